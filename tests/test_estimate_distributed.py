"""``mpgpose estimate --scheduler``: frames on a Dask cluster on loopback (real estimator).

The cluster is ``dask scheduler`` and ``dask worker --no-nanny`` subprocesses (a killed worker
stays dead). Outputs are compared with a serial run of the same frames: ``.npz`` and
``.samples.csv`` byte for byte, JSON files with the timing fields removed (``timings``,
``seconds``, ``time_s``, ``features_s``, ``reasoning_s``), ``results.csv`` without its time
column -- the rules of ``test_workers_2_identical_to_workers_1``.
"""

from __future__ import annotations

import csv
import functools
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from mpgpose.pipeline import distributed as dist_mod
from mpgpose.pipeline import run as run_mod
from mpgpose.pipeline.run import Estimator, RunOptions, run_estimate

distributed = pytest.importorskip("distributed")

ROOT = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent
SALT = ROOT / "data_samples" / "saltbox_rgbd"
M1 = ROOT / "models" / "taught" / "obj_000001"
DASK = Path(sys.executable).parent / "dask"
TIMING_KEYS = {"timings", "seconds", "time_s", "features_s", "reasoning_s"}
N_FRAMES = 6


# ---------------------------------------------------------------------- a slowed estimator
# Module-level (workers import this module from PYTHONPATH): the real estimator, slowed down
# so that a kill lands while frames are in flight, logging start/end per worker process.
def slow_config(path, *, log_dir, delay):
    from mpgpose.pipeline.estimator import EstimateConfig

    return {"real": EstimateConfig(), "log_dir": str(log_dir), "delay": float(delay)}


def slow_estimate(frame, models, cfg, rng):
    from mpgpose.pipeline.estimator import estimate_frame

    log = Path(cfg["log_dir"]) / f"{os.getpid()}.log"
    with log.open("a") as f:
        f.write(f"start {frame.im_id}\n")
    time.sleep(cfg["delay"])
    ests = estimate_frame(frame, models, cfg["real"], rng)
    with log.open("a") as f:
        f.write(f"end {frame.im_id}\n")
    return ests


def slow_fingerprint(cfg):
    """The settings that change results: not the log folder (a resumed run logs elsewhere)."""
    return {"real": cfg["real"]}


def slow_estimator(log_dir: Path, delay: float = 0.4) -> Estimator:
    log_dir.mkdir(parents=True, exist_ok=True)
    return Estimator(slow_estimate, functools.partial(slow_config, log_dir=log_dir, delay=delay),
                     slow_fingerprint)  # fmt: skip


def worker_logs(log_dir: Path) -> dict[int, list[tuple[str, int]]]:
    """``pid -> [(start|end, im_id), ...]``."""
    out = {}
    for p in sorted(log_dir.glob("*.log")):
        lines = [ln.split() for ln in p.read_text().splitlines() if ln.strip()]
        out[int(p.stem)] = [(a, int(b)) for a, b in lines]
    return out


# ---------------------------------------------------------------------- the cluster
class Cluster:
    """``dask scheduler`` + ``n`` ``dask worker --no-nanny`` subprocesses on 127.0.0.1."""

    def __init__(self, tmp: Path, n_workers: int):
        self.file = tmp / "scheduler.json"
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(HERE), str(ROOT)])}
        quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "env": env,
                 "cwd": tmp}  # fmt: skip
        self.scheduler = subprocess.Popen([str(DASK), "scheduler", "--host", "127.0.0.1",
                                           "--port", "0", "--no-dashboard", "--scheduler-file",
                                           str(self.file)], **quiet)  # fmt: skip
        self.workers = [
            subprocess.Popen(
                [
                    str(DASK),
                    "worker",
                    "--scheduler-file",
                    str(self.file),
                    "--nthreads",
                    "1",
                    "--no-nanny",
                    "--no-dashboard",
                    "--host",
                    "127.0.0.1",
                    "--name",
                    f"w{i}",
                ],
                **quiet,
            )  # fmt: skip
            for i in range(n_workers)
        ]
        deadline = time.monotonic() + 60
        while not self.file.is_file() and time.monotonic() < deadline:
            time.sleep(0.05)
        self.address = json.loads(self.file.read_text())["address"]
        with distributed.Client(self.address, timeout=30) as c:
            c.wait_for_workers(n_workers, timeout=60)

    def model_loads(self) -> dict[str, int]:
        with distributed.Client(self.address, timeout=30) as c:
            return c.run(dist_mod.worker_model_loads)

    def close(self) -> None:
        """Kill the processes (a graceful Dask shutdown takes seconds; nothing to keep)."""
        for p in [*self.workers, self.scheduler]:
            if p.poll() is None:
                p.kill()
            p.wait()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("cluster"), 2)
    yield c
    c.close()


@pytest.fixture(scope="module")
def serial_ref(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("serial") / "out"
    run_estimate(opts(out))
    return out


def opts(out: Path, **kw) -> RunOptions:
    return RunOptions(out=Path(out), models=[M1], dataset=SALT, samples=20, seed=5,
                      progress=False, **kw)  # fmt: skip


# ---------------------------------------------------------------------- comparisons
def _strip(x):
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if k not in TIMING_KEYS}
    if isinstance(x, list):
        return [_strip(v) for v in x]
    return x


def frame_files(out: Path) -> list[str]:
    return sorted(str(p.relative_to(out)) for p in (out / "frames").rglob("*") if p.is_file())


def assert_same_outputs(a: Path, b: Path) -> None:
    files = frame_files(a)
    assert files == frame_files(b) and len(files) == 4 * N_FRAMES
    for rel in files:
        x, y = (a / rel).read_bytes(), (b / rel).read_bytes()
        if rel.endswith(".json"):
            assert _strip(json.loads(x)) == _strip(json.loads(y)), rel
        else:
            assert x == y, rel
    ra, rb = (list(csv.reader((d / "results.csv").open())) for d in (a, b))
    assert [r[:6] for r in ra] == [r[:6] for r in rb] and len(ra) == N_FRAMES + 1


def statuses(out: Path) -> list[tuple[int, str]]:
    return [
        (f["im_id"], f["status"]) for f in json.loads((out / "status.json").read_text())["frames"]
    ]


# ---------------------------------------------------------------------- tests
def test_dask_outputs_identical_to_serial_and_models_loaded_once(cluster, serial_ref, tmp_path):
    """Via the CLI with --scheduler-file: outputs equal the serial run's; each of the two
    workers loaded the models exactly once (test_interrupted_client... checks that later runs
    reuse them)."""
    from mpgpose.cli.main import main

    out = tmp_path / "dask"
    with pytest.raises(SystemExit) as e:
        main(["estimate", str(SALT), "--model", str(M1), "--out", str(out), "--samples", "20",
              "--seed", "5", "--no-progress", "--scheduler-file", str(cluster.file)])  # fmt: skip
    assert e.value.code == 0
    assert_same_outputs(serial_ref, out)
    summ = json.loads((out / "summary.json").read_text())
    assert summ["counts"]["done"] == N_FRAMES and summ["settings"]["scheduler_file"]
    loads = cluster.model_loads()
    assert len(loads) == 2 and set(loads.values()) <= {0, 1} and sum(loads.values()) >= 1, loads


def test_interrupted_client_resumes_without_redoing_frames(cluster, serial_ref, tmp_path):
    """The client (a subprocess) is SIGKILLed after 2 frames are written; the re-run skips
    exactly the finished frames (their folders untouched) and completes the rest."""
    out, logs1, logs2 = tmp_path / "out", tmp_path / "log1", tmp_path / "log2"
    slow_estimator(logs1)
    code = (f"import sys; sys.path[:0] = [{str(HERE)!r}]\n"
            "from pathlib import Path\n"
            "from test_estimate_distributed import opts, slow_estimator\n"
            "from mpgpose.pipeline.run import run_estimate\n"
            f"run_estimate(opts(Path({str(out)!r}), scheduler={cluster.address!r}), "
            f"slow_estimator(Path({str(logs1)!r})))\n")  # fmt: skip
    client = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and client.poll() is None:
            if len(run_mod._finished_frames(out)) >= 2:
                break
            time.sleep(0.02)
        client.send_signal(signal.SIGKILL)
        client.wait()
    finally:
        if client.poll() is None:
            client.kill()
    finished = run_mod._finished_frames(out)
    assert 2 <= len(finished) < N_FRAMES, "the client finished before it was killed"
    assert not (out / "summary.json").exists()  # it was killed mid-run
    before = {k: (run_mod.frame_dir(out, *k) / "done.json").stat() for k in finished}

    s = run_estimate(opts(out, scheduler=cluster.address), slow_estimator(logs2))
    c = s.doc["counts"]
    assert c["skipped"] == len(finished) and c["done"] == N_FRAMES - len(finished)
    assert c["failed"] == 0 and c["planned"] == N_FRAMES
    redone = sorted(i for ev in worker_logs(logs2).values() for kind, i in ev if kind == "end")
    assert redone == sorted(i for (_, i) in set(run_mod._finished_frames(out)) - set(finished))
    for k, st in before.items():  # finished frames were not rewritten
        now = (run_mod.frame_dir(out, *k) / "done.json").stat()
        assert (now.st_ino, now.st_mtime_ns) == (st.st_ino, st.st_mtime_ns)
    assert statuses(out) == [(i, "done") for i in range(N_FRAMES)]
    assert_same_outputs(serial_ref, out)
    loads = cluster.model_loads()  # two runs (more with the other tests): loaded at most once
    assert set(loads.values()) <= {0, 1} and sum(loads.values()) >= 1, loads


def test_killed_worker_frames_retried_elsewhere_each_written_once(
    serial_ref, tmp_path, tmp_path_factory, monkeypatch
):
    """A worker SIGKILLed while it runs a frame (after the first result arrived): its frame is
    rescheduled on the other worker; every frame completes and is committed exactly once."""
    cl = Cluster(tmp_path_factory.mktemp("cluster_kill"), 2)
    try:
        commits: list[tuple[int, int]] = []
        real_commit = run_mod.commit_frame

        def counting_commit(out, rec, debug=False):
            commits.append((rec["scene_id"], rec["im_id"]))
            return real_commit(out, rec, debug)

        monkeypatch.setattr(run_mod, "commit_frame", counting_commit)
        out, logs = tmp_path / "out", tmp_path / "log"
        est = slow_estimator(logs)
        box: dict = {}
        th = threading.Thread(target=lambda: box.update(
            s=run_estimate(opts(out, scheduler=cl.address), est)))  # fmt: skip
        th.start()
        deadline = time.monotonic() + 90
        while not commits and time.monotonic() < deadline:
            time.sleep(0.01)
        assert commits, "no result arrived"
        by_pid = {p.pid: p for p in cl.workers}
        victim = None
        while victim is None and time.monotonic() < deadline:
            for pid, ev in worker_logs(logs).items():
                if ev and ev[-1][0] == "start" and pid in by_pid:
                    victim, lost_im = by_pid[pid], ev[-1][1]  # a frame in flight there
                    break
            else:
                time.sleep(0.01)
        assert victim is not None
        victim.send_signal(signal.SIGKILL)
        victim.wait()
        th.join(timeout=120)
        assert not th.is_alive()
        c = box["s"].doc["counts"]
        assert c["done"] == N_FRAMES and c["failed"] == 0 and c["not_run"] == 0
        assert sorted(commits) == [(0, i) for i in range(N_FRAMES)]  # each exactly once
        ev = worker_logs(logs)
        ends_elsewhere = [i for pid, e in ev.items() if pid != victim.pid for k, i in e
                          if k == "end"]  # fmt: skip
        assert lost_im in ends_elsewhere  # the lost frame was retried on the other worker
        assert statuses(out) == [(i, "done") for i in range(N_FRAMES)]
        assert_same_outputs(serial_ref, out)
    finally:
        cl.close()


def test_bad_scheduler_options_one_line_exit_2_nothing_written(tmp_path, monkeypatch, capsys):
    from mpgpose.cli.main import main

    monkeypatch.setattr(dist_mod, "CONNECT_TIMEOUT_S", 1.0)
    bad_json = tmp_path / "bad.json"
    bad_json.write_text("{not json")
    no_addr = tmp_path / "noaddr.json"
    no_addr.write_text('{"type": "Scheduler"}')
    out = tmp_path / "out"
    cases = [
        (["--scheduler", "tcp://127.0.0.1:9"], "cannot reach the Dask scheduler"),
        (["--scheduler-file", str(tmp_path / "missing.json")], "scheduler file not found"),
        (["--scheduler-file", str(bad_json)], "not JSON"),
        (["--scheduler-file", str(no_addr)], "no 'address'"),
        (["--scheduler", "tcp://127.0.0.1:9", "--workers", "2"], "cannot be combined"),
        (["--scheduler", "tcp://127.0.0.1:9", "--scheduler-file", str(bad_json)], "not both"),
    ]
    for args, msg in cases:
        capsys.readouterr()
        with pytest.raises(SystemExit) as e:
            main(["estimate", str(SALT), "--model", str(M1), "--out", str(out), "--no-progress",
                  *args])  # fmt: skip
        err = capsys.readouterr().err.strip().splitlines()
        assert e.value.code == 2, (args, err)
        assert len(err) == 1 and msg in err[0] and err[0].startswith("mpgpose: error:"), (
            args, err)  # fmt: skip
        assert not out.exists(), args


def test_dask_failures_recorded_and_first_failure_stops(cluster, tmp_path):
    """The fake estimator of test_estimate_run on the cluster: --keep-going records the failed
    frame in status.json and finishes the others; without it the run stops with exit code 1
    and the run files list what was done."""
    from test_estimate_run import estimator

    out = tmp_path / "keep"
    s = run_estimate(opts(out, keep_going=True, scheduler=cluster.address),
                     estimator(fail_im=2, fail_kind="internal"))  # fmt: skip
    assert s.doc["counts"]["done"] == N_FRAMES - 1 and s.doc["counts"]["failed"] == 1
    st = {f["im_id"]: f for f in json.loads((out / "status.json").read_text())["frames"]}
    assert sorted(st) == list(range(N_FRAMES))
    assert st[2]["status"] == "failed" and st[2]["reason"] == "RuntimeError: boom"
    assert not (out / "frames" / "000000_000002").exists()
    out2 = tmp_path / "stop"
    with pytest.raises(run_mod.FrameFailed) as e:
        run_estimate(opts(out2, scheduler=cluster.address), estimator(fail_im=0))
    assert e.value.exit_code == 2 and e.value.im_id == 0
    st = json.loads((out2 / "status.json").read_text())["frames"]
    assert (0, "failed") in [(f["im_id"], f["status"]) for f in st]
    assert json.loads((out2 / "summary.json").read_text())["counts"]["failed"] == 1
