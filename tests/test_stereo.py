"""Stereo depth: known shifts, saltbox_stereo GT depth, rectification, CLI, Middlebury."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from mpgpose.cli.main import main
from mpgpose.io.bop import image_path, read_depth, read_scene_camera
from mpgpose.perception.stereo import (
    StereoCalibration,
    StereoConfig,
    compute_disparity,
    disparity_to_depth,
    evaluate_disparity,
    rectify_pair,
    stereo_depth,
)

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "data_samples" / "saltbox_stereo"
MIDD = ROOT.parent / "shared" / "realdata" / "middlebury"


def _texture(rng: np.random.Generator, h: int = 240, w: int = 320) -> np.ndarray:
    """(h, w) float32 band-limited random texture in [0, 255]."""
    a = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), 1.2)
    a = (a - a.min()) / (a.max() - a.min())
    return 255 * a


def _pair(i: int):
    c = read_scene_camera(SCENE / "scene_camera.json")[i]
    left = cv2.imread(str(image_path(SCENE, "left", i)))
    right = cv2.imread(str(image_path(SCENE, "right", i)))
    return c, left, right


def test_yaml_documents_every_default():
    import yaml

    doc = yaml.safe_load((ROOT / "configs" / "stereo.yaml").read_text())["stereo"]
    code = StereoConfig()
    assert set(doc) == StereoConfig.field_names()
    for k, v in doc.items():
        assert v == getattr(code, k), k


def test_config_validation_names_field():
    from mpgpose.errors import InputError

    with pytest.raises(InputError, match="num_disparities"):
        StereoConfig(num_disparities=40)
    with pytest.raises(InputError, match="block_size"):
        StereoConfig(block_size=4)
    with pytest.raises(InputError, match="mode"):
        StereoConfig(mode="bm")


@pytest.mark.parametrize("shift", [17.0, 23.5, 30.25])
def test_known_shift_is_recovered(shift):
    """Right = left shifted by a constant (sub-pixel) disparity: SGBM + LR check recover it."""
    rng = np.random.default_rng(7)
    tex = _texture(rng, 240, 400)
    h, w = tex.shape
    x = np.arange(w, dtype=np.float32)[None, :].repeat(h, 0)
    y = np.arange(h, dtype=np.float32)[:, None].repeat(w, 1)
    # left(x) = tex(x), right(x) = tex(x + shift): a point at left x is at right x - shift
    left = np.clip(np.rint(tex), 0, 255).astype(np.uint8)
    right_f = cv2.remap(tex, x + shift, y, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    right = np.clip(np.rint(right_f), 0, 255).astype(np.uint8)
    cfg = StereoConfig(num_disparities=48, fill_holes=False)
    d, sd = compute_disparity(left, right, cfg)
    inner = np.zeros_like(d, bool)
    inner[8:-8, 56:-8] = True  # matchable columns (x >= num_disparities), away from borders
    v = inner & np.isfinite(d)
    assert v.sum() / inner.sum() > 0.95
    assert abs(np.median(d[v]) - shift) < 0.1
    assert np.mean(np.abs(d[v] - shift) > 0.5) < 0.02
    assert np.all(sd[v] >= cfg.sigma_d - 1e-6)
    assert np.all(np.isnan(sd[~np.isfinite(d)]))
    assert np.all(np.isnan(d[:, :10]))  # no match inside the image: invalid, not zero
    d0, _ = compute_disparity(
        left, right, StereoConfig(num_disparities=48, pad_border=False, fill_holes=False)
    )
    assert np.all(np.isnan(d0[:, :48]))  # unpadded SGBM leaves the search range out
    # with hole filling (default) the unmatchable columns get the row's value and a large sd
    df, sdf = compute_disparity(left, right, StereoConfig(num_disparities=48))
    assert np.all(np.isfinite(df))
    assert abs(np.median(df[8:-8, :10]) - shift) < 0.5
    assert np.all(sdf[:, :10] >= StereoConfig().fill_sd)


def test_disparity_to_depth_model():
    d = np.array([[10.0, 20.0, np.nan, 0.0, -3.0]])
    z, sz = disparity_to_depth(d, 600.0, 0.06, 0.5)
    np.testing.assert_allclose(z[0, :2], [3.6, 1.8], rtol=1e-6)
    np.testing.assert_allclose(sz[0, :2], np.array([3.6, 1.8]) ** 2 * 0.5 / 36.0, rtol=1e-6)
    assert np.all(np.isnan(z[0, 2:])) and np.all(np.isnan(sz[0, 2:]))
    z2, _ = disparity_to_depth(d, 600.0, 0.06, 0.5, doffs=8.0)
    np.testing.assert_allclose(z2[0, :2], [2.0, 36 / 28], rtol=1e-6)
    # first-order sd matches the spread of z under disparity noise (small sigma_d)
    rng = np.random.default_rng(0)
    dd = 30.0 + 0.2 * rng.standard_normal(200_000)
    zz, _ = disparity_to_depth(dd[None], 600.0, 0.06, 0.2)
    _, s0 = disparity_to_depth(np.array([[30.0]]), 600.0, 0.06, 0.2)
    assert abs(np.std(zz) / s0[0, 0] - 1) < 0.02


def test_saltbox_depth_agrees_with_gt_within_predicted_sd():
    """On the visible object, stereo depth matches the (noisy) GT depth and its predicted sd."""
    errs, sds = [], []
    for i in range(4):
        c, left, right = _pair(i)
        res = stereo_depth(left, right, c.K, c.baseline)
        gt = read_depth(image_path(SCENE, "depth", i), c.depth_scale)
        mask = cv2.imread(str(SCENE / "mask_visib" / f"{i:06d}_000000.png"), 0) > 0
        v = mask & (gt > 0) & np.isfinite(res.depth)
        assert v.sum() > 0.4 * (mask & (gt > 0)).sum()
        # GT depth carries the synth sensor noise a + b z^2 (configs/synth.yaml): add it
        sd_gt = 0.0005 + 0.0015 * gt[v] ** 2
        errs.append(res.depth[v] - gt[v])
        sds.append(np.sqrt(res.depth_sd[v] ** 2 + sd_gt**2))
    e, s = np.concatenate(errs), np.concatenate(sds)
    assert np.median(np.abs(e)) < 0.003  # measured 1.8 mm (objects at 0.66-1.15 m)
    assert abs(np.median(e)) < 0.001  # no bias
    within = np.mean(np.abs(e) <= 2 * s)
    assert within >= 0.9  # measured 0.98
    assert np.median(np.abs(e) / s) > 0.3  # and the sd is not absurdly conservative


def test_rectify_pair_identity_rig():
    c, left, right = _pair(0)
    calib = StereoCalibration(K1=c.K, D1=[], K2=c.K, D2=np.zeros(5), R=np.eye(3),
                              T=np.array([-c.baseline, 0.0, 0.0]))  # fmt: skip
    rp = rectify_pair(left, right, calib)
    np.testing.assert_allclose(rp.K_rect, c.K, atol=1e-6)
    np.testing.assert_allclose(rp.R_rect_left, np.eye(3), atol=1e-9)
    assert rp.baseline == pytest.approx(c.baseline)
    diff = np.abs(rp.left.astype(int) - left.astype(int))[2:-2, 2:-2]
    assert diff.max() <= 1


def test_rectify_pair_undoes_a_rotated_right_camera():
    """Turn the right camera by ~1 deg: rectified depth, mapped back, equals the original one."""
    from scipy.spatial.transform import Rotation

    c, left, right = _pair(2)
    K, B = c.K, c.baseline
    Rc = Rotation.from_rotvec([0.004, 0.012, -0.008]).as_matrix()  # p_raw = Rc p_rect_right
    Hm = K @ Rc @ np.linalg.inv(K)
    h, w = right.shape[:2]
    right_raw = cv2.warpPerspective(right, Hm, (w, h), flags=cv2.INTER_LINEAR)
    calib = StereoCalibration(K1=K, D1=[], K2=K, D2=[], R=Rc, T=Rc @ np.array([-B, 0.0, 0.0]))
    rp = rectify_pair(left, right_raw, calib)
    assert rp.baseline == pytest.approx(B, rel=1e-6)
    ref = stereo_depth(left, right, K, B)
    rec = stereo_depth(rp.left, rp.right, rp.K_rect, rp.baseline)
    vv, uu = np.mgrid[0:h, 0:w]
    ok = np.isfinite(rec.depth)
    P = np.linalg.inv(rp.K_rect) @ np.stack([uu[ok], vv[ok], np.ones(ok.sum())]) * rec.depth[ok]
    p = rp.R_rect_left.T @ P
    x = K @ p
    xi = np.rint(x[:2] / x[2]).astype(int)
    inb = (xi[0] >= 0) & (xi[0] < w) & (xi[1] >= 0) & (xi[1] < h)
    zr = ref.depth[xi[1][inb], xi[0][inb]]
    both = np.isfinite(zr)
    rel = np.abs(p[2][inb][both] - zr[both]) / zr[both]
    assert both.sum() > 0.4 * h * w
    # two independent SGBM runs on differently resampled images: ~0.2 px apart at d ~ 40 px
    assert abs(np.median(p[2][inb][both] - zr[both]) / np.median(zr[both])) < 0.005  # bias
    assert np.median(rel) < 0.015  # measured 0.009
    assert np.mean(rel < 0.03) > 0.9


def test_evaluate_disparity_counts():
    gt = np.array([[10.0, 10.0, 10.0, 10.0, np.nan]])
    d = np.array([[10.5, 11.5, 13.0, np.nan, 3.0]])
    r = evaluate_disparity(d, gt)
    assert r["n_gt"] == 4 and r["coverage"] == 0.75
    assert r["bad1"] == pytest.approx(3 / 4) and r["bad2"] == pytest.approx(2 / 4)
    assert r["bad1_valid"] == pytest.approx(2 / 3) and r["bad2_valid"] == pytest.approx(1 / 3)
    assert r["mae"] == pytest.approx(5 / 3)


# ---------------------------------------------------------------------- CLI
def _run(argv, capsys):
    with pytest.raises(SystemExit) as ex:
        main(argv)
    cap = capsys.readouterr()
    return ex.value.code, cap.out, cap.err


def test_cli_scene_happy_path(tmp_path, capsys):
    out = tmp_path / "o"
    code, stdout, err = _run(["depth", str(SCENE), "--im-id", "1", "--out", str(out), "--npy",
                              "--no-progress", "--sigma-d", "0.3"], capsys)  # fmt: skip
    assert code == 0, err
    cams = json.loads((out / "scene_camera.json").read_text())
    assert list(cams) == ["1"] and cams["1"]["baseline"] == 60.0
    scale = cams["1"]["depth_scale"]
    assert cams["1"]["depth_sd_scale"] == scale
    c, left, right = _pair(1)
    ref = stereo_depth(left, right, c.K, c.baseline, StereoConfig(sigma_d=0.3))
    png = cv2.imread(str(out / "depth" / "000001.png"), cv2.IMREAD_UNCHANGED)
    sd = cv2.imread(str(out / "depth_sd" / "000001.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and sd.dtype == np.uint16
    ok = png > 0
    np.testing.assert_array_equal(ok, np.isfinite(ref.depth) & (ref.depth * 1e3 / scale < 65535))
    assert np.max(np.abs(png[ok] * scale / 1e3 - ref.depth[ok])) <= scale / 2e3 + 1e-6
    assert np.max(np.abs(sd[ok] * scale / 1e3 - ref.depth_sd[ok])) <= scale / 2e3 + 1e-6
    disp = np.load(out / "disparity" / "000001.npy")
    assert disp.dtype == np.float32 and np.array_equal(np.isfinite(disp), ok)
    z = np.load(out / "depth" / "000001.npy")
    np.testing.assert_allclose(z[ok], ref.depth[ok])
    assert "wrote 1 depth maps" in stdout


def test_cli_pair_mode_raw_calibration_yaml(tmp_path, capsys):
    c, _, _ = _pair(0)
    cam = tmp_path / "cam.yaml"
    K = [float(x) for x in c.K.reshape(-1)]
    cam.write_text(f"K1: {K}\nK2: {K}\nD1: [0, 0, 0, 0, 0]\nR: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n"
                   f"T: [{-c.baseline * 1000}, 0, 0]\n")  # fmt: skip
    out = tmp_path / "o"
    code, _, err = _run(["depth", "--left", str(image_path(SCENE, "left", 0)), "--right",
                         str(image_path(SCENE, "right", 0)), "--camera", str(cam), "--out",
                         str(out), "--im-id", "5", "--no-progress"], capsys)  # fmt: skip
    assert code == 0, err
    e = json.loads((out / "scene_camera.json").read_text())["5"]
    assert e["baseline"] == pytest.approx(60.0) and len(e["R_rect_left"]) == 9
    assert (out / "depth" / "000005.png").is_file()


def test_cli_bad_inputs_exit_2_one_line_nothing_written(tmp_path, capsys):
    scene = tmp_path / "s"
    (scene / "left").mkdir(parents=True)
    (scene / "right").mkdir()
    cams = json.loads((SCENE / "scene_camera.json").read_text())
    del cams["1"]["baseline"]
    (scene / "scene_camera.json").write_text(json.dumps(cams))
    for i in range(4):
        for side in ("left", "right"):
            p = image_path(SCENE, side, i)
            (scene / side / p.name).write_bytes(p.read_bytes())
    out = tmp_path / "o"
    code, _, err = _run(["depth", str(scene), "--out", str(out), "--no-progress"], capsys)
    assert code == 2
    assert err.count("\n") == 1 and "scene_camera.json: 1.baseline:" in err
    assert not out.exists()
    # a right image of another size: named, nothing written
    small = cv2.imread(str(image_path(SCENE, "right", 0)))[:100]
    cv2.imwrite(str(scene / "right" / "000000.jpg"), small)
    code, _, err = _run(["depth", str(scene), "--im-id", "0", "--out", str(out)], capsys)
    assert code == 2 and "right/000000.jpg" in err and err.count("\n") == 1
    assert not out.exists()
    code, _, err = _run(["depth", str(SCENE), "--out", str(out), "--block-size", "4"], capsys)
    assert code == 2 and "--block-size" in err and not out.exists()


def test_cli_config_checked_strictly_and_short_out(tmp_path, capsys):
    """`--config` keys and values are checked (exit 2, one line: file, key, value, expected);
    `-o` is the short name of `--out`; the filled/ mask marks hole fills."""
    out = tmp_path / "o"
    for text, words in (
        ("stereo:\n  block_szie: 5\n", ["cfg.yaml", "stereo.block_szie", "block_size"]),
        ("stereo:\n  block_size: '5'\n", ["cfg.yaml", "stereo.block_size", "'5'", "integer"]),
        ("stereo:\n  fill_holes: 1\n", ["cfg.yaml", "stereo.fill_holes", "true or false", "got 1"]),
        ("stereo:\n  block_size: 4\n", ["cfg.yaml", "stereo.block_size", "odd"]),
        ("stereo: [1, 2]\n", ["cfg.yaml", "stereo", "mapping"]),
    ):
        cfg = tmp_path / "cfg.yaml"
        cfg.write_text(text)
        code, _, err = _run(["depth", str(SCENE), "-o", str(out), "--config", str(cfg)], capsys)
        assert code == 2 and err.count("\n") == 1, (text, err)
        assert all(w in err for w in words), (text, err)
        assert not out.exists()
    cfg.write_text("stereo:\n  num_disparities: 64\n  fill_sd: 5.0\n")
    code, _, err = _run(["depth", str(SCENE), "-o", str(out), "--config", str(cfg), "--im-id",
                         "3", "--no-progress"], capsys)  # fmt: skip
    assert code == 0, err
    filled = cv2.imread(str(out / "filled" / "000003.png"), cv2.IMREAD_UNCHANGED)
    c, left, right = _pair(3)
    ref = stereo_depth(left, right, c.K, c.baseline, StereoConfig(num_disparities=64, fill_sd=5.0))
    png = cv2.imread(str(out / "depth" / "000003.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(filled > 0, ref.filled & (png > 0))
    assert 0 < np.mean(filled > 0) < 0.5


def test_cli_help_lists_every_option(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "250")
    code, stdout, _ = _run(["depth", "--help"], capsys)
    assert code == 0
    for name in StereoConfig.field_names():
        flag = {"color": "--color", "pad_border": "--pad-border"}.get(name, name)
        assert "--" + flag.lstrip("-").replace("_", "-") in stdout, name
    for opt in ("--left", "--right", "--camera", "--config", "--depth-scale", "--im-id"):
        assert opt in stdout


# ---------------------------------------------------------------------- real data
# (accuracy floors on Cones and Teddy: tests/test_stereo_middlebury.py)
@pytest.mark.realdata
@pytest.mark.skipif(not MIDD.is_dir(), reason="../shared/realdata is absent")
def test_middlebury_rectification_matches_calib_depth():
    import importlib.util

    spec = importlib.util.spec_from_file_location("bm", ROOT / "benchmarks/stereo_middlebury.py")
    bm = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bm)
    m = bm.motorcycle_rectify_check(MIDD, ROOT / "configs" / "stereo.yaml")
    assert m["frac_within_1pct"] > 0.95 and m["median_rel_diff"] < 0.005  # measured 0.990, 0.0015


# ---------------------------------------------------------------------- sub-pixel and normals
def test_refinement_removes_pixel_locking_on_a_slanted_plane():
    """A plane slanted in x (disparity 20 -> 26 px across the image): SGBM's parabola sub-pixel
    values cluster at integers; the Gauss-Newton refinement spreads them and cuts the error."""
    rng = np.random.default_rng(3)
    tex = _texture(rng, 200, 400)
    h, w = tex.shape
    x = np.arange(w, dtype=np.float32)[None, :].repeat(h, 0)
    y = np.arange(h, dtype=np.float32)[:, None].repeat(w, 1)
    d_true = 20.0 + 6.0 * x / w
    # right(x - d(x)) = left(x): right(xr) = tex(xr + d) with d solved at xr (d is affine in x)
    a = 6.0 / w
    d_at_r = (20.0 + a * x) / (1 - a)
    left = np.clip(np.rint(tex), 0, 255).astype(np.uint8)
    right_f = cv2.remap(tex, x + d_at_r, y, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    right = np.clip(np.rint(right_f), 0, 255).astype(np.uint8)
    inner = np.zeros((h, w), bool)
    inner[10:-10, 60:-10] = True
    out = {}
    for it in (0, 2):
        cfg = StereoConfig(num_disparities=48, refine_iterations=it)
        d, _ = compute_disparity(left, right, cfg)
        v = inner & np.isfinite(d)
        assert v.mean() / inner.mean() > 0.95
        e = d[v] - d_true[v]
        frac = d[v] - np.floor(d[v])
        near_int = np.mean((frac < 0.125) | (frac > 0.875))  # 0.25 for no locking
        out[it] = (np.median(np.abs(e)), near_int)
    # measured: SGBM median |error| 0.087 px, 36 % within 1/8 px of an integer;
    # refined 0.031 px, 20 %
    assert out[2][0] < 0.5 * out[0][0]
    assert out[0][1] > 0.3 and out[2][1] < 0.27


def test_stereo_sample_normals_agree_with_the_model():
    """Plane-fit normals of correctly matched keypoints on the stereo sample's depth, against
    the independent reference: the GT pose applied to the model's surface normals."""
    from mpgpose.io.bop import read_scene_gt
    from mpgpose.objects.model import load_model
    from mpgpose.perception.matching import match_sift
    from mpgpose.pipeline import sift_matches as ss
    from mpgpose.pipeline.config import EstimateConfig
    from mpgpose.pipeline.frames import FrameConfig, SceneFrames

    cfg = EstimateConfig()
    model = load_model(ROOT / "models" / "taught" / "obj_000001")
    feats = model.features
    sf = SceneFrames(SCENE, 0, source="stereo", cfg=FrameConfig())
    gts = read_scene_gt(SCENE / "scene_gt.json")
    errs, zs = [], []
    for im in sf.im_ids:
        fr = sf.load(im, [1]).frame
        gt = gts[im][0]
        kps = ss.detect_keypoints(fr, cfg)
        mt = match_sift(kps.desc, feats.descriptors, feats.positions, ratio=cfg.match_ratio,
                        taught_groups=feats.sym_group)  # fmt: skip
        meas, keep = ss.measure_keypoints(fr, kps.xy[mt.query], kps.angle[mt.query], cfg)
        taught = mt.train[keep]
        p_gt = feats.positions[taught] @ gt.R_cam_obj.T + gt.t_cam_obj
        n_gt = feats.normals[taught] @ gt.R_cam_obj.T
        ok = np.linalg.norm(meas["P"] - p_gt, axis=1) < 0.01  # correct matches only
        cos = np.clip(np.sum(meas["normal"][ok] * n_gt[ok], axis=1), -1, 1)
        errs.append(np.rad2deg(np.arccos(cos)))
        zs.append(np.arccos(cos) / meas["normal_sd"][ok])
    e, z = np.concatenate(errs), np.concatenate(zs)
    # measured (30 correct matches): median 6.2°, 80 % within 11.2°, 87 % within 2 sd
    # (PCA fit on unrefined SGBM depth: median 5.7°, mean 9.2°, 90th percentile 17.5°)
    assert len(e) >= 25
    assert np.median(e) < 8.0
    assert np.mean(e < 15.0) >= 0.8
    assert np.mean(z < 2.0) >= 0.75  # the claimed sd covers the error


def test_plane_normals_exact_on_a_plane_and_robust_to_speckles():
    """The inverse-depth fit recovers a tilted plane's normal (exact without noise), its sd
    covers the error under noise, and a few outlying pixels do not tilt it."""
    from mpgpose.perception.keypoint_geometry import plane_normals

    K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    n_true = np.array([0.3, -0.4, -1.0])
    n_true /= np.linalg.norm(n_true)
    h = n_true @ np.array([0.05, 0.02, 0.8])  # plane n·X = h through (0.05, 0.02, 0.8)
    v, u = np.mgrid[0:480, 0:640].astype(float)
    ray = np.stack([(u - 319.5) / 600, (v - 239.5) / 600, np.ones_like(u)], -1)
    depth = h / (ray @ n_true)
    uv = np.array([[200.0, 150.0], [320.0, 240.0], [450.0, 300.0]])
    z = depth[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    gate = np.full(3, 0.03)
    sd = np.full_like(depth, 0.001)
    rng = np.random.default_rng(0)
    for noise, tol in [(0.0, 1e-6), (0.001, None)]:
        dn = depth + noise * rng.standard_normal(depth.shape)
        dn[::7, ::5] += 0.02 * (noise > 0)  # speckles (within the gate)
        n, s, frac = plane_normals(dn, sd, K, uv, z, gate, 6, 2)
        n = np.where((n @ n_true < 0)[:, None], -n, n)
        err = np.arccos(np.clip(n @ n_true, -1, 1))
        assert np.all(frac == 1.0)
        if tol is not None:
            assert np.all(err < tol)
        else:
            assert np.all(err < 3 * s) and np.all(np.rad2deg(err) < 3.0)
