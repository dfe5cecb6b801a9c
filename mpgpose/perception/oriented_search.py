"""Object pose from oriented surface points of the depth: PPF voting, depth scoring, ICP.

The search behind the depth-only source (:mod:`mpgpose.pipeline.oriented_source`, whose module
docstring gives the steps and the settings): the depth inside the object's region becomes
scene oriented points (:func:`~mpgpose.perception.geometric.scene_oriented_points`), pairs of
them vote through the model's point-pair table for pose hypotheses
(:func:`~mpgpose.perception.geometric.ppf_vote`), each hypothesis is scored against the depth
image, the best few are refined by point-to-plane ICP and scored again
(:func:`hypothesis_search`, a :class:`PoseSearch`); the scene points are then matched to the
model under the best pose (:func:`associate`) and under the other well-scoring, distinct poses
(:func:`alternative_matches`); :func:`farthest_point_order` and :func:`choose_pairs` spread
the features over the object.

Poses are ``T_cam_obj`` as ``(R (3,3), t (3,))``, ``p_cam = R p_obj + t`` (metres). The model
enters as arrays (its oriented points and point-pair table, from
:mod:`mpgpose.objects.shape_features`), not as an object model: this layer sits below
``objects``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .geometric import (
    OrientedPoints,
    PPFModel,
    back_project_region,
    depth_support_scores,
    icp_refine,
    ppf_vote,
    scene_oriented_points,
)

__all__ = [
    "PoseSearch", "alternative_matches", "associate", "choose_pairs", "farthest_point_order",
    "fpfh_allowed", "hypothesis_search",
]  # fmt: skip


@dataclass
class PoseSearch:
    """The verified, refined pose hypothesis of :func:`hypothesis_search`.

    Attributes
    ----------
    R : (3,3), t : (3,)
        The best refined pose ``T_cam_obj``.
    score : float
        Its depth score (support minus weighted violations, times coverage).
    scene : OrientedPoints
        The scene oriented points (camera frame) it was found from.
    n_hypotheses : int
        Number of voted hypotheses before refinement.
    alt_R : (k,3,3), alt_t : (k,3), alt_score : (k,)
        Every refined hypothesis (the best one included) and its score.
    """

    R: np.ndarray
    t: np.ndarray
    score: float
    scene: OrientedPoints
    n_hypotheses: int
    alt_R: np.ndarray
    alt_t: np.ndarray
    alt_score: np.ndarray


def farthest_point_order(points: np.ndarray, n: int) -> np.ndarray:
    """Indices ``(min(n, len),)`` of points ``(m,3)`` chosen by farthest-point sampling,
    starting nearest the centroid."""
    n = min(int(n), len(points))
    if n <= 0:
        return np.zeros(0, int)
    out = [int(np.argmin(np.linalg.norm(points - points.mean(0), axis=1)))]
    dist = np.linalg.norm(points - points[out[0]], axis=1)
    for _ in range(n - 1):
        k = int(np.argmax(dist))
        out.append(k)
        dist = np.minimum(dist, np.linalg.norm(points - points[k], axis=1))
    return np.asarray(out, int)


def choose_pairs(
    points: np.ndarray, n_features: int, n_pairs: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairs and single points spread over the matched points ``(m,3)``.

    ``n_features`` points by :func:`farthest_point_order`; the first ``min(n_pairs, half)`` of
    them each paired with the farthest matched point not used yet. Returns ``first (p,)``,
    ``second (p,)`` (indices into ``points``) and ``rings (r,)``: the chosen points not in a
    pair, in farthest-point order.
    """
    order = farthest_point_order(points, n_features)
    n_pairs = min(n_pairs, len(order) // 2)
    first = order[:n_pairs]
    used = np.zeros(len(points), bool)
    used[first] = True
    second = []
    for a in first:
        dist = np.where(used, -np.inf, np.linalg.norm(points - points[a], axis=1))
        b = int(np.argmax(dist))
        second.append(b)
        used[b] = True
    rings = np.array([k for k in order if not used[k]], int)
    return first, np.asarray(second, int), rings


def fpfh_allowed(scene_f: np.ndarray, model_f: np.ndarray, k: int) -> np.ndarray:
    """``(r, M)`` bool: model points among the ``k`` nearest FPFH neighbours of each row of
    ``scene_f (r,33)`` among ``model_f (M,33)``."""
    M = len(model_f)
    k = min(int(k), M)
    _, idx = cKDTree(model_f).query(scene_f, k=k)
    idx = np.asarray(idx).reshape(len(scene_f), k)
    allowed = np.zeros((len(scene_f), M), bool)
    allowed[np.arange(len(scene_f))[:, None], idx] = True
    return allowed


def hypothesis_search(
    depth: np.ndarray, K: np.ndarray, region: np.ndarray | None, coarse: OrientedPoints,
    dense: OrientedPoints, ppf: PPFModel, voxel: float, diameter: float, *,
    normal_radius: float, fpfh_radius: float, min_points: int, ref_step: int, fpfh_knn: int,
    alpha_bins: int, peaks: int, support_tol_m: float, violation_weight: float, n_refine: int,
    icp_iterations: int,
) -> PoseSearch | None:  # fmt: skip
    """The verified, refined pose hypothesis of the depth ``(H,W)`` (m) inside ``region``.

    Scene oriented points at ``voxel`` (normals over ``normal_radius``, FPFH at
    ``fpfh_radius``; m); None when fewer than ``min_points``. Every ``ref_step``-th one votes
    (:func:`~mpgpose.perception.geometric.ppf_vote` with ``ppf``, ``alpha_bins``, ``peaks``;
    for ``fpfh_knn > 0`` only for the model points among its FPFH neighbours in ``coarse``).
    Each hypothesis is scored on the ``coarse`` model points (``support_tol_m``,
    ``violation_weight``), the best ``n_refine`` are refined by ICP onto ``dense``
    (``icp_iterations``, correspondences 0.05 then 0.02 ``diameter``) and scored on
    ``dense``.
    """
    scene = scene_oriented_points(depth, K, region, voxel, normal_radius, fpfh_radius)
    if len(scene) < min_points:
        return None
    ref = np.arange(0, len(scene), max(int(ref_step), 1))
    allowed = None
    if fpfh_knn > 0:
        allowed = fpfh_allowed(scene.fpfh[ref], coarse.fpfh, fpfh_knn)
    h = ppf_vote(ppf, scene, ref, n_alpha=alpha_bins, allowed=allowed, peaks=peaks)
    sup, vio, cover = depth_support_scores(h["R"], h["t"], coarse.points, coarse.normals,
                                           depth, K, support_tol_m, region)  # fmt: skip
    score = (sup - violation_weight * vio) * cover
    top = np.argsort(-score, kind="stable")[:n_refine]
    Rs, ts = _icp_refined(depth, K, region, h["R"][top], h["t"][top], dense, diameter,
                          icp_iterations)  # fmt: skip
    s2, v2, c2 = depth_support_scores(Rs, ts, dense.points, dense.normals, depth, K,
                                      support_tol_m, region)  # fmt: skip
    score2 = (s2 - violation_weight * v2) * c2
    b = int(np.argmax(score2))
    return PoseSearch(Rs[b], ts[b], float(score2[b]), scene, len(h["t"]), Rs, ts, score2)


def _icp_refined(
    depth: np.ndarray, K: np.ndarray, region: np.ndarray | None, R0: np.ndarray,
    t0: np.ndarray, dense: OrientedPoints, diameter: float, iterations: int,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Poses ``(k,3,3), (k,3)`` refined from ``(R0, t0)`` by point-to-plane ICP of the
    region's depth points (at most ~4000, evenly strided) onto ``dense``, correspondence
    distance 0.05 then 0.02 ``diameter``."""
    P_full, _ = back_project_region(depth, K, region)
    P_icp = P_full[:: max(1, len(P_full) // 4000)]
    Rs, ts = [], []
    for R, t in zip(R0, t0, strict=True):  # a handful of ICP runs (Open3D)
        for corr in (0.05 * diameter, 0.02 * diameter):
            R, t, _ = icp_refine(R, t, P_icp, dense.points, dense.normals, corr, iterations)
        Rs.append(R)
        ts.append(t)
    return np.asarray(Rs), np.asarray(ts)


def associate(
    R: np.ndarray, t: np.ndarray, scene: OrientedPoints, dense: OrientedPoints, tol: float,
    max_normal_deg: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Scene oriented points matched to their nearest dense model points under ``T_cam_obj``.

    Returns ``scene index (a,)``, ``model index (a,)``, ``distance (a,)`` (m) of the matches
    within ``tol`` whose normals agree within ``max_normal_deg``.
    """
    p_obj = (scene.points - t) @ R
    n_obj = scene.normals @ R
    dist, j = cKDTree(dense.points).query(p_obj, k=1)
    cosang = np.sum(n_obj * dense.normals[j], axis=1)
    ok = (dist < tol) & (cosang > np.cos(np.deg2rad(max_normal_deg)))
    i = np.nonzero(ok)[0]
    return i, j[ok], dist[ok]


def alternative_matches(
    search: PoseSearch, dense: OrientedPoints, si: np.ndarray, *, n_alternatives: int,
    alt_score_frac: float, assoc_tol_m: float, assoc_normal_deg: float, diameter: float,
    syms: list = (),
) -> list[np.ndarray]:  # fmt: skip
    """Model matches of the scene points ``si`` under up to ``n_alternatives`` other refined
    hypotheses of ``search``: those scoring at least ``alt_score_frac`` × the best and
    differing from every kept pose by more than 0.1 ``diameter`` (largest displacement of the
    model's dense points), matched by :func:`associate` (``assoc_tol_m``,
    ``assoc_normal_deg``). One ``(len(si),)`` array of dense model indices (-1: unmatched)
    each.

    ``syms``: shape symmetries ``(4,4)`` (object frame) whose copies of the best pose the
    features carry anyway; an alternative near one of them is not kept (matched again, its
    copy would be a second, slightly displaced hypothesis at the best pose).
    """
    if n_alternatives <= 0 or len(search.alt_score) < 2:
        return []
    pts = dense.points[:: max(1, len(dense.points) // 200)]
    kept = [(search.R, search.t)]
    for S in syms:  # the twin T S^-1 of the best pose T: T S^-1 (S p) = T p
        Ri = search.R @ S[:3, :3].T
        kept.append((Ri, search.t - Ri @ S[:3, 3]))
    out = []
    pos = np.full(len(search.scene.points), -1)  # scene point -> its row in si (-1: none)
    pos[si] = np.arange(len(si))
    for h in np.argsort(-search.alt_score, kind="stable"):
        if len(out) >= n_alternatives or search.alt_score[h] < alt_score_frac * search.score:
            break
        R, t = search.alt_R[h], search.alt_t[h]
        if min(np.max(np.linalg.norm(pts @ (R - Rk).T + (t - tk), axis=1))
               for Rk, tk in kept) <= 0.1 * diameter:  # fmt: skip
            continue
        kept.append((R, t))
        a_si, a_mi, _ = associate(R, t, search.scene, dense, assoc_tol_m, assoc_normal_deg)
        m = np.full(len(si), -1, int)
        rows = pos[a_si]
        m[rows[rows >= 0]] = a_mi[rows >= 0]
        out.append(m)
    return out
