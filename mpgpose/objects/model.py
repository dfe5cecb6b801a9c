"""Object models: finding meshes (BOP ``models/`` folders or single files) and loading taught ones.

Layout of a taught model (BOP compatible, see docs/models.md)::

    <models>/models_info.json                  BOP (mm): diameter, extents, symmetries
    <models>/obj_000001.ply (+ .png texture)   mesh in mm
    <models>/taught/obj_000001/features.json   mpgpose.features/1 header (+ features.csv,
                                               descriptors.npy)
    <models>/taught/obj_000001/edges.json      mpgpose.edges/1
    <models>/taught/obj_000001/shape_features.npz  mpgpose.shape_features/1 (optional)

A single mesh file ``dir/foo.obj`` is taught into ``dir/taught/foo/`` unless told otherwise.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError
from ..io.bop import ModelInfo, read_models_info
from .edges import EdgeFeatures, load_edges
from .features import TaughtFeatures, load_features
from .info import compute_model_info
from .mesh import TexturedMesh, load_mesh

MESH_SUFFIXES = (".ply", ".obj", ".off", ".stl", ".glb", ".gltf")
_OBJ_RE = re.compile(r"^obj_(\d+)$")


@dataclass
class ModelSource:
    """Where one object's mesh lives and where its taught files go.

    Attributes: ``obj_id`` (int, 0 when the mesh is not in a BOP folder), ``mesh_path``,
    ``unit`` (length unit of the file), ``info`` (ModelInfo in metres or None), ``taught_dir``.
    """

    obj_id: int
    mesh_path: Path
    unit: str
    info: ModelInfo | None
    taught_dir: Path


def find_models(
    path: str | Path, obj_ids: list[int] | None = None, unit: str = "mm"
) -> list[ModelSource]:
    """Resolve a BOP ``models/`` folder (all ``obj_*.ply`` or those in ``obj_ids``) or one mesh.

    Parameters
    ----------
    path
        A folder with ``obj_XXXXXX.ply`` (and usually ``models_info.json``), or a mesh file.
    obj_ids
        Restrict a BOP folder to these objects.
    unit
        Length unit of the mesh files (BOP: ``"mm"``).
    """
    path = Path(path)
    if path.is_file():
        if path.suffix.lower() not in MESH_SUFFIXES:
            raise InputError(f"not a mesh file (expected one of {MESH_SUFFIXES})", file=str(path))
        m = _OBJ_RE.match(path.stem)
        oid = int(m.group(1)) if m else 0
        infos = _maybe_info(path.parent)
        return [ModelSource(oid, path, unit, infos.get(oid), path.parent / "taught" / path.stem)]
    if not path.is_dir():
        raise InputError(
            "model path not found (expected a models/ folder or a mesh)", file=str(path)
        )
    infos = _maybe_info(path)
    found: dict[int, Path] = {}
    for p in sorted(path.iterdir()):
        m = _OBJ_RE.match(p.stem)
        if m and p.suffix.lower() in MESH_SUFFIXES and p.is_file():
            found.setdefault(int(m.group(1)), p)
    if not found:
        raise InputError("no obj_XXXXXX mesh files in this folder", file=str(path))
    ids = sorted(found) if not obj_ids else list(obj_ids)
    out = []
    for oid in ids:
        if oid not in found:
            raise InputError(f"object {oid} not found (have {sorted(found)})", file=str(path),
                             field="obj_id")  # fmt: skip
        out.append(ModelSource(oid, found[oid], unit, infos.get(oid),
                               path / "taught" / f"obj_{oid:06d}"))  # fmt: skip
    return out


def _maybe_info(folder: Path) -> dict[int, ModelInfo]:
    p = folder / "models_info.json"
    return read_models_info(p) if p.is_file() else {}


@dataclass
class ObjectModel:
    """A taught object: mesh (metres), BOP info, SIFT features and edges.

    Attributes
    ----------
    obj_id
        BOP object id (0 if unknown).
    mesh
        :class:`TexturedMesh` in metres, object frame.
    info
        :class:`ModelInfo` (diameter, box, symmetries) in metres.
    features
        :class:`TaughtFeatures` (positions (N,3) m, normals, ref_dirs, scales, descriptors
        (N,128) float32, view_cone_deg, ...).
    edges
        :class:`EdgeFeatures` or None if not taught.
    taught_dir
        The taught folder it was loaded from (None for a model built in memory): where
        :func:`~mpgpose.objects.shape_features.shape_features` looks for stored shape features.
    """

    obj_id: int
    mesh: TexturedMesh
    info: ModelInfo
    features: TaughtFeatures
    edges: EdgeFeatures | None
    taught_dir: Path | None = None


def model_cached(model, name: str, key, make):
    """``make()`` computed once per ``key`` and kept on ``model`` (in ``model.<name>[key]``).

    For data derived from a model that every frame reuses (shape features, descriptor search
    indices, shape symmetries): an ObjectModel is loaded once per run or worker, and so is its
    cache.
    """
    cache = model.__dict__.setdefault(name, {})
    if key not in cache:
        cache[key] = make()
    return cache[key]


def load_model(path: str | Path, obj_id: int | None = None) -> ObjectModel:
    """Load a taught model.

    Parameters
    ----------
    path
        A taught folder (holding ``features.json``), a BOP ``models/`` folder (with ``obj_id``,
        or holding exactly one object), or a mesh file taught into ``<dir>/taught/<stem>/``.
    obj_id
        Object to pick from a BOP folder.

    Raises
    ------
    InputError
        Missing mesh, missing or malformed taught files (the message names the file and field).
    """
    path = Path(path)
    if path.is_dir() and (path / "features.json").is_file():
        feats = load_features(path)
        mesh_rel = feats.meta.get("mesh")
        if not mesh_rel:
            raise InputError("missing field", file=str(path / "features.json"), field="mesh")
        mesh_path = (path / mesh_rel).resolve()
        unit = feats.meta.get("mesh_unit", "mm")
        oid = int(feats.meta.get("obj_id", 0))
        src = ModelSource(oid, mesh_path, unit, _maybe_info(mesh_path.parent).get(oid), path)
    else:
        srcs = find_models(path, [obj_id] if obj_id is not None else None)
        if len(srcs) != 1:
            raise InputError(f"folder holds {len(srcs)} objects: pass obj_id", file=str(path))
        src = srcs[0]
        feats = load_features(src.taught_dir)
        if path.is_file() and src.obj_id < 1:  # a mesh taught with `teach --obj-id N`
            oid = int(feats.meta.get("obj_id", 0))
            info = _maybe_info(src.mesh_path.parent).get(oid)
            src = ModelSource(oid, src.mesh_path, src.unit, info, src.taught_dir)
    mesh = load_mesh(src.mesh_path, unit=src.unit)
    info = src.info or compute_model_info(mesh)
    ep = src.taught_dir / "edges.json"
    edges = load_edges(ep) if ep.is_file() else None
    return ObjectModel(obj_id=src.obj_id, mesh=mesh, info=info, features=feats, edges=edges,
                       taught_dir=src.taught_dir)  # fmt: skip
