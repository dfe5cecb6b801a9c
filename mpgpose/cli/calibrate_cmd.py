"""``mpgpose calibrate``: fit the noise parameters that make posteriors honest for a sensor
(docs/calibrate.md); the library part is :mod:`mpgpose.pipeline.calibrate`."""

import datetime
import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from ..errors import InputError
from ._app import app
from .options import out_option


def parse_grid(items: list[str] | None) -> dict | None:
    """``["KEY=V1,V2", ...]`` -> ``{KEY: [V1, V2]}`` (YAML scalars); ``["none"]`` -> ``{}``;
    nothing given -> None (the default grid)."""
    import yaml

    if not items:
        return None
    if [i.strip().lower() for i in items] == ["none"]:
        return {}
    out = {}
    for item in items:
        key, sep, vals = item.partition("=")
        if not sep or not key.strip() or not vals.strip():
            raise InputError(f"expected KEY=V1,V2,... or none, got {item!r}", field="--grid")
        try:
            out[key.strip()] = [yaml.safe_load(v) for v in vals.split(",")]
        except yaml.YAMLError:
            raise InputError(f"values must be numbers, got {vals!r}", field="--grid") from None
    return out


def _pair_models(datasets: list[Path], model: list[Path]) -> list[tuple[Path, list[Path]]]:
    if len(model) == 1:
        return [(d, [model[0]]) for d in datasets]
    if len(model) != len(datasets):
        raise InputError(f"give one --model per DATASET (in order) or one for all; got "
                         f"{len(datasets)} datasets and {len(model)} --model",
                         field="--model")  # fmt: skip
    return [(d, [m]) for d, m in zip(datasets, model, strict=True)]


def _base_config(config: Path | None):
    from ..pipeline.config import EstimateConfig
    from ..pipeline.schema import read_mapping

    if config is None:
        return EstimateConfig(), {}
    cfg = EstimateConfig.from_yaml(config)
    data = read_mapping(config)
    return cfg, {k: v for k, v in data.items()}


def _header(datasets, model, config, res, grid, argv) -> list[str]:
    rows = {r["label"]: r for r in res.rows}
    ins = rows["in-sample"]
    held = rows.get("held-out (all)")
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "Calibrated estimator settings: an overlay for `mpgpose estimate --config` (made by",
        "`mpgpose calibrate`, docs/calibrate.md).",
        f"Made {now} by: mpgpose calibrate {' '.join(argv)}",
        "Calibration data: " + ", ".join(str(d) for d in datasets),
        "Models: " + ", ".join(str(m) for m in model),
        f"Base config: {config if config else 'built-in defaults'}",
        "Grid tried: " + ("; ".join(f"{k} {v}" for k, v in grid.values.items()) or "none"),
        f"Objective (mean log density of the GT at its twins, nats, {ins['n']} instances): "
        f"{ins['before']['log_density']:.2f} before, {ins['after']['log_density']:.2f} after",
    ]
    if held is not None:
        lines.append(f"Leave-one-scene-out mean log density: {held['before']['log_density']:.2f} "
                     f"-> {held['after']['log_density']:.2f}")  # fmt: skip
    lines += ["Coverage (GT inside the alpha-highest-density region; before = base config, after =",
              "this file; per scene: fitted on the other scenes):"]  # fmt: skip
    return lines


@app.command("calibrate")
def calibrate_cmd(
    datasets: Annotated[list[Path], typer.Argument(
        help="Calibration data with GT: BOP scene folder(s) (scene_camera.json, rgb/, depth/, "
        "scene_gt.json, scene_gt_info.json) or split folder(s) of numeric scene folders. "
        "Each scene is one fold of leave-one-scene-out.", show_default=False)],
    out: Annotated[Path, out_option(
        "YAML overlay to write: the base config's keys with the fitted ones, and a comment "
        "header (data, date, objective, coverage table). Give it to `estimate --config`.",
        metavar="FILE")],
    model: Annotated[list[Path], typer.Option(
        "--model", help="Taught models: a BOP models/ folder with taught/ (or a taught object "
        "folder). One per DATASET, in the same order, or one for all.", show_default=False)],
    config: Annotated[Path | None, typer.Option(
        "--config", help="Estimate config to calibrate (e.g. with features: [oriented_points]); "
        "its keys are carried into the overlay. Default: built-in defaults.")] = None,
    grid: Annotated[list[str] | None, typer.Option(
        "--grid", help="KEY=V1,V2,...: values of one estimator setting to try (repeatable), "
        "e.g. depth_check_n_eff=10,3,1; the base config's value is always tried. 'none': fit "
        "the shared error only. Default: covariance_inflation=1,3 depth_check_n_eff=10,3,1 "
        "verify_n_eff=100,10,1. Reasoning settings re-run only the reasoning; others re-run "
        "the feature sources per value.", show_default=False)] = None,
    gt_boxes: Annotated[bool, typer.Option(
        "--gt-boxes/--no-gt-boxes", help="Use the GT visible boxes as each object's region "
        "(as `estimate --gt-boxes`).")] = True,
    min_visib: Annotated[float, typer.Option(
        "--min-visib", help="Leave out GT instances less visible than this fraction.")] = 0.0,
    samples: Annotated[int, typer.Option(
        "--samples", help="Exact samples per posterior for the coverage thresholds.")] = 1000,
    seed: Annotated[int, typer.Option(
        "--seed", help="Seed of the coverage samples (instance i uses (seed, i)).")] = 0,
    report: Annotated[Path | None, typer.Option(
        "--report", help="Also write the figures as JSON (rows, fitted settings, grid totals).",
        show_default=False)] = None,
    fold: Annotated[list[str] | None, typer.Option(
        "--fold", help="Fold label of each DATASET (one per DATASET, in order): its scenes are "
        "labelled LABEL/<scene id> for leave-one-scene-out instead of <index>/<scene id>, so "
        "datasets with the same label share folds (e.g. frames of one video taught "
        "differently).", show_default=False)] = None,
    posteriors: Annotated[Path | None, typer.Option(
        "--posteriors", help="Cache of the collected posteriors (a pickle: use only files you "
        "made): read instead of re-running the estimator when it was made with the same "
        "datasets, models, config, grid, options and mpgpose version, else written.",
        show_default=False)] = None,
    progress: Annotated[bool, typer.Option(
        "--progress/--no-progress", help="Show a progress bar.")] = True,
) -> None:  # fmt: skip
    """Fit the noise parameters that make posteriors honest for a sensor, by maximizing the GT
    poses' log density (at their symmetric twins) on calibration data with GT.

    Fitted: the shared error per source (rotation and translation sd), and the best value of
    each --grid setting (per-feature covariance inflation, the depth check's tempering).
    Reports coverage at 50/90/95 % before and after, in-sample and leave-one-scene-out (fit
    on the other scenes, score the held-out one).
    """
    from tqdm import tqdm

    from ..evaluation.metrics import symmetry_transformations
    from ..pipeline import calibrate as cal
    from ..pipeline.frame_task import load_models

    if samples < 10:
        raise InputError(f"expected at least 10, got {samples}", field="--samples")
    if not 0 <= min_visib <= 1:
        raise InputError(f"expected a fraction in [0, 1], got {min_visib}", field="--min-visib")
    for d in datasets:
        if not d.exists():
            raise InputError("dataset folder not found", file=str(d))
    if out.is_dir():
        raise InputError("expected a file name for the YAML overlay, got a folder", file=str(out))
    base, base_map = _base_config(config)
    g = parse_grid(grid)
    g = cal.Grid.make(cal.DEFAULT_GRID if g is None else g, base)
    if fold is not None and len(fold) != len(datasets):
        raise InputError(f"give one --fold per DATASET; got {len(datasets)} datasets and "
                         f"{len(fold)} --fold", field="--fold")  # fmt: skip
    from .. import __version__

    key = {"datasets": [str(d.resolve()) for d in datasets],
           "models": [str(m.resolve()) for m in model], "config": base.to_dict(),
           "grid": {k: list(v) for k, v in g.values.items()}, "gt_boxes": gt_boxes,
           "min_visib": min_visib, "fold": fold, "version": __version__}  # fmt: skip
    insts = cal.load_posteriors(posteriors, key) if posteriors is not None else None
    if insts is None:
        pairs = [(d, load_models(ms)) for d, ms in _pair_models(datasets, model)]
        n_frames, frames = cal.dataset_frames(pairs, gt_boxes, min_visib, fold)
        n_feat = len({g.feature_part(p) for p in g.points()})
        with tqdm(total=n_frames * n_feat, desc="calibrate: posteriors", unit="step",
                  disable=not progress, file=sys.stderr) as bar:  # fmt: skip
            insts = cal.collect(frames, base, g, lambda m: symmetry_transformations(m.info),
                                bar.update)  # fmt: skip
        if posteriors is not None:
            cal.save_posteriors(posteriors, key, insts)
    n_scenes = len({i.scene for i in insts})
    with tqdm(total=1 + (n_scenes if n_scenes > 1 else 0), desc="calibrate: fits",
              disable=not progress, file=sys.stderr) as bar:  # fmt: skip
        res = cal.calibrate(insts, base, g, n_samples=samples, seed=seed, progress=bar.update)
    from ..io.atomic import write_text_atomic

    argv = [*map(str, datasets), *(f"--model {m}" for m in model), f"-o {out}"]
    argv += [f"--config {config}"] if config else []
    argv += [f"--grid {x}" for x in grid or []] + ([] if gt_boxes else ["--no-gt-boxes"])
    argv += [f"--fold {x}" for x in fold or []]
    header = _header(datasets, model, config, res, g, argv)
    write_text_atomic(out, cal.overlay_text(base_map, res, header))
    if report is not None:
        doc = {"settings": res.settings, "rows": res.rows, "grid_totals": res.totals,
               "levels": list(res.levels), "n_instances": len(insts),
               "held_out": res.held_out}  # fmt: skip
        write_text_atomic(report, json.dumps(doc, indent=1, default=str) + "\n")
    typer.echo(cal.format_table(res))
    typer.echo("fitted: " + ", ".join(f"{k} {v}" for k, v in res.settings.items()))
    typer.echo(f"wrote {out}")
