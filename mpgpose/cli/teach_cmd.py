"""``mpgpose teach``: taught SIFT features, edge features and shape features of object meshes."""

import os
from dataclasses import asdict, fields
from pathlib import Path
from typing import Annotated

import typer

from ..errors import InputError
from ._app import app
from .options import out_option


def load_yaml_config(path: Path | None, allowed: set[str], section: str) -> dict:
    """Read a YAML config (mapping of option names to values); unknown keys are an error."""
    if path is None:
        return {}
    import yaml

    if not path.is_file():
        raise InputError("config file not found", file=str(path))
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except yaml.YAMLError as exc:
        raise InputError(f"invalid YAML: {exc}", file=str(path)) from exc
    if not isinstance(data, dict):
        raise InputError("expected a mapping at top level", file=str(path))
    data = data.get(section, data) if isinstance(data.get(section), dict) else data
    for k in data:
        if k not in allowed:
            raise InputError(f"unknown option (allowed: {sorted(allowed)})", file=str(path),
                             field=str(k))  # fmt: skip
    return data


def teach_config(config: Path | None, cli: dict, distances: str | None):
    """The :class:`~mpgpose.objects.teach.TeachConfig`: defaults < ``config`` file < options.

    ``cli`` maps TeachConfig field names to option values (None = not given); ``distances`` is
    the comma-separated ``--distances`` text.
    """
    from ..objects.teach import TeachConfig

    cfgd = load_yaml_config(config, {f.name for f in fields(TeachConfig)}, "teach")
    cli = dict(cli)
    if distances is not None:
        try:
            cli["distances"] = [float(x) for x in distances.split(",") if x.strip()]
        except ValueError as exc:
            raise InputError(f"expected numbers, got {distances!r}", field="--distances") from exc
    cfgd.update({k: v for k, v in cli.items() if v is not None})
    cfg = TeachConfig(**cfgd)
    if cfg.n_views < 0 or not cfg.distances or min(cfg.distances) <= 0:
        raise InputError("need n_views >= 0 and positive distances", field="config")
    return cfg


def symmetry_transforms(info) -> list:
    """4x4 ``T_obj_obj`` (m) of ``info``'s discrete symmetries, continuous ones every 10°."""
    import numpy as np

    syms = list(info.symmetries_discrete) if info else []
    if info and info.symmetries_continuous:
        from scipy.spatial.transform import Rotation

        for s in info.symmetries_continuous:
            for a in np.arange(1, 36) * np.pi / 18:
                T = np.eye(4)
                T[:3, :3] = Rotation.from_rotvec(np.asarray(s["axis"]) * a).as_matrix()
                T[:3, 3] = s["offset"] - T[:3, :3] @ s["offset"]
                syms.append(T)
    return syms


def render_observations(mesh, caster, cfg, progress: bool, obj_id: int) -> tuple[list, list]:
    """Detections on the rendered view sphere: (teaching poses, Observations per view)."""
    import numpy as np
    from tqdm import tqdm

    from ..objects.render import RenderItem, render
    from ..objects.teach import observe, teaching_poses

    poses = teaching_poses(mesh, cfg) if cfg.n_views > 0 else []
    K = cfg.K()
    obs = []
    with tqdm(total=len(poses), desc=f"teach obj {obj_id}", disable=not progress,
              unit="view") as bar:  # fmt: skip
        for i, T in enumerate(poses):
            r = render([RenderItem(mesh, T)], K, cfg.width, cfg.height, ambient=cfg.ambient,
                       diffuse=cfg.diffuse, supersample=cfg.supersample)  # fmt: skip
            img = np.clip(np.rint(r.rgb), 0, 255).astype(np.uint8)
            obs.append(observe(caster, img, K, T, r.item == 0, cfg, i))
            bar.update(1)
    return poses, obs


def write_shape_features(tdir: Path, mesh, info) -> str:
    """Build and store the shape features (the estimator's default parameters) in ``tdir``."""
    from ..objects import shape_features as sf
    from ..objects.info import compute_model_info

    # the diameter load_model will use: models_info.json's, else computed from the mesh
    d = float((info or compute_model_info(mesh)).diameter)
    feats = sf.build_shape_features(mesh, d, sf.DEFAULT_PARAMS)
    sf.save_shape_features(tdir, feats, sf.DEFAULT_PARAMS, d, sf.mesh_digest(mesh))
    return f"{len(feats.coarse)} shape points"


def write_shape_twins(tdir: Path, mesh, info) -> str:
    """Search and store the shape symmetries and near twins (the estimator's default
    ``shape_symmetry`` / ``twins`` parameters) in ``tdir/shape_twins.json``."""
    from ..objects.info import compute_model_info
    from ..objects.shape_symmetry import store_model_twins

    info = info or compute_model_info(mesh)  # what load_model will use
    _, syms, near = store_model_twins(tdir, mesh, float(info.diameter),
                                      info.symmetries_discrete)  # fmt: skip
    return f"{len(syms)} shape symmetries, {len(near['T'])} near twins"


def teach_one(src, cfg, images: list[Path], tdir: Path, opts: dict) -> str:
    """Teach one object (``src``: ModelSource) into ``tdir``; the summary line to print.

    ``opts``: ``progress``, ``edges``, ``min_dihedral``, ``min_edge_length``,
    ``shape_features`` (the command's options).
    """
    from ..objects.edges import extract_edges, save_edges
    from ..objects.features import save_features
    from ..objects.mesh import load_mesh
    from ..objects.teach import (
        MeshCaster,
        Observations,
        features_from_observations,
        observe_scene,
    )  # fmt: skip

    mesh = load_mesh(src.mesh_path, unit=src.unit)
    if not mesh.has_color:
        typer.echo(f"warning: {src.mesh_path} has no texture or colours: no SIFT features",
                   err=True)  # fmt: skip
    caster = MeshCaster(mesh)
    syms = symmetry_transforms(src.info)
    poses, obs = render_observations(mesh, caster, cfg, opts["progress"], src.obj_id)
    n_img = 0
    for d in images:
        o, n = observe_scene(caster, d, src.obj_id, cfg, view_offset=len(poses) + n_img)
        obs += o
        n_img += n
    if images and n_img == 0:
        typer.echo(f"warning: no reference frame shows object {src.obj_id}", err=True)
    feats, stats = features_from_observations(Observations.concat(obs), cfg, caster, poses,
                                              syms)  # fmt: skip
    stats["views"] = len(poses)
    stats["reference_images"] = n_img
    feats.meta = {"obj_id": src.obj_id,
                  "mesh": os.path.relpath(src.mesh_path.resolve(), tdir.resolve()),
                  "mesh_unit": src.unit,
                  "teach": {"config": asdict(cfg), "stats": stats,
                            "images": [str(p) for p in images]}}  # fmt: skip
    save_features(tdir, feats)
    msg = f"obj {src.obj_id}: {stats['features']} features from {stats['detections']} " \
          f"detections ({len(poses)} views, {n_img} images)"  # fmt: skip
    if opts["edges"]:
        e = extract_edges(mesh, syms, min_dihedral_deg=opts["min_dihedral"],
                          min_length=opts["min_edge_length"])  # fmt: skip
        save_edges(tdir / "edges.json", e)
        msg += f", {len(e)} edges"
    if opts["shape_features"]:
        msg += ", " + write_shape_features(tdir, mesh, src.info)
        msg += ", " + write_shape_twins(tdir, mesh, src.info)
    return f"{msg} -> {tdir}"


@app.command("teach")
def teach_cmd(
    model_path: Annotated[Path, typer.Argument(
        help="BOP models/ folder (obj_XXXXXX.ply + models_info.json) or one mesh file "
        "(.ply/.obj, textured or with vertex colours).")],
    obj_id: Annotated[list[int] | None, typer.Option(
        "--obj-id", help="BOP object id(s), >= 1: of a models/ folder, teach only these "
        "(repeatable); of a single mesh, its id (needed unless the file is named obj_XXXXXX).")
    ] = None,
    images: Annotated[list[Path] | None, typer.Option(
        "--images", help="BOP scene folder(s) with rgb/, scene_camera.json, scene_gt.json "
        "(depth/ optional): real reference frames whose keypoints are added (repeatable).")
    ] = None,
    out: Annotated[Path | None, out_option(
        "Output folder for a single mesh (default <models>/taught/obj_XXXXXX or "
        "<dir>/taught/<stem>).")] = None,
    unit: Annotated[str, typer.Option(
        "--unit", help="Length unit of the mesh files: mm (BOP) or m.")] = "mm",
    config: Annotated[Path | None, typer.Option(
        "--config", help="YAML file with teaching parameters (see configs/teach.yaml); "
        "command-line options override it.")] = None,
    views: Annotated[int | None, typer.Option(
        "--views", help="Number of view directions on the sphere (default 80); "
        "0 = teach from --images only.")] = None,
    distances: Annotated[str | None, typer.Option(
        "--distances", help="Comma-separated camera distances in metres (default 0.45,0.8).")
    ] = None,
    width: Annotated[int | None, typer.Option(
        "--width", help="Render width in pixels (default 640).")] = None,
    height: Annotated[int | None, typer.Option(
        "--height", help="Render height in pixels (default 480).")] = None,
    focal: Annotated[float | None, typer.Option(
        "--focal", help="Render focal length in pixels (default 600).")] = None,
    min_obs: Annotated[int | None, typer.Option(
        "--min-obs", help="Detections a taught feature needs (default 2).")] = None,
    edges: Annotated[bool, typer.Option(
        "--edges/--no-edges", help="Also extract edge features.")] = True,
    min_dihedral: Annotated[float, typer.Option(
        "--min-dihedral", help="Edges: least angle (deg) between adjacent face normals.")
    ] = 30.0,
    min_edge_length: Annotated[float, typer.Option(
        "--min-edge-length", help="Edges: shortest straight edge kept (metres).")] = 0.01,
    shape_features: Annotated[bool, typer.Option(
        "--shape-features/--no-shape-features", help="Also store the oriented points' shape "
        "features (shape_features.npz, built for the estimator's default oriented_points settings) "
        "and the mesh's shape symmetries and near twins (shape_twins.json, for the default "
        "shape_symmetry and twins settings); without them both are computed from the mesh in "
        "every estimate process.")] = True,
    progress: Annotated[bool, typer.Option(
        "--progress/--no-progress", help="Show a progress bar.")] = True,
) -> None:  # fmt: skip
    """Teach object models: render a sphere of views, detect SIFT, back-project and cluster.

    Writes <models>/taught/obj_XXXXXX/{features.json,features.csv,descriptors.npy,edges.json,
    shape_features.npz,shape_twins.json} (formats mpgpose.features/1, mpgpose.shape_features/1,
    mpgpose.shape_twins/1, docs/models.md). Deterministic: the same inputs give the same bytes.
    """
    from ..objects.teach import teach_sources

    cfg = teach_config(config, {"n_views": views, "width": width, "height": height,
                                "focal_px": focal, "min_obs": min_obs}, distances)  # fmt: skip
    srcs = teach_sources(model_path, obj_id or None, unit=unit)
    if out is not None and len(srcs) > 1:
        raise InputError("--out needs a single object (use --obj-id)", field="--out")
    opts = {"progress": progress, "edges": edges, "min_dihedral": min_dihedral,
            "min_edge_length": min_edge_length, "shape_features": shape_features}  # fmt: skip
    for src in srcs:
        tdir = out if out is not None else src.taught_dir
        typer.echo(teach_one(src, cfg, list(images or []), tdir, opts))
