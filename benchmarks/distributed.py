"""Dask benchmark of ``mpgpose estimate``: frames per second with 1 and 2 Dask workers against
the local process pool (``--workers 1/2``) on the same frames, in the same process run.

Run: ``.venv/bin/python benchmarks/distributed.py [--frames 24] [--repeats 4]
[--work out/bench_distributed]`` (output also written to ``benchmarks/distributed_latest.txt``).

1. ``mpgpose synth`` renders N RGB-D frames of the salt box once (``configs/synth_samples.yaml``,
   seed 101; skipped when ``WORK/scene`` exists, whose first N frames are then used; not timed);
2. two ``LocalCluster`` s (1 and 2 worker processes, one thread each, loopback) are started
   (start-up reported, not timed); after an untimed local run (page cache, imports), one cold
   Dask run on each (workers load the models on their first task); then ``--repeats`` rounds,
   each ``run_estimate`` on the N frames into a fresh folder: local ``--workers 1`` (this
   process), Dask 1 worker (warm: models cached), local ``--workers 2`` (spawned pool, each
   process loads the models), Dask 2 workers (warm); then the same rounds with an estimator
   that finds nothing (frames are still loaded and ``done.json`` written): the framework's own
   cost per task, pool against Dask;
3. prints, from the best run of each, frames per second, Dask/pool ratios and the overhead per
   task ``(t_dask - t_pool) / frames`` for the same worker count.
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import subprocess
import sys
import time
from datetime import date
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# this file's name would shadow the ``distributed`` package: drop its folder from the path
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(ROOT))


def cli(*args) -> None:
    subprocess.run([sys.executable, "-m", "mpgpose.cli.main", *map(str, args)], cwd=ROOT,
                   check=True)  # fmt: skip


def noop_estimate(frame, models, cfg, rng):
    """An estimator that finds nothing: what is left of a run is the framework's own cost."""
    return []


def noop_config(path):
    return {}


def timed_run(scene: Path, out: Path, estimator=None, **kw) -> float:
    from mpgpose.pipeline.run import RunOptions, run_estimate

    shutil.rmtree(out, ignore_errors=True)
    o = RunOptions(out=out, models=[ROOT / "models/taught/obj_000001"], dataset=scene,
                   progress=False, **kw)  # fmt: skip
    t0 = time.perf_counter()
    s = run_estimate(o, estimator)
    dt = time.perf_counter() - t0
    c = s.doc["counts"]
    assert c["done"] == c["planned"] and c["failed"] == 0, c
    return dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=24, help="frames to generate and run")
    ap.add_argument("--repeats", type=int, default=4, help="interleaved rounds (best kept)")
    ap.add_argument("--work", type=Path, default=ROOT / "out" / "bench_distributed")
    ap.add_argument("--seed", type=int, default=101)
    args = ap.parse_args()
    scene = args.work / "scene"
    if not (scene / "scene_gt.json").exists():
        t0 = time.perf_counter()
        cli("synth", "-o", scene, "--config", ROOT / "configs/synth_samples.yaml", "--obj-id", 1,
            "--frames", args.frames, "--seed", args.seed, "--no-progress")  # fmt: skip
        print(f"synth: {time.perf_counter() - t0:.1f} s for {args.frames} frames")

    from distributed import LocalCluster

    import mpgpose
    from mpgpose.io.bop import read_scene_camera

    n = min(args.frames, len(read_scene_camera(scene / "scene_camera.json")))
    load0 = os.getloadavg()[0]
    where = scene.relative_to(ROOT) if scene.is_relative_to(ROOT) else scene
    lines = [f"# Dask benchmark: {n} frames of {where} "
             f"({date.today().isoformat()}, {os.cpu_count()} cores, mpgpose "
             f"{getattr(mpgpose, '__version__', '?')}; best of {args.repeats} interleaved "
             f"rounds)"]  # fmt: skip
    logging.getLogger("distributed").setLevel(logging.ERROR)  # start-up/shutdown chatter
    clusters, t_start = {}, {}
    for w in (1, 2):
        t0 = time.perf_counter()
        clusters[w] = LocalCluster(n_workers=w, processes=True, threads_per_worker=1,
                                   host="127.0.0.1", dashboard_address=":0")  # fmt: skip
        t_start[w] = time.perf_counter() - t0
    runs: dict[str, list[float]] = {}

    def run(key: str, **kw) -> None:
        out = args.work / f"est_{key}"
        runs.setdefault(key, []).append(timed_run(scene, out, max_frames=n, **kw))

    try:
        timed_run(scene, args.work / "est_warmup", max_frames=n)  # page cache, imports: untimed
        for w in (1, 2):  # first task on each worker loads the models
            run(f"dask{w}_cold", scheduler=clusters[w].scheduler_address)
        for _ in range(args.repeats):
            for w in (1, 2):
                run(f"pool{w}", workers=w)
                run(f"dask{w}_warm", scheduler=clusters[w].scheduler_address)
        from mpgpose.pipeline.run import Estimator

        noop = Estimator(noop_estimate, noop_config)
        for _ in range(args.repeats):
            for w in (1, 2):
                run(f"noop_pool{w}", workers=w, estimator=noop)
                run(f"noop_dask{w}", scheduler=clusters[w].scheduler_address, estimator=noop)
    finally:
        for c in clusters.values():
            c.close()
    t = {k: min(v) for k, v in runs.items()}

    def fps(k):
        return n / t[k]

    rows = [
        ("local --workers 1 (this process, loads the models)", "pool1"),
        ("local --workers 2 (spawned pool, each loads models)", "pool2"),
    ]
    for w in (1, 2):
        name = f"Dask {w} worker{'s' * (w > 1)}"
        rows += [(f"{name}, cold (first run: workers load models)", f"dask{w}_cold"),
                 (f"{name}, warm (models cached on workers)", f"dask{w}_warm")]  # fmt: skip
    width = max(len(a) for a, _ in rows)
    lines.append(f"{'run (wall time of run_estimate)':<{width}}  {'wall s':>7}  {'frames/s':>8}  "
                 f"{'s/frame':>7}  all runs (s)")  # fmt: skip
    for label, k in rows:
        all_ = " ".join(f"{x:.2f}" for x in runs[k])
        lines.append(f"{label:<{width}}  {t[k]:7.2f}  {fps(k):8.2f}  {t[k] / n:7.3f}  {all_}")
    lines.append(f"LocalCluster start-up (not in the runs): 1 worker {t_start[1]:.1f} s, "
                 f"2 workers {t_start[2]:.1f} s")  # fmt: skip
    for w in (1, 2):
        for kind in ("cold", "warm"):
            k = f"dask{w}_{kind}"
            over = (t[k] - t[f"pool{w}"]) / n
            lines.append(
                f"Dask {w} {kind} / pool --workers {w}: frames/s ratio "
                f"{fps(k) / fps(f'pool{w}'):.2f}, overhead per task {over * 1e3:+.1f} ms"
            )
    for w in (1, 2):
        d, q = t[f"noop_dask{w}"], t[f"noop_pool{w}"]
        lines.append(f"framework only (estimator finding nothing; frames still loaded, done.json "
                     f"written), {w} worker{'s' * (w > 1)}: pool {q:.2f} s, Dask {d:.2f} s, "
                     f"overhead per task {(d - q) / n * 1e3:+.1f} ms")  # fmt: skip
    lines.append(f"speed-up 2 vs 1 workers: pool {t['pool1'] / t['pool2']:.2f}, Dask warm "
                 f"{t['dask1_warm'] / t['dask2_warm']:.2f}")  # fmt: skip
    lines.append(f"load average (1 min) at start {load0:.1f}, at end {os.getloadavg()[0]:.1f} "
                 "(other processes on the machine slow every row)")  # fmt: skip
    text = "\n".join(lines) + "\n"
    print(text, end="")
    (ROOT / "benchmarks" / "distributed_latest.txt").write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
