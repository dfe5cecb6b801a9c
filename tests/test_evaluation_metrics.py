"""Pose-error metrics against hand-computed cases and brute force (mpgpose.evaluation.metrics)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mpgpose.evaluation import metrics as M
from mpgpose.io.bop import ModelInfo, read_models_info
from mpgpose.objects.mesh import load_mesh

MODELS = Path(__file__).resolve().parents[1] / "models"
K = np.array([[600.0, 0.0, 320.0], [0.0, 610.0, 240.0], [0.0, 0.0, 1.0]])


def rot(rotvec) -> np.ndarray:
    return Rotation.from_rotvec(rotvec).as_matrix()


def random_pose(rng, z=0.6):
    return Rotation.random(random_state=rng).as_matrix(), np.r_[rng.normal(0, 0.05, 2), z]


def brute_mssd(R_e, t_e, R_g, t_g, pts, R_sym, t_sym):
    """Loops, all points: max over points of the distance, min over symmetries."""
    best = np.inf
    for Rs, ts in zip(R_sym, t_sym, strict=True):
        worst = 0.0
        for x in pts:
            worst = max(worst, np.linalg.norm((R_e @ x + t_e) - (R_g @ (Rs @ x + ts) + t_g)))
        best = min(best, worst)
    return best


def test_rotation_error_known_angles():
    axis = np.array([0.48, -0.6, 0.64])
    for deg in (0.0, 1e-6, 0.5, 37.0, 90.0, 179.0, 180.0):
        R = rot(np.radians(deg) * axis)
        R0 = rot([0.3, -0.2, 0.1])
        assert M.rotation_error_deg(R0 @ R, R0) == pytest.approx(deg, abs=1e-9)
    # batched, symmetric in the arguments
    rng = np.random.default_rng(0)
    A, B = Rotation.random(5, random_state=1).as_matrix(), Rotation.random(5, random_state=2)
    B = B.as_matrix()
    ref = np.degrees(
        np.linalg.norm(Rotation.from_matrix(A.transpose(0, 2, 1) @ B).as_rotvec(), axis=1)
    )
    np.testing.assert_allclose(M.rotation_error_deg(A, B), ref, atol=1e-9)
    np.testing.assert_allclose(M.rotation_error_deg(B, A), ref, atol=1e-9)
    assert M.translation_error(np.r_[0.1, 0.2, 0.3], np.r_[0.1, 0.2, 0.34]) == pytest.approx(0.04)
    del rng


def test_add_adds_hand_cases():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.05, 0.05, (300, 3))
    R, t = random_pose(rng)
    shift = np.r_[0.003, -0.004, 0.0]  # 5 mm
    assert M.add(R, t + shift, R, t, pts) == pytest.approx(0.005)
    assert M.adds(R, t, R, t, pts) == pytest.approx(0.0, abs=1e-12)  # rounding: ~1e-17
    for _ in range(5):
        Re, te = random_pose(rng)
        assert M.adds(Re, te, R, t, pts) <= M.add(Re, te, R, t, pts) + 1e-15
    # a symmetric point set: rotating by its symmetry keeps ADD-S at 0, ADD large
    ang = np.linspace(0, 2 * np.pi, 36, endpoint=False)
    ring = np.stack([0.05 * np.cos(ang), 0.05 * np.sin(ang), np.zeros(36)], 1)
    Rz = rot([0, 0, 2 * np.pi / 36 * 5])
    assert M.adds(R @ Rz, t, R, t, ring) < 1e-12
    assert M.add(R @ Rz, t, R, t, ring) == pytest.approx(2 * 0.05 * np.sin(np.pi * 5 / 36))


def test_mssd_exact_with_hull_vs_brute_force():
    rng = np.random.default_rng(2)
    verts = rng.normal(0, 0.03, (800, 3))
    mp = M.model_points(verts, max_points=40, seed=0)
    assert len(mp.pts) == 40 and len(mp.extreme) < 800
    R, t = random_pose(rng)
    info = ModelInfo(0.1, np.zeros(3), np.ones(3), [np.diag([-1.0, -1.0, 1.0, 1.0])], [])
    Rs, ts = M.symmetry_transformations(info)
    for _ in range(3):
        Re, te = rot(rng.normal(0, 0.1, 3)) @ R, t + rng.normal(0, 0.01, 3)
        fast = M.mssd(Re, te, R, t, mp.extreme, Rs, ts)
        assert fast == pytest.approx(brute_mssd(Re, te, R, t, verts, Rs, ts), rel=1e-12)
    # deterministic subset
    assert np.array_equal(M.model_points(verts, 40, 0).pts, mp.pts)
    # diameter from the hull equals the brute-force diameter
    d = np.max(np.linalg.norm(verts[:, None] - verts[None], axis=-1))
    assert mp.diameter == pytest.approx(d)


def test_mssd_zero_under_model_symmetry_shipped_obj2():
    infos = read_models_info(MODELS / "models_info.json")
    info = infos[2]
    mesh = load_mesh(MODELS / "obj_000002.ply")
    mp = M.model_points(mesh.vertices, diameter=info.diameter)
    Rs, ts = M.symmetry_transformations(info)
    assert len(Rs) == 3  # identity + 2 discrete (120°, 240° about z)
    rng = np.random.default_rng(3)
    R, t = random_pose(rng)
    for s in range(3):
        Re, te = R @ Rs[s], R @ ts[s] + t  # GT ∘ S
        assert M.mssd(Re, te, R, t, mp.extreme, Rs, ts) < 1e-5  # file rounding (6 digits)
        assert M.mspd(Re, te, R, t, K, mp.extreme, Rs, ts) < 1e-2
        assert M.symmetric_rotation_error_deg(Re, R, Rs) < 1e-3
    # without the symmetries the 120° pose is far off
    # (a 120° turn moves the rim, radius 33 mm, by 33·√3 mm)
    e = M.mssd(R @ Rs[1], t, R, t, mp.extreme)
    assert e == pytest.approx(0.033 * np.sqrt(3), rel=1e-4)


def test_continuous_symmetry_discretization_as_bop():
    off = np.r_[0.01, -0.02, 0.0]
    info = ModelInfo(0.1, np.zeros(3), np.ones(3), [np.diag([1.0, -1.0, -1.0, 1.0])],
                     [{"axis": np.r_[0.0, 0.0, 1.0], "offset": off}])  # fmt: skip
    Rs, ts = M.symmetry_transformations(info, 0.01)
    n = int(np.ceil(np.pi / 0.01))
    assert n == 315 and Rs.shape == (2 * n, 3, 3) and ts.shape == (2 * n, 3)
    np.testing.assert_allclose(Rs[0], np.eye(3), atol=1e-15)
    np.testing.assert_allclose(ts[0], 0, atol=1e-15)
    # the continuous part keeps the axis through the offset fixed: R o + t = o
    np.testing.assert_allclose(np.einsum("sij,j->si", Rs[:n], off) + ts[:n], off[None] + 0 * ts[:n],
                               atol=1e-15)  # fmt: skip
    ang = np.degrees(np.arccos(np.clip((np.trace(Rs[:n], axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert np.max(np.diff(np.sort(ang))) == pytest.approx(360 / n, abs=1e-6)
    # a pose rotated about the axis by an angle off the grid: MSSD <= half a step of the
    # furthest point (within step/2 · r_max)
    rng = np.random.default_rng(4)
    ang = np.linspace(0, 2 * np.pi, 50)
    pts = np.concatenate([np.stack([0.04 * np.cos(ang), 0.04 * np.sin(ang), z + 0 * ang], 1)
                          for z in (-0.05, 0.05)]) + off  # fmt: skip
    R, t = random_pose(rng)
    a = 2 * np.pi / n * 17.5
    S = rot([0, 0, a])
    Re, te = R @ S, R @ (off - S @ off) + t
    e = M.mssd(Re, te, R, t, pts, Rs, ts)
    assert e <= 0.04 * 2 * np.sin(np.pi / n / 2) + 1e-12
    assert e > 0


def test_mspd_known_shift():
    # planar model at z=0, identity rotation: a shift dx at depth Z moves every pixel by fx dx/Z
    g = np.linspace(-0.04, 0.04, 9)
    pts = np.stack(np.meshgrid(g, g, [0.0]), -1).reshape(-1, 3)
    t = np.r_[0.0, 0.0, 0.5]
    for dx, dy in ((0.002, 0.0), (0.0, -0.003), (0.001, 0.001)):
        ref = np.hypot(600 * dx / 0.5, 610 * dy / 0.5)
        assert M.mspd(np.eye(3), t + [dx, dy, 0], np.eye(3), t, K, pts) == pytest.approx(ref)


def test_recalls_strict_and_missing():
    e = np.array([0.5, 1.0, np.nan, 2.0])
    np.testing.assert_allclose(M.recalls(e, np.array([1.0, 2.0, 3.0])), [0.25, 0.5, 0.75])
    # per-instance thresholds
    th = np.array([[1.0], [1.1], [1.0], [1.0]])
    np.testing.assert_allclose(M.recalls(e, th), [0.5])
    np.testing.assert_allclose(M.mssd_thresholds(0.2), np.arange(1, 11) * 0.01)
    np.testing.assert_allclose(M.mspd_thresholds(1280), np.arange(1, 11) * 2.5)
