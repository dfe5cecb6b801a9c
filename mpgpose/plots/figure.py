"""Deterministic off-screen matplotlib figures: exact pixel size, byte-stable PNG and SVG files.

Figures are plain :class:`matplotlib.figure.Figure` objects on an Agg canvas (no pyplot, no
display, no global figure registry). A figure made with :func:`new_figure` has exactly
``width_px × height_px`` pixels in PNG at :data:`DPI`; the SVG of the same figure has the same
aspect, ``width_px * 72 / DPI`` by ``height_px * 72 / DPI`` points. :func:`save_figure` writes
atomically and strips everything that changes from run to run (SVG date, random SVG ids, PNG
software tag), so the same inputs and seed give the same bytes on one machine and lock.
"""

from __future__ import annotations

import io
import os
import sys
from pathlib import Path

import matplotlib

if "matplotlib.pyplot" not in sys.modules:  # never switch the backend under a running pyplot
    matplotlib.use("Agg")

import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from ..errors import InputError  # noqa: E402
from ..io.atomic import write_bytes_atomic  # noqa: E402

DPI = 100
"""Dots per inch of every figure: 1 pt = DPI/72 px in PNG."""

FORMATS = ("png", "svg")
_SVG_SALT = "mpgpose"
_RC = {
    "svg.hashsalt": _SVG_SALT,
    "svg.fonttype": "path",
    "path.simplify": True,
    "font.size": 9,
    "axes.titlesize": 9,
    "axes.labelsize": 8,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "legend.fontsize": 7,
}


def check_size(width_px: int, height_px: int) -> tuple[int, int]:
    """Validate a requested figure size in pixels (16 … 8000 each).

    Raises
    ------
    InputError
        Naming ``width_px`` or ``height_px``.
    """
    out = []
    for name, v in (("width_px", width_px), ("height_px", height_px)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or not 16 <= v <= 8000:
            raise InputError(f"must be an integer from 16 to 8000, got {v!r}", field=name)
        out.append(int(v))
    return out[0], out[1]


def new_figure(width_px: int, height_px: int) -> Figure:
    """A blank white figure of exactly ``width_px × height_px`` pixels (PNG) on an Agg canvas."""
    width_px, height_px = check_size(width_px, height_px)
    with matplotlib.rc_context(_RC):
        fig = Figure(figsize=(width_px / DPI, height_px / DPI), dpi=DPI, facecolor="white")
    FigureCanvasAgg(fig)
    return fig


def figure_format(path: str | os.PathLike, format: str | None = None) -> str:
    """``"png"`` or ``"svg"``: ``format`` if given, else from the extension of ``path``.

    Raises
    ------
    InputError
        For another format or extension.
    """
    f = (format or Path(path).suffix.lstrip(".")).lower()
    if f not in FORMATS:
        raise InputError(
            f"cannot write a figure as {f or '(no extension)'!r}: use .png or .svg",
            file=str(path),
        )
    return f


def figure_bytes(fig: Figure, format: str = "png") -> bytes:
    """The encoded figure (``png`` or ``svg``) with run-dependent metadata removed."""
    format = figure_format("x." + format)
    meta = {"Date": None} if format == "svg" else {"Software": None}
    buf = io.BytesIO()
    with matplotlib.rc_context(_RC):
        fig.savefig(buf, format=format, dpi=DPI, metadata=meta, facecolor=fig.get_facecolor())
    return buf.getvalue()


def save_figure(fig: Figure, path: str | os.PathLike, format: str | None = None) -> Path:
    """Write ``fig`` to ``path`` (PNG or SVG by extension or ``format``), atomically.

    Returns
    -------
    Path
        The written path.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError("is a directory, expected an output file name", file=str(path))
    data = figure_bytes(fig, figure_format(path, format))
    write_bytes_atomic(path, data)
    return path


def figure_to_rgb(fig: Figure) -> np.ndarray:
    """Draw ``fig`` and return its pixels, ``(H, W, 3)`` uint8 RGB (what the PNG holds)."""
    with matplotlib.rc_context(_RC):
        fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def rc_context():
    """The rc settings every mpgpose figure is built and drawn under (a context manager)."""
    return matplotlib.rc_context(_RC)
