"""Acceptance of taught features on held-out synthetic frames, and teaching itself."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from mpgpose.io.bop import image_path, read_scene_camera, read_scene_gt
from mpgpose.objects.mesh import load_mesh, read_image
from mpgpose.objects.model import load_model
from mpgpose.objects.render import project
from mpgpose.objects.teach import MeshCaster, TeachConfig, teach_from_renders
from mpgpose.perception.matching import match_sift
from mpgpose.perception.sift import detect_sift
from mpgpose.synth.scene import SynthConfig, generate_scene

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def heldout(tmp_path_factory):
    """8 held-out cluttered frames of the salt box at 0.4-1.0 m (teaching never saw them)."""
    out = tmp_path_factory.mktemp("heldout")
    cfg = SynthConfig(models=str(ROOT / "models"), obj_ids=[1], frames=8, seed=987,
                      dist_min=0.4, dist_max=1.0, depth=False, masks=False,
                      fx=610.0, fy=605.0, cx=322.0, cy=238.0)  # fmt: skip
    generate_scene(cfg, out)
    return out


def _match_frames(scene: Path, model):
    cams = read_scene_camera(scene / "scene_camera.json")
    gts = read_scene_gt(scene / "scene_gt.json")
    f = model.features
    errs, ang_err = [], []
    for im in sorted(gts):
        img = read_image(image_path(scene, "rgb", im))
        kp, d = detect_sift(img)
        m = match_sift(d, f.descriptors, f.positions, ratio=0.7)
        g = gts[im][0]
        K = cams[im].K
        p_cam = f.positions[m.train] @ g.R_cam_obj.T + g.t_cam_obj
        e = np.linalg.norm(project(K, p_cam) - kp.xy[m.query], axis=1)
        errs.append(e)
        # orientation: the projected reference direction vs the keypoint angle
        tip = project(K, p_cam + 0.002 * (f.ref_dirs[m.train] @ g.R_cam_obj.T))
        v = tip - project(K, p_cam)
        a_pred = np.degrees(np.arctan2(v[:, 1], v[:, 0]))
        da = (a_pred - kp.angle_deg[m.query] + 180) % 360 - 180
        ang_err.append(np.abs(da[e < 2]))
    return np.concatenate(errs), np.concatenate(ang_err)


def test_matches_land_within_2px(heldout):
    model = load_model(ROOT / "models", obj_id=1)
    e, da = _match_frames(heldout, model)
    frac = float(np.mean(e < 2.0))
    print(f"held-out: {len(e)} ratio-test matches, {frac:.3f} within 2 px")
    assert len(e) > 200
    assert frac >= 0.8
    # the taught reference direction reproduces the keypoint orientation
    assert np.median(da) < 8.0


def test_teach_small_is_deterministic_and_on_surface():
    mesh = load_mesh(ROOT / "models" / "obj_000001.ply")
    cfg = TeachConfig(n_views=10, distances=[0.5], supersample=1)
    f1, st = teach_from_renders(mesh, cfg)
    f2, _ = teach_from_renders(mesh, cfg)
    assert len(f1) > 50 and st["views"] == 10
    np.testing.assert_array_equal(f1.positions, f2.positions)
    np.testing.assert_array_equal(f1.descriptors, f2.descriptors)
    caster = MeshCaster(mesh)
    import open3d as o3d

    d = caster.scene.compute_distance(o3d.core.Tensor(f1.positions.astype(np.float32))).numpy()
    assert np.percentile(d, 95) < 3e-4
    assert np.all(f1.view_cone_deg >= 0) and np.all(f1.view_cone_deg < 90)
    assert np.all((f1.detect_rate >= 0) & (f1.detect_rate <= 1))


@pytest.mark.slow
def test_teach_cli_saltbox_time_and_regenerates(tmp_path):
    """Full teach of the salt box: <= 2 minutes and the committed output, within tolerances.

    Not byte for byte: ray casting picks SIMD kernels by CPU, which moves a few samples across a
    clustering threshold (seen: 10800 vs 10801 clusters for both shipped objects). Same data means:
    cluster count within 0.1 %, >= 99 % of the committed features have a regenerated one within
    0.1 mm with a descriptor within 5 % (relative L2), and the edges equal in value.
    """
    from regen_compare import compare_json
    from scipy.spatial import cKDTree
    from typer.testing import CliRunner

    from mpgpose.cli.main import app
    from mpgpose.objects.features import load_features

    models = tmp_path / "models"
    models.mkdir()
    for n in ("obj_000001.ply", "obj_000001.png", "models_info.json"):
        shutil.copy(ROOT / "models" / n, models / n)
    t0 = time.perf_counter()
    res = CliRunner().invoke(app, ["teach", str(models), "--obj-id", "1", "--no-progress"])
    dt = time.perf_counter() - t0
    assert res.exit_code == 0, res.output
    print(f"teach salt box: {dt:.1f} s")
    assert dt <= 120
    new = load_features(models / "taught" / "obj_000001")
    ref = load_features(ROOT / "models" / "taught" / "obj_000001")
    n_new, n_ref = len(new.positions), len(ref.positions)
    assert abs(n_new - n_ref) <= 1e-3 * n_ref, (n_new, n_ref)
    # Several features can share a 3-D point (other scales / views): any one within reach counts.
    near = cKDTree(new.positions).query_ball_point(ref.positions, r=1e-4)
    ref_norm = np.maximum(np.linalg.norm(ref.descriptors, axis=1), 1e-12)
    found = [
        len(js) > 0
        and np.min(np.linalg.norm(new.descriptors[js] - ref.descriptors[i], axis=1)) / ref_norm[i]
        <= 0.05
        for i, js in enumerate(near)
    ]
    assert np.mean(found) >= 0.99, np.mean(found)
    compare_json(models / "taught" / "obj_000001" / "edges.json",
                 ROOT / "models" / "taught" / "obj_000001" / "edges.json")  # fmt: skip
