"""Middlebury stereo files: ``calib.txt`` (2014 format) and ground-truth disparity images.

``calib.txt`` holds ``key=value`` lines (values may span lines)::

    cam0=[f 0 cx0; 0 f cy; 0 0 1]    left intrinsics (px)
    cam1=[f 0 cx1; 0 f cy; 0 0 1]    right intrinsics (px)
    doffs=cx1-cx0                    principal-point offset (px)
    baseline=193.001                 mm
    width=741 height=497 ndisp=70 vmin=7 vmax=65 ...

The pair is rectified; depth is ``Z = baseline * f / (d + doffs)``. :func:`read_middlebury_calib`
returns lengths in metres (mpgpose convention).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..units import MM


@dataclass
class MiddleburyCalib:
    """Contents of a Middlebury ``calib.txt``.

    Attributes
    ----------
    K0, K1
        (3, 3) intrinsics of the left (im0) and right (im1) image (px).
    doffs
        ``cx1 - cx0`` (px).
    baseline
        Baseline (m).
    extra
        The other numeric keys (width, height, ndisp, vmin, vmax, ...), as floats.
    """

    K0: np.ndarray
    K1: np.ndarray
    doffs: float
    baseline: float
    extra: dict = field(default_factory=dict)


def read_middlebury_calib(path: str | Path) -> MiddleburyCalib:
    """Parse a Middlebury 2014 ``calib.txt``; errors name the file and the key."""
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found", file=str(path))
    text = path.read_text(encoding="utf-8", errors="replace")
    vals: dict[str, str] = {}
    for m in re.finditer(r"([A-Za-z_][A-Za-z0-9_]*)\s*=\s*(\[[^\]]*\]|[^\s\[]+)", text):
        vals[m.group(1)] = m.group(2)

    def num(key: str) -> float:
        if key not in vals:
            raise InputError(f"missing {key}", file=str(path), field=key)
        try:
            return float(vals[key])
        except ValueError as exc:
            raise InputError(f"not a number: {vals[key]!r}", file=str(path), field=key) from exc

    def mat(key: str) -> np.ndarray:
        if key not in vals:
            raise InputError(f"missing {key}", file=str(path), field=key)
        toks = vals[key].strip("[]").replace(";", " ").split()
        try:
            a = np.array([float(t) for t in toks])
        except ValueError as exc:
            raise InputError("expected 9 numbers", file=str(path), field=key) from exc
        if a.size != 9 or not np.all(np.isfinite(a)):
            raise InputError(f"expected 9 numbers, got {a.size}", file=str(path), field=key)
        return a.reshape(3, 3)

    K0, K1 = mat("cam0"), mat("cam1")
    b = num("baseline")
    if not b > 0:
        raise InputError(f"must be > 0, got {b}", file=str(path), field="baseline")
    doffs = num("doffs") if "doffs" in vals else float(K1[0, 2] - K0[0, 2])
    extra = {}
    for k, v in vals.items():
        if k in ("cam0", "cam1", "doffs", "baseline"):
            continue
        try:
            extra[k] = float(v)
        except ValueError:
            continue
    return MiddleburyCalib(K0=K0, K1=K1, doffs=doffs, baseline=b / MM, extra=extra)


def read_png_disparity(path: str | Path, scale: float = 4.0) -> np.ndarray:
    """Read an 8/16-bit Middlebury GT disparity PNG: ``d = value / scale`` px, NaN where 0.

    The 2003 quarter-size sets (Cones, Teddy ``disp2.png``) use ``scale = 4``.

    Returns
    -------
    numpy.ndarray
        (H, W) float32 disparity (px), NaN where unknown.
    """
    import cv2

    path = Path(path)
    a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if a is None:
        raise InputError("cannot read disparity image", file=str(path))
    if a.ndim == 3:
        a = a[..., 0]
    d = a.astype(np.float32) / np.float32(scale)
    d[a == 0] = np.nan
    return d
