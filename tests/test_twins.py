"""Twins stay twins (pipeline/twins.py), on generated objects and depth images.

The depth images are ray cast with Open3D (objects/render.py), independently of the depth
check's projected surface samples. References: the geometry of the generated objects (which
poses a box with or without a small nub cannot be told apart by, and when the nub is seen),
matrix products for the composition in the model frame, Monte Carlo for the ring spread and
the 90 % region.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from mpgpose.geometry import matrix_to_quat, quat_to_matrix
from mpgpose.geometry.camera import pixel_rays
from mpgpose.geometry.chart import from_chart
from mpgpose.mpg.mixture import MPG, Box
from mpgpose.objects.render import RenderItem, build_scene, cast
from mpgpose.pipeline.config import EstimateConfig
from mpgpose.pipeline.estimator import DepthCheck
from mpgpose.pipeline.feature_set import KIND_ORIENTED_POINT, KIND_SIFT
from mpgpose.pipeline.twins import add_twins, model_twins, twin_operands

K = np.array([[500.0, 0, 160], [0, 500.0, 120], [0, 0, 1]])
W, H = 320, 240
BOX = Box(np.array([-1.0, -1.0, 0.1]), np.array([1.0, 1.0, 2.0]))


def _model(mesh: trimesh.Trimesh):
    v, f = np.asarray(mesh.vertices, float), np.asarray(mesh.faces)
    d = float(np.max(np.linalg.norm(v[:, None] - v[None], axis=2)))
    info = SimpleNamespace(diameter=d, symmetries_discrete=[], symmetries_continuous=[])
    return SimpleNamespace(obj_id=1, mesh=SimpleNamespace(vertices=v, faces=f), info=info)


def _box(nub: bool) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=[0.10, 0.06, 0.04])
    if not nub:
        return box
    # a small peg under the bottom face, towards +x: a feature the top view never sees (longer
    # than the depth check's 15 mm tolerance, so that the depth can see it at all)
    n = trimesh.creation.box(extents=[0.012, 0.012, 0.025])
    n.apply_translation([0.03, 0.0, -0.02 - 0.0125])
    return trimesh.util.concatenate([box, n])


def _look(direction: np.ndarray, dist: float = 0.45) -> np.ndarray:
    """``T_cam_obj`` placing the object origin ``dist`` ahead, seen from ``direction`` (object
    frame, from the object towards the camera)."""
    z = -direction / np.linalg.norm(direction)  # the camera's optical axis, object frame
    x = np.cross([0.3, 1.0, 0.1], z)
    x /= np.linalg.norm(x)
    R_obj_cam = np.stack([x, np.cross(z, x), z], axis=1)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_obj_cam.T, [0.0, 0.0, dist]
    return T


def _frame(model, T_cam_obj: np.ndarray):
    """Ray-cast depth of the object at ``T_cam_obj`` in front of a wall at 0.8 m."""
    wall = SimpleNamespace(vertices=np.array([[-2, -2, 0.8], [2, -2, 0.8], [2, 2, 0.8],
                                               [-2, 2, 0.8]]),
                           faces=np.array([[0, 1, 2], [0, 2, 3]]))  # fmt: skip
    items = [RenderItem(model.mesh, T_cam_obj), RenderItem(wall, np.eye(4))]
    uv = np.stack(np.meshgrid(np.arange(W), np.arange(H)), axis=-1).reshape(-1, 2).astype(float)
    dirs = pixel_rays(K, uv)
    hits = cast(build_scene(items), np.zeros_like(dirs), dirs, 2)
    depth = np.where(hits.hit, hits.t * dirs[:, 2], np.nan).reshape(H, W)
    return SimpleNamespace(K=K, depth=depth, depth_sd=None)


def _posterior(T: np.ndarray, rot_sd_deg: float = 1.0, trans_sd: float = 0.002) -> MPG:
    cov = np.diag([np.tan(np.deg2rad(rot_sd_deg) / 2) ** 2] * 3 + [trans_sd**2] * 3)
    return MPG(matrix_to_quat(T[:3, :3])[None], np.r_[0, 0, 0, T[:3, 3]][None], cov[None],
               np.log([0.99]), np.log(0.01), BOX)  # fmt: skip


def _poses(m: MPG) -> np.ndarray:
    q = from_chart(m.tangent, m.mean[:, :3])
    T = np.tile(np.eye(4), (len(m), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = quat_to_matrix(q), m.mean[:, 3:]
    return T


def _mass_near(m: MPG, T_ref: np.ndarray, deg: float = 10.0) -> float:
    T = _poses(m)
    ang = Rotation.from_matrix(np.swapaxes(T[:, :3, :3], 1, 2) @ T_ref[:3, :3]).magnitude()
    near = (np.rad2deg(ang) < deg) & (np.linalg.norm(T[:, :3, 3] - T_ref[:3, 3], axis=1) < 0.01)
    return float(m.weights[near].sum())


def _in_hdr(m: MPG, T: np.ndarray, alpha: float, rng) -> bool:
    """The pose inside the α highest-density region: its density above the 1 − α quantile of
    the mixture's density at its own exact samples (Monte Carlo)."""
    q, t, _ = m.sample(4000, rng)
    thr = np.quantile(m.log_pdf(q, t), 1 - alpha)
    return bool(m.log_pdf(matrix_to_quat(T[:3, :3])[None], T[:3, 3][None])[0] > thr)


def _half_turn(axis) -> np.ndarray:
    S = np.eye(4)
    S[:3, :3] = Rotation.from_rotvec(np.pi * np.asarray(axis, float)).as_matrix()
    return S


@pytest.fixture(scope="module")
def cfg():
    return EstimateConfig(features=["oriented_points"])


def test_twin_members_are_composed_in_the_model_frame(cfg):
    model = _model(_box(nub=False))
    table = model_twins(model, cfg.twins, cfg.shape_symmetry_tol_frac)
    # a box's twins: the identity and its three half-turns about its own axes (exact)
    assert len(table["T"]) == 4 and np.allclose(table["T"][0], np.eye(4))
    for axis in np.eye(3):
        assert any(np.allclose(S, _half_turn(axis), atol=1e-6) for S in table["T"][1:])
    T = _look(np.array([0.2, -0.4, 1.0]))
    T[:3, 3] += [0.02, -0.01, 0.0]
    post = _posterior(T)
    frame = _frame(model, T)
    out = add_twins(post, model, DepthCheck(frame, model, cfg), [], np.zeros(0, int), cfg)
    got = _poses(out)
    for S in table["T"]:
        ref = T @ S  # T_cam_obj ∘ S_obj_obj: the twin in the model frame
        d = [np.linalg.norm(g[:3, :3] - ref[:3, :3]) + np.linalg.norm(g[:3, 3] - ref[:3, 3])
             for g in got]  # fmt: skip
        assert min(d) < 1e-6


def test_exact_twins_keep_equal_weight_and_the_gt_is_in_the_90_region(cfg):
    # a plain box seen from above: all four twins give the same depth image, so the posterior
    # that preferred one (as fusing ~100 oriented points does) must not any more
    model = _model(_box(nub=False))
    T_gt = _look(np.array([0.3, -0.2, 1.0]))
    T_wrong = T_gt @ _half_turn([0, 0, 1])
    frame = _frame(model, T_gt)
    post = _posterior(T_wrong)
    rng = np.random.default_rng(7)
    assert not _in_hdr(post, T_gt, 0.9, rng)
    out = add_twins(post, model, DepthCheck(frame, model, cfg), [], np.zeros(0, int), cfg)
    assert _mass_near(out, T_gt) == pytest.approx(0.99 / 4, abs=1e-6)
    assert _mass_near(out, T_wrong) == pytest.approx(0.99 / 4, abs=1e-6)
    assert _in_hdr(out, T_gt, 0.9, rng)


def test_texture_evidence_decides_between_twins(cfg):
    # one SIFT feature whose mixture sits at the GT (the print seen): the split follows its
    # density ratio, the depth being the same for both twins
    model = _model(_box(nub=False))
    T_gt = _look(np.array([0.3, -0.2, 1.0]))
    T_wrong = T_gt @ _half_turn([0, 0, 1])
    frame = _frame(model, T_gt)
    sift = _posterior(T_gt, rot_sd_deg=5.0, trans_sd=0.01)
    sift = MPG(sift.tangent, sift.mean, sift.cov, np.log([0.7]), np.log(0.3), BOX)
    kinds = np.array([KIND_SIFT, KIND_ORIENTED_POINT])
    out = add_twins(_posterior(T_wrong), model, DepthCheck(frame, model, cfg),
                    [sift, _posterior(T_wrong)], kinds, cfg)  # fmt: skip
    p = [float(sift.pdf(matrix_to_quat(T[:3, :3])[None], T[:3, 3][None])[0])
         for T in (T_gt, T_wrong)]  # fmt: skip
    # the two other twins (half-turns about x, y) have the wrong one's density: the uniform's
    ref = p[0] / (p[0] + 3 * p[1])
    assert _mass_near(out, T_gt) == pytest.approx(0.99 * ref, rel=1e-6)
    assert _mass_near(out, T_gt) > 0.9
    # switched off, texture has no say
    cfg2 = EstimateConfig(features=["oriented_points"], twins={"sift": False})
    out2 = add_twins(_posterior(T_wrong), model, DepthCheck(frame, model, cfg2),
                     [sift, _posterior(T_wrong)], kinds, cfg2)  # fmt: skip
    assert _mass_near(out2, T_gt) == pytest.approx(0.99 / 4, abs=1e-6)


def test_near_twins_follow_the_data(cfg):
    """Item 5: a box with a small nub under it, off-centre. Seen from above the nub is never
    seen: its half-turn about the vertical axis gives the same depth image, and the split
    stays near even. Seen from below, the twin puts the nub where the depth shows the wall
    behind: the data decides, by the tempered likelihood of the violations it sees."""
    model = _model(_box(nub=True))
    table = model_twins(model, cfg.twins, cfg.shape_symmetry_tol_frac)
    # no exact symmetry left; the three half-turns are near twins
    assert len(table["T"]) == 4
    S_z = next(S for S in table["T"][1:] if abs(S[2, 2] - 1) < 0.01)
    assert Rotation.from_matrix(S_z[:3, :3] @ _half_turn([0, 0, 1])[:3, :3].T).magnitude() < 0.02
    check_cfg = cfg
    # from above: the nub is hidden in both; the top half-turn twin is as good as the truth
    T_top = _look(np.array([0.15, -0.1, 1.0]))
    frame = _frame(model, T_top)
    out = add_twins(_posterior(T_top @ S_z), model, DepthCheck(frame, model, check_cfg), [],
                    np.zeros(0, int), check_cfg)  # fmt: skip
    m_true, m_twin = _mass_near(out, T_top), _mass_near(out, T_top @ S_z)
    assert 0.6 < m_true / m_twin < 1.6, (m_true, m_twin)
    # from below (the peg towards the camera): the twin puts the peg where the depth sees the
    # box's bottom through it (violations) and leaves the real peg unexplained: the data
    # favours the truth, by the tempered likelihood: log ratio proportional to n_eff
    T_bot = _look(np.array([-0.5, 0.2, -1.0]))
    frame = _frame(model, T_bot)
    check = DepthCheck(frame, model, check_cfg)
    log_ratio = {}
    for n_eff in (0.0, 10.0, 100.0):
        c = EstimateConfig(features=["oriented_points"], twins={"n_eff": n_eff})
        out = add_twins(_posterior(T_bot @ S_z), model, check, [], np.zeros(0, int), c)
        log_ratio[n_eff] = np.log(_mass_near(out, T_bot) / _mass_near(out, T_bot @ S_z))
    assert log_ratio[0.0] == pytest.approx(0.0, abs=1e-9)  # no depth term: an even split
    assert 0.0 < log_ratio[10.0] and log_ratio[100.0] > np.log(2.0), log_ratio
    assert log_ratio[100.0] == pytest.approx(10 * log_ratio[10.0], rel=1e-6)


def test_ring_twins_spread_about_their_axis():
    # a ring twin (turn about an axis through c, step 30°) composed with an exact pose: the
    # rotation about the axis has the sd of a uniform over the step, step/√12 (Monte Carlo)
    a, c, step = np.array([0.0, 0.0, 1.0]), np.array([0.01, 0.0, 0.0]), np.deg2rad(30.0)
    S = np.eye(4)
    S[:3, :3] = Rotation.from_rotvec(np.deg2rad(60.0) * a).as_matrix()
    S[:3, 3] = c - S[:3, :3] @ c
    table = {"T": S[None], "axis": a[None], "centre": c[None], "spread": np.array([step / 12**0.5])}
    tY, mY, SY = twin_operands(table)
    m = MPG(tY, mY, SY, np.zeros(1))
    q, t, _ = m.sample(20000, np.random.default_rng(3))
    R = quat_to_matrix(q)
    rel = Rotation.from_matrix(np.swapaxes(R, 1, 2) @ S[:3, :3][None]).as_rotvec()
    assert np.std(rel @ a) == pytest.approx(step / 12**0.5, rel=0.03)
    assert np.max(np.abs(rel - np.outer(rel @ a, a))) < 1e-4  # about the axis only
    # every sample is a turn about the same axis line: it keeps c where it is, up to the
    # linearized lever (|c| δ²/2: 0.1 mm at one sd, 1 cm off the origin)
    moved = np.linalg.norm(np.einsum("nij,j->ni", R, c) + t - c, axis=1)
    assert np.sqrt(np.mean(moved**2)) < 3e-4 and np.max(moved) < 3e-3


def test_batched_feature_density_equals_the_sum_of_each_features_log_pdf():
    # the twins' SIFT term evaluates all features' components in one batch; the reference is
    # each mixture's own log_pdf (uniform and its box included), summed
    from mpgpose.pipeline.twins import _feature_log_density

    rng = np.random.default_rng(21)
    q_all = Rotation.random(90, random_state=rng).as_quat(scalar_first=True)
    mixes = []
    for i in range(30):
        k = 1 + i % 3
        A = rng.normal(size=(k, 6, 6)) * 0.05
        cov = A @ np.swapaxes(A, 1, 2) + 1e-3 * np.eye(6)
        mean = np.c_[rng.normal(0, 0.1, (k, 3)), rng.normal(0, 0.05, (k, 3)) + [0, 0, 0.8]]
        mixes.append(MPG.from_weights(q_all[3 * i : 3 * i + k], mean, cov, rng.random(k) + 0.1,
                                      0.3, BOX))  # fmt: skip
    mixes.append(MPG.uniform(BOX))  # a feature with no component
    q = Rotation.random(40, random_state=rng).as_quat(scalar_first=True)
    t = rng.normal(0, 0.05, (40, 3)) + [0, 0, 0.8]
    t[0] = [5.0, 5.0, 5.0]  # outside every box: density 0 from every uniform
    ref = np.sum([m.log_pdf(q, t) for m in mixes], axis=0)
    got = _feature_log_density(mixes, q, t)
    fin = np.isfinite(ref)
    assert np.array_equal(fin, np.isfinite(got)) and fin.sum() >= 39
    np.testing.assert_allclose(got[fin], ref[fin], rtol=1e-12, atol=1e-9)
