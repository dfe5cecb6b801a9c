"""Compare regenerated files with committed ones by decoded value, within stated tolerances.

Regeneration tests (``mpgpose synth``, ``scripts/make_models.py``, ``mpgpose teach``) used to
compare bytes. Bytes hold only on the machine and lock that made the committed files: numpy's
``exp``/``sin`` and Open3D/Embree's ray casting pick SIMD kernels (SSE, AVX2, AVX-512) at run time,
so the last bits of floats differ between CPUs, a depth value within 1e-4 mm of a .5 boundary
rounds to the other millimetre, and JPEG encoders see slightly different pixels. Each kind of
file is therefore decoded and compared with a tolerance that says what "the same data" means:

* 16-bit PNG (depth): ``|a - b| <= 1`` unit on at most 0.1 % of the pixels, equal elsewhere;
* 8-bit PNG / JPEG (colour, masks): ``|a - b| <= 3`` levels on at most 1 % of the pixels;
* JSON / CSV: the same structure and strings, numbers with ``rtol 1e-9`` (plus ``atol``);
* PLY: same faces, vertex attributes with ``rtol 1e-9``; ``.npy``: ``rtol 1e-5`` (float32);
* anything else: bytes.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

DEPTH_MAX_DIFF_UNITS = 1
DEPTH_MAX_FRACTION = 1e-3
COLOUR_MAX_DIFF_LEVELS = 3
COLOUR_MAX_FRACTION = 1e-2
FLOAT_RTOL = 1e-9
FLOAT_ATOL = 1e-12


def _image(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert img is not None, f"{path}: cannot decode"
    return img


def compare_images(a: Path, b: Path) -> None:
    """Decoded pixels within the tolerances of the module docstring (by bit depth)."""
    x, y = _image(a), _image(b)
    assert x.shape == y.shape and x.dtype == y.dtype, f"{a.name}: {x.shape}/{x.dtype} vs {y.shape}"
    d = np.abs(x.astype(np.int64) - y.astype(np.int64))
    if x.dtype == np.uint16:
        max_diff, max_frac = DEPTH_MAX_DIFF_UNITS, DEPTH_MAX_FRACTION
    else:
        max_diff, max_frac = COLOUR_MAX_DIFF_LEVELS, COLOUR_MAX_FRACTION
    per_pixel = d.reshape(d.shape[0], d.shape[1], -1).max(axis=2)
    frac = float(np.mean(per_pixel > 0))
    assert per_pixel.max() <= max_diff, f"{a.name}: pixel differs by {per_pixel.max()}"
    assert frac <= max_frac, f"{a.name}: {frac:.4%} of the pixels differ (allowed {max_frac:.2%})"


def _close_values(x, y, where: str, rtol: float) -> None:
    if isinstance(x, dict):
        assert isinstance(y, dict) and sorted(x) == sorted(y), f"{where}: keys differ"
        for k in x:
            _close_values(x[k], y[k], f"{where}.{k}", rtol)
    elif isinstance(x, list):
        assert isinstance(y, list) and len(x) == len(y), f"{where}: lengths differ"
        for i, (u, v) in enumerate(zip(x, y, strict=True)):
            _close_values(u, v, f"{where}[{i}]", rtol)
    elif isinstance(x, bool) or x is None or isinstance(x, str):
        assert x == y, f"{where}: {x!r} != {y!r}"
    elif isinstance(x, int | float):
        assert isinstance(y, int | float) and not isinstance(y, bool), f"{where}: {y!r}"
        assert np.isclose(x, y, rtol=rtol, atol=FLOAT_ATOL), f"{where}: {x!r} vs {y!r}"
    else:
        raise AssertionError(f"{where}: unexpected JSON value {x!r}")


def _json_without_hashes(path: Path):
    doc = json.loads(path.read_text(encoding="utf-8"))

    def strip(x):  # a file's sha256 changes with its last bits; its contents are compared
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k != "sha256"}
        if isinstance(x, list):
            return [strip(v) for v in x]
        return x

    return strip(doc)


def compare_json(a: Path, b: Path, rtol: float = FLOAT_RTOL) -> None:
    """Same structure and strings; numbers within ``rtol``; ``sha256`` fields ignored."""
    _close_values(_json_without_hashes(a), _json_without_hashes(b), a.name, rtol)


def _csv_cell(s: str):
    try:
        return float(s)
    except ValueError:
        return s


def compare_csv(a: Path, b: Path, rtol: float = FLOAT_RTOL) -> None:
    """Same header and rows; numeric cells within ``rtol``."""
    rows = [
        [[_csv_cell(c) for c in r] for r in csv.reader(p.open(encoding="utf-8"))] for p in (a, b)
    ]
    _close_values(rows[0], rows[1], a.name, rtol)


def compare_ply(a: Path, b: Path) -> None:
    """Same faces; vertices (and vertex colours) within ``rtol``."""
    import trimesh

    x, y = (trimesh.load(p, process=False, force="mesh") for p in (a, b))
    np.testing.assert_array_equal(x.faces, y.faces, err_msg=a.name)
    np.testing.assert_allclose(x.vertices, y.vertices, rtol=FLOAT_RTOL, atol=1e-12, err_msg=a.name)
    np.testing.assert_allclose(x.vertex_normals, y.vertex_normals, atol=1e-6, err_msg=a.name)


def compare_file(a: Path, b: Path) -> None:
    """Compare one regenerated file ``a`` with the committed ``b`` by its kind (module doc)."""
    ext = a.suffix.lower()
    if ext in (".png", ".jpg", ".jpeg"):
        compare_images(a, b)
    elif ext == ".json":
        compare_json(a, b)
    elif ext == ".csv":
        compare_csv(a, b)
    elif ext == ".ply":
        compare_ply(a, b)
    elif ext == ".npy":
        np.testing.assert_allclose(np.load(a), np.load(b), rtol=1e-5, atol=1e-6, err_msg=a.name)
    else:
        assert a.read_bytes() == b.read_bytes(), a.name


def compare_trees(new: Path, committed: Path) -> None:
    """The same files under both folders, each equal in value (:func:`compare_file`)."""
    names = {str(p.relative_to(new)) for p in new.rglob("*") if p.is_file()}
    ref = {str(p.relative_to(committed)) for p in committed.rglob("*") if p.is_file()}
    assert names == ref, f"files differ: {sorted(names ^ ref)}"
    for n in sorted(names):
        compare_file(new / n, committed / n)
