"""ICP of depth points onto a model surface (perception/geometric.icp_refine): it agrees with
Open3D's registration_icp where the surface constrains the pose, and unlike it gives the same
pose in every call, also where the surface leaves a direction free (a cylinder's turn)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mpgpose.evaluation.metrics import rotation_error_deg
from mpgpose.geometry.surface import sample_surface
from mpgpose.perception.geometric import icp_refine


def _box(sx=0.07, sy=0.04, sz=0.13):
    """Closed box mesh (m), centred at the origin."""
    v = np.array([[x, y, z] for x in (-sx / 2, sx / 2) for y in (-sy / 2, sy / 2)
                  for z in (-sz / 2, sz / 2)])  # fmt: skip
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])  # fmt: skip
    return v, f


def _cylinder_points(n: int, rng: np.random.Generator, r=0.033, h=0.11):
    """Points and outward normals ``(n,3)`` on a cylinder's side (axis z, m)."""
    a = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(-h / 2, h / 2, n)
    nrm = np.c_[np.cos(a), np.sin(a), np.zeros(n)]
    return np.c_[r * nrm[:, :2], z], nrm


def _o3d_icp(R, t, scene, pts, nrm, corr, iters):
    o3d = pytest.importorskip("open3d")
    reg = o3d.pipelines.registration
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(scene))
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    tgt.normals = o3d.utility.Vector3dVector(nrm)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    out = reg.registration_icp(src, tgt, corr, np.linalg.inv(T),
                               reg.TransformationEstimationPointToPlane(),
                               reg.ICPConvergenceCriteria(max_iteration=iters))  # fmt: skip
    T2 = np.linalg.inv(np.asarray(out.transformation))
    return T2[:3, :3], T2[:3, 3]


@pytest.mark.parametrize("normals", [True, False])
def test_icp_agrees_with_open3d_and_the_truth_on_a_box(normals):
    v, f = _box()
    pts, nrm = sample_surface(v, f, 4000, np.random.default_rng(0))
    R = Rotation.from_rotvec([0.3, -0.4, 0.2]).as_matrix()
    t = np.r_[0.02, -0.01, 0.7]
    seen = sample_surface(v, f, 1500, np.random.default_rng(1))[0]
    scene = seen @ R.T + t + np.random.default_rng(2).normal(0, 3e-4, (1500, 3))
    R0 = Rotation.from_rotvec([0.03, 0.02, -0.04]).as_matrix() @ R
    t0 = t + [0.005, -0.004, 0.003]
    Ri, ti, info = icp_refine(R0, t0, scene, pts, nrm if normals else None, 0.02, 60)
    assert rotation_error_deg(Ri, R) < 0.3 and np.linalg.norm(ti - t) < 1e-3
    assert info["fitness"] > 0.95 and info["n_source"] == 1500
    if normals:  # Open3D's point-to-plane ICP from the same start lands at the same pose
        Ro, to = _o3d_icp(R0, t0, scene, pts, nrm, 0.02, 60)
        assert rotation_error_deg(Ri, Ro) < 0.05 and np.linalg.norm(ti - to) < 2e-4


def test_icp_is_reproducible_where_the_surface_leaves_a_turn_free():
    """A cylinder's side: the turn about its axis is not constrained. Repeated calls give the
    identical pose (Open3D's differ by round-off, which ICP amplifies along that direction);
    the constrained part (axis direction, position across the axis) is right."""
    rng = np.random.default_rng(5)
    pts, nrm = _cylinder_points(6000, rng)
    R = Rotation.from_rotvec([0.9, 0.2, 0.1]).as_matrix()
    t = np.r_[0.0, 0.03, 0.8]
    seen, seen_n = _cylinder_points(2000, rng)
    front = (seen_n @ R.T)[:, 2] < 0  # the half facing the camera
    scene = seen[front] @ R.T + t + rng.normal(0, 5e-4, (int(front.sum()), 3))
    R0 = Rotation.from_rotvec([0.02, -0.03, 0.05]).as_matrix() @ R
    t0 = t + [0.003, 0.002, -0.004]
    runs = [icp_refine(R0, t0, scene, pts, nrm, 0.01, 50) for _ in range(4)]
    for Ri, ti, _ in runs[1:]:
        assert np.array_equal(Ri, runs[0][0]) and np.array_equal(ti, runs[0][1])
    Ri, ti, _ = runs[0]
    axis_err = np.degrees(np.arccos(np.clip(abs(Ri[:, 2] @ R[:, 2]), -1, 1)))
    across = ti - t - ((ti - t) @ R[:, 2]) * R[:, 2]
    assert axis_err < 0.5 and np.linalg.norm(across) < 1e-3
