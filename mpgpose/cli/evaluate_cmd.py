"""``mpgpose evaluate``: BOP metrics, uncertainty scores and baselines for an ``estimate`` output.

Exit codes: 0 = evaluated (and every ``--thresholds`` bound met); 1 = evaluated, but at least one
metric fell short of its threshold (a regression, not a user mistake: CI can tell the two apart);
2 = user mistake (missing folder, malformed file, unknown metric in the thresholds file, ...).
"""

from __future__ import annotations

from pathlib import Path

import typer

from ._app import app


@app.command("evaluate")
def evaluate_cmd(
    out: Path = typer.Argument(..., help="Output folder of `mpgpose estimate` (docs/outputs.md)."),
    dataset: Path = typer.Option(
        ...,
        "--dataset",
        help="BOP scene or split folder the run was made on (scene_gt.json, "
        "scene_camera.json, depth/).",
    ),
    models: Path = typer.Option(
        None,
        "--models",
        help="BOP models/ folder (obj_XXXXXX.ply in mm + models_info.json); "
        "default: inferred from summary.json or next to the dataset.",
    ),
    baselines: bool = typer.Option(
        True,
        "--baselines/--no-baselines",
        help="Also run OpenCV PnP-RANSAC+LM and 3-D RANSAC (Kabsch)+ICP on the saved matches.",
    ),
    samples: int = typer.Option(
        1000, "--samples", help="Samples per mixture for the highest-density-region thresholds."
    ),
    seed: int = typer.Option(0, "--seed", help="Base seed (samples, RANSAC, model points)."),
    thresholds: Path = typer.Option(
        None,
        "--thresholds",
        help="YAML CI bounds {method: {metric: {max|min, measured, "
        "comment}}}; exit 1 when one is not met (docs/evaluation.md).",
    ),
    out_json: Path = typer.Option(
        None, "--out-json", help="Full report as JSON (default OUT/evaluation.json)."
    ),
    out_csv: Path = typer.Option(
        None,
        "--out-csv",
        help="Per (method, GT instance) rows as CSV (default OUT/evaluation.csv).",
    ),
    max_points: int = typer.Option(
        2000,
        "--max-points",
        help="Random model-vertex subset size for MSSD and MSPD (convex "
        "hull always added); ADD and ADD-S use every vertex.",
    ),
    plots: Path = typer.Option(
        None, "--plots", help="Also write error histograms and the calibration plot (PNG) here."
    ),
    min_visib: float = typer.Option(
        0.1,
        "--min-visib",
        help="GT instances less visible than this (visib_fract of "
        "scene_gt_info.json) are not targets, as in BOP (0.1); 0 counts every instance.",
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No per-frame progress on stderr."),
) -> None:
    """Score an estimate output against the dataset's ground truth (docs/evaluation.md)."""
    from ..evaluation.report import (
        check_thresholds,
        evaluate_run,
        load_thresholds,
        summary_table,
        thresholds_table,
        write_csv,
        write_json,
    )
    from ..io.atomic import check_output_folder

    bounds = load_thresholds(thresholds) if thresholds is not None else None  # fail early
    json_path, csv_path = out_json or out / "evaluation.json", out_csv or out / "evaluation.csv"
    for option, folder in (("--out-json", json_path.parent), ("--out-csv", csv_path.parent),
                           ("--plots", plots)):  # fmt: skip
        if folder is not None:  # every output location is checked before the evaluation
            check_output_folder(folder, option)
    log = None if quiet else (lambda s: typer.echo(s, err=True))
    report = evaluate_run(
        out,
        dataset,
        models,
        baselines=baselines,
        n_samples=samples,
        seed=seed,
        max_points=max_points,
        min_visib=min_visib,
        log=log,
    )
    checks = None
    if bounds is not None:
        checks = check_thresholds(report, bounds, file=str(thresholds))
        report["thresholds"] = {"file": str(thresholds), "checks": checks}
    write_json(report, json_path)
    write_csv(report, csv_path)
    if plots is not None:
        from ..plots.evaluation import plot_evaluation

        plot_evaluation(report, plots)
    typer.echo(summary_table(report))
    if checks is not None:
        failed = [c for c in checks if not c["ok"]]
        if failed:
            typer.echo(f"\n{len(failed)} of {len(checks)} thresholds not met:")
            typer.echo(thresholds_table(failed))
            raise typer.Exit(code=1)
        typer.echo(f"\nall {len(checks)} thresholds met")
