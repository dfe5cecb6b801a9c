"""Frames of ``mpgpose estimate`` as tasks on a Dask distributed cluster (docs/estimate.md).

``mpgpose estimate ... --scheduler tcp://HOST:PORT`` (or ``--scheduler-file FILE``, the JSON
that ``dask scheduler --scheduler-file FILE`` writes) runs every frame as one task of a running
cluster instead of the local process pool:

- frames travel as paths (the dataset, models and detections must be readable at the same
  absolute paths on every worker: shared storage); relative paths are made absolute here;
- each worker loads the models once and keeps them (a module-level cache keyed by the model
  paths, object ids and the files' sizes and modification times); the rest of a run's settings
  is installed on a worker by the run's first task there;
- a task returns the frame's record with its files rendered in memory
  (:func:`mpgpose.pipeline.frame_task.compute_frame`); the client writes them atomically
  (:func:`mpgpose.pipeline.run.commit_frame`), so outputs are those of a serial run and no
  worker writes into the output folder;
- a worker lost mid-run has its tasks rescheduled on the others by the scheduler (a frame is
  given up, as failed with reason ``KilledWorker``, after it was running on
  ``distributed.scheduler.allowed-failures`` + 1 workers that died); tasks that raise are
  retried :data:`RETRIES` times. The client handles every frame's result exactly once.

Only the pipeline and the CLI import Dask, and only when a scheduler is given.
"""

from __future__ import annotations

import json
import logging
import threading
import uuid
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

from ..errors import InputError
from . import frame_task

CONNECT_TIMEOUT_S = 5.0
"""Seconds to wait for the scheduler to answer before giving up (exit 2)."""
WORKER_WAIT_S = 30.0
"""Seconds to wait for at least one worker to be connected to the scheduler."""
RETRIES = 2
"""Retries of a task that raised (lost workers are handled by the scheduler separately)."""

# ---------------------------------------------------------------------- worker side
_WORKER: dict = {"run": None, "models_key": None, "models": None, "model_loads": 0}
_WORKER_LOCK = threading.Lock()


def _ensure_worker_state(run_id: str, payload: dict) -> None:
    """Install a run's settings in this worker process; load the models only when they differ.

    Parameters
    ----------
    run_id
        Identifies the run (one per client run); the settings are installed once per run.
    payload
        The run's settings (:func:`mpgpose.pipeline.run.run_estimate`), with ``models_key``.
    """
    with _WORKER_LOCK:
        if _WORKER["run"] == run_id:
            return
        if _WORKER["models_key"] != payload["models_key"]:
            _WORKER["models"] = frame_task.load_models(
                [Path(p) for p in payload["model_paths"]], payload["obj_ids"]
            )
            _WORKER["models_key"] = payload["models_key"]
            _WORKER["model_loads"] += 1
        frame_task.init_process({**payload, "models": _WORKER["models"]})
        _WORKER["run"] = run_id


def compute_frame_task(job: frame_task.FrameJob, run_id: str, payload: dict) -> dict:
    """The Dask task of one frame: :func:`mpgpose.pipeline.frame_task.compute_frame` on a worker.

    Never raises for a frame's own failure (setting up the worker included): that is a
    ``failed`` record, as in a local run.
    """
    try:
        _ensure_worker_state(run_id, payload)
    except Exception as exc:
        return frame_task.failed_record({"scene_id": job.scene_id, "im_id": job.im_id}, exc,
                                        debug=payload.get("debug", False))  # fmt: skip
    return frame_task.compute_frame(job)


def worker_model_loads() -> int:
    """How many times this worker process loaded models (run on workers with ``Client.run``)."""
    return int(_WORKER["model_loads"])


# ---------------------------------------------------------------------- client side
def validate_scheduler_options(scheduler: str | None, scheduler_file, workers: int) -> None:
    """Check the scheduler options before anything is written.

    Raises
    ------
    InputError
        Both ``--scheduler`` and ``--scheduler-file``, either with ``--workers`` > 1, an empty
        address, a missing scheduler file, or Dask not installed.
    """
    if scheduler is not None and scheduler_file is not None:
        raise InputError("give --scheduler or --scheduler-file, not both", field="--scheduler")
    name = "--scheduler" if scheduler is not None else "--scheduler-file"
    if workers > 1:
        raise InputError(f"the local process pool (--workers {workers}) cannot be combined "
                         f"with {name}: the cluster's workers run the frames",
                         field="--workers")  # fmt: skip
    if scheduler is not None and not str(scheduler).strip():
        raise InputError("empty scheduler address (expected tcp://HOST:PORT)", field=name)
    if scheduler_file is not None and not Path(scheduler_file).is_file():
        raise InputError("scheduler file not found", file=str(scheduler_file), field=name)
    try:
        import distributed  # noqa: F401
    except ImportError as exc:  # pragma: no cover - a dependency of mpgpose
        raise InputError(f"{name} needs the 'distributed' package "
                         "(pip install 'dask[distributed]')", field=name) from exc  # fmt: skip


def scheduler_address(scheduler: str | None, scheduler_file) -> str:
    """The scheduler address: ``scheduler`` itself, or the ``address`` of the scheduler file."""
    if scheduler is not None:
        return str(scheduler).strip()
    try:
        doc = json.loads(Path(scheduler_file).read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"cannot read scheduler file ({exc.strerror})",
                         file=str(scheduler_file), field="--scheduler-file") from exc  # fmt: skip
    except ValueError as exc:
        raise InputError("scheduler file is not JSON (expected the file written by "
                         "'dask scheduler --scheduler-file')", file=str(scheduler_file),
                         field="--scheduler-file") from exc  # fmt: skip
    addr = doc.get("address") if isinstance(doc, dict) else None
    if not isinstance(addr, str) or not addr:
        raise InputError("scheduler file has no 'address'", file=str(scheduler_file),
                         field="address")  # fmt: skip
    return addr


@contextmanager
def _quiet_dask_logs():
    """Silence Dask's connection-retry log lines while connecting (we report one line)."""
    loggers = [logging.getLogger(n) for n in ("distributed", "distributed.client",
                                              "distributed.comm", "distributed.core")]  # fmt: skip
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for lg, lv in zip(loggers, levels, strict=True):
            lg.setLevel(lv)


def connect(scheduler: str | None = None, scheduler_file=None, *,
            timeout: float | None = None, worker_wait: float | None = None):  # fmt: skip
    """A ``distributed.Client`` of a running scheduler that has at least one worker.

    Parameters
    ----------
    scheduler
        Address ``tcp://HOST:PORT`` (or ``HOST:PORT``).
    scheduler_file
        The JSON file ``dask scheduler --scheduler-file FILE`` writes (its ``address``).
    timeout
        Seconds to wait for the scheduler (default :data:`CONNECT_TIMEOUT_S`).
    worker_wait
        Seconds to wait for the first worker (default :data:`WORKER_WAIT_S`).

    Raises
    ------
    InputError
        The scheduler cannot be reached, or no worker joined within ``worker_wait``.
    """
    from distributed import Client

    timeout = CONNECT_TIMEOUT_S if timeout is None else timeout
    worker_wait = WORKER_WAIT_S if worker_wait is None else worker_wait
    addr = scheduler_address(scheduler, scheduler_file)
    name = "--scheduler" if scheduler is not None else "--scheduler-file"
    with _quiet_dask_logs():
        try:
            client = Client(addr, timeout=timeout, set_as_default=False)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            why = str(exc).splitlines()[0] if str(exc).strip() else type(exc).__name__
            why = "" if "timed out" in why.lower() else f" ({why})"
            raise InputError(f"cannot reach the Dask scheduler at {addr} within {timeout:g} s"
                             f"{why}", field=name) from None  # fmt: skip
    try:
        client.wait_for_workers(1, timeout=worker_wait)
    except (TimeoutError, OSError):
        client.close()
        raise InputError(f"no Dask worker connected to {addr} within {worker_wait:g} s (start "
                         f"some with 'dask worker {addr}')", field=name) from None  # fmt: skip
    except BaseException:
        client.close()
        raise
    return client


def _models_key(paths: list[str], obj_ids) -> tuple:
    """Cache key of loaded models: paths, object ids, and the size and mtime of every file
    the models are loaded from (:func:`mpgpose.pipeline.run_folder.model_files`)."""
    from .run_folder import model_files

    files = []
    for q in model_files(paths):
        st = q.stat()
        files.append((str(q), st.st_size, st.st_mtime_ns))
    return (tuple(paths), tuple(obj_ids or ()), tuple(files))


def _absolute(p):
    return None if p is None else str(Path(p).resolve())


class DaskExecutor:
    """Frames as tasks of a Dask distributed cluster (same interface as
    :class:`mpgpose.pipeline.run.SerialExecutor`).

    Parameters
    ----------
    payload
        The run's settings (as for the local pool); paths are made absolute.
    scheduler, scheduler_file
        Where the scheduler is (one of them).
    timeout
        Seconds to wait for the scheduler (default :data:`CONNECT_TIMEOUT_S`).
    """

    def __init__(self, payload: dict, *, scheduler: str | None = None, scheduler_file=None,
                 timeout: float | None = None):  # fmt: skip
        model_paths = [_absolute(p) for p in payload["model_paths"]]
        single = payload.get("single")
        if single is not None:
            names = ("camera", "rgb", "depth", "left", "right")
            single = replace(single, **{k: Path(v).resolve() for k in names
                                        if (v := getattr(single, k)) is not None})  # fmt: skip
        self._payload = {
            **payload,
            "model_paths": model_paths,
            "single": single,
            "detections_path": _absolute(payload.get("detections_path")),
            "models_key": _models_key(model_paths, payload.get("obj_ids")),
        }
        self._payload.pop("models", None)
        self._run_id = uuid.uuid4().hex
        self._client = connect(scheduler, scheduler_file, timeout=timeout)
        self._futs: dict = {}

    @property
    def client(self):
        """The ``distributed.Client``."""
        return self._client

    def results(self, jobs: list[frame_task.FrameJob]):
        """Submit every job (in plan order, which is the scheduler's priority) and yield
        ``(job, record)`` as tasks finish; a task that ended in an error (a frame whose
        workers kept dying: ``KilledWorker``) yields a failed record."""
        from distributed import as_completed

        jobs = [replace(j, scene_dir=None if j.scene_dir is None else Path(j.scene_dir).resolve())
                for j in jobs]  # fmt: skip
        keys = [f"mpgpose-frame-{j.scene_id:06d}_{j.im_id:06d}-{self._run_id[:8]}" for j in jobs]
        futs = self._client.map(compute_frame_task, jobs, run_id=self._run_id,
                                payload=self._payload, key=keys, pure=False,
                                retries=RETRIES)  # fmt: skip
        self._futs = dict(zip(futs, jobs, strict=True))
        for fut in as_completed(futs, loop=self._client.loop):
            job = self._futs.pop(fut, None)
            if job is None or fut.status == "cancelled":
                continue
            try:
                rec = fut.result()
            except Exception as exc:  # KilledWorker, or a task that failed RETRIES + 1 times
                where = {"scene_id": job.scene_id, "im_id": job.im_id}
                rec = frame_task.failed_record(where, exc, debug=self._payload.get("debug", False))
            fut.release()  # frees the result on the cluster
            yield job, rec

    def stop(self) -> None:
        """Cancel the tasks not finished yet (tasks in flight included)."""
        pending = [f for f in self._futs if not f.done()]
        if pending:
            self._client.cancel(pending)

    def abort(self) -> None:
        """Cancel every task not finished (an interrupted run): the same as :meth:`stop`."""
        self.stop()

    def close(self) -> None:
        """Cancel what is left and disconnect."""
        try:
            self.stop()
        finally:
            self._futs = {}
            self._client.close()
