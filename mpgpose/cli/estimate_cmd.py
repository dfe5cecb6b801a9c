"""``mpgpose estimate``: object-pose posteriors for every frame of a dataset (docs/estimate.md)."""

# No "from __future__ import annotations": typer would eval every option's string annotation
# twice per command at each start (0.1 s CPU for all commands); evaluated once at import here.
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from ._app import app
from .options import DepthSource, out_option

if TYPE_CHECKING:
    from ..pipeline.run import RunOptions, SingleFrame

_OUT_HELP = (
    "Output folder (layout in docs/outputs.md). Re-running with the same settings resumes: "
    "frames whose done.json exists are skipped. Other settings (its fingerprint.json differs): "
    "exit 2, unless --force. One run at a time (OUT/.lock)."
)


# Required options come first: a Python parameter without a default cannot follow DATASET's.
@app.command("estimate")
def estimate_cmd(
    model: Annotated[list[Path], typer.Option(
        "--model", help="Taught model folder (models/taught/obj_XXXXXX/) or BOP models/ "
        "folder (all its taught objects, or those of --obj-id). Repeatable.",
        show_default=False)],
    out: Annotated[Path, out_option(_OUT_HELP)],
    dataset: Annotated[Path | None, typer.Argument(
        help="BOP scene folder (scene_camera.json, rgb/ + depth/ or left/ + right/) or a "
        "split folder of numeric scene folders. Omit for a single frame (--rgb/--depth or "
        "--left/--right with --camera).", show_default=False)] = None,
    force: Annotated[bool, typer.Option(
        "--force", help="Discard the frames and run files already in --out and "
        "recompute everything (needed when --out was made with other settings).")] = False,
    config: Annotated[Path | None, typer.Option(
        "--config", help="YAML with the estimator's settings (configs/estimate.yaml) and "
        "the frame loader's: depth_noise {sigma0_m, k_per_m}, stereo {matcher parameters}, "
        "rectify_alpha, min_detection_score. Default: built-in defaults.")] = None,
    obj_id: Annotated[list[int] | None, typer.Option(
        "--obj-id", help="Estimate only these objects (repeatable). Default: the objects "
        "of each image's scene_gt.json, else of its detections, else every loaded model.")] = None,
    source: Annotated[DepthSource, typer.Option(
        "--source", help="Where depth comes from: rgbd (depth/ PNGs + noise model), "
        "stereo (left/ + right/ -> stereo matching), auto (rgbd when depth/ exists, else "
        "stereo).")] = DepthSource.auto,
    detections: Annotated[Path | None, typer.Option(
        "--detections", help="BOP detections JSON (scene_id, image_id, category_id, bbox "
        "[x,y,w,h], score, optional segmentation RLE/polygons): restricts each object's "
        "evidence to its detected region, and names the objects of images without GT.")] = None,
    gt_boxes: Annotated[bool, typer.Option(
        "--gt-boxes", help="Use the GT visible boxes (bbox_visib of scene_gt_info.json) "
        "as regions (oracle detections).")] = False,
    samples: Annotated[int, typer.Option(
        "--samples", help="Write N exact samples per object (obj_*.samples.csv); 0: none.")] = 0,
    seed: Annotated[int, typer.Option(
        "--seed", help="Base seed (>= 0). Each frame's generators are derived from (seed, "
        "scene_id, im_id), so results do not depend on --workers.")] = 0,
    workers: Annotated[int, typer.Option(
        "--workers", help="Local worker processes (spawned; each loads the models once).")] = 1,
    scheduler: Annotated[str | None, typer.Option(
        "--scheduler", help="Run the frames as tasks of a running Dask cluster: its "
        "scheduler address tcp://HOST:PORT (workers: 'dask worker tcp://HOST:PORT'; paths must "
        "be readable on every worker). Results come back and are written here.",
        show_default=False)] = None,
    scheduler_file: Annotated[Path | None, typer.Option(
        "--scheduler-file", help="Like --scheduler, with the JSON file written by "
        "'dask scheduler --scheduler-file FILE'.", show_default=False)] = None,
    keep_going: Annotated[bool, typer.Option(
        "--keep-going", help="Record a failing frame (status.json: reason) and go on; "
        "if any frame failed, list them and exit 3. Without it the first failure stops the "
        "run: exit 2 if the failure is an input problem, 1 if it is an internal error "
        "(finished frames and the run files are kept). Ctrl-C/SIGTERM: exit 130.")] = False,
    plots: Annotated[bool, typer.Option(
        "--plots", help="Also write obj_*.posterior.png per object (docs/plots.md).")] = False,
    max_frames: Annotated[int | None, typer.Option(
        "--max-frames", help="Plan at most N frames (the first N in scene/image order, "
        "frames already done included).")] = None,
    im_id: Annotated[list[int] | None, typer.Option(
        "--im-id", help="Only these image ids (repeatable). Single-frame mode: the id to "
        "write (default 0).")] = None,
    rgb: Annotated[Path | None, typer.Option("--rgb", help="Single frame: colour image.")] = None,
    depth: Annotated[Path | None, typer.Option(
        "--depth", help="Single frame: depth PNG (uint16, mm = value * depth_scale) or "
        ".npy (float, m).")] = None,
    left: Annotated[Path | None, typer.Option(
        "--left", help="Single frame: left stereo image.")] = None,
    right: Annotated[Path | None, typer.Option(
        "--right", help="Single frame: right stereo image.")] = None,
    camera: Annotated[Path | None, typer.Option(
        "--camera", help="Single frame: JSON/YAML with cam_K (9 numbers) or fx, fy, cx, cy "
        "(pixels) and depth_scale; for stereo baseline (mm), or K1, D1, K2, D2, R, T (mm) of a "
        "raw pair.")] = None,
    scene_id: Annotated[int, typer.Option(
        "--scene-id", help="Single frame: the scene id to write.")] = 0,
    progress: Annotated[bool, typer.Option(
        "--progress/--no-progress", help="Show a progress bar.")] = True,
    debug: Annotated[bool, typer.Option(
        "--debug", help="Keep tracebacks of failed frames (stderr and status.json).")] = False,
) -> int:  # fmt: skip
    """Estimate object-pose posteriors (MPG) for each frame; write mixtures, samples, matches,
    BOP results.csv, status.json and summary.json.

    All inputs (dataset, models, config, detections, image files) are checked before anything is
    written; each frame's folder appears complete (done.json last) or not at all.

    Exit codes: 0 every planned frame done; 1 an internal error stopped the run; 2 bad input,
    --out made with other settings or in use by another run, or a frame's input problem
    stopped the run; 3 some frames failed under --keep-going; 130 interrupted (Ctrl-C,
    SIGTERM: the frame being written is finished, the run files are written).
    """
    from ..pipeline.run import RunOptions

    single = _single_frame(dataset, rgb, depth, left, right, camera, scene_id, im_id)
    opts = RunOptions(
        out=out, models=list(model), dataset=dataset, single=single, config=config,
        obj_ids=list(obj_id) if obj_id else None, source=source.value, detections=detections,
        gt_boxes=gt_boxes, samples=samples, seed=seed, workers=workers, keep_going=keep_going,
        plots=plots, max_frames=max_frames,
        im_ids=list(im_id) if (im_id and single is None) else None, debug=debug,
        progress=progress, scheduler=scheduler, scheduler_file=scheduler_file, force=force,
    )  # fmt: skip
    return run_and_report(opts)


def _single_frame(
    dataset, rgb, depth, left, right, camera, scene_id, im_id
) -> "SingleFrame | None":
    """The single frame the file options name (``None`` when none is given); checks they fit."""
    from ..errors import InputError
    from ..pipeline.run import SingleFrame

    if all(v is None for v in (rgb, depth, left, right, camera)):
        return None
    if dataset is not None:
        raise InputError("give DATASET or single-frame files (--rgb/--depth or --left/--right "
                         "with --camera), not both", field="DATASET")  # fmt: skip
    if camera is None:
        raise InputError("a single frame needs --camera", field="--camera")
    if im_id and len(im_id) > 1:
        raise InputError("a single frame has one image id", field="--im-id")
    return SingleFrame(camera=camera, rgb=rgb, depth=depth, left=left, right=right,
                       scene_id=scene_id, im_id=im_id[0] if im_id else 0)  # fmt: skip


def run_and_report(opts: "RunOptions") -> int:
    """Run :func:`mpgpose.pipeline.run.run_estimate` and print its outcome; the exit code.

    A stopped run (a failed frame without ``keep_going``, an interrupt) prints one line on
    stderr and returns its exit code (1, 2 or 130); failures under ``keep_going`` are listed
    and give :data:`~mpgpose.pipeline.run.KEEP_GOING_FAILED_EXIT`.
    """
    from ..pipeline.interrupts import RunInterrupted
    from ..pipeline.run import KEEP_GOING_FAILED_EXIT, FrameFailed, format_summary, run_estimate

    out = opts.out
    try:
        summary = run_estimate(opts)
    except FrameFailed as exc:
        if exc.traceback:
            print(exc.traceback, file=sys.stderr, end="")
        print(f"mpgpose: error: {exc} (run stopped; use --keep-going to continue past failed "
              f"frames)", file=sys.stderr)  # fmt: skip
        return exc.exit_code
    except RunInterrupted as exc:
        if exc.doc is None:  # stopped before the run files were written
            raise
        typer.echo(format_summary(exc.doc))
        c = exc.doc["counts"]
        print(f"mpgpose: interrupted by {exc.signame}: {c['done']} frames done in this run, "
              f"{c['finished_in_out']} finished in {out}, {c['not_run']} not run (re-run the "
              "same command to resume)", file=sys.stderr)  # fmt: skip
        return exc.exit_code
    typer.echo(format_summary(summary.doc))
    for f in sorted(summary.failures, key=lambda f: (f["scene_id"], f["im_id"])):
        if f.get("traceback"):
            print(f["traceback"], file=sys.stderr, end="")
        print(f"failed: scene {f['scene_id']} image {f['im_id']}: {f['reason']}", file=sys.stderr)
    typer.echo(f"wrote {out}")
    if summary.failures:
        n = len(summary.failures)
        print(f"mpgpose: {n} frames failed (listed above; reasons in {out / 'status.json'}): "
              f"exit {KEEP_GOING_FAILED_EXIT}", file=sys.stderr)  # fmt: skip
        return KEEP_GOING_FAILED_EXIT
    return 0
