"""Forward reasoning's fusion order and the depth verification of its result.

The features here are single projected Gaussians (plus the wrong-match uniform) around known
poses, so the right answer is known without running the estimator: the pose most features
agree on.
"""

from __future__ import annotations

import numpy as np

from mpgpose.geometry.chart import from_chart
from mpgpose.mpg.mixture import MPG
from mpgpose.pipeline.config import EstimateConfig
from mpgpose.pipeline.estimator import (
    consensus_order,
    forward_reasoning,
    stack_features,
    verified_reasoning,
)

CFG = EstimateConfig()
BOX = CFG.uniform_box()


def _quat(axis, deg) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    h = 0.5 * np.deg2rad(deg)
    return np.r_[np.cos(h), np.sin(h) * axis]


def _qmul(a, b) -> np.ndarray:
    w1, v1, w2, v2 = a[0], a[1:], b[0], b[1:]
    return np.r_[w1 * w2 - v1 @ v2, w1 * v2 + w2 * v1 + np.cross(v1, v2)]


def _feature(q, t, rng, rot_sd_deg=5.0, trans_sd=0.004, weight=0.75) -> MPG:
    """One feature's mixture: a PG at a noisy copy of ``(q, t)`` and the uniform (1 - weight)."""
    noise = _quat(rng.normal(size=3), rng.normal(0, 0.5 * rot_sd_deg))
    cov = np.diag([np.tan(0.5 * np.deg2rad(rot_sd_deg)) ** 2] * 3 + [trans_sd**2] * 3)
    mean = np.r_[0, 0, 0, t + rng.normal(0, 0.5 * trans_sd, 3)]
    return MPG.from_weights(_qmul(noise, q)[None], mean[None], cov[None], [weight], 1 - weight, BOX)


def _angle_deg(q1, q2) -> float:
    return float(np.rad2deg(2 * np.arccos(min(1.0, abs(float(q1 @ q2))))))


def _mode(m: MPG):
    k = int(np.argmax(m.log_weight))
    return from_chart(m.tangent[k], m.mean[k, :3]), m.mean[k, 3:], float(np.exp(m.log_weight[k]))


Q_A, T_A = _quat([1, 0, 0], 120), np.array([0.3, -0.1, 1.4])  # where 3 wrong matches agree
Q_B, T_B = _quat([0, 1, 1], 40), np.array([-0.05, 0.02, 0.9])  # the object: 5 matches


def _two_groups(rng):
    wrong = [_feature(Q_A, T_A, rng) for _ in range(3)]
    right = [_feature(Q_B, T_B, rng) for _ in range(5)]
    return wrong + right  # the wrong ones are the "most distinctive": fused first


def test_consensus_order_puts_the_largest_agreeing_group_first():
    rng = np.random.default_rng(3)
    order = consensus_order(stack_features(_two_groups(rng)), CFG.consensus_seed_features)
    assert sorted(order[:5]) == [3, 4, 5, 6, 7]
    assert sorted(order) == list(range(8))


def test_agreeing_wrong_matches_fused_first_do_not_win():
    rng = np.random.default_rng(4)
    feats = _two_groups(rng)
    labels = [f"f{i}" for i in range(len(feats))]
    # in the given order the pruning after each step loses the larger group (the test's power)
    q, t, _ = _mode(forward_reasoning(feats, CFG)[0])
    assert _angle_deg(q, Q_A) < 5 and np.linalg.norm(t - T_A) < 0.01
    post, trace, rejected = verified_reasoning(feats, labels, None, CFG)
    q, t, w = _mode(post)
    assert _angle_deg(q, Q_B) < 3 and np.linalg.norm(t - T_B) < 0.005 and w > 0.99
    assert [s["feature"] for s in trace[:5]] == ["f3", "f4", "f5", "f6", "f7"]
    assert rejected == []


class _DepthOnlyAt:
    """Stand-in for the estimator's DepthCheck: poses within 2.5 degrees and 5 mm of one pose
    agree with the depth, every other pose shows free space where the object would be."""

    def __init__(self, q, t):
        self.q, self.t = q, t

    def fractions(self, tangent, mean):
        q = from_chart(tangent, mean[:, :3])
        cos = np.abs(q @ self.q)
        near = (cos > np.cos(np.deg2rad(1.25))) & (
            np.linalg.norm(mean[:, 3:] - self.t, axis=1) < 0.005
        )
        return np.where(near, 0.0, 0.3), np.where(near, 0.9, 0.1)


def test_verification_weighs_every_mode_not_only_the_dominant_one():
    rng = np.random.default_rng(5)
    good = [_feature(Q_B, T_B, rng, rot_sd_deg=8.0, trans_sd=0.002) for _ in range(2)]
    # a correct match with a badly measured normal: 25 degrees off, mostly "wrong" after the
    # depth check; fused, it still pulls the dominant mode (weight 0.9) off by 5 degrees
    off = _feature(_qmul(_quat([0, 0, 1], 25), Q_B), T_B + [0.034, 0, 0], rng, rot_sd_deg=12.0,
                   trans_sd=0.006, weight=0.02)  # fmt: skip
    feats, labels = good + [off], ["g0", "g1", "off"]
    q0, _, _ = _mode(forward_reasoning(feats, CFG)[0])
    assert _angle_deg(q0, Q_B) > 3  # the dominant mode without verification: pulled off
    post, _, rejected = verified_reasoning(feats, labels, _DepthOnlyAt(Q_B, T_B), CFG)
    q, t, w = _mode(post)
    assert rejected == []  # the neighbouring mode without the bad feature stands
    assert _angle_deg(q, Q_B) < 3 and np.linalg.norm(t - T_B) < 0.005 and w > 0.99
