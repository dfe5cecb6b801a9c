"""``mpgpose synth``: render synthetic RGB-D / stereo scenes in BOP layout with ground truth."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import typer

from ._app import app
from .teach_cmd import load_yaml_config


@app.command("synth")
def synth_cmd(
    out: Path = typer.Argument(
        ...,
        help=(
            "Output BOP scene folder (rgb/, depth/, left/, right/, mask_visib/, "
            "scene_camera.json, scene_gt.json, scene_gt_info.json)."
        ),
    ),
    config: Path = typer.Option(
        None,
        "--config",
        help=(
            "YAML file with any of the options below (configs/synth.yaml documents "
            "all defaults); options override it."
        ),
    ),
    models: Path = typer.Option(
        None,
        "--models",
        help=("BOP models/ folder (default models)."),
    ),
    obj_id: list[int] = typer.Option(
        None,
        "--obj-id",
        help=("Object ids to place, one instance each per frame (repeatable) (default 1)."),
    ),
    frames: int = typer.Option(
        None,
        "--frames",
        help=("Number of frames (default 6)."),
    ),
    seed: int = typer.Option(
        None,
        "--seed",
        help=("Random seed; frame i uses (seed, i) (default 0)."),
    ),
    width: int = typer.Option(
        None,
        "--width",
        help=("Image width in px (default 640)."),
    ),
    height: int = typer.Option(
        None,
        "--height",
        help=("Image height in px (default 480)."),
    ),
    fx: float = typer.Option(
        None,
        "--fx",
        help=("Focal length x in px (default 600)."),
    ),
    fy: float = typer.Option(
        None,
        "--fy",
        help=("Focal length y in px (default 600)."),
    ),
    cx: float = typer.Option(
        None,
        "--cx",
        help=("Principal point x in px (default 319.5)."),
    ),
    cy: float = typer.Option(
        None,
        "--cy",
        help=("Principal point y in px (default 239.5)."),
    ),
    dist_min: float = typer.Option(
        None,
        "--dist-min",
        help=("Least object depth in m (default 0.4)."),
    ),
    dist_max: float = typer.Option(
        None,
        "--dist-max",
        help=("Largest object depth in m (default 1.2)."),
    ),
    center_region: float = typer.Option(
        None,
        "--center-region",
        help=("Object centres project into this central fraction of the image (default 0.6)."),
    ),
    distractors: int = typer.Option(
        None,
        "--distractors",
        help=("Random printed boxes (default 3)."),
    ),
    occlusion_prob: float = typer.Option(
        None,
        "--occlusion-prob",
        help=("Probability of an occluding box in front of a target (default 0.5)."),
    ),
    ambient_min: float = typer.Option(
        None,
        "--ambient-min",
        help=("Ambient light range low (default 0.25)."),
    ),
    ambient_max: float = typer.Option(
        None,
        "--ambient-max",
        help=("Ambient light range high (default 0.55)."),
    ),
    diffuse_min: float = typer.Option(
        None,
        "--diffuse-min",
        help=("Directional light low (default 0.4)."),
    ),
    diffuse_max: float = typer.Option(
        None,
        "--diffuse-max",
        help=("Directional light high (default 0.9)."),
    ),
    supersample: int = typer.Option(
        None,
        "--supersample",
        help=("Samples per pixel side (default 2)."),
    ),
    blur_max: float = typer.Option(
        None,
        "--blur-max",
        help=("Largest Gaussian blur sigma, px (default 0.8)."),
    ),
    noise_min: float = typer.Option(
        None,
        "--noise-min",
        help=("Least image noise sigma, grey levels (default 1)."),
    ),
    noise_max: float = typer.Option(
        None,
        "--noise-max",
        help=("Largest image noise sigma (default 3)."),
    ),
    depth: bool = typer.Option(
        None,
        "--depth/--no-depth",
        help=("Write depth/ (default yes)."),
    ),
    depth_scale: float = typer.Option(
        None,
        "--depth-scale",
        help=("depth_mm = PNG value * scale (default 0.1)."),
    ),
    depth_noise_a: float = typer.Option(
        None,
        "--depth-noise-a",
        help=("Depth noise sigma = a + b z^2: a in m (default 0.0005)."),
    ),
    depth_noise_b: float = typer.Option(
        None,
        "--depth-noise-b",
        help=("b in 1/m (default 0.0015)."),
    ),
    grazing_deg: float = typer.Option(
        None,
        "--grazing-deg",
        help=("No depth beyond this viewing angle, deg (default 78)."),
    ),
    edge_jump: float = typer.Option(
        None,
        "--edge-jump",
        help=("Depth step (m) that counts as an edge (default 0.02)."),
    ),
    edge_drop: float = typer.Option(
        None,
        "--edge-drop",
        help=("Probability an edge pixel loses depth (default 0.7)."),
    ),
    dropout: float = typer.Option(
        None,
        "--dropout",
        help=("Random depth dropout probability (default 0.003)."),
    ),
    max_range: float = typer.Option(
        None,
        "--max-range",
        help=("No depth beyond this range, m (default 3)."),
    ),
    rgb: bool = typer.Option(
        None,
        "--rgb/--no-rgb",
        help=("Write rgb/ (default yes) (left/ holds the same image)."),
    ),
    stereo: bool = typer.Option(
        None,
        "--stereo/--no-stereo",
        help=("Write rectified left/ and right/ (default no)."),
    ),
    baseline: float = typer.Option(
        None,
        "--baseline",
        help=("Stereo baseline in m (default 0.06)."),
    ),
    masks: bool = typer.Option(
        None,
        "--masks/--no-masks",
        help=("Write mask_visib/ (default yes)."),
    ),
    image_format: str = typer.Option(
        None,
        "--image-format",
        help=("png or jpg for colour images (default png)."),
    ),
    jpg_quality: int = typer.Option(
        None,
        "--jpg-quality",
        help=("JPEG quality (default 92)."),
    ),
    progress: bool = typer.Option(
        True,
        "--progress/--no-progress",
        help=("Show a progress bar."),
    ),
) -> None:
    """Render a synthetic BOP scene (seeded: same command, same bytes on one machine and lock)."""
    from tqdm import tqdm

    from ..synth.scene import SynthConfig, generate_scene

    allowed = {f.name for f in fields(SynthConfig)}
    cfgd = load_yaml_config(config, allowed, "synth")
    loc = dict(locals())
    cli = {k: loc[k] for k in allowed if k in loc and loc[k] is not None}
    if obj_id:
        cli["obj_ids"] = list(obj_id)
    if models is not None:
        cli["models"] = str(models)
    cfgd.update(cli)
    cfg = SynthConfig(**cfgd)
    with tqdm(total=cfg.frames, desc="synth", unit="frame", disable=not progress) as bar:
        summary = generate_scene(cfg, out, progress=bar.update)
    typer.echo(
        f"wrote {summary['frames']} frames ({summary['instances']} instances, distance "
        f"{summary['distance_min']:.2f}-{summary['distance_max']:.2f} m, least visible "
        f"fraction {summary['visib_fract_min']:.2f}) -> {out}"
    )
