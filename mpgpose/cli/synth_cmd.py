"""``mpgpose synth``: render synthetic RGB-D / stereo scenes in BOP layout with ground truth."""

# No "from __future__ import annotations": typer would eval every option's string annotation
# twice per command at each start (0.1 s CPU for all commands); evaluated once at import here.
import enum
from dataclasses import fields
from pathlib import Path
from typing import Annotated

import typer

from ._app import app
from .options import ImageFormat, out_option, resolve_out
from .teach_cmd import load_yaml_config

_OUT_HELP = (
    "Output BOP scene folder (rgb/, depth/, left/, right/, mask_visib/, scene_camera.json, "
    "scene_gt.json, scene_gt_info.json)."
)


@app.command("synth")
def synth_cmd(
    out: Annotated[Path | None, out_option(_OUT_HELP)] = None,
    out_positional: Annotated[
        Path | None,
        typer.Argument(
            hidden=True,
            show_default=False,
            metavar="OUT",
            help="Old spelling of -o/--out (a positional OUT), kept for existing command lines.",
        ),
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            help="YAML file with any of the options below (configs/synth.yaml documents "
            "all defaults); options override it.",
        ),
    ] = None,
    models: Annotated[
        Path | None, typer.Option("--models", help="BOP models/ folder (default models).")
    ] = None,
    obj_id: Annotated[
        list[int] | None,
        typer.Option(
            "--obj-id",
            help="Object ids to place, one instance each per frame (repeatable) (default 1).",
        ),
    ] = None,
    frames: Annotated[
        int | None, typer.Option("--frames", help="Number of frames (default 6).")
    ] = None,
    seed: Annotated[
        int | None, typer.Option("--seed", help="Random seed; frame i uses (seed, i) (default 0).")
    ] = None,
    width: Annotated[
        int | None, typer.Option("--width", help="Image width in px (default 640).")
    ] = None,
    height: Annotated[
        int | None, typer.Option("--height", help="Image height in px (default 480).")
    ] = None,
    fx: Annotated[
        float | None, typer.Option("--fx", help="Focal length x in px (default 600).")
    ] = None,
    fy: Annotated[
        float | None, typer.Option("--fy", help="Focal length y in px (default 600).")
    ] = None,
    cx: Annotated[
        float | None, typer.Option("--cx", help="Principal point x in px (default 319.5).")
    ] = None,
    cy: Annotated[
        float | None, typer.Option("--cy", help="Principal point y in px (default 239.5).")
    ] = None,
    dist_min: Annotated[
        float | None, typer.Option("--dist-min", help="Least object depth in m (default 0.4).")
    ] = None,
    dist_max: Annotated[
        float | None, typer.Option("--dist-max", help="Largest object depth in m (default 1.2).")
    ] = None,
    center_region: Annotated[
        float | None,
        typer.Option(
            "--center-region",
            help="Object centres project into this central fraction of the image (default 0.6).",
        ),
    ] = None,
    distractors: Annotated[
        int | None, typer.Option("--distractors", help="Random printed boxes (default 3).")
    ] = None,
    occlusion_prob: Annotated[
        float | None,
        typer.Option(
            "--occlusion-prob",
            help="Probability of an occluding box in front of a target (default 0.5).",
        ),
    ] = None,
    ambient_min: Annotated[
        float | None,
        typer.Option(
            "--ambient-min",
            help="Least ambient light weight; each frame draws it uniformly from [ambient-min, "
            "ambient-max] (colour = albedo * (ambient + diffuse * max(0, n.l))) (default 0.25).",
        ),
    ] = None,
    ambient_max: Annotated[
        float | None,
        typer.Option("--ambient-max", help="Largest ambient light weight (default 0.55)."),
    ] = None,
    diffuse_min: Annotated[
        float | None,
        typer.Option(
            "--diffuse-min",
            help="Least directional (diffuse) light weight, drawn per frame like the ambient one "
            "(default 0.4).",
        ),
    ] = None,
    diffuse_max: Annotated[
        float | None,
        typer.Option(
            "--diffuse-max", help="Largest directional (diffuse) light weight (default 0.9)."
        ),
    ] = None,
    supersample: Annotated[
        int | None,
        typer.Option(
            "--supersample", help="Colour samples per pixel side, for anti-aliasing (default 2)."
        ),
    ] = None,
    blur_max: Annotated[
        float | None,
        typer.Option(
            "--blur-max",
            help="Largest Gaussian blur sigma, px; each frame draws it from [0, blur-max] "
            "(default 0.8).",
        ),
    ] = None,
    noise_min: Annotated[
        float | None,
        typer.Option(
            "--noise-min",
            help="Least additive Gaussian image noise sigma, grey levels; each frame draws it from "
            "[noise-min, noise-max] (default 1).",
        ),
    ] = None,
    noise_max: Annotated[
        float | None,
        typer.Option("--noise-max", help="Largest image noise sigma, grey levels (default 3)."),
    ] = None,
    depth: Annotated[
        bool | None, typer.Option("--depth/--no-depth", help="Write depth/ (default yes).")
    ] = None,
    depth_scale: Annotated[
        float | None,
        typer.Option("--depth-scale", help="depth_mm = PNG value * scale (default 0.1)."),
    ] = None,
    depth_noise_a: Annotated[
        float | None,
        typer.Option(
            "--depth-noise-a", help="Depth noise sigma = a + b z^2: a in m (default 0.0005)."
        ),
    ] = None,
    depth_noise_b: Annotated[
        float | None,
        typer.Option(
            "--depth-noise-b", help="Depth noise sigma = a + b z^2: b in 1/m (default 0.0015)."
        ),
    ] = None,
    grazing_deg: Annotated[
        float | None,
        typer.Option("--grazing-deg", help="No depth beyond this viewing angle, deg (default 78)."),
    ] = None,
    edge_jump: Annotated[
        float | None,
        typer.Option("--edge-jump", help="Depth step (m) that counts as an edge (default 0.02)."),
    ] = None,
    edge_drop: Annotated[
        float | None,
        typer.Option("--edge-drop", help="Probability an edge pixel loses depth (default 0.7)."),
    ] = None,
    dropout: Annotated[
        float | None,
        typer.Option("--dropout", help="Random depth dropout probability (default 0.003)."),
    ] = None,
    max_range: Annotated[
        float | None, typer.Option("--max-range", help="No depth beyond this range, m (default 3).")
    ] = None,
    rgb: Annotated[
        bool | None,
        typer.Option(
            "--rgb/--no-rgb", help="Write rgb/ (default yes) (left/ holds the same image)."
        ),
    ] = None,
    stereo: Annotated[
        bool | None,
        typer.Option("--stereo/--no-stereo", help="Write rectified left/ and right/ (default no)."),
    ] = None,
    baseline: Annotated[
        float | None, typer.Option("--baseline", help="Stereo baseline in m (default 0.06).")
    ] = None,
    masks: Annotated[
        bool | None, typer.Option("--masks/--no-masks", help="Write mask_visib/ (default yes).")
    ] = None,
    image_format: Annotated[
        ImageFormat | None,
        typer.Option(
            "--image-format",
            help="File format of the colour images (default png).",
            show_default=False,
        ),
    ] = None,
    jpg_quality: Annotated[
        int | None, typer.Option("--jpg-quality", help="JPEG quality (default 92).")
    ] = None,
    progress: Annotated[
        bool, typer.Option("--progress/--no-progress", help="Show a progress bar.")
    ] = True,
) -> None:
    """Render a synthetic BOP scene (seeded: same command, same bytes on one machine and lock)."""
    options = dict(locals())  # first: the command's options by name, before any other local
    out = resolve_out(out, out_positional, alias_name="OUT")
    cfg = synth_config(config, options)
    summary = render_scene(cfg, out, progress)
    typer.echo(
        f"wrote {summary['frames']} frames ({summary['instances']} instances, distance "
        f"{summary['distance_min']:.2f}-{summary['distance_max']:.2f} m, least visible "
        f"fraction {summary['visib_fract_min']:.2f}) -> {out}"
    )


def synth_config(config: Path | None, options: dict):
    """The :class:`~mpgpose.synth.scene.SynthConfig` of ``--config`` overridden by the options.

    ``options`` maps the command's parameter names to their values; ``None`` (not given) keeps
    the file's value or the default; ``obj_id`` and ``models`` map to ``obj_ids`` and ``models``.
    """
    from ..synth.scene import SynthConfig

    allowed = {f.name for f in fields(SynthConfig)}
    cfgd = load_yaml_config(config, allowed, "synth")
    cli = {k: options[k] for k in allowed if options.get(k) is not None}
    cli = {k: v.value if isinstance(v, enum.Enum) else v for k, v in cli.items()}
    if options.get("obj_id"):
        cli["obj_ids"] = list(options["obj_id"])
    if options.get("models") is not None:
        cli["models"] = str(options["models"])
    cfgd.update(cli)
    return SynthConfig(**cfgd)


def render_scene(cfg, out: Path, progress: bool) -> dict:
    """Render ``cfg`` into the scene folder ``out`` with a progress bar; the scene's summary."""
    from tqdm import tqdm

    from ..synth.scene import generate_scene

    with tqdm(total=cfg.frames, desc="synth", unit="frame", disable=not progress) as bar:
        return generate_scene(cfg, out, progress=bar.update)
