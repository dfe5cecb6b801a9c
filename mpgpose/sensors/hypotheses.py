"""Per-feature object-pose mixtures from per-hypothesis feature-pose PGs (all sensor models).

A measured feature has one or more hypotheses (which taught feature, model edge or symmetric
copy it is); each gives a feature pose PG ``T_cam_feat`` and an exactly known
``T_feat_obj``. :func:`hypothesis_mixtures` composes all hypotheses of all features in one
batch and hands back one ``T_cam_obj`` mixture per feature, with its uniform (wrong-match)
component.
"""

from __future__ import annotations

import numpy as np

from ..mpg.composition import compose_each
from ..mpg.mixture import MPG, Box


def hypothesis_mixtures(
    q_cam_feat: np.ndarray,
    mean_cam_feat: np.ndarray,
    cov_cam_feat: np.ndarray,
    hyp_feature: np.ndarray,
    q_feat_obj: np.ndarray,
    t_feat_obj: np.ndarray,
    p_wrong: np.ndarray,
    box: Box,
    n_features: int,
    split_tolerance: float = 1e9,
    log_weight: np.ndarray | None = None,
) -> list[MPG]:
    """Per-feature ``T_cam_obj`` mixtures from per-hypothesis feature-pose PGs (batched maths).

    Parameters
    ----------
    q_cam_feat : (H,4)
        Tangent points of the feature-pose PGs ``T_cam_feat`` (rotation mean 0 in that chart).
    mean_cam_feat : (H,6)
        Means ``[x; t]`` (camera frame, m).
    cov_cam_feat : (H,6,6)
        Covariances (rotation block in the body frame of the tangent point's chart).
    hyp_feature : (H,)
        Index of the measured feature each hypothesis explains (``0 .. n_features-1``).
    q_feat_obj, t_feat_obj : (H,4), (H,3)
        The exactly known feature-to-object transform of each hypothesis.
    p_wrong : (n_features,)
        Weight of each feature's uniform component.
    box
        Translation box of the uniform components (camera frame).
    n_features
        Number of features (a feature without hypotheses gets the uniform alone).
    split_tolerance
        Passed to :func:`~mpgpose.mpg.composition.compose_each` (wide rotations x long lever
        arms are split into narrower pieces below it).
    log_weight : (H,), optional
        Relative log weights of the hypotheses within their feature (default equal).

    Returns
    -------
    list of MPG
        ``n_features`` mixtures; hypotheses of a feature share ``1 − p_wrong``.
    """
    hyp_feature = np.asarray(hyp_feature, dtype=np.int64)
    p_wrong = np.broadcast_to(np.asarray(p_wrong, dtype=float), (n_features,))
    H = len(hyp_feature)
    rel = np.zeros(H) if log_weight is None else np.asarray(log_weight, dtype=float)
    out_lw = np.log(np.maximum(1.0 - p_wrong, 1e-300))
    if H:
        rel = rel - _group_logsumexp(rel, hyp_feature, n_features)[hyp_feature]
        lw = rel + out_lw[hyp_feature]
        X = MPG(q_cam_feat, mean_cam_feat, cov_cam_feat, lw, -np.inf, None, {})
        comp, parent = compose_each(X, q_feat_obj, t_feat_obj, split_tolerance=split_tolerance)
        # compose_each normalizes over everything; restore each hypothesis' own weight.
        c_lw = comp.log_weight - _group_logsumexp(comp.log_weight, parent, H)[parent] + lw[parent]
        owner = hyp_feature[parent]
    else:
        comp, c_lw, owner = None, np.zeros(0), np.zeros(0, np.int64)
    order = np.argsort(owner, kind="stable")
    bounds = np.searchsorted(owner[order], np.arange(n_features + 1))
    out = []
    for f in range(n_features):  # assembling per-feature mixtures; the maths above is batched
        sel = order[bounds[f] : bounds[f + 1]]
        if not len(sel):
            out.append(MPG.uniform(box))
            continue
        lu = float(np.log(p_wrong[f])) if p_wrong[f] > 0 else -np.inf
        lwf = c_lw[sel]
        tot = np.logaddexp(np.logaddexp.reduce(lwf), lu)  # exact 1 up to rounding; renormalize
        out.append(MPG(comp.tangent[sel], comp.mean[sel], comp.cov[sel], lwf - tot, lu - tot,
                       box, {}))  # fmt: skip
    return out


def _group_logsumexp(values: np.ndarray, groups: np.ndarray, n: int) -> np.ndarray:
    """``log Σ exp(values)`` per group ``(n,)`` (``-inf`` for empty groups)."""
    m = np.full(n, -np.inf)
    np.maximum.at(m, groups, values)
    s = np.zeros(n)
    mg = np.where(np.isfinite(m), m, 0.0)
    np.add.at(s, groups, np.exp(values - mg[groups]))
    with np.errstate(divide="ignore"):
        return np.where(s > 0, mg + np.log(s), -np.inf)
