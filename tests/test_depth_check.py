"""Depth consistency of pose hypotheses (mpgpose/sensors/depth_check.py) and its use in reasoning.

References: the ground-truth pose of a shipped RGB-D sample (consistent by construction), poses
moved away from it by known amounts, and a brute-force per-point classification.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mpgpose.geometry.surface import sample_surface
from mpgpose.mpg.mixture import PG
from mpgpose.pipeline.estimator import add_shared_error
from mpgpose.pipeline.frames import SceneFrames
from mpgpose.pipeline.run import load_models
from mpgpose.sensors.depth_check import depth_agreement

ROOT = Path(__file__).resolve().parents[1]


def _frame_and_samples():
    model = load_models([ROOT / "models" / "taught" / "obj_000001"])[1]
    sf = SceneFrames(ROOT / "data_samples" / "saltbox_rgbd", 0)
    frame = sf.load(0, [1]).frame
    pts, nrm = sample_surface(model.mesh.vertices, model.mesh.faces, 400,
                               np.random.default_rng(1))  # fmt: skip
    return frame, sf.gt[0][0], pts, nrm


def test_sample_surface_lies_on_the_mesh():
    model = load_models([ROOT / "models" / "taught" / "obj_000001"])[1]
    pts, nrm = sample_surface(model.mesh.vertices, model.mesh.faces, 500,
                               np.random.default_rng(0))  # fmt: skip
    lo, hi = model.mesh.vertices.min(0), model.mesh.vertices.max(0)
    # the salt box is a box: every sample lies on one of its six faces, normal along that axis
    on_face = np.isclose(pts, lo, atol=1e-9) | np.isclose(pts, hi, atol=1e-9)
    assert on_face.any(axis=1).all()
    assert np.allclose(np.abs(nrm).max(axis=1), 1.0)


def test_gt_pose_is_consistent_and_displaced_poses_are_not():
    frame, gt, pts, nrm = _frame_and_samples()
    R, t = gt.R_cam_obj, gt.t_cam_obj
    poses_t = np.array([t, t + [0, 0, 0.05], t + [0.08, 0, 0], t + [0, 0, -0.05]])
    v, _, n = depth_agreement(np.repeat(R[None], 4, 0), poses_t, pts, nrm, frame.K,
                              frame.depth, 0.015)  # fmt: skip
    assert n[0] > 50 and v[0] < 0.05
    assert v[1] < 0.05  # 5 cm behind the surface: hidden by the real box ("occluded"), allowed
    assert v[2] > 0.3  # beside the box: the background is far behind
    assert v[3] > 0.3  # 5 cm in front: the camera sees the real surface behind it
    # brute force for the displaced-forward pose, point by point
    p = pts @ R.T + poses_t[3]
    facing = np.sum((nrm @ R.T) * p, axis=1) < 0
    u = np.rint(frame.K[0, 0] * p[:, 0] / p[:, 2] + frame.K[0, 2]).astype(int)
    w = np.rint(frame.K[1, 1] * p[:, 1] / p[:, 2] + frame.K[1, 2]).astype(int)
    inside = (u >= 0) & (u < frame.depth.shape[1]) & (w >= 0) & (w < frame.depth.shape[0])
    sel = facing & inside
    d = frame.depth[w[sel], u[sel]]
    ok = np.isfinite(d)
    assert np.isclose(v[3], np.mean(d[ok] > p[sel][ok, 2] + 0.015))


def test_shared_error_adds_the_stated_covariance():
    pg = PG(np.array([1.0, 0, 0, 0]), np.zeros(6), np.eye(6) * 1e-6)
    out = add_shared_error(pg, 0.2, 0.0004)
    extra = out.cov[0] - pg.cov[0]
    assert np.allclose(np.diag(extra)[:3], np.tan(np.deg2rad(0.1)) ** 2)
    assert np.allclose(np.diag(extra)[3:], 0.0004**2)
    assert np.allclose(extra - np.diag(np.diag(extra)), 0.0)


def test_nearest_depth_window_forgives_a_misaligned_silhouette():
    """A pose 2 px off at a depth edge: single-pixel test says violation, the 7x7 window not."""
    from mpgpose.sensors.depth_check import nearest_depth

    depth = np.full((40, 40), 2.0)
    depth[:, :20] = 1.0  # a surface at 1 m left of column 20, background at 2 m right of it
    depth[5, 5] = np.nan
    near = nearest_depth(depth, 3)
    # brute force of the window minimum, ignoring NaN
    for v, u in [(10, 22), (10, 23), (10, 24), (5, 5), (30, 30)]:
        win = depth[max(v - 3, 0) : v + 4, max(u - 3, 0) : u + 4]
        assert near[v, u] == np.nanmin(win)
    K = np.array([[100.0, 0, 20], [0, 100.0, 20], [0, 0, 1]])
    pts = np.array([[0.021, 0.0, 0.0]])  # projects to u = 22.1 at z = 1
    nrm = np.array([[0.0, 0.0, -1.0]])
    R, t = np.eye(3)[None], np.array([[0.0, 0.0, 1.0]])
    v1, _, _ = depth_agreement(R, t, pts, nrm, K, depth, 0.015)
    v7, _, _ = depth_agreement(R, t, pts, nrm, K, depth, 0.015, depth_near=near)
    assert v1[0] == 1.0 and v7[0] == 0.0


def test_projected_surface_pixels_honour_the_camera_skew():
    """project_surface rounds the pinhole projection with skew K[0,1]: checked against the
    projection written out per point (u = (fx x + s y) / z + cx, v = fy y / z + cy)."""
    from mpgpose.sensors.depth_check import project_surface

    rng = np.random.default_rng(4)
    K = np.array([[600.0, 35.0, 320.0], [0.0, 590.0, 240.0], [0.0, 0.0, 1.0]])
    pts = rng.uniform(-0.05, 0.05, (50, 3))
    normals = np.tile([0.0, 0.0, -1.0], (50, 1))  # facing the camera
    R, t = np.eye(3)[None], np.array([[0.01, -0.02, 0.8]])
    z, u, v, front, inside = project_surface(R, t, pts, normals, K, (480, 640), 0.0)
    p = pts + t[0]
    u_ref = np.rint((K[0, 0] * p[:, 0] + K[0, 1] * p[:, 1]) / p[:, 2] + K[0, 2])
    v_ref = np.rint(K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2])
    assert inside.all()
    np.testing.assert_array_equal(u[0], u_ref)
    np.testing.assert_array_equal(v[0], v_ref)
    np.testing.assert_allclose(z[0], p[:, 2])
