"""Honest run folders of ``mpgpose estimate`` (mpgpose.pipeline.run_folder, .interrupts).

The fake estimator of test_estimate_run (a Gaussian at the GT pose) on data_samples/saltbox_rgbd
keeps these quick. Covered: the fingerprint (a mismatch stops with exit 2 and changes nothing,
``--force`` recomputes, equal settings resume, model / input file changes are seen, a folder
without a fingerprint is refused), the lock (a second run exits 2 naming the holder's pid; a
killed holder leaves no lock), SIGINT/SIGTERM (real subprocesses stopped mid-run: exit 130 and
consistent run files; in-process: the frame being committed finishes), stale leftovers, and
``--keep-going``'s exit code with the failed frame ids.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import test_estimate_run as ter

from mpgpose.pipeline import run as run_mod
from mpgpose.pipeline.interrupts import RunInterrupted
from mpgpose.pipeline.run import Estimator, FrameFailed, run_estimate
from mpgpose.pipeline.run_folder import FINGERPRINT_JSON, LOCK_NAME, RunFolder

ROOT = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent
SALT, M1 = ter.SALT, ter.M1
N_FRAMES = 6  # saltbox_rgbd
DELAY_S = 0.8  # per frame in the subprocess runs: a signal lands while a frame is computed


# ---------------------------------------------------------------------- helpers
def snapshot(out: Path) -> dict[str, tuple[bytes, int]]:
    """Every file under ``out`` (hidden ones included) with its bytes and mtime."""
    return {str(p.relative_to(out)): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(out.rglob("*")) if p.is_file()}  # fmt: skip


def cli(monkeypatch, capsys, *args, est=None) -> tuple[int, str, str]:
    """``mpgpose estimate SALT --model M1 --no-progress ARGS`` in-process with the fake
    estimator; (exit code, stdout, stderr)."""
    from mpgpose.cli.main import main

    monkeypatch.setattr(run_mod, "default_estimator", lambda: est or ter.estimator())
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main(["estimate", str(args[0]), "--model", str(M1), "--no-progress",
              *map(str, args[1:])])  # fmt: skip
    cap = capsys.readouterr()
    return e.value.code, cap.out, cap.err


def slow_fake(frame, models, cfg, rng):
    """The fake estimator, slowed down (module level: pool workers import it)."""
    time.sleep(DELAY_S)
    return ter.fake_estimate(frame, models, cfg, rng)


_SUBPROCESS = """\
import functools, sys
sys.path[:0] = [{here!r}]
import test_estimate_run as ter, test_run_folders as trf
from mpgpose.pipeline import run as run_mod
run_mod.default_estimator = lambda: run_mod.Estimator(
    trf.slow_fake, functools.partial(ter.fake_config, scene=ter.SALT))
from mpgpose.cli.main import main
main(sys.argv[1:])
"""


def start_slow_run(out: Path, *args) -> subprocess.Popen:
    """``mpgpose estimate SALT --model M1 --out OUT ARGS`` with :func:`slow_fake`, in its own
    process group (a terminal's Ctrl-C reaches the whole group)."""
    code = _SUBPROCESS.format(here=str(HERE))
    cmd = [sys.executable, "-c", code, "estimate", str(SALT), "--model", str(M1), "--out",
           str(out), "--no-progress", *map(str, args)]  # fmt: skip
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)  # fmt: skip


def wait_finished(out: Path, n: int, proc: subprocess.Popen, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while len(run_mod._finished_frames(out)) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "frames did not finish in time"
        time.sleep(0.02)


def assert_consistent(out: Path, n_planned: int, signame: str) -> dict:
    """The run files of a stopped run describe exactly the finished frames."""
    finished = run_mod._finished_frames(out)
    rows = ter.results_rows(out)
    assert sorted((int(r[0]), int(r[1])) for r in rows) == sorted(finished)
    st = json.loads((out / "status.json").read_text())["frames"]
    assert [(f["scene_id"], f["im_id"]) for f in st] == sorted(finished)
    assert all(f["status"] == "done" for f in st)
    summ = json.loads((out / "summary.json").read_text())
    c = summ["counts"]
    assert summ["interrupted"] == signame
    assert c["done"] == c["finished_in_out"] == len(finished) and c["failed"] == 0
    assert c["not_run"] == n_planned - len(finished) > 0
    assert not list(out.rglob("*.partial")) and not list(out.rglob("*.tmp"))
    assert not (out / LOCK_NAME).exists()
    return summ


# ---------------------------------------------------------------------- fingerprint
def test_other_settings_exit_2_and_nothing_changed_then_force_recomputes(
    tmp_path, monkeypatch, capsys
):
    out = tmp_path / "out"
    run_estimate(ter.opts(out, max_frames=2), ter.estimator())
    fp = json.loads((out / FINGERPRINT_JSON).read_text())
    assert fp["options"]["seed"] == 0 and fp["format"] == "mpgpose.fingerprint/1"
    summ = json.loads((out / "summary.json").read_text())
    assert summ["settings"]["fingerprint"]["file"] == FINGERPRINT_JSON
    before = snapshot(out)
    ter.CALLS.clear()
    code, _, err = cli(monkeypatch, capsys, SALT, "--out", out, "--seed", 1)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1, err
    assert "options.seed: 0 -> 1" in lines[0] and "--force" in lines[0]
    assert "fingerprint.json" in lines[0] and "Traceback" not in err
    assert ter.CALLS == [] and snapshot(out) == before  # nothing computed, nothing changed
    # --force: the old frames are discarded, the plan is recomputed under the new settings
    mix = out / "frames" / "000000_000000" / "obj_000001.mixture.json"
    old_mix = mix.read_bytes()
    code, stdout, _ = cli(monkeypatch, capsys, SALT, "--out", out, "--seed", 1, "--force",
                          "--max-frames", 1)  # fmt: skip
    assert code == 0 and "frames done" in stdout
    assert ter.CALLS == [(0, 0)]
    assert [p.name for p in (out / "frames").iterdir()] == ["000000_000000"]
    assert mix.read_bytes() != old_mix  # recomputed with seed 1
    assert json.loads((out / FINGERPRINT_JSON).read_text())["options"]["seed"] == 1
    summ = json.loads((out / "summary.json").read_text())
    assert summ["settings"]["force"] is True and summ["counts"]["finished_in_out"] == 1
    assert len(ter.results_rows(out)) == 1 and not (out / LOCK_NAME).exists()
    # and the new settings resume
    ter.CALLS.clear()
    code, _, _ = cli(monkeypatch, capsys, SALT, "--out", out, "--seed", 1, "--max-frames", 3)
    assert code == 0 and ter.CALLS == [(0, 1), (0, 2)]


def test_same_settings_resume_other_workers_and_plan(tmp_path):
    """What only selects or schedules frames (max_frames, im_ids, workers, keep_going) is not
    in the fingerprint: a grown plan resumes."""
    out = tmp_path / "out"
    run_estimate(ter.opts(out, im_ids=[1]), ter.estimator())
    fp = (out / FINGERPRINT_JSON).read_bytes()
    ter.CALLS.clear()
    s = run_estimate(ter.opts(out, max_frames=3, keep_going=True, workers=1), ter.estimator())
    assert ter.CALLS == [(0, 0), (0, 2)] and s.doc["counts"]["skipped"] == 1
    assert (out / FINGERPRINT_JSON).read_bytes() == fp


def test_model_and_input_file_changes_are_seen(tmp_path):
    models, scene = tmp_path / "models", tmp_path / "scene"
    shutil.copytree(ROOT / "models", models)
    shutil.copytree(SALT, scene)
    m1 = models / "taught" / "obj_000001"
    out = tmp_path / "out"

    def run():
        return run_estimate(ter.opts(out, dataset=scene, models=(m1,), max_frames=1),
                            ter.estimator(scene))  # fmt: skip

    run()
    os.utime(m1 / "features.json")  # a new mtime alone changes nothing
    os.utime(scene / "scene_gt.json")
    assert run().doc["counts"]["skipped"] == 1
    info = models / "models_info.json"  # the mesh folder's file, outside the taught folder
    info.write_text(json.dumps(json.loads(info.read_text()), indent=3))
    with pytest.raises(run_mod.InputError, match=r"model file .*models_info\.json changed"):
        run()
    shutil.copy(ROOT / "models" / "models_info.json", info)
    gt = scene / "scene_gt.json"
    gt.write_text(json.dumps(json.loads(gt.read_text()), indent=3))
    with pytest.raises(run_mod.InputError, match=r"input .*scene_gt\.json changed"):
        run()
    shutil.copy(SALT / "scene_gt.json", gt)
    (scene / "rgb" / "000005.png").write_bytes(b"")  # an image folder listing changes
    with pytest.raises(run_mod.InputError, match=r"input .*/rgb changed"):
        run()


def test_output_folder_inside_the_dataset_resumes(tmp_path):
    scene = tmp_path / "scene"
    shutil.copytree(SALT, scene)
    out = scene / "rgb" / "est"  # its files are not part of the input's fingerprint
    run_estimate(ter.opts(out, dataset=scene, max_frames=1), ter.estimator(scene))
    s = run_estimate(ter.opts(out, dataset=scene, max_frames=2), ter.estimator(scene))
    assert s.doc["counts"]["skipped"] == 1 and s.doc["counts"]["done"] == 1


def test_folder_without_fingerprint_refused_unless_force(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    run_estimate(ter.opts(out, max_frames=1), ter.estimator())
    (out / FINGERPRINT_JSON).unlink()  # as made by an older mpgpose
    code, _, err = cli(monkeypatch, capsys, SALT, "--out", out, "--max-frames", 1)
    assert code == 2 and "no fingerprint.json" in err and len(err.strip().splitlines()) == 1
    code, _, _ = cli(monkeypatch, capsys, SALT, "--out", out, "--max-frames", 1, "--force")
    assert code == 0 and (out / FINGERPRINT_JSON).is_file()
    # no finished frame to protect: other settings start afresh without --force
    shutil.rmtree(out / "frames")
    code, _, _ = cli(monkeypatch, capsys, SALT, "--out", out, "--max-frames", 1, "--seed", 4)
    assert code == 0 and json.loads((out / FINGERPRINT_JSON).read_text())["options"]["seed"] == 4


# ---------------------------------------------------------------------- lock
def test_second_run_exits_2_naming_the_first_pid(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    code = ("import sys, time\nfrom mpgpose.pipeline.run_folder import RunFolder\n"
            "RunFolder(sys.argv[1]).__enter__()\nprint('locked', flush=True)\n"
            "time.sleep(120)\n")  # fmt: skip
    holder = subprocess.Popen([sys.executable, "-c", code, str(out)], cwd=ROOT,
                              stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "locked"
        ter.CALLS.clear()
        rc, _, err = cli(monkeypatch, capsys, SALT, "--out", out, "--max-frames", 1)
        assert rc == 2 and len(err.strip().splitlines()) == 1, err
        assert f"pid {holder.pid}" in err and "another run" in err
        assert ter.CALLS == [] and not (out / "frames").exists()
    finally:
        holder.kill()
        holder.wait()
    # the killed holder left its lock file, but not the lock
    assert (out / LOCK_NAME).is_file()
    rc, _, _ = cli(monkeypatch, capsys, SALT, "--out", out, "--max-frames", 1)
    assert rc == 0 and not (out / LOCK_NAME).exists()


def test_lock_released_on_errors(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(FrameFailed):
        run_estimate(ter.opts(out), ter.estimator(fail_im=1, fail_kind="internal"))
    assert not (out / LOCK_NAME).exists()
    with RunFolder(out):  # free again
        assert (out / LOCK_NAME).read_text().strip() == str(os.getpid())


# ---------------------------------------------------------------------- stale leftovers
def test_stale_partial_folders_and_temporary_files_removed(tmp_path):
    out = tmp_path / "out"
    run_estimate(ter.opts(out, max_frames=2), ter.estimator())
    partial = out / "frames" / ".000000_000002.k3j2x.partial"  # as commit_frame names them
    partial.mkdir()
    (partial / "obj_000001.mixture.json").write_text("{")
    unfinished = out / "frames" / "000000_000003"  # a frame folder without done.json
    unfinished.mkdir()
    (unfinished / "junk").write_text("x")
    tmp_csv = out / ".results.csv.abcd1234.tmp"  # io.atomic's temporary name
    tmp_csv.write_text("half")
    aside = out / ".discarded-xyz" / "frames"  # an interrupted --force
    aside.mkdir(parents=True)
    s = run_estimate(ter.opts(out), ter.estimator())
    assert s.doc["counts"]["done"] == 4 and s.doc["counts"]["skipped"] == 2
    assert not partial.exists() and not tmp_csv.exists() and not aside.parent.exists()
    assert not (unfinished / "junk").exists() and (unfinished / "done.json").is_file()
    assert sorted(p.name for p in (out / "frames").iterdir()) == [
        f"000000_{i:06d}" for i in range(N_FRAMES)]  # fmt: skip


# ---------------------------------------------------------------------- interrupts
def test_sigterm_mid_run_exit_130_consistent_files_then_resume(tmp_path):
    out = tmp_path / "out"
    proc = start_slow_run(out)
    try:
        wait_finished(out, 2, proc)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert time.monotonic() - t0 < 30  # promptly, however loaded the machine
    assert "interrupted by SIGTERM" in stderr and "Traceback" not in stderr
    assert "frames done" in stdout  # the summary table
    summ = assert_consistent(out, N_FRAMES, "SIGTERM")
    n_done = summ["counts"]["done"]
    assert 2 <= n_done < N_FRAMES  # 2 unless the signal came later than a frame takes
    # the same settings resume with the frames not run
    ter.CALLS.clear()
    s = run_estimate(ter.opts(out), ter.estimator())
    assert ter.CALLS == [(0, i) for i in range(n_done, N_FRAMES)]
    assert s.doc["counts"]["skipped"] == n_done and s.doc["interrupted"] is None
    assert len(ter.results_rows(out)) == N_FRAMES


def test_ctrl_c_to_the_process_group_with_workers(tmp_path):
    """Ctrl-C reaches the pool workers too: they leave it to the parent, which stops them."""
    out = tmp_path / "out"
    proc = start_slow_run(out, "--workers", 2)
    try:
        wait_finished(out, 2, proc)
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, stderr
    assert "interrupted by SIGINT" in stderr and "Traceback" not in stderr
    assert_consistent(out, N_FRAMES, "SIGINT")


def test_signal_during_commit_lets_the_frame_finish(tmp_path, monkeypatch):
    """In-process and deterministic: SIGTERM arrives while frame 2 is being committed."""
    got: list[int] = []
    previous = signal.signal(signal.SIGTERM, lambda s, f: got.append(s))  # guards pytest
    real_commit = run_mod.commit_frame

    def commit(out, rec, debug=False):
        if rec["im_id"] == 2:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)  # the handler has run by now, inside the commit
        return real_commit(out, rec, debug)

    monkeypatch.setattr(run_mod, "commit_frame", commit)
    out = tmp_path / "out"
    ter.CALLS.clear()
    try:
        with pytest.raises(RunInterrupted) as e:
            run_estimate(ter.opts(out), ter.estimator())
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert got == []  # the run's handler got it, and put the previous one back
    assert e.value.exit_code == 130 and e.value.signame == "SIGTERM"
    assert ter.CALLS == [(0, 0), (0, 1), (0, 2)]
    assert sorted(run_mod._finished_frames(out)) == [(0, 0), (0, 1), (0, 2)]
    summ = assert_consistent(out, N_FRAMES, "SIGTERM")
    assert e.value.doc == summ


# ---------------------------------------------------------------------- --keep-going
def test_keep_going_exit_3_lists_failed_frames(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    est = ter.estimator(fail_im=3, fail_kind="internal")
    code, stdout, err = cli(monkeypatch, capsys, SALT, "--out", out, "--keep-going", est=est)
    assert code == run_mod.KEEP_GOING_FAILED_EXIT == 3
    lines = err.strip().splitlines()
    assert lines[0] == "failed: scene 0 image 3: RuntimeError: boom"
    assert "1 frames failed" in lines[-1] and "exit 3" in lines[-1]
    assert f"wrote {out}" in stdout
    st = {f["im_id"]: f["status"] for f in json.loads((out / "status.json").read_text())["frames"]}
    assert st == {i: "failed" if i == 3 else "done" for i in range(N_FRAMES)}
    # all frames fine: exit 0
    code, _, _ = cli(monkeypatch, capsys, SALT, "--out", tmp_path / "ok", "--keep-going",
                     "--max-frames", 2)  # fmt: skip
    assert code == 0


def test_estimator_fingerprint_hook(tmp_path):
    """An estimator may name the settings that change results (here: not a log folder)."""
    import functools

    def est(log):
        return Estimator(ter.fake_estimate, functools.partial(ter.fake_config, scene=SALT,
                         fail_while=log), _without_fail_while)  # fmt: skip

    out = tmp_path / "out"
    run_estimate(ter.opts(out, max_frames=1), est(tmp_path / "a"))
    s = run_estimate(ter.opts(out, max_frames=2), est(tmp_path / "b"))
    assert s.doc["counts"]["skipped"] == 1


def _without_fail_while(cfg):
    return {k: v for k, v in cfg.items() if k != "fail_while"}
