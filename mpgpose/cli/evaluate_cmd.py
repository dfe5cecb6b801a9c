"""``mpgpose evaluate``: BOP metrics, uncertainty scores and baselines for an ``estimate`` output.

Exit codes: 0 = evaluated (and every ``--thresholds`` bound met); 1 = evaluated, but at least one
metric fell short of its threshold (a regression, not a user mistake: CI can tell the two apart);
2 = user mistake (missing folder, malformed file, unknown metric in the thresholds file, ...).
"""

# No "from __future__ import annotations": typer would eval every option's string annotation
# twice per command at each start (0.1 s CPU for all commands); evaluated once at import here.
from pathlib import Path
from typing import Annotated

import typer

from ._app import app


@app.command("evaluate")
def evaluate_cmd(
    out: Annotated[
        Path, typer.Argument(help="Output folder of `mpgpose estimate` (docs/outputs.md).")
    ],
    dataset: Annotated[
        Path,
        typer.Option(
            "--dataset",
            help="BOP scene or split folder the run was made on (scene_gt.json, "
            "scene_camera.json, depth/).",
        ),
    ],
    models: Annotated[
        Path | None,
        typer.Option(
            "--models",
            help="BOP models/ folder (obj_XXXXXX.ply in mm + models_info.json); "
            "default: inferred from summary.json or next to the dataset.",
        ),
    ] = None,
    baselines: Annotated[
        bool,
        typer.Option(
            "--baselines/--no-baselines",
            help="Also run OpenCV PnP-RANSAC+LM and 3-D RANSAC (Kabsch)+ICP on the saved matches.",
        ),
    ] = True,
    samples: Annotated[
        int,
        typer.Option(
            "--samples", help="Samples per mixture for the highest-density-region thresholds."
        ),
    ] = 1000,
    seed: Annotated[
        int, typer.Option("--seed", help="Base seed (samples, RANSAC, model points).")
    ] = 0,
    thresholds: Annotated[
        Path | None,
        typer.Option(
            "--thresholds",
            help="YAML CI bounds {method: {metric: {max|min, measured, "
            "comment}}}; exit 1 when one is not met (docs/evaluation.md).",
        ),
    ] = None,
    out_json: Annotated[
        Path | None,
        typer.Option("--out-json", help="Full report as JSON (default OUT/evaluation.json)."),
    ] = None,
    out_csv: Annotated[
        Path | None,
        typer.Option(
            "--out-csv", help="Per (method, GT instance) rows as CSV (default OUT/evaluation.csv)."
        ),
    ] = None,
    max_points: Annotated[
        int,
        typer.Option(
            "--max-points",
            help="Random model-vertex subset size for MSSD and MSPD (convex "
            "hull always added); ADD and ADD-S use every vertex.",
        ),
    ] = 2000,
    plots: Annotated[
        Path | None,
        typer.Option(
            "--plots", help="Also write error histograms and the calibration plot (PNG) here."
        ),
    ] = None,
    min_visib: Annotated[
        float,
        typer.Option(
            "--min-visib",
            help="GT instances less visible than this (visib_fract of "
            "scene_gt_info.json) are not targets, as in BOP (0.1); 0 counts every instance.",
        ),
    ] = 0.1,
    quiet: Annotated[
        bool, typer.Option("--quiet", "-q", help="No per-frame progress on stderr.")
    ] = False,
) -> None:
    """Score an estimate output against the dataset's ground truth (docs/evaluation.md)."""
    from ..evaluation.report import evaluate_run
    from ..evaluation.report_output import load_thresholds

    bounds = load_thresholds(thresholds) if thresholds is not None else None  # fail early
    json_path, csv_path = _check_outputs(out, out_json, out_csv, plots)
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
    failed = write_report(report, json_path, csv_path, plots, bounds, thresholds)
    if failed:
        raise typer.Exit(code=1)


def _check_outputs(out: Path, out_json: Path | None, out_csv: Path | None, plots: Path | None):
    """The JSON and CSV paths (defaults under ``out``); every output folder checked up front."""
    from ..io.atomic import check_output_folder

    json_path, csv_path = out_json or out / "evaluation.json", out_csv or out / "evaluation.csv"
    for option, folder in (("--out-json", json_path.parent), ("--out-csv", csv_path.parent),
                           ("--plots", plots)):  # fmt: skip
        if folder is not None:  # every output location is checked before the evaluation
            check_output_folder(folder, option)
    return json_path, csv_path


def write_report(report: dict, json_path: Path, csv_path: Path, plots: Path | None,
                 bounds: dict | None, thresholds: Path | None) -> bool:  # fmt: skip
    """Check the bounds, write the report's JSON, CSV and plots, print the tables.

    Returns True when some threshold of ``bounds`` (read from the file ``thresholds``) is not met.
    """
    from ..evaluation.report_output import (
        check_thresholds,
        summary_table,
        thresholds_table,
        write_csv,
        write_json,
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
    if checks is None:
        return False
    failed = [c for c in checks if not c["ok"]]
    if failed:
        typer.echo(f"\n{len(failed)} of {len(checks)} thresholds not met:")
        typer.echo(thresholds_table(failed))
        return True
    typer.echo(f"\nall {len(checks)} thresholds met")
    return False
