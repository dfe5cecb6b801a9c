"""Teaching a real BOP models/ folder (LINEMOD, per-vertex colours) and real reference frames."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from mpgpose.cli.main import app
from mpgpose.objects.model import load_model

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "realdata" / "lmo_test_000002_im000003"
pytestmark = [
    pytest.mark.realdata,
    pytest.mark.skipif(not REAL.is_dir(), reason="../shared/realdata is absent"),
]


def test_teach_lmo_can_from_renders_and_real_frame(tmp_path):
    out = tmp_path / "taught"
    res = CliRunner().invoke(app, [
        "teach", str(REAL / "models"), "--obj-id", "5", "--views", "12", "--distances", "0.6",
        "--images", str(REAL / "test" / "000002"), "--min-obs", "1", "--out", str(out),
        "--no-progress",
    ])  # fmt: skip
    assert res.exit_code == 0, res.output
    m = load_model(out)
    assert m.obj_id == 5 and m.mesh.vertex_colors is not None
    f = m.features
    assert len(f) > 20
    assert (f.source == 1).sum() > 5  # keypoints from the real Kinect frame
    ext = m.info.size_xyz
    lo = m.info.min_xyz
    assert ((f.positions >= lo - 1e-3) & (f.positions <= lo + ext + 1e-3)).all()


YCBV = ROOT.parent / "shared" / "realdata" / "ycbv_train_real"


def _one_frame_scene(src: Path, dst: Path, im: int) -> Path:
    """A copy of BOP scene ``src`` holding only image ``im`` (rgb, depth and the three JSONs)."""
    import json
    import shutil

    for sub in ("rgb", "depth"):
        (dst / sub).mkdir(parents=True)
        shutil.copy(src / sub / f"{im:06d}.png", dst / sub)
    for name in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json"):
        d = json.loads((src / name).read_text())
        (dst / name).write_text(json.dumps({str(im): d[str(im)]}))
    return dst


@pytest.mark.skipif(not YCBV.is_dir(), reason="../shared/realdata/ycbv_train_real is absent")
def test_teach_ycbv_sift_from_one_real_frame_finds_it_in_another(tmp_path):
    """YCB-V meshes carry no texture: SIFT taught from real frame 1 of video 1 (``--views 0``)
    is matched in frame 20 of the same video; the matched taught points, projected with frame
    20's GT pose (independent of the teaching), land on the detected keypoints."""
    import json

    import cv2
    import numpy as np

    scene = YCBV / "train_real" / "000001"
    one = _one_frame_scene(scene, tmp_path / "scene", 1)
    out = tmp_path / "taught"
    res = CliRunner().invoke(app, [
        "teach", str(YCBV / "models"), "--obj-id", "2", "--views", "0", "--min-obs", "1",
        "--images", str(one), "--no-edges", "--no-shape-features", "-o", str(out),
        "--no-progress",
    ])  # fmt: skip
    assert res.exit_code == 0, res.output
    f = load_model(out).features
    assert len(f) > 200 and (f.source == 1).all()
    gts = json.loads((scene / "scene_gt.json").read_text())["20"]
    infos = json.loads((scene / "scene_gt_info.json").read_text())["20"]
    j = next(i for i, g in enumerate(gts) if g["obj_id"] == 2)
    R = np.array(gts[j]["cam_R_m2c"], float).reshape(3, 3)
    t = np.array(gts[j]["cam_t_m2c"], float) / 1000
    K = np.array(json.loads((scene / "scene_camera.json").read_text())["20"]["cam_K"]).reshape(3, 3)
    x, y, w, h = infos[j]["bbox_visib"]
    img = cv2.imread(str(scene / "rgb" / "000020.png"), cv2.IMREAD_GRAYSCALE)
    mask = np.zeros_like(img)
    mask[y : y + h, x : x + w] = 255
    kp, d = cv2.SIFT_create(contrastThreshold=0.03).detectAndCompute(img, mask)

    def root(a):  # RootSIFT
        return np.sqrt(a / np.maximum(a.sum(1, keepdims=True), 1e-12)).astype(np.float32)

    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(root(d), root(f.descriptors), k=2)
    good = [(a.queryIdx, a.trainIdx) for a, b in pairs if a.distance < 0.7 * b.distance]
    p = f.positions @ R.T + t
    proj = p[:, :2] / p[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    err = np.array([np.linalg.norm(np.subtract(kp[q].pt, proj[i])) for q, i in good])
    # measured 2026-12-18: 186 matches, 94 % within 5 px, median 1.1 px
    assert len(good) >= 100
    assert np.mean(err < 5) >= 0.85 and np.median(err) < 2.0
