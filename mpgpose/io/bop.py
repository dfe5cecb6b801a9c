"""Reading and writing BOP datasets (scene folders, models_info), with mm <-> m at the boundary.

BOP (https://bop.felk.cvut.cz/) stores a scene as a folder::

    <scene>/rgb/000000.png         colour image (or .jpg)
    <scene>/depth/000000.png       uint16 depth, depth_mm = value * depth_scale
    <scene>/scene_camera.json      {"0": {"cam_K": [9 floats, row-major], "depth_scale": s, ...}}
    <scene>/scene_gt.json          {"0": [{"cam_R_m2c": [9], "cam_t_m2c": [3, mm], "obj_id": n}]}
    <scene>/scene_gt_info.json     {"0": [{"bbox_obj": [x,y,w,h], "visib_fract": f, ...}]}

Pose estimates are exchanged as a BOP results CSV (:func:`results_csv_text`,
:func:`read_results_csv`; an ``estimate`` run's ``results.csv``).

Poses map model to camera coordinates, ``p_cam = R p_obj + t`` (the mpgpose convention).
mpgpose adds, for rectified stereo pairs in ``left/`` and ``right/``, the key ``"baseline"``
(mm) to each ``scene_camera.json`` entry: the right camera is the left (= ``rgb``) camera
translated by ``+baseline`` along its x axis, with the same ``cam_K``.

Inside mpgpose all lengths are metres; these functions convert. JSON is written with keys in
ascending numeric order and floats in shortest round-trip form, so output is deterministic.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..units import MM
from .atomic import write_text_atomic
from .images import check_image_file
from .jsonfile import read_json


# ---------------------------------------------------------------------- JSON helpers
def _fmt(x) -> str:
    if isinstance(x, bool) or x is None:
        return json.dumps(x)
    if isinstance(x, int | np.integer):
        return str(int(x))
    if isinstance(x, float | np.floating):
        f = float(x)
        if not math.isfinite(f):
            raise InputError(f"non-finite number {f} cannot be written to JSON")
        if f == int(f) and abs(f) < 1e15:
            return f"{int(f)}.0"
        return repr(f)
    if isinstance(x, str):
        return json.dumps(x)
    if isinstance(x, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))}: {_fmt(v)}" for k, v in x.items()) + "}"
    if isinstance(x, list | tuple | np.ndarray):
        return "[" + ", ".join(_fmt(v) for v in list(x)) + "]"
    raise TypeError(f"cannot write {type(x)} to JSON")


def dumps_bop(d: dict) -> str:
    """Serialize a BOP-style dict {int: value}: one top-level key per line, stable and exact."""
    keys = sorted(d, key=lambda k: int(k))
    lines = [f"  {json.dumps(str(k))}: {_fmt(d[k])}" for k in keys]
    return "{\n" + ",\n".join(lines) + "\n}\n"


def _load_json(path: Path) -> dict:
    data = read_json(path)
    if not isinstance(data, dict):
        raise InputError("expected a JSON object at top level", file=str(path))
    return data


def _floats(v, n: int, path: Path, fld: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InputError("expected numbers", file=str(path), field=fld) from exc
    if a.size != n or not np.all(np.isfinite(a)):
        raise InputError(f"expected {n} finite numbers, got {a.size}", file=str(path), field=fld)
    return a


def _im_key(k: str, path: Path) -> int:
    """A top-level key of a BOP scene file: a non-negative integer image id in a string."""
    if not (isinstance(k, str) and k.strip().isdigit()):
        raise InputError("expected an image id (a non-negative integer) as key",
                         file=str(path), field=repr(k))  # fmt: skip
    return int(k)


def _mapping(e, path: Path, fld: str) -> dict:
    if not isinstance(e, dict):
        raise InputError(f"expected a JSON object, got {type(e).__name__}", file=str(path),
                         field=fld)  # fmt: skip
    return e


def positive_number(v, path: str | Path | None, fld: str, unit: str = "") -> float:
    """``v`` as a finite float > 0, else an :class:`InputError` naming ``fld``."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        x = math.nan
    if isinstance(v, bool) or not (math.isfinite(x) and x > 0):
        raise InputError(f"expected a finite number > 0{unit}, got {v!r}",
                         file=None if path is None else str(path), field=fld)  # fmt: skip
    return x


def check_intrinsics(K: np.ndarray, file: str | None, field: str) -> np.ndarray:
    """Check a (3, 3) pinhole matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` (pixels).

    ``fx`` and ``fy`` must be > 0 (a negative or zero focal length mirrors or collapses the
    image and still "works", giving wrong poses), the other entries finite, the last row
    ``0 0 1`` and ``K[1, 0]`` zero. Returns ``K`` as float64; raises :class:`InputError`
    naming ``file`` and ``field`` otherwise.
    """
    try:
        K = np.asarray(K, np.float64).reshape(3, 3)
    except (TypeError, ValueError):
        raise InputError("expected 9 numbers (row-major 3x3)", file=file, field=field) from None
    if not np.all(np.isfinite(K)):
        raise InputError("expected finite numbers", file=file, field=field)
    for name, v in (("fx", K[0, 0]), ("fy", K[1, 1])):
        if not v > 0:
            raise InputError(f"focal length {name} must be > 0 (pixels), got {v:g}", file=file,
                             field=field)  # fmt: skip
    if K[1, 0] != 0 or not np.allclose(K[2], [0, 0, 1], rtol=0, atol=1e-9):
        raise InputError("not a pinhole matrix: expected [fx, s, cx, 0, fy, cy, 0, 0, 1]",
                         file=file, field=field)  # fmt: skip
    return K


# ---------------------------------------------------------------------- cameras
@dataclass
class CameraInfo:
    """Intrinsics of one frame.

    Attributes
    ----------
    K
        (3, 3) pinhole matrix in pixels (OpenCV axes: x right, y down, z forward).
    depth_scale
        depth in mm = PNG value * depth_scale.
    baseline
        Stereo baseline in metres (right camera at +baseline along x), or None.
    extra
        Other keys of the entry, passed through unchanged.
    """

    K: np.ndarray
    depth_scale: float = 1.0
    baseline: float | None = None
    extra: dict = field(default_factory=dict)


def read_scene_camera(path: str | Path) -> dict[int, CameraInfo]:
    """Read ``scene_camera.json`` into {im_id: CameraInfo} (baseline converted to metres)."""
    path = Path(path)
    out: dict[int, CameraInfo] = {}
    for k, e in _load_json(path).items():
        iid = _im_key(k, path)
        e = _mapping(e, path, str(k))
        if "cam_K" not in e:
            raise InputError("missing cam_K (9 numbers, row-major)", file=str(path),
                             field=f"{k}.cam_K")  # fmt: skip
        K = check_intrinsics(_floats(e["cam_K"], 9, path, f"{k}.cam_K"), str(path), f"{k}.cam_K")
        extra = {kk: vv for kk, vv in e.items() if kk not in ("cam_K", "depth_scale", "baseline")}
        b = e.get("baseline")
        out[iid] = CameraInfo(
            K=K,
            depth_scale=positive_number(e.get("depth_scale", 1.0), path, f"{k}.depth_scale"),
            baseline=None if b is None else positive_number(b, path, f"{k}.baseline", " (mm)") / MM,
            extra=extra,
        )
    return out


def write_scene_camera(path: str | Path, cams: dict[int, CameraInfo]) -> None:
    """Write {im_id: CameraInfo} as ``scene_camera.json`` (baseline in mm)."""
    d = {}
    for k, c in cams.items():
        e = {"cam_K": [float(x) for x in np.asarray(c.K).reshape(-1)],
             "depth_scale": float(c.depth_scale)}  # fmt: skip
        if c.baseline is not None:
            e["baseline"] = float(c.baseline) * MM
        e.update(c.extra)
        d[int(k)] = e
    write_text_atomic(path, dumps_bop(d))


# ---------------------------------------------------------------------- ground truth
@dataclass
class GtPose:
    """One annotated object instance: ``p_cam = R_cam_obj p_obj + t_cam_obj`` (metres)."""

    obj_id: int
    R_cam_obj: np.ndarray
    t_cam_obj: np.ndarray

    @property
    def T_cam_obj(self) -> np.ndarray:
        """(4, 4) homogeneous transform object -> camera, translation in metres."""
        T = np.eye(4)
        T[:3, :3] = self.R_cam_obj
        T[:3, 3] = self.t_cam_obj
        return T

    def quaternion_wxyz(self) -> np.ndarray:
        """(4,) unit quaternion (qw, qx, qy, qz) of ``R_cam_obj`` (orthonormalized first)."""
        from scipy.spatial.transform import Rotation

        U, _, Vt = np.linalg.svd(self.R_cam_obj)
        R = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
        x, y, z, w = Rotation.from_matrix(R).as_quat()
        q = np.array([w, x, y, z])
        return q if q[0] >= 0 else -q


def read_scene_gt(path: str | Path) -> dict[int, list[GtPose]]:
    """Read ``scene_gt.json`` into {im_id: [GtPose, ...]} with translations in metres."""
    path = Path(path)
    out: dict[int, list[GtPose]] = {}
    for k, lst in _load_json(path).items():
        iid = _im_key(k, path)
        if not isinstance(lst, list):
            raise InputError("expected a list of instances", file=str(path), field=str(k))
        poses = []
        for j, e in enumerate(lst):
            f = f"{k}[{j}]"
            e = _mapping(e, path, f)
            for key in ("cam_R_m2c", "cam_t_m2c", "obj_id"):
                if key not in e:
                    raise InputError(f"missing {key}", file=str(path), field=f"{f}.{key}")
            R = _floats(e["cam_R_m2c"], 9, path, f"{f}.cam_R_m2c").reshape(3, 3)
            t = _floats(e["cam_t_m2c"], 3, path, f"{f}.cam_t_m2c") / MM
            poses.append(GtPose(obj_id=obj_id_value(e["obj_id"], path, f"{f}.obj_id"),
                                R_cam_obj=R, t_cam_obj=t))  # fmt: skip
        out[iid] = poses
    return out


def obj_id_value(v, path: str | Path | None, fld: str) -> int:
    """``v`` as an object id (a non-negative integer; ``3.0`` is accepted), else InputError."""
    ok = isinstance(v, int | np.integer) and not isinstance(v, bool)
    if isinstance(v, float) and v.is_integer():
        ok, v = True, int(v)
    if not ok or v < 0:
        raise InputError(f"expected an object id (an integer >= 0), got {v!r}",
                         file=None if path is None else str(path), field=fld)  # fmt: skip
    return int(v)


def write_scene_gt(path: str | Path, gt: dict[int, list[GtPose]]) -> None:
    """Write {im_id: [GtPose]} as ``scene_gt.json`` (translations in mm)."""
    d = {}
    for k, lst in gt.items():
        d[int(k)] = [
            {
                "cam_R_m2c": [float(x) for x in np.asarray(p.R_cam_obj).reshape(-1)],
                "cam_t_m2c": [float(x) * MM for x in np.asarray(p.t_cam_obj).reshape(-1)],
                "obj_id": int(p.obj_id),
            }  # fmt: skip
            for p in lst
        ]
    write_text_atomic(path, dumps_bop(d))


def read_scene_gt_info(path: str | Path) -> dict[int, list[dict]]:
    """Read ``scene_gt_info.json`` ({im_id: [{bbox_obj, bbox_visib, px_count_*, visib_fract}]})."""
    path = Path(path)
    out = {}
    for k, v in _load_json(path).items():
        if not isinstance(v, list):
            raise InputError("expected a list of instances", file=str(path), field=str(k))
        out[_im_key(k, path)] = [_mapping(e, path, f"{k}[{j}]") for j, e in enumerate(v)]
    return out


def write_scene_gt_info(path: str | Path, info: dict[int, list[dict]]) -> None:
    """Write ``scene_gt_info.json`` (values as given: pixel counts, boxes, fractions)."""
    write_text_atomic(path, dumps_bop({int(k): v for k, v in info.items()}))


# ---------------------------------------------------------------------- depth images
def read_depth(path: str | Path, depth_scale: float) -> np.ndarray:
    """Read a 16-bit BOP depth PNG; return (H, W) float64 depth in metres, 0 where missing."""
    import cv2

    path = Path(path)
    check_image_file(path, depth=True)
    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None:
        raise InputError("cannot read depth image", file=str(path))
    if d.ndim != 2:
        raise InputError(f"depth image must be single-channel, got shape {d.shape}", file=str(path))
    if d.dtype != np.uint16:
        raise InputError(f"depth image is {d.dtype}; expected uint16 (BOP depth, depth_mm = "
                         f"value * depth_scale)", file=str(path))  # fmt: skip
    return d.astype(np.float64) * float(depth_scale) / MM


def depth_to_png_values(depth_m: np.ndarray, depth_scale: float) -> np.ndarray:
    """(H, W) metres -> uint16 PNG values (``round(depth_mm / depth_scale)``, 0 = missing)."""
    v = np.rint(np.nan_to_num(depth_m, nan=0.0) * MM / depth_scale)
    return np.clip(v, 0, 65535).astype(np.uint16)


# ---------------------------------------------------------------------- models_info
@dataclass
class ModelInfo:
    """One entry of ``models_info.json``, in metres.

    Attributes
    ----------
    diameter
        Largest vertex distance (m).
    min_xyz, size_xyz
        (3,) bounding-box corner and extents (m), object frame.
    symmetries_discrete
        List of (4, 4) ``T_obj_obj`` (translation in m) leaving the appearance unchanged.
    symmetries_continuous
        List of dicts ``{"axis": (3,), "offset": (3,) m}``.
    """

    diameter: float
    min_xyz: np.ndarray
    size_xyz: np.ndarray
    symmetries_discrete: list[np.ndarray] = field(default_factory=list)
    symmetries_continuous: list[dict] = field(default_factory=list)


def read_models_info(path: str | Path) -> dict[int, ModelInfo]:
    """Read BOP ``models_info.json`` (mm) into {obj_id: ModelInfo} (m)."""
    path = Path(path)
    out: dict[int, ModelInfo] = {}
    for k, e in _load_json(path).items():
        f = str(k)
        for key in ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z"):
            if key not in e:
                raise InputError(f"missing {key}", file=str(path), field=f"{f}.{key}")
        syms = []
        for j, s in enumerate(e.get("symmetries_discrete", [])):
            T = _floats(s, 16, path, f"{f}.symmetries_discrete[{j}]").reshape(4, 4).copy()
            T[:3, 3] /= MM
            syms.append(T)
        cont = []
        for j, s in enumerate(e.get("symmetries_continuous", [])):
            fld = f"{f}.symmetries_continuous[{j}]"
            axis = _floats(s.get("axis"), 3, path, fld + ".axis")
            off = _floats(s.get("offset", [0, 0, 0]), 3, path, fld + ".offset") / MM
            cont.append({"axis": axis / np.linalg.norm(axis), "offset": off})
        out[int(k)] = ModelInfo(
            diameter=float(e["diameter"]) / MM,
            min_xyz=np.array([e["min_x"], e["min_y"], e["min_z"]], float) / MM,
            size_xyz=np.array([e["size_x"], e["size_y"], e["size_z"]], float) / MM,
            symmetries_discrete=syms,
            symmetries_continuous=cont,
        )
    return out


def models_info_entry(info: ModelInfo, ndigits: int = 6) -> dict:
    """The BOP JSON entry (mm) of one ModelInfo, floats rounded to ``ndigits`` decimals."""

    def r(x):
        return round(float(x), ndigits)

    e = {"diameter": r(info.diameter * MM)}
    for a, v in zip("xyz", info.min_xyz, strict=True):
        e[f"min_{a}"] = r(v * MM)
    for a, v in zip("xyz", info.size_xyz, strict=True):
        e[f"size_{a}"] = r(v * MM)
    if info.symmetries_discrete:
        lst = []
        for T in info.symmetries_discrete:
            T = np.array(T, float)
            T[:3, 3] *= MM
            lst.append([r(x) + 0.0 for x in T.reshape(-1)])
        e["symmetries_discrete"] = lst
    if info.symmetries_continuous:
        e["symmetries_continuous"] = [
            {
                "axis": [r(x) + 0.0 for x in s["axis"]],
                "offset": [r(x * MM) + 0.0 for x in s["offset"]],
            }  # fmt: skip
            for s in info.symmetries_continuous
        ]
    return e


def write_models_info(path: str | Path, infos: dict[int, ModelInfo]) -> None:
    """Write {obj_id: ModelInfo} as BOP ``models_info.json`` (mm)."""
    write_text_atomic(path, dumps_bop({k: models_info_entry(v) for k, v in infos.items()}))


# ---------------------------------------------------------------------- layout helpers
def image_path(scene_dir: str | Path, kind: str, im_id: int) -> Path:
    """Path of image ``im_id`` of ``kind`` (rgb, depth, left, right, gray, ...): .png or .jpg.

    When the file does not exist, the path returned (to be reported as missing) has the
    extension the folder's other images have (``.png`` if it has none), not always ``.png``.
    """
    d = Path(scene_dir) / kind
    for ext in IMAGE_EXTENSIONS:
        p = d / f"{im_id:06d}{ext}"
        if p.is_file():
            return p
    ext = ".png"
    if d.is_dir():
        found = next((p.suffix for p in d.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS), None)
        ext = found or ext
    return d / f"{im_id:06d}{ext}"


IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif")


# ---------------------------------------------------------------------- results CSV
#: Header of a BOP results CSV (BOP's ``bop_toolkit_lib/inout.py`` format).
RESULTS_HEADER = "scene_id,im_id,obj_id,score,R,t,time"
_RESULTS_COLUMNS = RESULTS_HEADER.split(",")


def _num(x: float) -> str:
    """Shortest round-trip text of a float (``-0`` written as ``0``, integers without ``.0``)."""
    f = float(x) + 0.0
    if f == int(f) and abs(f) < 1e15:
        return str(int(f))
    return repr(f)


def results_csv_text(frames: dict[tuple[int, int], dict]) -> str:
    """BOP results CSV text of per-image estimates, rows sorted by (scene_id, im_id, obj_id).

    The format (BOP challenge, ``scene_id,im_id,obj_id,score,R,t,time``): one row per estimate;
    ``R`` is the rotation matrix of the model-to-camera pose (``p_cam = R p_obj + t``) as 9
    space-separated floats, row-major; ``t`` its translation as 3 space-separated floats in
    **mm**; ``score`` the estimate's confidence (higher is better); ``time`` the image's
    processing time in seconds, the same on every row of one image (-1: unknown). Floats are
    written in shortest round-trip form, so :func:`read_results_csv` reads back the same values.

    Parameters
    ----------
    frames : dict
        ``(scene_id, im_id) -> {"results": [{"obj_id": int, "score": float, "R": 9 floats
        row-major, "t_mm": 3 floats}, ...], "time_s": float}`` (an ``estimate`` frame's
        ``done.json``; ``time_s`` missing: -1).

    Returns
    -------
    str
        The CSV text, header line first, ending in a newline.
    """
    lines = [RESULTS_HEADER]
    for (sid, iid), doc in sorted(frames.items()):
        tm = _num(doc.get("time_s", -1.0))
        for r in sorted(doc.get("results", []), key=lambda r: r["obj_id"]):
            R = " ".join(_num(x) for x in r["R"])
            t = " ".join(_num(x) for x in r["t_mm"])
            lines.append(f"{sid},{iid},{r['obj_id']},{_num(r['score'])},{R},{t},{tm}")
    return "\n".join(lines) + "\n"


def read_results_csv(path: str | Path) -> dict[tuple[int, int, int], tuple]:
    """BOP results CSV -> ``{(scene_id, im_id, obj_id): (score, R (3,3), t (3,) m, time_s)}``.

    The format is that of :func:`results_csv_text` (columns in any order, found by the header;
    ``R`` row-major, ``t`` in mm, converted here to metres). Where one object has several rows
    in one image, the highest score wins. Errors name the file, line and column.
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        raise InputError(f"empty file: expected header {RESULTS_HEADER}", file=str(path))
    header = [c.strip() for c in rows[0]]
    if any(c not in header for c in _RESULTS_COLUMNS):
        raise InputError(f"header must hold {RESULTS_HEADER}", file=str(path), field="line 1")
    col = {c: header.index(c) for c in _RESULTS_COLUMNS}
    out: dict[tuple[int, int, int], tuple] = {}
    for ln, cells in enumerate(rows[1:], start=2):
        if not cells or not any(c.strip() for c in cells):
            continue
        where = f"line {ln}"
        if len(cells) != len(header):
            raise InputError(
                f"expected {len(header)} columns, got {len(cells)}", file=str(path), field=where
            )
        try:
            key = tuple(int(cells[col[c]]) for c in ("scene_id", "im_id", "obj_id"))
            score = float(cells[col["score"]])
            R = np.array(cells[col["R"]].split(), dtype=float)
            t = np.array(cells[col["t"]].split(), dtype=float) / MM
            tm = float(cells[col["time"]])
        except ValueError as exc:
            raise InputError(f"not a number: {exc}", file=str(path), field=where) from None
        if R.size != 9 or t.size != 3:
            raise InputError("R needs 9 numbers and t 3", file=str(path), field=where)
        if key not in out or score > out[key][0]:
            out[key] = (score, R.reshape(3, 3), t, tm)
    return out
