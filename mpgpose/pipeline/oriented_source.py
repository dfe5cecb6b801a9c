"""Oriented surface points from depth (texture-poor objects) -> object-pose mixtures.

For each object of a frame (``features: [oriented_points]`` in the config):

1. **Scene oriented points**: the depth inside the object's region, back-projected, normals by
   local PCA (towards the camera), voxel-averaged at ``voxel = oriented_voxel_frac ×
   diameter``, FPFH at ``oriented_fpfh_radius_frac × diameter``
   (:func:`mpgpose.perception.geometric.scene_oriented_points`). The model's oriented points,
   FPFH and point-pair table come from the mesh (:mod:`mpgpose.objects.shape_features`).
2. **Matching by pairs of oriented points**: one oriented point fixes the pose only up to the
   rotation about its normal; a pair pins it. Every ``oriented_ref_step``-th scene point is paired
   with its neighbours and the pairs vote, through the model's point-pair-feature table, for a
   (model point, rotation about the normal) (Drost et al. 2010; optionally only for the model
   points among its ``oriented_fpfh_knn`` nearest FPFH neighbours). The peaks are pose
   hypotheses.
3. **Verification**: each hypothesis is scored against the depth image (model points facing
   the camera whose measured depth agrees, minus ``oriented_violation_weight`` × those where
   the camera sees through the object or that would be visible outside the object's region;
   with a region, times the fraction of the region's box the agreeing points span, against
   poses hidden behind the visible surfaces);
   the best ``oriented_refine`` are refined by point-to-plane ICP on the region's depth and
   re-scored; the best one decides which scene points match which model points (nearest model
   point within ``oriented_assoc_tol_m``, normals within ``oriented_assoc_normal_deg``).
4. **Sensor model** (:mod:`mpgpose.sensors.oriented_point`): ``oriented_pairs`` well separated
   matched pairs give one pinned component each; the other matched points (spread over the
   object by farthest-point sampling) give rings of ``oriented_ring`` components about their
   normals. Every mixture carries a uniform component of weight ``oriented_p_wrong``.
5. **Shape symmetries** (``shape_symmetries``; :mod:`mpgpose.objects.shape_symmetry`): depth
   cannot tell apart poses related by a rotational symmetry of the mesh's shape, so every
   hypothesis ``(p, m)`` is also made as ``(S p, R_S m)`` for each symmetry ``S``; an
   alternative refined pose that is such a twin of the best one is not matched again.

Fusion order (``rank``): pairs first (rank in ``[0, 0.5)``), then rings (``[0.5, 1]``) in
farthest-point order. ``matches`` holds one row per feature (a pair: its first point):
``p_obj`` the associated model point, ``p_cam`` the scene point, ``uv`` its pixel,
``kind = KIND_ORIENTED_POINT``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..objects.shape_features import shape_features
from ..objects.shape_symmetry import model_shape_symmetries
from ..perception.geometric import (
    back_project_region,
    depth_support_scores,
    icp_refine,
    ppf_vote,
    scene_oriented_points,
)
from ..sensors.oriented_point import pair_mixtures, point_covariance, ring_mixtures
from .config import EstimateConfig
from .feature_set import KIND_ORIENTED_POINT, FeatureSet
from .types import Frame


class _Shared:
    """Nothing is shared between objects (all work depends on the object's region)."""

    seconds = 0.0


def shared_error(cfg: EstimateConfig) -> tuple[float, float]:
    """Error sds (rotation deg, translation m) all of an object's oriented points share: they
    are matched under one refined pose, whose error does not average out (docs/realdata.md)."""
    return cfg.oriented_shared_rot_deg, cfg.oriented_shared_trans_m


def prepare(frame: Frame, cfg: EstimateConfig) -> _Shared:
    """No per-frame work: scene points depend on each object's region and voxel."""
    return _Shared()


def farthest_point_order(points: np.ndarray, n: int) -> np.ndarray:
    """Indices of ``n`` points chosen by farthest-point sampling, starting nearest the centroid."""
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


def _fpfh_allowed(scene_f: np.ndarray, model_f: np.ndarray, k: int) -> np.ndarray:
    """``(r, M)`` bool: model points among the ``k`` nearest FPFH neighbours of each row."""
    M = len(model_f)
    k = min(int(k), M)
    _, idx = cKDTree(model_f).query(scene_f, k=k)
    idx = np.asarray(idx).reshape(len(scene_f), k)
    allowed = np.zeros((len(scene_f), M), bool)
    allowed[np.arange(len(scene_f))[:, None], idx] = True
    return allowed


def hypothesis_search(frame: Frame, model, cfg: EstimateConfig, region) -> dict | None:
    """Steps 1-3 of the module docstring: the verified, refined pose hypothesis.

    Returns None when the region holds too few depth points, else a dict with ``R, t``
    (``T_cam_obj``), ``score``, ``scene`` (OrientedPoints), ``shape`` (ShapeFeatures),
    ``n_hypotheses`` and the alternatives ``alt_R, alt_t, alt_score`` of the refined set.
    """
    sf = shape_features(model, cfg.oriented_voxel_frac, cfg.oriented_fpfh_radius_frac,
                        cfg.oriented_ppf_angle_deg, cfg.oriented_ppf_max_per_bin)  # fmt: skip
    d = float(model.info.diameter)
    vox = sf.voxel
    scene = scene_oriented_points(frame.depth, frame.K, region, vox,
                                  cfg.oriented_normal_radius_vox * vox,
                                  cfg.oriented_fpfh_radius_frac * d)  # fmt: skip
    if len(scene) < cfg.oriented_min_points:
        return None
    ref = np.arange(0, len(scene), max(int(cfg.oriented_ref_step), 1))
    allowed = None
    if cfg.oriented_fpfh_knn > 0:
        allowed = _fpfh_allowed(scene.fpfh[ref], sf.coarse.fpfh, cfg.oriented_fpfh_knn)
    h = ppf_vote(sf.ppf, scene, ref, n_alpha=cfg.oriented_ppf_alpha_bins, allowed=allowed,
                 peaks=cfg.oriented_peaks)  # fmt: skip
    tol = cfg.oriented_support_tol_m
    w_vio = cfg.oriented_violation_weight
    sup, vio, cover = depth_support_scores(h["R"], h["t"], sf.coarse.points, sf.coarse.normals,
                                           frame.depth, frame.K, tol, region)  # fmt: skip
    score = (sup - w_vio * vio) * cover
    top = np.argsort(-score, kind="stable")[: cfg.oriented_refine]
    P_full, _ = back_project_region(frame.depth, frame.K, region)
    step = max(1, len(P_full) // 4000)
    P_icp = P_full[::step]
    Rs, ts = [], []
    for i in top:  # a handful of ICP runs (Open3D); the voting above is batched
        R, t = h["R"][i], h["t"][i]
        for corr in (0.05 * d, 0.02 * d):
            R, t, _ = icp_refine(R, t, P_icp, sf.dense.points, sf.dense.normals, corr,
                                 cfg.oriented_icp_iterations)  # fmt: skip
        Rs.append(R)
        ts.append(t)
    Rs, ts = np.asarray(Rs), np.asarray(ts)
    s2, v2, c2 = depth_support_scores(Rs, ts, sf.dense.points, sf.dense.normals, frame.depth,
                                      frame.K, tol, region)  # fmt: skip
    score2 = (s2 - w_vio * v2) * c2
    b = int(np.argmax(score2))
    return {"R": Rs[b], "t": ts[b], "score": float(score2[b]), "scene": scene, "shape": sf,
            "n_hypotheses": len(h["t"]), "alt_R": Rs, "alt_t": ts, "alt_score": score2}  # fmt: skip


def associate(
    R: np.ndarray, t: np.ndarray, scene, dense, tol: float, max_normal_deg: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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


def alternative_matches(hyp: dict, scene, sf, cfg: EstimateConfig, diameter: float,
                        si: np.ndarray, syms: list = ()) -> list[np.ndarray]:  # fmt: skip
    """Model matches of the scene points ``si`` under up to ``oriented_hypotheses - 1`` other
    refined hypotheses: those scoring at least ``oriented_alt_score_frac`` × the best and
    differing from every kept pose by more than 0.1 diameter (largest displacement of the
    model's dense points). One ``(len(si),)`` array of dense model indices (-1: unmatched) each.

    ``syms``: shape symmetries whose copies of the best pose the features carry anyway; an
    alternative near one of them is not kept (matched again, its copy would be a second,
    slightly displaced hypothesis at the best pose).
    """
    n_alt = int(cfg.oriented_hypotheses) - 1
    if n_alt <= 0 or len(hyp["alt_score"]) < 2:
        return []
    pts = sf.dense.points[:: max(1, len(sf.dense.points) // 200)]
    kept = [(hyp["R"], hyp["t"])]
    for S in syms:  # the twin T S^-1 of the best pose T: T S^-1 (S p) = T p
        Ri = hyp["R"] @ S[:3, :3].T
        kept.append((Ri, hyp["t"] - Ri @ S[:3, 3]))
    out = []
    best = hyp["score"]
    pos = np.full(len(scene.points), -1)  # scene point -> its row in si (-1: not matched)
    pos[si] = np.arange(len(si))
    for h in np.argsort(-hyp["alt_score"], kind="stable"):
        if len(out) >= n_alt or hyp["alt_score"][h] < cfg.oriented_alt_score_frac * best:
            break
        R, t = hyp["alt_R"][h], hyp["alt_t"][h]
        if min(np.max(np.linalg.norm(pts @ (R - Rk).T + (t - tk), axis=1))
               for Rk, tk in kept) <= 0.1 * diameter:  # fmt: skip
            continue
        kept.append((R, t))
        a_si, a_mi, _ = associate(R, t, scene, sf.dense, cfg.oriented_assoc_tol_m,
                                  cfg.oriented_assoc_normal_deg)  # fmt: skip
        m = np.full(len(si), -1, int)
        rows = pos[a_si]
        m[rows[rows >= 0]] = a_mi[rows >= 0]
        out.append(m)
    return out


def _symmetric_copies(syms: list, owner: np.ndarray, *arrays: np.ndarray) -> tuple:
    """Hypothesis arrays extended by their copies under each symmetry ``S`` (object frame).

    ``owner (H,)``: which feature each hypothesis belongs to; then model points and normals
    ``(H,3)``, alternating (a pair's first point, its normal, its second point: points at
    even positions, normals at odd). Copies: ``S p`` and ``R_S n``.
    """
    out = [[owner], *[[a] for a in arrays]]
    for S in syms:
        R, t = S[:3, :3], S[:3, 3]
        out[0].append(owner)
        for i, a in enumerate(arrays):
            out[i + 1].append(a @ R.T + (t if i % 2 == 0 else 0.0))
    return tuple(np.concatenate(o) for o in out)


def features(
    frame: Frame, model, cfg: EstimateConfig, shared: _Shared, region: np.ndarray | None
) -> FeatureSet:
    """Object-pose mixtures of the matched oriented points of ``model`` (module docstring)."""
    hyp = hypothesis_search(frame, model, cfg, region)
    if hyp is None:
        return FeatureSet.empty()
    scene, sf = hyp["scene"], hyp["shape"]
    si, mi, res = associate(hyp["R"], hyp["t"], scene, sf.dense, cfg.oriented_assoc_tol_m,
                            cfg.oriented_assoc_normal_deg)  # fmt: skip
    if len(si) < 3:
        return FeatureSet.empty()
    K = frame.K
    P = scene.points[si]
    n_cam = scene.normals[si]
    p_obj = sf.dense.points[mi]
    m_obj = sf.dense.normals[mi]
    uv = (P @ K.T)[:, :2] / P[:, 2:3]
    H, W = frame.depth.shape
    u = np.clip(np.rint(uv[:, 0]).astype(int), 0, W - 1)
    v = np.clip(np.rint(uv[:, 1]).astype(int), 0, H - 1)
    sd_z = frame.depth_sd[v, u]
    sd_z = np.where(np.isfinite(sd_z), sd_z, cfg.oriented_point_sd_m)
    infl = cfg.covariance_inflation
    sd_n = np.sqrt(infl) * np.maximum(sd_z, cfg.oriented_point_sd_m)
    sd_t = np.sqrt(infl) * np.full(len(si), cfg.oriented_tangent_sd_frac * sf.voxel)
    cov = point_covariance(n_cam, sd_n, sd_t)
    normal_sd = np.full(len(si), np.deg2rad(cfg.oriented_normal_sd_deg) * np.sqrt(infl))
    box = cfg.uniform_box()
    n_feat = min(cfg.oriented_max_features, len(si))
    order = farthest_point_order(P, n_feat)
    n_pairs = min(cfg.oriented_pairs, len(order) // 2)
    # pairs: the first FPS points, each with the farthest unused matched point
    first = order[:n_pairs]
    used = np.zeros(len(si), bool)
    used[first] = True
    second = []
    for a in first:
        dist = np.where(used, -np.inf, np.linalg.norm(P - P[a], axis=1))
        b = int(np.argmax(dist))
        second.append(b)
        used[b] = True
    second = np.asarray(second, int)
    rings = np.array([k for k in order if not used[k]], int)
    # alternative hypotheses: the same scene points matched under other well-scoring poses
    syms = (model_shape_symmetries(model, cfg.shape_symmetry_tol_frac)
            if cfg.shape_symmetries else [])  # fmt: skip
    alt = alternative_matches(hyp, scene, sf, cfg, model.info.diameter, si, syms)
    hp, hr = np.arange(n_pairs), np.arange(len(rings))
    p1, m1, p2 = p_obj[first], m_obj[first], p_obj[second]
    pr, mr = p_obj[rings], m_obj[rings]
    for a_mi in alt:  # (len(si),) model index per matched point, -1 where unmatched
        okp = (a_mi[first] >= 0) & (a_mi[second] >= 0)
        hp = np.concatenate([hp, np.nonzero(okp)[0]])
        p1 = np.concatenate([p1, sf.dense.points[a_mi[first][okp]]])
        m1 = np.concatenate([m1, sf.dense.normals[a_mi[first][okp]]])
        p2 = np.concatenate([p2, sf.dense.points[a_mi[second][okp]]])
        okr = a_mi[rings] >= 0
        hr = np.concatenate([hr, np.nonzero(okr)[0]])
        pr = np.concatenate([pr, sf.dense.points[a_mi[rings][okr]]])
        mr = np.concatenate([mr, sf.dense.normals[a_mi[rings][okr]]])
    if syms:  # every hypothesis also under the shape's symmetries
        hp, p1, m1, p2 = _symmetric_copies(syms, hp, p1, m1, p2)
        hr, pr, mr = _symmetric_copies(syms, hr, pr, mr)
    mixtures, labels, rank = [], [], []
    tol = cfg.oriented_assoc_tol_m
    if n_pairs:
        pw = np.full(n_pairs, cfg.oriented_p_wrong)
        mixtures += pair_mixtures(P[first], cov[first], n_cam[first], P[second], cov[second],
                                  normal_sd[first], p1, m1, p2, pw, box, hyp_pair=hp)  # fmt: skip
        labels += [f"opair:{int(mi[a])}-{int(mi[b])}" for a, b in zip(first, second, strict=True)]
        rank += list(0.5 * np.clip(0.5 * (res[first] + res[second]) / tol, 0, 0.999))
    if len(rings):
        pw = np.full(len(rings), cfg.oriented_p_wrong)
        mixtures += ring_mixtures(P[rings], cov[rings], n_cam[rings], normal_sd[rings], hr, pr,
                                  mr, pw, box, cfg.oriented_ring,
                                  cfg.oriented_ring_sd_frac)  # fmt: skip
        labels += [f"opoint:{int(mi[k])}" for k in rings]
        rank += list(0.5 + 0.5 * np.arange(len(rings)) / max(len(rings), 1))
    rows = np.concatenate([first, rings]).astype(int)
    matches = {"uv": uv[rows], "p_obj": p_obj[rows], "p_cam": P[rows],
               "kind": np.full(len(rows), KIND_ORIENTED_POINT)}  # fmt: skip
    return FeatureSet(mixtures, labels, np.asarray(rank, float), matches)
