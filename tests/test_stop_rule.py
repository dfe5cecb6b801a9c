"""Forward reasoning's stop rule with shape twins (pipeline/estimator.py, issue 14).

Depth cannot tell a pose from its shape twins ``T ∘ S``; a feature from depth carries every
hypothesis under each symmetry, so the posterior holds the mode and its twins with about equal
weight and the mode alone never reaches ``stop_mode_weight``. The rule counts the mode together
with its twins. References here: the family's mass by Monte Carlo (exact samples of the
posterior, counted inside a region around the family's poses), never the code's own figure.
"""

from __future__ import annotations

import numpy as np

from mpgpose.geometry import compose_qt, from_chart, matrix_to_quat, qmul, quat_distance
from mpgpose.mpg.mixture import MPG
from mpgpose.pipeline.config import EstimateConfig
from mpgpose.pipeline.estimator import forward_reasoning, mode_family_weight

CFG = EstimateConfig()
BOX = CFG.uniform_box()


def _turn(axis, deg, centre) -> np.ndarray:
    """``T_obj_obj (4,4)``: rotation by ``deg`` about the line through ``centre`` along ``axis``."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    th = np.deg2rad(deg)
    R = np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.asarray(centre) - R @ centre
    return T


# a box's shape symmetries: half-turns about three axes through its centre (off the origin,
# so the twins' translations depend on the composition's lever)
CENTRE = np.array([0.012, -0.02, 0.005])
SYMS = np.array([_turn(a, 180, CENTRE) for a in ([0, 0, 1], [1, 0, 0], [0, 1, 0])])
Q_OBJ = np.array([0.8, 0.2, -0.4, 0.4]) / np.linalg.norm([0.8, 0.2, -0.4, 0.4])
T_OBJ = np.array([0.05, -0.03, 0.8])


def _qt(T) -> tuple[np.ndarray, np.ndarray]:
    return matrix_to_quat(T[..., :3, :3]), T[..., :3, 3]


def _family_poses(q, t, syms) -> tuple[np.ndarray, np.ndarray]:
    """``(q, t)`` composed with the identity and each symmetry: ``(M+1,4), (M+1,3)``."""
    qs, ts = _qt(np.concatenate([np.eye(4)[None], syms]))
    return compose_qt(q[None], t[None], qs, ts)


def _feature(rng, rot_sd_deg=1.0, trans_sd=0.002, uniform=0.2, split=None) -> MPG:
    """A depth feature: a noisy copy of the object pose under every symmetry (equal weights
    unless ``split``), plus the wrong-match uniform."""
    axis = rng.normal(size=3)
    h = np.deg2rad(rng.normal(0, rot_sd_deg)) / 2
    q = qmul(np.r_[np.cos(h), np.sin(h) * axis / np.linalg.norm(axis)], Q_OBJ)
    t = T_OBJ + rng.normal(0, trans_sd, 3)
    qf, tf = _family_poses(q, t, SYMS)
    n = len(qf)
    w = np.full(n, 1.0 / n) if split is None else np.asarray(split)
    cov = np.diag([np.tan(0.5 * np.deg2rad(rot_sd_deg)) ** 2] * 3 + [trans_sd**2] * 3)
    mean = np.concatenate([np.zeros((n, 3)), tf], axis=1)
    return MPG.from_weights(qf, mean, np.repeat(cov[None], n, 0), (1 - uniform) * w, uniform, BOX)


def _mc_family_mass(m: MPG, q_mode, t_mode, syms, rng, n=40000, rot_deg=5.0, trans_m=0.01):
    """Monte Carlo mass of ``m`` within ``rot_deg`` / ``trans_m`` of the mode's family poses."""
    qf, tf = _family_poses(q_mode, t_mode, syms)
    q, t, _ = m.sample(n, rng)
    inside = (quat_distance(q[:, None], qf[None]) <= np.deg2rad(rot_deg)) & (
        np.linalg.norm(t[:, None] - tf[None], axis=2) <= trans_m
    )
    return float(np.mean(inside.any(axis=1)))


def _mode(m: MPG):
    k = int(np.argmax(m.log_weight))
    return k, from_chart(m.tangent[k], m.mean[k, :3]), m.mean[k, 3:]


def test_family_weight_matches_monte_carlo_on_a_mixture_with_a_distractor():
    # mode 0.3, its three twins 0.15 / 0.1 / 0.05, a distractor 0.25 (not a twin: 90° off),
    # a component 8° off the mode (outside the 5° tolerance), uniform 0.1
    rng = np.random.default_rng(11)
    qf, tf = _family_poses(Q_OBJ, T_OBJ, SYMS)
    q_d, t_d = compose_qt(Q_OBJ, T_OBJ, np.r_[np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0], CENTRE)
    q_off = qmul(Q_OBJ, np.r_[np.cos(np.deg2rad(4)), np.sin(np.deg2rad(4)), 0, 0])
    q = np.concatenate([qf, q_d[None], q_off[None]])
    t = np.concatenate([tf, t_d[None], T_OBJ[None]])
    cov = np.diag([np.tan(np.deg2rad(0.25)) ** 2] * 3 + [0.001**2] * 3)
    mean = np.concatenate([np.zeros((6, 3)), t], axis=1)
    m = MPG.from_weights(q, mean, np.repeat(cov[None], 6, 0), [0.3, 0.15, 0.1, 0.05, 0.25, 0.05],
                         0.1, BOX)  # fmt: skip
    mc = _mc_family_mass(m, Q_OBJ, T_OBJ, SYMS, rng)  # SE ~0.0025
    assert abs(mode_family_weight(m, 0, SYMS) - mc) < 0.01
    assert abs(mode_family_weight(m, 0, SYMS) - 0.6) < 1e-9
    assert mode_family_weight(m, 0, None) == np.exp(m.log_weight[0])  # no symmetries: w_k
    assert abs(mode_family_weight(m, 0, SYMS[:1]) - 0.45) < 1e-9  # only the z half-turn


def test_stop_rule_stops_at_min_features_on_a_symmetric_case_with_the_same_family_mass():
    rng = np.random.default_rng(7)
    feats = [_feature(rng) for _ in range(24)]
    _, trace_old = forward_reasoning(feats, CFG)  # old call: the mode alone (~1/4) never stops
    post, trace = forward_reasoning(feats, CFG, symmetries=SYMS)
    assert len(trace_old) == 24 and max(s["mode_weight"] for s in trace_old) < 0.5
    assert len(trace) == CFG.min_features
    last = trace[-1]
    assert last["family_weight"] >= CFG.stop_mode_weight and last["mode_weight"] < 0.5
    assert last["mode_rot_sd_deg"] <= CFG.stop_rot_sd_deg
    assert last["mode_trans_sd_m"] <= CFG.stop_trans_sd_m
    # the unstopped run (every feature fused): its family mass by Monte Carlo about its own
    # mode equals the stopped run's rule figure within 0.01 (MC SE ~0.001 near 1)
    full, _ = forward_reasoning(feats, CFG)
    _, qm, tm = _mode(full)
    mc_full = _mc_family_mass(full, qm, tm, SYMS, rng)
    k, qs, ts = _mode(post)
    assert abs(last["family_weight"] - mc_full) < 0.01
    assert abs(_mc_family_mass(post, qs, ts, SYMS, rng) - last["family_weight"]) < 0.01
    # both modes are the object pose or one of its twins (quaternions up to sign)
    qf, tf = _family_poses(Q_OBJ, T_OBJ, SYMS)
    for q, t in ((qm, tm), (qs, ts)):
        j = int(np.argmin(quat_distance(q[None], qf)))
        assert np.rad2deg(quat_distance(q, qf[j])) < 1.5 and np.linalg.norm(t - tf[j]) < 0.003


def test_stop_rule_unchanged_when_the_mode_alone_holds_the_weight():
    # features without symmetric copies: with or without symmetries the same steps
    rng = np.random.default_rng(8)
    feats = [_feature(rng, split=[1, 0, 0, 0]) for _ in range(16)]
    _, t0 = forward_reasoning(feats, CFG)
    _, t1 = forward_reasoning(feats, CFG, symmetries=SYMS)
    assert len(t0) == len(t1) == CFG.min_features
    assert [s["mode_weight"] for s in t0] == [s["mode_weight"] for s in t1]
