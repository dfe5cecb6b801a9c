"""The ``estimate`` run loop: dataset frames -> per-object posteriors on disk (docs/estimate.md).

The output folder is locked for the run and must carry the run's fingerprint (same settings,
models and inputs) before finished frames are resumed; ``force`` discards them instead; a
killed run's leftovers are removed (:mod:`mpgpose.pipeline.run_folder`). Then, for every
planned frame (scenes from :func:`mpgpose.io.dataset.list_scenes`, image ids from
``scene_camera.json``, filtered by ``im_ids`` and capped by ``max_frames``) whose ``done.json``
does not exist yet:

1. load it (:mod:`mpgpose.pipeline.frames`), call the estimator's ``estimate_frame`` with the
   models (loaded once per process: worker processes load them in their initializer, Dask
   workers on their first task, :mod:`mpgpose.pipeline.distributed`) and a generator seeded
   from ``(seed, scene_id, im_id)`` only, so results do not depend on worker scheduling, and
   render the frame's files (:mod:`mpgpose.io.dataset` layout) in memory
   (:func:`mpgpose.pipeline.frame_task.compute_frame`);
2. in this process, write them into a hidden temporary folder, ``done.json`` last, then rename
   the folder into place (:func:`commit_frame`): a frame folder exists complete or not at all;
3. at the end rebuild ``results.csv`` (BOP) from every finished frame under ``OUT/frames``
   (sorted, atomic), write ``status.json`` and ``summary.json``.

Frames are computed by an executor (:class:`SerialExecutor`, :class:`PoolExecutor` for
``workers > 1``, :class:`~mpgpose.pipeline.distributed.DaskExecutor` for a Dask scheduler);
they all feed the same result handling in :func:`run_estimate`.

Failures: a frame that raises is recorded with its reason. With ``keep_going`` the run goes on;
without it the first failure stops the run (frames already finished stay, the run files are
still written) and :class:`FrameFailed` is raised (``exit_code`` 2 for user mistakes,
:class:`~mpgpose.errors.MpgposeError`, 1 for internal errors). SIGINT/SIGTERM stop the run
after the frame being committed, the run files are still written, and
:class:`~mpgpose.pipeline.interrupts.RunInterrupted` is raised (exit code 130).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.atomic import check_output_folder, output_error, write_text_atomic
from ..io.bop import results_csv_text
from ..io.dataset import RESULTS_CSV, STATUS_JSON, SUMMARY_JSON, frame_dir, list_scenes
from .frame_task import (
    DONE_JSON,
    FrameJob,
    compute_frame,
    failed_record,
    init_process,
    load_models,
    reset_process,
)
from .frames import FrameConfig, SceneFrames, check_single_frame, single_frame_kind
from .interrupts import GracefulStop, RunInterrupted
from .regions import read_detections
from .run_folder import FINGERPRINT_JSON, RunFolder, fingerprint_digest, make_fingerprint

KEEP_GOING_FAILED_EXIT = 3
"""Exit code of ``mpgpose estimate --keep-going`` when any frame failed (the run went on)."""


# ---------------------------------------------------------------------- options and errors
@dataclass(frozen=True)
class Estimator:
    """The per-frame estimator the run loop calls (module-level functions: they are pickled by
    reference into worker processes).

    Attributes
    ----------
    estimate_frame
        ``(frame, models, cfg, rng) -> list[ObjectEstimate]``.
    load_config
        ``(path or None) -> cfg`` (defaults for None).
    fingerprint
        ``cfg -> JSON-able``: the settings that change results, for the run folder's
        fingerprint (:mod:`mpgpose.pipeline.run_folder`); None: the whole config.
    """

    estimate_frame: Callable
    load_config: Callable
    fingerprint: Callable | None = None


def default_estimator() -> Estimator:
    """:func:`mpgpose.pipeline.estimator.estimate_frame` with ``EstimateConfig``."""
    from .estimator import estimate_frame

    return Estimator(estimate_frame, _load_estimate_config)


def _load_estimate_config(path):
    from .estimator import EstimateConfig

    return EstimateConfig() if path is None else EstimateConfig.from_yaml(path)


@dataclass
class SingleFrame:
    """Files of a single frame (``--rgb --depth`` or ``--left --right``, with ``--camera``)."""

    camera: Path
    rgb: Path | None = None
    depth: Path | None = None
    left: Path | None = None
    right: Path | None = None
    scene_id: int = 0
    im_id: int = 0


@dataclass
class RunOptions:
    """Everything ``mpgpose estimate`` was asked to do (see docs/estimate.md for each option)."""

    out: Path
    models: list[Path]
    dataset: Path | None = None
    single: SingleFrame | None = None
    config: Path | None = None
    obj_ids: list[int] | None = None
    source: str = "auto"
    detections: Path | None = None
    gt_boxes: bool = False
    samples: int = 0
    seed: int = 0
    workers: int = 1
    keep_going: bool = False
    plots: bool = False
    max_frames: int | None = None
    im_ids: list[int] | None = None
    debug: bool = False
    progress: bool = True
    scheduler: str | None = None
    scheduler_file: Path | None = None
    force: bool = False


class FrameFailed(Exception):
    """A frame failed and the run stopped (no ``keep_going``).

    Attributes
    ----------
    exit_code
        2 when the frame's error was a user mistake (:class:`MpgposeError`), else 1.
    scene_id, im_id, reason, traceback
    """

    def __init__(self, scene_id: int, im_id: int, reason: str, user_error: bool, tb: str = ""):
        self.scene_id, self.im_id, self.reason = scene_id, im_id, reason
        self.exit_code = 2 if user_error else 1
        self.traceback = tb
        super().__init__(f"scene {scene_id} image {im_id}: {reason}")


@dataclass
class RunSummary:
    """What :func:`run_estimate` did (also written to ``summary.json``)."""

    doc: dict
    failures: list[dict] = field(default_factory=list)


def commit_frame(out: Path, rec: dict, debug: bool = False) -> dict:
    """Write a done record's files as ``OUT/frames/SSSSSS_IIIIII`` atomically; never raises.

    The files go into a hidden temporary folder beside the final one (``done.json`` last),
    which is then renamed into place: a frame folder exists complete or not at all. A frame
    folder that already has ``done.json`` is never replaced (the record is returned as done
    without writing). Returns the record without ``files`` (failed if writing failed; with
    the traceback when ``debug``).
    """
    files = rec.pop("files", None)
    if rec.get("status") != "done" or files is None:
        return rec
    final = frame_dir(out, rec["scene_id"], rec["im_id"])
    if (final / DONE_JSON).is_file():  # finished meanwhile (e.g. by another client)
        return rec
    tmp = None
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".partial", dir=final.parent))
        for name, data in files:
            (tmp / name).write_bytes(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)
        if final.exists():  # an unfinished folder from elsewhere (never one with done.json)
            shutil.rmtree(final)
        os.replace(tmp, final)
        tmp = None
    except OSError as exc:  # full disk, permissions: the user's to fix (exit 2), one line
        failed_record(rec, output_error(exc, final), debug)
    except Exception as exc:
        failed_record(rec, exc, debug)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return rec


# ---------------------------------------------------------------------- executors
class SerialExecutor:
    """Frames one after the other in this process (``--workers 1``).

    Every executor has the same interface: ``results(jobs)`` yields ``(job, record)`` of
    :func:`compute_frame` as frames finish (any order), ``stop()`` drops the frames not
    started yet (frames in flight are still yielded), ``abort()`` drops the frames in flight
    too (an interrupted run), ``close()`` releases resources.
    """

    def __init__(self, payload: dict, models: dict):
        init_process({**payload, "models": models})
        self._stopped = False

    def results(self, jobs: list[FrameJob]):
        for j in jobs:
            if self._stopped:
                return
            yield j, compute_frame(j)

    def stop(self) -> None:
        self._stopped = True

    def abort(self) -> None:
        self._stopped = True  # the frame in flight was cut by the signal itself

    def close(self) -> None:
        reset_process()


def _init_pool_process(payload: dict) -> None:
    """Pool worker initializer: leave SIGINT/SIGTERM to the parent, which stops the run (a
    terminal's Ctrl-C reaches every process of the group) and ends the workers itself."""
    import signal

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_IGN)
    init_process(payload)


class PoolExecutor:
    """Frames on ``workers`` spawned local processes, each loading the models once."""

    def __init__(self, payload: dict, workers: int):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        self._ex = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                       initializer=_init_pool_process,
                                       initargs=(payload,))  # fmt: skip
        self._futs: dict = {}

    def results(self, jobs: list[FrameJob]):
        from concurrent.futures import as_completed

        self._futs = {self._ex.submit(compute_frame, j): j for j in jobs}
        for fut in as_completed(self._futs):
            if not fut.cancelled():
                yield self._futs[fut], fut.result()

    def stop(self) -> None:
        for f in self._futs:
            f.cancel()

    def abort(self) -> None:
        """Cancel the frames not started and kill the workers (they ignore SIGINT/SIGTERM)."""
        self.stop()
        procs = getattr(self._ex, "_processes", None) or {}  # pid -> Process (CPython)
        for p in list(procs.values()):
            p.kill()

    def close(self) -> None:
        self._ex.shutdown(wait=True, cancel_futures=True)


def _make_executor(opts: RunOptions, payload: dict, models: dict, n_todo: int):
    """The executor of ``opts``: Dask (``scheduler``/``scheduler_file``), a pool, or serial."""
    if opts.scheduler is not None or opts.scheduler_file is not None:
        from .distributed import DaskExecutor

        return DaskExecutor(payload, scheduler=opts.scheduler, scheduler_file=opts.scheduler_file)
    if opts.workers == 1 or n_todo <= 1:
        return SerialExecutor(payload, models)
    return PoolExecutor(payload, min(opts.workers, n_todo))


# ---------------------------------------------------------------------- planning
def plan_frames(
    opts: RunOptions, frame_cfg: FrameConfig, detections
) -> tuple[list[FrameJob], dict[Path, SceneFrames]]:
    """The frames to process, in order, and their scenes; validates folders, ids, input files.

    A single frame is checked whole (camera file, images decoded, sizes). Dataset frames: the
    files of every planned frame must exist; their contents (complete JPEG/PNG, 16-bit depth,
    stereo geometry: :meth:`SceneFrames.check_inputs`) are checked here too unless
    ``keep_going``, where a bad frame fails on its own with the same reason instead.
    """
    if opts.single is not None:
        s = opts.single
        for name, p in (("--camera", s.camera), ("--rgb", s.rgb), ("--depth", s.depth),
                        ("--left", s.left), ("--right", s.right)):  # fmt: skip
            if p is not None and not Path(p).is_file():
                raise InputError("file not found", file=str(p), field=name)
        check_single_frame(s.camera, rgb=s.rgb, depth=s.depth, left=s.left, right=s.right)
        return [FrameJob(s.scene_id, s.im_id, None)], {}
    jobs = []
    seen_ids: set[int] = set()
    for sc in list_scenes(opts.dataset):
        frames = SceneFrames(sc.path, sc.scene_id, opts.source, frame_cfg, detections,
                             opts.gt_boxes)  # fmt: skip
        ids = frames.im_ids
        seen_ids.update(ids)
        if opts.im_ids:
            ids = [i for i in ids if i in set(opts.im_ids)]
        jobs += [FrameJob(sc.scene_id, i, sc.path) for i in ids]
    if opts.im_ids:
        missing = sorted(set(opts.im_ids) - seen_ids)
        if missing:
            raise InputError(f"image ids {missing} are in no scene_camera.json", field="--im-id")
    if opts.max_frames is not None:
        jobs = jobs[: opts.max_frames]
    if not jobs:
        raise InputError("no frames to process", file=str(opts.dataset))
    scenes = {}
    for j in jobs:  # the files each frame reads must exist (and be sound)
        sf = scenes.get(j.scene_dir) or SceneFrames(
            j.scene_dir, j.scene_id, opts.source, frame_cfg, detections, opts.gt_boxes
        )
        scenes[j.scene_dir] = sf
        for p in sf.input_paths(j.im_id):
            if not p.is_file():
                raise InputError("image not found", file=str(p))
        if not opts.keep_going:
            sf.check_inputs(j.im_id)
    return jobs, scenes


def _validate(opts: RunOptions) -> None:
    if (opts.dataset is None) == (opts.single is None):
        raise InputError("give a DATASET or a single frame (--rgb/--depth or --left/--right "
                         "with --camera), not both or neither", field="DATASET")  # fmt: skip
    if opts.dataset is not None and not Path(opts.dataset).exists():
        raise InputError("dataset folder not found", file=str(opts.dataset))
    if not opts.models:
        raise InputError("at least one --model is needed", field="--model")
    if opts.detections is not None and opts.gt_boxes:
        raise InputError("give --detections or --gt-boxes, not both", field="--gt-boxes")
    if opts.gt_boxes and opts.single is not None:
        raise InputError("--gt-boxes needs a DATASET (scene_gt_info.json)", field="--gt-boxes")
    for name, v, lo in (("--samples", opts.samples, 0), ("--seed", opts.seed, 0),
                        ("--workers", opts.workers, 1)):  # fmt: skip
        if v < lo:
            raise InputError(f"must be >= {lo}, got {v}", field=name)
    if opts.scheduler is not None or opts.scheduler_file is not None:
        from .distributed import validate_scheduler_options

        validate_scheduler_options(opts.scheduler, opts.scheduler_file, opts.workers)
    if opts.max_frames is not None and opts.max_frames < 1:
        raise InputError(f"must be >= 1, got {opts.max_frames}", field="--max-frames")
    if opts.single is not None:
        s = opts.single
        single_frame_kind(s.rgb, s.depth, s.left, s.right)
    check_output_folder(opts.out, "--out")  # before any frame is computed


# ---------------------------------------------------------------------- run files
def _finished_frames(out: Path) -> dict[tuple[int, int], dict]:
    """``(scene_id, im_id) -> done.json`` of every finished frame under ``OUT/frames``."""
    res = {}
    fdir = out / "frames"
    if not fdir.is_dir():
        return res
    for d in sorted(fdir.iterdir()):
        p = d / DONE_JSON
        parts = d.name.split("_")
        if len(parts) != 2 or not all(x.isdigit() for x in parts) or not p.is_file():
            continue
        try:
            doc = json.loads(p.read_text(encoding="utf-8"))
        except json.JSONDecodeError:
            continue  # cannot happen with atomic writes; treat as unfinished
        res[(int(parts[0]), int(parts[1]))] = doc
    return res


def _old_status(out: Path) -> dict[tuple[int, int], dict]:
    p = out / STATUS_JSON
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
        return {(int(f["scene_id"]), int(f["im_id"])): f for f in doc.get("frames", [])}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return {}


def _stats(x: list[float]) -> dict:
    if not x:
        return {"n": 0}
    a = np.asarray(x, float)
    return {"n": int(a.size), "min": float(a.min()), "median": float(np.median(a)),
            "mean": float(a.mean()), "max": float(a.max())}  # fmt: skip


def _write_run_files(out: Path, opts: RunOptions, records: dict, skipped: set, n_planned: int,
                     est_cfg, frame_cfg: FrameConfig, wall_s: float, fingerprint: str,
                     interrupted: str | None = None) -> dict:  # fmt: skip
    """Rebuild ``results.csv``, ``status.json`` and ``summary.json`` from ``OUT`` and this
    run's records; ``interrupted``: the signal that stopped the run (``SIGINT``/``SIGTERM``)."""
    finished = _finished_frames(out)
    write_text_atomic(out / RESULTS_CSV, results_csv_text(finished))
    frames = _status_frames(out, finished, records, skipped)
    write_text_atomic(
        out / STATUS_JSON,
        json.dumps({"format": "mpgpose.status/1", "frames": frames}, indent=1) + "\n",
    )
    settings = _run_settings(opts, est_cfg, frame_cfg, fingerprint)
    doc = _summary_doc(finished, records, skipped, n_planned, wall_s, interrupted, settings)
    write_text_atomic(out / SUMMARY_JSON, json.dumps(_plain(doc), indent=1) + "\n")
    return doc


def _status_frames(out: Path, finished: dict, records: dict, skipped: set) -> list[dict]:
    """``status.json``'s frames: the earlier status, updated with every finished frame under
    ``OUT`` (``resumed`` if skipped in this run) and this run's failures; sorted."""
    status = _old_status(out)
    for key, doc in finished.items():
        status[key] = {"scene_id": key[0], "im_id": key[1], "status": "done", "reason": "",
                       "objects": list(doc.get("objects", []))}  # fmt: skip
        if key in skipped:
            status[key]["resumed"] = True
    for key, rec in records.items():
        if rec["status"] == "failed":
            entry = {"scene_id": key[0], "im_id": key[1], "status": "failed",
                     "reason": rec["reason"], "objects": []}  # fmt: skip
            if "traceback" in rec:
                entry["traceback"] = rec["traceback"]
            status[key] = entry
    return [status[k] for k in sorted(status)]


def _run_settings(opts: RunOptions, est_cfg, frame_cfg: FrameConfig, fingerprint: str) -> dict:
    """``summary.json``'s settings: the run's options as plain JSON values, and its configs."""
    return {
        "dataset": None if opts.dataset is None else str(opts.dataset),
        "single": None if opts.single is None else {k: None if v is None else str(v)
                                                    for k, v in vars(opts.single).items()},
        "model": str(opts.models[0]),
        "models": [str(m) for m in opts.models],
        "config": None if opts.config is None else str(opts.config),
        "obj_ids": opts.obj_ids or None,
        "source": opts.source,
        "detections": None if opts.detections is None else str(opts.detections),
        "gt_boxes": opts.gt_boxes,
        "samples": opts.samples,
        "seed": opts.seed,
        "workers": opts.workers,
        "scheduler": opts.scheduler,
        "scheduler_file": None if opts.scheduler_file is None else str(opts.scheduler_file),
        "keep_going": opts.keep_going,
        "plots": opts.plots,
        "max_frames": opts.max_frames,
        "im_ids": opts.im_ids or None,
        "force": opts.force,
        "fingerprint": {"file": FINGERPRINT_JSON, "sha256": fingerprint},
        "frames": frame_cfg.to_dict(),
        "estimator": _plain(est_cfg),
    }  # fmt: skip


def _summary_doc(finished: dict, records: dict, skipped: set, n_planned: int, wall_s: float,
                 interrupted: str | None, settings: dict) -> dict:  # fmt: skip
    """``summary.json``: counts, timings and mode weights of the run (``mpgpose.summary/1``)."""
    done_now = [r for r in records.values() if r["status"] == "done"]
    failed_now = [r for r in records.values() if r["status"] == "failed"]
    weights = [r["score"] for d in finished.values() for r in d.get("results", [])]
    n_obj = sum(len(d.get("objects", [])) for d in finished.values())
    n_found = sum(len(d.get("results", [])) for d in finished.values())
    return {
        "format": "mpgpose.summary/1",
        "counts": {
            "planned": n_planned,
            "done": len(done_now),
            "failed": len(failed_now),
            "skipped": len(skipped),
            "not_run": n_planned - len(done_now) - len(failed_now) - len(skipped),
            "finished_in_out": len(finished),
            "objects": n_obj,
            "objects_with_mode": n_found,
        },
        "timings": {
            "wall_s": wall_s,
            "frame_s": _stats([r["time_s"] for r in done_now]),
            "features_s": _stats([r["features_s"] for r in done_now]),
            "reasoning_s": _stats([r["reasoning_s"] for r in done_now]),
        },
        "mode_weight": _stats(weights),
        "interrupted": interrupted,
        "failures": [{"scene_id": r["scene_id"], "im_id": r["im_id"], "reason": r["reason"]}
                     for r in failed_now],
        "settings": settings,
    }  # fmt: skip


def _plain(x):
    """JSON-safe copy (dataclasses -> dicts, numpy -> lists, non-finite floats -> None)."""
    from dataclasses import asdict, is_dataclass

    if is_dataclass(x) and not isinstance(x, type):
        return _plain(asdict(x))
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, np.generic):
        return _plain(x.item())
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, Path):
        return str(x)
    if x is None or isinstance(x, bool | int | str):
        return x
    return repr(x)


def format_summary(doc: dict) -> str:
    """The table printed at the end of a run."""
    c, t, w = doc["counts"], doc["timings"], doc["mode_weight"]

    def mean(s):
        return f"{s['mean']:.3f} s" if s.get("n") else "-"

    rows = [
        ("frames planned", str(c["planned"])),
        ("frames done", str(c["done"])),
        ("frames failed", str(c["failed"])),
        ("frames skipped (already done)", str(c["skipped"])),
        ("frames not run", str(c["not_run"])),
        ("objects estimated (all finished frames)", str(c["objects"])),
        ("objects with a mode (results.csv rows)", str(c["objects_with_mode"])),
        ("mean time per frame", mean(t["frame_s"])),
        ("  features (extraction + matching)", mean(t["features_s"])),
        ("  reasoning (fusion)", mean(t["reasoning_s"])),
    ]
    if w.get("n"):
        rows.append(("mode weight min / median / max",
                     f"{w['min']:.3f} / {w['median']:.3f} / {w['max']:.3f}"))  # fmt: skip
    width = max(len(a) for a, _ in rows)
    return "\n".join(f"{a:<{width}}  {b}" for a, b in rows)


# ---------------------------------------------------------------------- the run
def run_estimate(opts: RunOptions, estimator: Estimator | None = None) -> RunSummary:
    """Run ``estimate`` (see the module docstring); returns the summary.

    Parameters
    ----------
    opts
        :class:`RunOptions`.
    estimator
        The per-frame estimator; default :func:`default_estimator`. With ``workers > 1`` or a
        Dask scheduler its functions must be importable module-level functions (they are
        pickled by reference into spawned processes or Dask workers).

    Raises
    ------
    InputError
        Bad inputs, found before anything is written.
    FrameFailed
        A frame failed without ``keep_going`` (the run files are written first).
    RunInterrupted
        SIGINT/SIGTERM (a ``KeyboardInterrupt``; ``doc``: the summary when the run files were
        written).
    """
    t_start = time.perf_counter()
    _validate(opts)
    frame_cfg = FrameConfig.from_yaml(opts.config)
    detections = read_detections(opts.detections) if opts.detections is not None else None
    jobs, scenes = plan_frames(opts, frame_cfg, detections)
    models = load_models(opts.models, opts.obj_ids)
    if opts.obj_ids:
        missing = sorted(set(opts.obj_ids) - set(models))
        if missing:
            raise InputError(f"no --model for objects {missing} (have {sorted(models)})",
                             field="--obj-id")  # fmt: skip
    if scenes and not any(scenes[j.scene_dir].objects(j.im_id, sorted(models), opts.obj_ids)
                          for j in jobs):  # fmt: skip
        gt_ids = sorted({p.obj_id for sf in scenes.values() for v in sf.gt.values() for p in v})
        raise InputError(f"no planned frame shows an object with a model (dataset objects "
                         f"{gt_ids}, models {sorted(models)})", field="--model")  # fmt: skip
    estimator = estimator or default_estimator()
    est_cfg = estimator.load_config(opts.config)

    out = Path(opts.out)
    payload = {
        "out": str(out),
        "model_paths": [str(p) for p in opts.models],
        "obj_ids": list(opts.obj_ids) if opts.obj_ids else None,
        "source": opts.source,
        "frame_cfg": frame_cfg,
        "est_cfg": est_cfg,
        "estimator": estimator,
        "detections_path": None if opts.detections is None else str(opts.detections),
        "gt_boxes": opts.gt_boxes,
        "single": opts.single,
        "samples": int(opts.samples),
        "seed": int(opts.seed),
        "plots": opts.plots,
        "debug": opts.debug,
    }
    est_settings = estimator.fingerprint(est_cfg) if estimator.fingerprint else est_cfg
    scene_paths = [sc.path for sc in list_scenes(opts.dataset)] if opts.dataset else []
    fp = make_fingerprint(opts, _plain(est_settings), _plain(frame_cfg.to_dict()), scene_paths)
    return _run_frames(opts, payload, models, jobs, est_cfg, frame_cfg, fp, t_start)


def _run_frames(opts: RunOptions, payload: dict, models: dict, jobs: list[FrameJob], est_cfg,
                frame_cfg: FrameConfig, fp: dict, t_start: float) -> RunSummary:  # fmt: skip
    """Compute and commit the frames not finished yet, then write the run files.

    The output folder is locked meanwhile and must carry the run's fingerprint (or be
    discarded by ``force``): :class:`~mpgpose.pipeline.run_folder.RunFolder`. SIGINT/SIGTERM
    stop the run after the frame being committed (:mod:`mpgpose.pipeline.interrupts`): the
    frames in flight are dropped, the run files written, and :class:`RunInterrupted` raised.
    """
    from tqdm import tqdm

    out = Path(opts.out)
    keys = [(j.scene_id, j.im_id) for j in jobs]
    maybe_done = set() if opts.force else set(_finished_frames(out))  # sizes the pool only
    n_todo = sum(k not in maybe_done for k in keys)
    executor = _make_executor(opts, payload, models, n_todo)  # connects before writing
    records: dict[tuple[int, int], dict] = {}
    stopping, interrupted = False, None
    try:
        with GracefulStop() as gs, RunFolder(out) as folder:
            folder.adopt(fp, has_frames=bool(_finished_frames(out)), force=opts.force)
            folder.clean_stale()
            finished = _finished_frames(out)
            skipped = {k for k in keys if k in finished}
            todo = [j for j in jobs if (j.scene_id, j.im_id) not in skipped]
            bar = tqdm(total=len(todo), desc="estimate", unit="frame", disable=not opts.progress)
            try:
                for j, rec in executor.results(todo):
                    with gs.deferred():  # a signal waits for the frame being committed
                        rec = commit_frame(out, rec, opts.debug)  # written by this process
                        records[(j.scene_id, j.im_id)] = rec
                        bar.update(1)
                    if rec["status"] == "failed" and not opts.keep_going and not stopping:
                        stopping = True
                        executor.stop()
            except RunInterrupted as exc:
                interrupted = exc
                executor.abort()
            finally:
                gs.finishing()  # the run files below are written whatever comes now
                bar.close()
            doc = _write_run_files(out, opts, records, skipped, len(jobs), est_cfg, frame_cfg,
                                   time.perf_counter() - t_start, fingerprint_digest(fp),
                                   interrupted and interrupted.signame)  # fmt: skip
    finally:
        executor.close()
    if interrupted is not None:
        raise RunInterrupted(interrupted.signum, doc)
    if stopping:  # the first failed frame in id order (frames in flight may have finished)
        stop = min((r for r in records.values() if r["status"] == "failed"),
                   key=lambda r: (r["scene_id"], r["im_id"]))  # fmt: skip
        raise FrameFailed(stop["scene_id"], stop["im_id"], stop["reason"],
                          bool(stop.get("user_error")), stop.get("traceback", ""))  # fmt: skip
    return RunSummary(doc, [r for r in records.values() if r["status"] == "failed"])
