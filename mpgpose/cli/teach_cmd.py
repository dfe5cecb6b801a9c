"""``mpgpose teach``: taught SIFT features and edge features of object meshes."""

from __future__ import annotations

import os
from dataclasses import fields
from pathlib import Path

import typer

from ..errors import InputError
from ._app import app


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


@app.command("teach")
def teach_cmd(
    model_path: Path = typer.Argument(
        ..., help="BOP models/ folder (obj_XXXXXX.ply + models_info.json) or one mesh file "
        "(.ply/.obj, textured or with vertex colours)."),
    obj_id: list[int] = typer.Option(
        None, "--obj-id", help="BOP object id(s), >= 1: of a models/ folder, teach only these "
        "(repeatable); of a single mesh, its id (needed unless the file is named obj_XXXXXX)."),
    images: list[Path] = typer.Option(
        None, "--images", help="BOP scene folder(s) with rgb/, scene_camera.json, scene_gt.json "
        "(depth/ optional): real reference frames whose keypoints are added (repeatable)."),
    out: Path = typer.Option(
        None, "--out", help="Output folder for a single mesh (default <models>/taught/obj_XXXXXX "
        "or <dir>/taught/<stem>)."),
    unit: str = typer.Option("mm", "--unit", help="Length unit of the mesh files: mm (BOP) or m."),
    config: Path = typer.Option(
        None, "--config", help="YAML file with teaching parameters (see configs/teach.yaml); "
        "command-line options override it."),
    views: int = typer.Option(
        None, "--views", help="Number of view directions on the sphere (default 80); "
        "0 = teach from --images only."),
    distances: str = typer.Option(
        None, "--distances", help="Comma-separated camera distances in metres (default 0.45,0.8)."),
    width: int = typer.Option(None, "--width", help="Render width in pixels (default 640)."),
    height: int = typer.Option(None, "--height", help="Render height in pixels (default 480)."),
    focal: float = typer.Option(
        None, "--focal", help="Render focal length in pixels (default 600)."),
    min_obs: int = typer.Option(
        None, "--min-obs", help="Detections a taught feature needs (default 2)."),
    edges: bool = typer.Option(True, "--edges/--no-edges", help="Also extract edge features."),
    min_dihedral: float = typer.Option(
        30.0, "--min-dihedral", help="Edges: least angle (deg) between adjacent face normals."),
    min_edge_length: float = typer.Option(
        0.01, "--min-edge-length", help="Edges: shortest straight edge kept (metres)."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:  # fmt: skip
    """Teach object models: render a sphere of views, detect SIFT, back-project and cluster.

    Writes <models>/taught/obj_XXXXXX/{features.json,features.csv,descriptors.npy,edges.json}
    (format mpgpose.features/1, docs/models.md). Deterministic: the same inputs give the same
    bytes.
    """
    import numpy as np
    from tqdm import tqdm

    from ..objects.edges import extract_edges, save_edges
    from ..objects.features import save_features
    from ..objects.mesh import load_mesh
    from ..objects.teach import (
        MeshCaster,
        TeachConfig,
        features_from_observations,
        observe,
        observe_scene,
        teach_sources,
        teaching_poses,
    )  # fmt: skip

    allowed = {f.name for f in fields(TeachConfig)}
    cfgd = load_yaml_config(config, allowed, "teach")
    cli = {"n_views": views, "width": width, "height": height, "focal_px": focal,
           "min_obs": min_obs}  # fmt: skip
    if distances is not None:
        try:
            cli["distances"] = [float(x) for x in distances.split(",") if x.strip()]
        except ValueError as exc:
            raise InputError(f"expected numbers, got {distances!r}", field="--distances") from exc
    cfgd.update({k: v for k, v in cli.items() if v is not None})
    cfg = TeachConfig(**cfgd)
    if cfg.n_views < 0 or not cfg.distances or min(cfg.distances) <= 0:
        raise InputError("need n_views >= 0 and positive distances", field="config")
    srcs = teach_sources(model_path, obj_id or None, unit=unit)
    if out is not None and len(srcs) > 1:
        raise InputError("--out needs a single object (use --obj-id)", field="--out")
    for src in srcs:
        mesh = load_mesh(src.mesh_path, unit=src.unit)
        if not mesh.has_color:
            typer.echo(f"warning: {src.mesh_path} has no texture or colours: no SIFT features",
                       err=True)  # fmt: skip
        caster = MeshCaster(mesh)
        syms = list(src.info.symmetries_discrete) if src.info else []
        if src.info and src.info.symmetries_continuous:
            from scipy.spatial.transform import Rotation

            for s in src.info.symmetries_continuous:
                for a in np.arange(1, 36) * np.pi / 18:
                    T = np.eye(4)
                    T[:3, :3] = Rotation.from_rotvec(np.asarray(s["axis"]) * a).as_matrix()
                    T[:3, 3] = s["offset"] - T[:3, :3] @ s["offset"]
                    syms.append(T)
        poses = teaching_poses(mesh, cfg) if cfg.n_views > 0 else []
        obs = []
        bar = tqdm(total=len(poses), desc=f"teach obj {src.obj_id}", disable=not progress,
                   unit="view")  # fmt: skip
        from ..objects.render import RenderItem, render

        K = cfg.K()
        for i, T in enumerate(poses):
            r = render([RenderItem(mesh, T)], K, cfg.width, cfg.height, ambient=cfg.ambient,
                       diffuse=cfg.diffuse, supersample=cfg.supersample)  # fmt: skip
            img = np.clip(np.rint(r.rgb), 0, 255).astype(np.uint8)
            obs.append(observe(caster, img, K, T, r.item == 0, cfg, i))
            bar.update(1)
        bar.close()
        n_img = 0
        for d in images or []:
            o, n = observe_scene(caster, d, src.obj_id, cfg, view_offset=len(poses) + n_img)
            obs += o
            n_img += n
        if images and n_img == 0:
            typer.echo(f"warning: no reference frame shows object {src.obj_id}", err=True)
        from ..objects.teach import Observations

        feats, stats = features_from_observations(Observations.concat(obs), cfg, caster, poses,
                                                  syms)  # fmt: skip
        stats["views"] = len(poses)
        stats["reference_images"] = n_img
        tdir = out if out is not None else src.taught_dir
        from dataclasses import asdict

        feats.meta = {"obj_id": src.obj_id,
                      "mesh": os.path.relpath(src.mesh_path.resolve(), tdir.resolve()),
                      "mesh_unit": src.unit,
                      "teach": {"config": asdict(cfg), "stats": stats,
                                "images": [str(p) for p in images or []]}}  # fmt: skip
        save_features(tdir, feats)
        msg = f"obj {src.obj_id}: {stats['features']} features from {stats['detections']} " \
              f"detections ({len(poses)} views, {n_img} images)"  # fmt: skip
        if edges:
            e = extract_edges(mesh, syms, min_dihedral_deg=min_dihedral,
                              min_length=min_edge_length)  # fmt: skip
            save_edges(tdir / "edges.json", e)
            msg += f", {len(e)} edges"
        typer.echo(f"{msg} -> {tdir}")
