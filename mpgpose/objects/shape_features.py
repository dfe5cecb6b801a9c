"""Model-side geometric features for depth-only matching: oriented points, FPFH, PPF table.

Built from the mesh the first time an object is estimated with the ``oriented_points`` source
and cached on the :class:`~mpgpose.objects.model.ObjectModel` per parameter set. ``mpgpose
teach`` also stores them in the taught folder (``shape_features.npz``, format
``mpgpose.shape_features/1``, docs/models.md): loading uses that file when it was built with the
same parameters, builder version and mesh geometry, else rebuilds (the same result, only
slower); every taught model, old or new, works. Deterministic: the surface samples come from a
fixed-seed generator and voxel averaging orders voxels by coordinate.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.atomic import write_bytes_atomic
from ..perception.geometric import (
    OrientedPoints,
    PPFModel,
    align_to_x,
    build_ppf_model,
    model_oriented_points,
)
from .model import model_cached

FORMAT = "mpgpose.shape_features/1"
FILE_NAME = "shape_features.npz"
#: Bumped whenever the construction below changes its result: a stored file of another
#: version is stale and rebuilt.
BUILDER_VERSION = 1
#: Surface samples of the coarse and the dense oriented points, and their generator's seed.
N_COARSE, N_DENSE, SEED = 40_000, 80_000, 0
#: The parameters ``mpgpose teach`` stores the features for: the estimator's defaults
#: (``oriented_points.voxel_frac``, ``.fpfh_radius_frac``, ``.ppf_angle_deg``,
#: ``.ppf_max_per_bin`` of mpgpose.pipeline.config; a test keeps them equal).
DEFAULT_PARAMS = {"voxel_frac": 0.05, "fpfh_radius_frac": 0.2, "ppf_angle_deg": 12.0,
                  "ppf_max_per_bin": 256}  # fmt: skip


@dataclass
class ShapeFeatures:
    """Geometric features of one model (object frame, metres).

    Attributes
    ----------
    coarse : OrientedPoints
        Voxel-averaged oriented points at ``voxel`` with FPFH (the points PPF voting uses).
    ppf : PPFModel
        Hashed point-pair features of ``coarse``.
    dense : OrientedPoints
        Finer samples (``voxel / 4``) of the surface: ICP target, depth verification and the
        model points matched oriented points are associated with.
    voxel : float
        Coarse voxel size (m).
    """

    coarse: OrientedPoints
    ppf: PPFModel
    dense: OrientedPoints
    voxel: float


def shape_params(
    voxel_frac: float, fpfh_radius_frac: float, ppf_angle_deg: float, ppf_max_per_bin: int = 256
) -> dict:
    """The parameter record stored with (and compared against) a shape-features file."""
    return {"voxel_frac": float(voxel_frac), "fpfh_radius_frac": float(fpfh_radius_frac),
            "ppf_angle_deg": float(ppf_angle_deg),
            "ppf_max_per_bin": int(ppf_max_per_bin)}  # fmt: skip


def build_shape_features(mesh, diameter: float, params: dict) -> ShapeFeatures:
    """:class:`ShapeFeatures` of ``mesh`` (TexturedMesh, m) for an object of ``diameter`` (m).

    ``voxel = voxel_frac × diameter``, FPFH radius ``fpfh_radius_frac × diameter``, PPF angle
    quantization ``ppf_angle_deg``; the PPF distance step is the voxel; at most
    ``ppf_max_per_bin`` pairs per PPF bin (``params`` as :func:`shape_params` gives them).
    """
    d = float(diameter)
    voxel = params["voxel_frac"] * d
    v, f = mesh.vertices, mesh.faces
    coarse = model_oriented_points(v, f, voxel, params["fpfh_radius_frac"] * d,
                                   n_samples=N_COARSE, seed=SEED)  # fmt: skip
    angle = np.deg2rad(params["ppf_angle_deg"])
    ppf = build_ppf_model(coarse.points, coarse.normals, voxel, angle, params["ppf_max_per_bin"])
    dense = model_oriented_points(v, f, voxel / 4, None, n_samples=N_DENSE, seed=SEED)
    return ShapeFeatures(coarse, ppf, dense, voxel)


def mesh_digest(mesh) -> str:
    """SHA-256 of the mesh geometry (vertices in m as little-endian float64, faces as int64).

    Identifies the geometry a stored file was built from (a re-exported mesh with the same
    vertices and faces keeps it; texture and colours do not enter).
    """
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype="<f8").tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype="<i8").tobytes())
    return h.hexdigest()


def _header(params: dict, diameter: float, digest: str) -> dict:
    return {"format": FORMAT, "builder_version": BUILDER_VERSION, "params": params,
            "diameter_m": float(diameter), "mesh_sha256": digest,
            "samples": {"coarse": N_COARSE, "dense": N_DENSE, "seed": SEED}}  # fmt: skip


def save_shape_features(
    folder: str | Path, sf: ShapeFeatures, params: dict, diameter: float, digest: str
) -> Path:
    """Write ``sf`` to ``folder/shape_features.npz`` (atomic; the same features, the same bytes).

    The zip members carry a fixed date so that teaching stays byte-deterministic; ``header`` is
    the JSON record :func:`load_shape_features` compares (format, builder version, parameters,
    diameter, mesh digest).
    """
    arrays = {
        "header": np.frombuffer(json.dumps(_header(params, diameter, digest),
                                           sort_keys=True).encode(), np.uint8),  # fmt: skip
        "coarse_points": sf.coarse.points, "coarse_normals": sf.coarse.normals,
        "coarse_fpfh": sf.coarse.fpfh, "dense_points": sf.dense.points,
        "dense_normals": sf.dense.normals, "ppf_keys": sf.ppf.keys, "ppf_ref": sf.ppf.ref,
        "ppf_alpha": sf.ppf.alpha,
        "scalars": np.array([sf.voxel, sf.ppf.dist_step, sf.ppf.angle_step, sf.ppf.max_dist]),
    }  # fmt: skip
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, a in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(a), allow_pickle=False)
            z.writestr(zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0)),
                       member.getvalue(), compress_type=zipfile.ZIP_DEFLATED)  # fmt: skip
    path = Path(folder) / FILE_NAME
    write_bytes_atomic(path, buf.getvalue())
    return path


_SHAPES = {"coarse_points": (None, 3), "coarse_normals": (None, 3), "coarse_fpfh": (None, 33),
           "dense_points": (None, 3), "dense_normals": (None, 3), "ppf_keys": (None,),
           "ppf_ref": (None,), "ppf_alpha": (None,), "scalars": (4,)}  # fmt: skip


def _read_npz(path: Path) -> dict:
    """The arrays of a stored file; anything unreadable or malformed is an InputError."""
    if not zipfile.is_zipfile(path):  # np.load would call other bytes "pickled data"
        raise InputError("not a shape-features file (expected a .npz zip archive); delete it or "
                         "re-run `mpgpose teach`", file=str(path))  # fmt: skip
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in ("header", *_SHAPES)}
        header = json.loads(bytes(data.pop("header")).decode("utf-8"))
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(f"unreadable shape-features file ({type(exc).__name__}: {exc}); "
                         "delete it or re-run `mpgpose teach`",
                         file=str(path)) from exc  # fmt: skip
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        got = header.get("format") if isinstance(header, dict) else None
        raise InputError(f"expected format {FORMAT!r}, got {got!r}", file=str(path),
                         field="format")  # fmt: skip
    for k, shp in _SHAPES.items():
        a = data[k]
        if a.ndim != len(shp) or any(
            s is not None and s != g for s, g in zip(shp, a.shape, strict=False)
        ):
            raise InputError(f"expected shape {shp} (None = any), got {a.shape}", file=str(path),
                             field=k)  # fmt: skip
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise InputError("contains non-finite values", file=str(path), field=k)
    data["header"] = header
    return data


def load_shape_features(
    path: str | Path, params: dict, diameter: float, digest: str
) -> ShapeFeatures | None:
    """The stored features at ``path`` if they match, else None (stale: rebuild).

    Matching: same builder version and samples, the same ``params``, ``diameter`` within 1e-9 m
    and the same mesh digest. A missing file is None too.

    Raises
    ------
    InputError
        The file exists but is not a readable ``mpgpose.shape_features/1`` file (names it).
    """
    path = Path(path)
    if not path.is_file():
        return None
    data = _read_npz(path)
    h, want = data["header"], _header(params, diameter, digest)
    if any(h.get(k) != want[k] for k in ("builder_version", "params", "mesh_sha256", "samples")):
        return None
    if not isinstance(h.get("diameter_m"), float) or abs(h["diameter_m"] - diameter) > 1e-9:
        return None
    n, m = len(data["coarse_points"]), len(data["ppf_keys"])
    if (len(data["coarse_normals"]), len(data["coarse_fpfh"])) != (n, n) or \
            len(data["dense_normals"]) != len(data["dense_points"]) or \
            (len(data["ppf_ref"]), len(data["ppf_alpha"])) != (m, m):  # fmt: skip
        raise InputError("array lengths disagree", file=str(path))
    voxel, dist_step, angle_step, max_dist = (float(x) for x in data["scalars"])
    cp, cn = data["coarse_points"], data["coarse_normals"]
    coarse = OrientedPoints(cp, cn, data["coarse_fpfh"])
    ppf = PPFModel(cp, cn, align_to_x(cn), data["ppf_keys"].astype(np.int64),
                   data["ppf_ref"].astype(np.int64), data["ppf_alpha"], dist_step, angle_step,
                   max_dist)  # fmt: skip
    return ShapeFeatures(coarse, ppf, OrientedPoints(data["dense_points"], data["dense_normals"]),
                         voxel)  # fmt: skip


def shape_features(
    model, voxel_frac: float, fpfh_radius_frac: float, ppf_angle_deg: float,
    ppf_max_per_bin: int = 256,
) -> ShapeFeatures:  # fmt: skip
    """The (cached) :class:`ShapeFeatures` of ``model`` (an ObjectModel).

    From ``model.taught_dir/shape_features.npz`` when it matches (see
    :func:`load_shape_features`), else built from the mesh (:func:`build_shape_features`).
    """
    params = shape_params(voxel_frac, fpfh_radius_frac, ppf_angle_deg, ppf_max_per_bin)

    def make() -> ShapeFeatures:
        d = float(model.info.diameter)
        tdir = getattr(model, "taught_dir", None)
        if tdir is not None and (Path(tdir) / FILE_NAME).is_file():
            sf = load_shape_features(Path(tdir) / FILE_NAME, params, d, mesh_digest(model.mesh))
            if sf is not None:
                return sf
        return build_shape_features(model.mesh, d, params)

    key = tuple(params.values())
    return model_cached(model, "_shape_features", key, make)
