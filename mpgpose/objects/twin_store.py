"""The mesh's shape symmetries and near-twins stored with the taught model (``shape_twins.json``).

:func:`mpgpose.objects.shape_symmetry.shape_symmetries` and
:func:`~mpgpose.objects.shape_symmetry.near_twins` search the mesh (surface samples, KD-tree
queries, trimmed ICP from 36 candidates): ~0.35 s per model and process for the near twins,
paid again in every ``mpgpose estimate`` process. ``mpgpose teach`` stores both in the taught
folder, like ``shape_features.npz``; loading uses the file when it was built with the same
parameters, builder version, diameter, ``models_info`` symmetries and mesh geometry, else the
search runs again (the same result, only slower).

Format ``mpgpose.shape_twins/1`` (JSON, floats written round-trip exact; docs/models.md)::

    {"format": "mpgpose.shape_twins/1", "builder_version": 1,
     "params": {"tol_frac": .., "near_tol_frac": .., "ring_step_deg": ..},
     "diameter_m": .., "mesh_sha256": "..", "known_symmetries": [[4x4], ...],
     "symmetries": [[4x4], ...],
     "near_twins": {"T": [[4x4], ...], "excess": [..], "ring": [..], "axis": [[3], ...],
                    "centre": [[3], ...], "step": [..]}}

Transforms are ``T_obj_obj`` in metres (object frame), rotations as 3x3 blocks; ``known_symmetries``
are the ``models_info`` discrete symmetries the search was given (metres).

This module reads and writes the file only; the search itself lives in shape_symmetry.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.atomic import write_text_atomic

FORMAT = "mpgpose.shape_twins/1"
FILE_NAME = "shape_twins.json"
#: Bumped whenever the search (samples, seeds, candidates, ICP) changes its result: a stored
#: file of another version is stale and the search runs again.
BUILDER_VERSION = 1
#: The parameters ``mpgpose teach`` stores the search for: the estimator's defaults
#: (``shape_symmetry.tol_frac``, ``twins.near_tol_frac``, ``twins.ring_step_deg`` of
#: mpgpose.pipeline.config; a test keeps them equal).
DEFAULT_PARAMS = {"tol_frac": 0.01, "near_tol_frac": 0.012, "ring_step_deg": 30.0}

# near-twin table: field -> shape after the leading J (None: no further axes)
_NEAR = {"T": (4, 4), "excess": (), "ring": (), "axis": (3,), "centre": (3,), "step": ()}


def twin_params(tol_frac: float, near_tol_frac: float, ring_step_deg: float) -> dict:
    """The parameter record stored with (and compared against) a shape-twins file."""
    return {"tol_frac": float(tol_frac), "near_tol_frac": float(near_tol_frac),
            "ring_step_deg": float(ring_step_deg)}  # fmt: skip


def _mats(known) -> list:
    return [np.asarray(S, float).reshape(4, 4).tolist() for S in (known or [])]


def save_twins(
    folder: str | Path, symmetries: list, near: dict, params: dict, diameter: float, digest: str,
    known=None,
) -> Path:  # fmt: skip
    """Write ``folder/shape_twins.json`` (atomic; the same search, the same bytes).

    ``symmetries``: :func:`~mpgpose.objects.shape_symmetry.shape_symmetries` at
    ``params["tol_frac"]``; ``near``: :func:`~mpgpose.objects.shape_symmetry.near_twins` at all
    three parameters; ``known``: the ``models_info`` discrete symmetries they were given.
    """
    doc = {
        "format": FORMAT, "builder_version": BUILDER_VERSION, "params": dict(params),
        "diameter_m": float(diameter), "mesh_sha256": digest, "known_symmetries": _mats(known),
        "symmetries": _mats(symmetries),
        "near_twins": {k: np.asarray(near[k]).tolist() for k in _NEAR},
    }  # fmt: skip
    path = Path(folder) / FILE_NAME
    write_text_atomic(path, json.dumps(doc, indent=1) + "\n")
    return path


def _array(doc: dict, key: str, shape: tuple, path: Path, field: str, dtype=float) -> np.ndarray:
    """``doc[key]`` as an array of ``(J, *shape)`` (J any), finite; else an InputError."""
    try:
        a = np.asarray(doc[key], dtype=dtype)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"missing or not numeric ({type(exc).__name__})", file=str(path),
                         field=field) from exc  # fmt: skip
    if a.size == 0:
        a = a.reshape((0, *shape))
    if a.ndim != 1 + len(shape) or a.shape[1:] != shape:
        raise InputError(f"expected shape (J, {', '.join(map(str, shape))}), got {a.shape}",
                         file=str(path), field=field)  # fmt: skip
    if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        raise InputError("contains non-finite values", file=str(path), field=field)
    return a


def _read(path: Path) -> dict:
    """The parsed, validated document; anything unreadable or malformed is an InputError."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"unreadable shape-twins file ({type(exc).__name__}: {exc}); delete it "
                         "or re-run `mpgpose teach`", file=str(path)) from exc  # fmt: skip
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else None
        raise InputError(f"expected format {FORMAT!r}, got {got!r}", file=str(path),
                         field="format")  # fmt: skip
    near = doc.get("near_twins")
    if not isinstance(near, dict):
        raise InputError("expected an object", file=str(path), field="near_twins")
    arrays = {k: _array(near, k, s, path, f"near_twins.{k}", bool if k == "ring" else float)
              for k, s in _NEAR.items()}  # fmt: skip
    if len({len(a) for a in arrays.values()}) != 1:
        raise InputError("array lengths disagree", file=str(path), field="near_twins")
    doc["near_twins"] = arrays
    doc["symmetries"] = _array(doc, "symmetries", (4, 4), path, "symmetries")
    doc["known_symmetries"] = _array(doc, "known_symmetries", (4, 4), path, "known_symmetries")
    return doc


def load_twins(
    path: str | Path, params: dict, diameter: float, digest: str, known=None
) -> tuple[list, dict] | None:
    """``(symmetries, near_twins)`` stored at ``path`` if they match, else None (stale).

    Matching: the same builder version, the stored parameters equal to every key ``params``
    gives (all three for the near twins; ``{"tol_frac": ..}`` is enough for the exact
    symmetries alone), ``diameter`` within 1e-9 m, the same
    mesh digest and ``models_info`` discrete symmetries (``known``, within 1e-12). A missing
    file is None too. The symmetries are a list of ``(4,4)``, the near twins the dict of
    :func:`~mpgpose.objects.shape_symmetry.near_twins`.

    Raises
    ------
    InputError
        The file exists but is not a readable ``mpgpose.shape_twins/1`` file (names it).
    """
    path = Path(path)
    if not path.is_file():
        return None
    doc = _read(path)
    stored = doc.get("params")
    if doc.get("builder_version") != BUILDER_VERSION or not isinstance(stored, dict):
        return None
    if any(k not in DEFAULT_PARAMS or stored.get(k) != float(v) for k, v in params.items()):
        return None
    if doc.get("mesh_sha256") != digest:
        return None
    d = doc.get("diameter_m")
    if not isinstance(d, float) or abs(d - float(diameter)) > 1e-9:
        return None
    want = np.asarray(_mats(known), float).reshape(-1, 4, 4)
    got = doc["known_symmetries"]
    if got.shape != want.shape or not np.allclose(got, want, rtol=0, atol=1e-12):
        return None
    return list(doc["symmetries"]), doc["near_twins"]
