"""Taught SIFT features of an object: struct of arrays and the versioned on-disk format.

Format ``mpgpose.features/1`` is a folder (usually ``<models>/taught/obj_<id>/``) holding

* ``features.json``: header, first key ``"format": "mpgpose.features/1"``; then ``obj_id``,
  ``mesh`` (path of the mesh, relative to this folder), ``length_unit`` (``"m"``), ``count``,
  ``descriptor`` (``{"type": "opencv-sift", "dim": 128, "file": "descriptors.npy",
  "dtype": "float32", "sha256": ...}``), ``columns`` (the CSV header), ``table`` (the CSV file
  name, its ``sha256``) and ``teach`` (the parameters and statistics of the teaching run);
* ``features.csv``: one row per feature, columns
  ``id,x,y,z,nx,ny,nz,rx,ry,rz,scale,view_cone_deg,n_obs,detect_rate,sym_group,source``:
  position ``(x, y, z)`` in the object frame (m), outward unit normal ``n``, unit reference
  direction ``r`` (tangent to the surface, the 3-D direction the keypoint orientation points
  along), ``scale`` (m, the keypoint diameter on the surface), ``view_cone_deg`` (largest angle
  between the normal and the viewing ray at which it was detected), ``n_obs`` (detections
  merged), ``detect_rate`` (detections / views in which the point was visible inside its
  cone), ``sym_group`` (features mapped onto each other by the object's symmetries share it),
  ``source`` (0 = rendered views, 1 = reference images);
* ``descriptors.npy``: (N, 128) float32, row i belongs to CSV row i.

Floats are written in shortest round-trip form; the same features give the same bytes.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.atomic import write_bytes_atomic, write_text_atomic
from ..io.jsonfile import read_json

FORMAT = "mpgpose.features/1"
COLUMNS = ["id", "x", "y", "z", "nx", "ny", "nz", "rx", "ry", "rz", "scale", "view_cone_deg",
           "n_obs", "detect_rate", "sym_group", "source"]  # fmt: skip


@dataclass
class TaughtFeatures:
    """Taught features of one object (object frame, metres).

    Attributes
    ----------
    positions
        (N, 3) points ``p_obj`` on the surface (m).
    normals
        (N, 3) outward unit surface normals.
    ref_dirs
        (N, 3) unit tangent directions along the keypoint orientation.
    scales
        (N,) keypoint diameter on the surface (m).
    descriptors
        (N, 128) float32 SIFT descriptors.
    view_cone_deg
        (N,) half-angle (degrees, from the normal) of the measured detection cone.
    n_obs
        (N,) int number of merged detections.
    detect_rate
        (N,) fraction of views in which the point was visible in its cone and detected.
    sym_group
        (N,) int symmetry-equivalence group.
    source
        (N,) int 0 = rendered views, 1 = reference images.
    meta
        Header fields (obj_id, mesh, teach parameters, ...).
    """

    positions: np.ndarray
    normals: np.ndarray
    ref_dirs: np.ndarray
    scales: np.ndarray
    descriptors: np.ndarray
    view_cone_deg: np.ndarray
    n_obs: np.ndarray
    detect_rate: np.ndarray
    sym_group: np.ndarray
    source: np.ndarray
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.positions)

    def subset(self, idx) -> TaughtFeatures:
        """The features selected by an index array or boolean mask."""
        f = {k: getattr(self, k)[idx] for k in _ARRAYS}
        return TaughtFeatures(**f, meta=dict(self.meta))

    def validate(self, file: str | None = None) -> None:
        """Check shapes, finiteness and unit vectors; raise InputError naming the field."""
        n = len(self.positions)
        shapes = {"positions": (n, 3), "normals": (n, 3), "ref_dirs": (n, 3), "scales": (n,),
                  "descriptors": (n, 128), "view_cone_deg": (n,), "n_obs": (n,),
                  "detect_rate": (n,), "sym_group": (n,), "source": (n,)}  # fmt: skip
        for k, shp in shapes.items():
            a = np.asarray(getattr(self, k))
            if a.shape != shp:
                raise InputError(f"expected shape {shp}, got {a.shape}", file=file, field=k)
            if not np.all(np.isfinite(a)):
                raise InputError("contains non-finite values", file=file, field=k)
        for k in ("normals", "ref_dirs"):
            nrm = np.linalg.norm(getattr(self, k), axis=1)
            if n and np.abs(nrm - 1).max() > 1e-4:
                raise InputError("vectors must have unit length", file=file, field=k)


_ARRAYS = ["positions", "normals", "ref_dirs", "scales", "descriptors", "view_cone_deg",
           "n_obs", "detect_rate", "sym_group", "source"]  # fmt: skip


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _npy_bytes(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(a, dtype="<f4"), allow_pickle=False)
    return buf.getvalue()


def _f(x: float) -> str:
    r = repr(float(x))
    return "0.0" if r == "-0.0" else r


def save_features(folder: str | Path, feats: TaughtFeatures) -> None:
    """Write ``feats`` to ``folder`` in format ``mpgpose.features/1`` (atomic, deterministic)."""
    feats.validate()
    folder = Path(folder)
    n = len(feats)
    rows = [",".join(COLUMNS)]
    P, Nn, Rr = feats.positions, feats.normals, feats.ref_dirs
    for i in range(n):
        vals = [str(i), *(_f(v) for v in P[i]), *(_f(v) for v in Nn[i]), *(_f(v) for v in Rr[i]),
                _f(feats.scales[i]), _f(feats.view_cone_deg[i]), str(int(feats.n_obs[i])),
                _f(feats.detect_rate[i]), str(int(feats.sym_group[i])),
                str(int(feats.source[i]))]  # fmt: skip
        rows.append(",".join(vals))
    csv = ("\n".join(rows) + "\n").encode("utf-8")
    npy = _npy_bytes(feats.descriptors)
    header = {"format": FORMAT}
    meta = dict(feats.meta)
    for k in ("obj_id", "mesh"):
        if k in meta:
            header[k] = meta.pop(k)
    header["length_unit"] = "m"
    header["count"] = n
    header["descriptor"] = {"type": "opencv-sift", "dim": 128, "file": "descriptors.npy",
                            "dtype": "float32", "sha256": _sha(npy)}  # fmt: skip
    header["table"] = {"file": "features.csv", "sha256": _sha(csv)}
    header["columns"] = COLUMNS
    header.update(meta)
    write_bytes_atomic(folder / "descriptors.npy", npy)
    write_bytes_atomic(folder / "features.csv", csv)
    write_text_atomic(folder / "features.json", json.dumps(header, indent=2) + "\n")


def load_features(folder: str | Path) -> TaughtFeatures:
    """Load and validate a ``mpgpose.features/1`` folder (or its ``features.json``).

    Raises
    ------
    InputError
        Naming the file and field that is missing, malformed or inconsistent.
    """
    folder = Path(folder)
    if folder.name == "features.json":
        folder = folder.parent
    hp = folder / "features.json"
    header = read_json(hp, missing="no taught features here (run `mpgpose teach` first)")
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        got = header.get("format") if isinstance(header, dict) else None
        raise InputError(f"expected format {FORMAT!r}, got {got!r}", file=str(hp), field="format")
    for k in ("count", "descriptor", "table", "columns"):
        if k not in header:
            raise InputError("missing field", file=str(hp), field=k)
    if header.get("length_unit", "m") != "m":
        raise InputError("only 'm' is supported", file=str(hp), field="length_unit")
    if list(header["columns"]) != COLUMNS:
        raise InputError(f"columns must be {COLUMNS}", file=str(hp), field="columns")
    n = header["count"]
    if not isinstance(n, int) or n < 0:
        raise InputError("must be a non-negative integer", file=str(hp), field="count")
    tp = folder / header["table"].get("file", "features.csv")
    dp = folder / header["descriptor"].get("file", "descriptors.npy")
    for p, fld in ((tp, "table.file"), (dp, "descriptor.file")):
        if not p.is_file():
            raise InputError("file named in the header is missing", file=str(hp), field=fld)
    csv = tp.read_bytes()
    npy = dp.read_bytes()
    for data, sec, p in ((csv, "table", tp), (npy, "descriptor", dp)):
        want = header[sec].get("sha256")
        if want is not None and want != _sha(data):
            raise InputError(f"checksum mismatch with features.json {sec}.sha256 (file changed?)",
                             file=str(p))  # fmt: skip
    lines = csv.decode("utf-8").strip().splitlines()
    if not lines or lines[0].split(",") != COLUMNS:
        raise InputError(f"header row must be {','.join(COLUMNS)}", file=str(tp), field="row 1")
    if len(lines) - 1 != n:
        raise InputError(f"{len(lines) - 1} rows but count is {n}", file=str(tp))
    try:
        tab = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]], float)
    except ValueError as exc:
        raise InputError(f"non-numeric value: {exc}", file=str(tp)) from exc
    tab = tab.reshape(n, len(COLUMNS))
    try:
        desc = np.load(io.BytesIO(npy), allow_pickle=False)
    except Exception as exc:
        raise InputError(f"not a .npy array: {exc}", file=str(dp)) from exc
    if desc.shape != (n, 128):
        raise InputError(f"expected shape ({n}, 128), got {desc.shape}", file=str(dp))
    c = {name: tab[:, i] for i, name in enumerate(COLUMNS)}
    structural = ("format", "count", "descriptor", "table", "columns", "length_unit")
    meta = {k: v for k, v in header.items() if k not in structural}
    feats = TaughtFeatures(
        positions=np.stack([c["x"], c["y"], c["z"]], 1),
        normals=np.stack([c["nx"], c["ny"], c["nz"]], 1),
        ref_dirs=np.stack([c["rx"], c["ry"], c["rz"]], 1),
        scales=c["scale"],
        descriptors=desc.astype(np.float32),
        view_cone_deg=c["view_cone_deg"],
        n_obs=c["n_obs"].astype(np.int64),
        detect_rate=c["detect_rate"],
        sym_group=c["sym_group"].astype(np.int64),
        source=c["source"].astype(np.int64),
        meta=meta,
    )
    feats.validate(file=str(tp))
    return feats
