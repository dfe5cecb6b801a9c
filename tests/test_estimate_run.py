"""Run-loop mechanics of ``mpgpose estimate`` with a deterministic fake estimator.

The fake returns, per object of the frame, a projected Gaussian at the GT pose of
``scene_gt.json`` (translation nudged by the frame's generator, so seeding is tested too) plus a
10% uniform part. This tests the loader, the run loop and the files, not the estimator's maths.
"""

from __future__ import annotations

import csv
import functools
import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from mpgpose.errors import InputError
from mpgpose.geometry import from_chart, quat_to_matrix
from mpgpose.io.bop import image_path, read_depth, read_scene_camera, read_scene_gt
from mpgpose.io.mixture_files import load_mixture, load_samples
from mpgpose.mpg.mixture import MPG, Box
from mpgpose.pipeline import frame_task
from mpgpose.pipeline import run as run_mod
from mpgpose.pipeline.frames import DepthNoise, FrameConfig, SceneFrames, resolve_source
from mpgpose.pipeline.regions import Detection, box_mask, regions_from_detections, rle_decode
from mpgpose.pipeline.run import Estimator, FrameFailed, RunOptions, run_estimate
from mpgpose.pipeline.types import ObjectEstimate

ROOT = Path(__file__).resolve().parents[1]
SALT = ROOT / "data_samples" / "saltbox_rgbd"
CAN = ROOT / "data_samples" / "can_rgbd"
STEREO = ROOT / "data_samples" / "saltbox_stereo"
M1 = ROOT / "models" / "taught" / "obj_000001"
M2 = ROOT / "models" / "taught" / "obj_000002"

CALLS: list[tuple[int, int]] = []
SEEN: dict[tuple[int, int], object] = {}


# ---------------------------------------------------------------------- the fake estimator
def fake_config(path, *, scene, fail_im=None, fail_kind="input", bad_matches_im=None,
                fail_while=None):  # fmt: skip
    """``fail_while``: a file; ``fail_im`` fails only while it exists (a transient failure)."""
    return {"scene": str(scene), "fail_im": fail_im, "fail_kind": fail_kind,
            "bad_matches_im": bad_matches_im,
            "fail_while": None if fail_while is None else str(fail_while)}  # fmt: skip


def fake_estimate(frame, models, cfg, rng):
    CALLS.append((frame.scene_id, frame.im_id))
    SEEN[(frame.scene_id, frame.im_id)] = frame
    transient_gone = cfg.get("fail_while") and not Path(cfg["fail_while"]).exists()
    if frame.im_id == cfg["fail_im"] and not transient_gone:
        if cfg["fail_kind"] == "input":
            raise InputError("unreadable feature file", file="x.json")
        raise RuntimeError("boom")
    gt = read_scene_gt(Path(cfg["scene"]) / "scene_gt.json").get(frame.im_id, [])
    out = []
    for oid in frame.objects:
        p = next((g for g in gt if g.obj_id == oid), None)
        q = p.quaternion_wxyz() if p is not None else np.array([1.0, 0, 0, 0])
        t = p.t_cam_obj if p is not None else np.array([0.0, 0, 0.8])
        mean = np.r_[0.0, 0, 0, t + 1e-4 * rng.standard_normal(3)]
        cov = np.diag([1e-3] * 3 + [1e-6] * 3)
        m = MPG.from_weights(q[None], mean[None], cov[None], [0.9], 0.1,
                             Box(t - 0.2, t + 0.2), meta={"trace": [{"feature": 0}]})  # fmt: skip
        n = 5
        matches = {"uv": np.zeros((n, 2)), "p_obj": np.zeros((n, 3)), "p_cam": np.zeros((n, 3)),
                   "kind": np.zeros(n, int)}  # fmt: skip
        if frame.im_id == cfg["bad_matches_im"]:
            matches["uv"] = object()  # fails after the mixture file is written
        out.append(ObjectEstimate(oid, m, [m], matches, {"features_s": 0.01, "reasoning_s": 0.02}))
    return out


def estimator(scene=SALT, **kw) -> Estimator:
    return Estimator(fake_estimate, functools.partial(fake_config, scene=scene, **kw))


def opts(out, dataset=SALT, models=(M1,), **kw) -> RunOptions:
    return RunOptions(out=Path(out), models=[Path(m) for m in models], dataset=dataset,
                      progress=False, **kw)  # fmt: skip


def results_rows(out: Path) -> list[list[str]]:
    rows = list(csv.reader((out / "results.csv").open()))
    assert rows[0] == ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]
    return rows[1:]


def tree(out: Path) -> list[str]:
    return sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())


# ---------------------------------------------------------------------- layout and formats
def test_layout_results_and_meta(tmp_path):
    out = tmp_path / "out"
    s = run_estimate(opts(out, samples=25, seed=3), estimator())
    assert s.doc["counts"]["done"] == 6 and s.doc["counts"]["failed"] == 0
    gt = read_scene_gt(SALT / "scene_gt.json")
    for i in range(6):
        d = out / "frames" / f"000000_{i:06d}"
        assert sorted(p.name for p in d.iterdir()) == [
            "done.json", "obj_000001.matches.npz", "obj_000001.mixture.json",
            "obj_000001.samples.csv"]  # fmt: skip
        m = load_mixture(d / "obj_000001.mixture.json")
        assert {k: m.meta[k] for k in ("scene_id", "im_id", "obj_id")} == {
            "scene_id": 0, "im_id": i, "obj_id": 1}  # fmt: skip
        assert m.meta["timings"] == {"features_s": 0.01, "reasoning_s": 0.02}
        assert m.meta["features_used"] == 1 and m.meta["trace"] == [{"feature": 0}]
        q, t, c = load_samples(d / "obj_000001.samples.csv")
        assert q.shape == (25, 4)
        z = np.load(d / "obj_000001.matches.npz")
        assert set(z.files) == {"uv", "p_obj", "p_cam", "kind", "K"}
        np.testing.assert_array_equal(z["K"], read_scene_camera(SALT / "scene_camera.json")[i].K)
    rows = results_rows(out)
    assert [(int(r[0]), int(r[1]), int(r[2])) for r in rows] == [(0, i, 1) for i in range(6)]
    for r in rows:
        i = int(r[1])
        m = load_mixture(out / "frames" / f"000000_{i:06d}" / "obj_000001.mixture.json")
        R = quat_to_matrix(from_chart(m.tangent[0], m.mean[0, :3]))
        assert [float(x) for x in r[4].split()] == R.reshape(-1).tolist()  # row-major, exact
        assert [float(x) for x in r[5].split()] == (m.mean[0, 3:] * 1000).tolist()  # mm, exact
        np.testing.assert_allclose(np.array(r[4].split(), float).reshape(3, 3),
                                   gt[i][0].R_cam_obj, atol=1e-9)  # fmt: skip
        np.testing.assert_allclose(np.array(r[5].split(), float), gt[i][0].t_cam_obj * 1000,
                                   atol=1.0)  # fmt: skip
        assert float(r[3]) == pytest.approx(0.9)
        done = json.loads((out / "frames" / f"000000_{i:06d}" / "done.json").read_text())
        assert float(r[6]) == done["time_s"] > 0
    st = json.loads((out / "status.json").read_text())
    assert st["format"] == "mpgpose.status/1"
    assert [(f["im_id"], f["status"], f["objects"]) for f in st["frames"]] == [
        (i, "done", [1]) for i in range(6)]  # fmt: skip
    summ = json.loads((out / "summary.json").read_text())
    assert summ["mode_weight"]["median"] == pytest.approx(0.9)
    assert summ["settings"]["model"] == str(M1)
    assert "frames done" in run_mod.format_summary(summ)


def test_resume_skips_finished_frames(tmp_path):
    out = tmp_path / "out"
    CALLS.clear()
    s1 = run_estimate(opts(out, max_frames=2), estimator())
    assert CALLS == [(0, 0), (0, 1)] and s1.doc["counts"]["done"] == 2
    first = (out / "frames" / "000000_000000" / "obj_000001.mixture.json").read_bytes()
    CALLS.clear()
    s2 = run_estimate(opts(out), estimator())
    assert CALLS == [(0, i) for i in range(2, 6)]
    assert s2.doc["counts"] == {**s2.doc["counts"], "done": 4, "skipped": 2, "planned": 6}
    assert (out / "frames" / "000000_000000" / "obj_000001.mixture.json").read_bytes() == first
    assert len(results_rows(out)) == 6
    st = json.loads((out / "status.json").read_text())["frames"]
    assert [f.get("resumed", False) for f in st] == [True, True, False, False, False, False]


def test_keep_going_records_failure_and_continues(tmp_path):
    out, flag = tmp_path / "out", tmp_path / "failing"
    flag.touch()
    est = estimator(fail_im=2, fail_kind="internal", fail_while=flag)
    s = run_estimate(opts(out, keep_going=True), est)
    assert s.doc["counts"]["done"] == 5 and s.doc["counts"]["failed"] == 1
    st = {f["im_id"]: f for f in json.loads((out / "status.json").read_text())["frames"]}
    assert st[2]["status"] == "failed" and st[2]["reason"] == "RuntimeError: boom"
    assert "traceback" not in st[2]
    assert not (out / "frames" / "000000_000002").exists()
    assert [int(r[1]) for r in results_rows(out)] == [0, 1, 3, 4, 5]
    # re-running (same settings) retries exactly the failed frame
    flag.unlink()
    CALLS.clear()
    run_estimate(opts(out, keep_going=True), est)
    assert CALLS == [(0, 2)]
    st = json.loads((out / "status.json").read_text())["frames"]
    assert all(f["status"] == "done" for f in st) and len(results_rows(out)) == 6


@pytest.mark.parametrize("kind,code", [("input", 2), ("internal", 1)])
def test_first_failure_stops_with_exit_code(tmp_path, monkeypatch, capsys, kind, code):
    from mpgpose.cli.main import main

    out = tmp_path / "out"
    monkeypatch.setattr(run_mod, "default_estimator",
                        lambda: estimator(fail_im=1, fail_kind=kind))  # fmt: skip
    CALLS.clear()
    with pytest.raises(SystemExit) as e:
        main(["estimate", str(SALT), "--model", str(M1), "--out", str(out), "--no-progress"])
    assert e.value.code == code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "scene 0 image 1" in err[0] and "Traceback" not in err[0]
    assert CALLS == [(0, 0), (0, 1)]  # stopped at the first failure
    st = json.loads((out / "status.json").read_text())["frames"]
    assert [(f["im_id"], f["status"]) for f in st] == [(0, "done"), (1, "failed")]
    assert len(results_rows(out)) == 1


def test_cli_keep_going_exit_3_and_summary_table(tmp_path, monkeypatch, capsys):
    from mpgpose.cli.main import main

    monkeypatch.setattr(run_mod, "default_estimator", lambda: estimator(fail_im=4))
    with pytest.raises(SystemExit) as e:  # -o: the short name of --out
        main(["estimate", str(SALT), "--model", str(M1), "-o", str(tmp_path / "o"),
              "--keep-going", "--no-progress"])  # fmt: skip
    assert e.value.code == run_mod.KEEP_GOING_FAILED_EXIT == 3
    cap = capsys.readouterr()
    assert "frames failed" in cap.out and "1 frames failed" in cap.err
    assert "failed: scene 0 image 4: " in cap.err


def test_frame_failing_midway_leaves_no_partial_files(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(FrameFailed) as e:
        run_estimate(opts(out), estimator(bad_matches_im=1))
    assert e.value.exit_code == 1
    assert (out / "frames" / "000000_000000" / "done.json").is_file()
    assert not (out / "frames" / "000000_000001").exists()
    names = [p.name for p in (out / "frames").iterdir()]
    assert names == ["000000_000000"]  # no temporary folder left behind
    assert not any(p.name.endswith(".tmp") for p in out.rglob("*"))


def test_workers_2_identical_to_workers_1(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    run_estimate(opts(a, dataset=CAN, models=(M2,), samples=10, seed=7), estimator(CAN))
    run_estimate(opts(b, dataset=CAN, models=(M2,), samples=10, seed=7, workers=2),
                 estimator(CAN))  # fmt: skip
    assert tree(a) == tree(b)
    for rel in tree(a):
        if rel.endswith((".mixture.json", ".samples.csv", ".npz")):
            assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    strip = [r[:6] for r in results_rows(a)]
    assert strip == [r[:6] for r in results_rows(b)] and len(strip) == 4
    # a different seed changes the samples
    c = tmp_path / "c"
    run_estimate(opts(c, dataset=CAN, models=(M2,), samples=10, seed=8, max_frames=1),
                 estimator(CAN))  # fmt: skip
    rel = "frames/000000_000000/obj_000002.samples.csv"
    assert (a / rel).read_bytes() != (c / rel).read_bytes()


# ---------------------------------------------------------------------- regions
def _rle_encode_string(mask: np.ndarray) -> dict:
    """COCO compressed RLE (port of pycocotools rleToString) as an independent reference."""
    flat = mask.T.reshape(-1).astype(int)
    runs, cur, n = [], 0, 0
    for v in flat:
        if v != cur:
            runs.append(n)
            cur, n = v, 0
        n += 1
    runs.append(n)
    s = []
    for i, x in enumerate(runs):
        if i > 2:
            x -= runs[i - 2]
        more = True
        while more:
            c = x & 0x1F
            x >>= 5
            more = (x != -1) if (c & 0x10) else (x != 0)
            if more:
                c |= 0x20
            s.append(chr(c + 48))
    return {"size": list(mask.shape), "counts": "".join(s)}


def test_rle_and_polygon_and_box_masks():
    rng = np.random.default_rng(0)
    m = np.zeros((37, 53), bool)
    m[5:30, 10:40] = True
    m &= rng.random(m.shape) < 0.7
    np.testing.assert_array_equal(rle_decode(_rle_encode_string(m)), m)
    runs = [3, 4, 5]  # uncompressed counts, column-major
    dec = rle_decode({"size": [4, 3], "counts": runs})
    assert dec.T.reshape(-1).tolist() == [False] * 3 + [True] * 4 + [False] * 5
    with pytest.raises(InputError, match="counts sum"):
        rle_decode({"size": [4, 3], "counts": [1, 2]})
    assert box_mask([10, 20, 5, 3], (480, 640)).sum() == 15
    dets = [
        Detection(0, 0, 1, (0, 0, 4, 4), 0.9, [[10, 10, 20, 10, 20, 20, 10, 20]]),
        Detection(0, 0, 1, (100, 100, 2, 2), 0.8),
        Detection(0, 0, 2, (0, 0, 2, 2), 0.1),
    ]
    reg = regions_from_detections(dets, (480, 640), min_score=0.5)
    assert set(reg) == {1} and reg[1][15, 15] and reg[1][100, 100] and not reg[1][50, 50]


def test_gt_boxes_and_detections_become_regions(tmp_path):
    info = json.loads((SALT / "scene_gt_info.json").read_text())
    sf = SceneFrames(SALT, 0, gt_boxes=True)
    lf = sf.load(3, [1, 2])
    x, y, w, h = info["3"][0]["bbox_visib"]
    r = lf.frame.regions[1]
    assert r.sum() == w * h and r[y, x] and r[y + h - 1, x + w - 1] and not r[y + h, x]
    assert lf.frame.objects == [1]
    # detections through the run loop: region, and objects named by detections without GT
    det = [{"scene_id": 0, "image_id": 0, "category_id": 1, "bbox": [100, 50, 30, 20],
            "score": 0.9}]  # fmt: skip
    (tmp_path / "det.json").write_text(json.dumps(det))
    SEEN.clear()
    run_estimate(opts(tmp_path / "o", max_frames=2, detections=tmp_path / "det.json"),
                 estimator())  # fmt: skip
    assert SEEN[(0, 0)].regions[1].sum() == 600 and SEEN[(0, 1)].regions == {}
    bad = [{"scene_id": 0, "image_id": 0, "bbox": [1, 2, 3, 4]}]
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(InputError, match=r"\[0\]\.category_id"):
        run_estimate(opts(tmp_path / "o2", detections=tmp_path / "bad.json"), estimator())
    assert not (tmp_path / "o2").exists()


# ---------------------------------------------------------------------- frames
def test_rgbd_frame_depth_and_noise_model():
    import yaml

    synth = yaml.safe_load((ROOT / "configs" / "synth.yaml").read_text())
    flat = {k: v for sec in synth.values() if isinstance(sec, dict) for k, v in sec.items()}
    dn = DepthNoise()
    assert (dn.sigma0_m, dn.k_per_m) == (flat["depth_noise_a"], flat["depth_noise_b"])
    f = SceneFrames(SALT, 0).load(0, [1]).frame
    cam = read_scene_camera(SALT / "scene_camera.json")[0]
    raw = read_depth(image_path(SALT, "depth", 0), cam.depth_scale)
    assert f.source == "rgbd" and f.rgb.shape == raw.shape + (3,) and f.rgb.dtype == np.uint8
    np.testing.assert_array_equal(np.isnan(f.depth), raw == 0)
    ok = raw > 0
    np.testing.assert_allclose(f.depth[ok], raw[ok])
    np.testing.assert_allclose(f.depth_sd[ok], 0.0005 + 0.0015 * raw[ok] ** 2)
    assert np.isnan(f.depth_sd[~ok]).all()
    bgr = cv2.imread(str(image_path(SALT, "rgb", 0)))
    np.testing.assert_array_equal(f.rgb, bgr[..., ::-1])  # RGB order
    cfg = FrameConfig.from_dict({"depth_noise": {"sigma0_m": 0.001, "k_per_m": 0.0}})
    f2 = SceneFrames(SALT, 0, cfg=cfg).load(0, [1]).frame
    assert np.nanmax(f2.depth_sd) == pytest.approx(0.001)
    with pytest.raises(InputError, match="depth_noise.sigma"):
        FrameConfig.from_dict({"depth_noise": {"sigma": 1}})


def test_stereo_frame_depth_close_to_gt_on_object():
    assert resolve_source(STEREO, "auto") == "rgbd"  # depth/ present; colour from left/
    sf = SceneFrames(STEREO, 0, source="stereo")
    for i in (0, 2):
        f = sf.load(i, [1]).frame
        cam = read_scene_camera(STEREO / "scene_camera.json")[i]
        gt = read_depth(image_path(STEREO, "depth", i), cam.depth_scale)
        mask = cv2.imread(str(STEREO / "mask_visib" / f"{i:06d}_000000.png"), 0) > 0
        v = mask & (gt > 0) & np.isfinite(f.depth)
        assert f.source == "stereo" and v.sum() > 0.4 * (mask & (gt > 0)).sum()
        assert np.median(np.abs(f.depth[v] - gt[v])) < 0.004
        assert np.all(np.isfinite(f.depth_sd[v])) and np.all(f.depth_sd[v] > 0)
        np.testing.assert_array_equal(f.K, cam.K)


def test_single_frame_mode(tmp_path, monkeypatch):
    from mpgpose.cli.main import main

    cam = {"cam_K": [600.0, 0, 319.5, 0, 600.0, 239.5, 0, 0, 1], "depth_scale": 1.0}
    (tmp_path / "cam.json").write_text(json.dumps(cam))
    monkeypatch.setattr(run_mod, "default_estimator", lambda: estimator())
    out = tmp_path / "o"
    with pytest.raises(SystemExit) as e:
        main(["estimate", "--rgb", str(image_path(SALT, "rgb", 2)), "--depth",
              str(image_path(SALT, "depth", 2)), "--camera", str(tmp_path / "cam.json"),
              "--model", str(M1), "--model", str(M2), "--im-id", "2", "--out", str(out),
              "--no-progress"])  # fmt: skip
    assert e.value.code == 0
    d = out / "frames" / "000000_000002"
    assert (d / "obj_000001.mixture.json").is_file() and (d / "obj_000002.mixture.json").is_file()
    assert [int(r[2]) for r in results_rows(out)] == [1, 2]  # all models: no GT in this mode


# ---------------------------------------------------------------------- bad inputs
def _cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mpgpose.cli.main", "estimate", *map(str, args)],
                          capture_output=True, text=True, cwd=ROOT)  # fmt: skip


def test_bad_inputs_one_line_exit_2_nothing_written(tmp_path):
    out = tmp_path / "out"
    cases = [
        ((tmp_path / "nope", "--model", M1), "dataset folder not found"),
        ((SALT, "--model", tmp_path / "nomodel"), "model not found"),
        ((SALT, "--model", M1, "--gt-boxes", "--detections", tmp_path / "d.json"), "not both"),
        ((SALT, "--model", M1, "--source", "lidar"), "--source"),
        ((SALT, "--model", M1, "--source", "stereo"), "needs left/ and right/"),
        ((SALT, "--model", M1, "--im-id", "99"), "[99]"),
        ((SALT, "--model", M2), "no planned frame shows an object with a model"),
        ((SALT, "--model", M1, "--samples", "-1"), "--samples"),
    ]
    for args, msg in cases:
        r = _cli(*args, "--out", out)
        err = r.stderr.strip().splitlines()
        assert r.returncode == 2, (args, r.stderr)
        assert len(err) == 1 and msg in err[0], (args, r.stderr)
        assert not out.exists(), args


def test_missing_image_detected_before_writing(tmp_path):
    scene = tmp_path / "scene"
    shutil.copytree(SALT, scene)
    (scene / "depth" / "000004.png").unlink()
    with pytest.raises(InputError, match="000004.png"):
        run_estimate(opts(tmp_path / "o", dataset=scene), estimator(scene))
    assert not (tmp_path / "o").exists()


def test_plots_written_next_to_mixture(tmp_path):
    out = tmp_path / "o"
    run_estimate(opts(out, max_frames=1, plots=True), estimator())
    png = out / "frames" / "000000_000000" / "obj_000001.posterior.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_raw_stereo_calibration_is_rectified(tmp_path):
    scene = tmp_path / "raw"
    scene.mkdir()
    for sub in ("left", "right"):
        (scene / sub).mkdir()
        shutil.copy(image_path(STEREO, sub, 0), scene / sub / "000000.png")
    cam = read_scene_camera(STEREO / "scene_camera.json")[0]
    K = cam.K.reshape(-1).tolist()
    entry = {"cam_K": K, "depth_scale": 1.0, "K1": K, "K2": K, "D1": [0.0] * 5,
             "D2": [0.0] * 5, "R": np.eye(3).reshape(-1).tolist(),
             "T": [-cam.baseline * 1000, 0.0, 0.0]}  # fmt: skip
    (scene / "scene_camera.json").write_text(json.dumps({"0": entry}))
    lf = SceneFrames(scene, 0).load(0, [1])
    assert lf.frame.source == "stereo"
    np.testing.assert_allclose(lf.R_out_cam, np.eye(3), atol=1e-9)
    gt = read_depth(image_path(STEREO, "depth", 0), 1.0)
    mask = cv2.imread(str(STEREO / "mask_visib" / "000000_000000.png"), 0) > 0
    v = mask & (gt > 0) & np.isfinite(lf.frame.depth)
    assert v.sum() > 0.4 * mask.sum() and np.median(np.abs(lf.frame.depth[v] - gt[v])) < 0.004


def test_mixture_to_frame_is_exact_for_components():
    from scipy.spatial.transform import Rotation

    from mpgpose.geometry import matrix_to_quat, qmul

    rng = np.random.default_rng(1)
    R = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    A = rng.standard_normal((2, 6, 6)) * 0.05
    cov = A @ np.swapaxes(A, 1, 2) + 1e-3 * np.eye(6)
    qs = Rotation.random(2, random_state=2).as_quat()[:, [3, 0, 1, 2]]
    m = MPG.from_weights(qs, rng.standard_normal((2, 6)) * 0.1, cov, [0.3, 0.7])
    m2 = frame_task.mixture_to_frame(m, R)
    q, t, _ = m.sample(50, rng)
    r = matrix_to_quat(R)
    np.testing.assert_allclose(m2.log_pdf(qmul(np.broadcast_to(r, q.shape), q), t @ R.T),
                               m.log_pdf(q, t), rtol=1e-9, atol=1e-9)  # fmt: skip
    assert frame_task.mode_pose(m2)[0] == pytest.approx(0.7)
