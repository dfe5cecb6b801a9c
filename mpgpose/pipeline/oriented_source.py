"""Oriented surface points from depth (texture-poor objects) -> object-pose mixtures.

For each object of a frame (``features: [oriented_points]`` in the config); steps 1-3 are the
search of :mod:`mpgpose.perception.oriented_search` (this module unpacks the configuration for
it, :func:`search`), steps 4-5 build the mixtures here:

1. **Scene oriented points**: the depth inside the object's region, back-projected, normals by
   local PCA (towards the camera), voxel-averaged at ``voxel = voxel_frac × diameter``, FPFH
   at ``fpfh_radius_frac × diameter`` (settings of the ``oriented_points`` section)
   (:func:`mpgpose.perception.geometric.scene_oriented_points`). The model's oriented points,
   FPFH and point-pair table come from the mesh (:mod:`mpgpose.objects.shape_features`).
2. **Matching by pairs of oriented points**: one oriented point fixes the pose only up to the
   rotation about its normal; a pair pins it. Every ``oriented_points.ref_step``-th scene
   point is paired with its neighbours and the pairs vote, through the model's
   point-pair-feature table, for a (model point, rotation about the normal) (Drost et al.
   2010; optionally only for the model points among its ``oriented_points.fpfh_knn`` nearest
   FPFH neighbours). The peaks are pose hypotheses.
3. **Verification**: each hypothesis is scored against the depth image (model points facing
   the camera whose measured depth agrees, minus ``oriented_points.violation_weight`` × those
   where the camera sees through the object or that would be visible outside the object's
   region; with a region, times the fraction of the region's box the agreeing points span,
   against poses hidden behind the visible surfaces); the best ``oriented_points.refine`` are
   refined by point-to-plane ICP on the region's depth and re-scored; the best one decides
   which scene points match which model points (nearest model point within
   ``oriented_points.assoc_tol_m``, normals within ``oriented_points.assoc_normal_deg``).
4. **Sensor model** (:mod:`mpgpose.sensors.oriented_point`): ``oriented_points.pairs`` well
   separated matched pairs give one pinned component each; the other matched points (spread
   over the object by farthest-point sampling) give rings of ``oriented_points.ring``
   components about their normals. Every mixture carries a uniform component of weight
   ``oriented_points.p_wrong``.
5. **Shape symmetries** (``shape_symmetry.enabled``; :mod:`mpgpose.objects.shape_symmetry`):
   depth cannot tell apart poses related by a rotational symmetry of the mesh's shape, so every
   hypothesis ``(p, m)`` is also made as ``(S p, R_S m)`` for each symmetry ``S``; an
   alternative refined pose that is such a twin of the best one is not matched again.

Fusion order (``rank``): pairs first (rank in ``[0, 0.5)``), then rings (``[0.5, 1]``) in
farthest-point order. ``matches`` holds one row per feature (a pair: its first point):
``p_obj`` the associated model point, ``p_cam`` the scene point, ``uv`` its pixel,
``kind = KIND_ORIENTED_POINT``.
"""

from __future__ import annotations

import numpy as np

from ..geometry.camera import project
from ..objects.shape_features import shape_features
from ..objects.shape_symmetry import model_shape_symmetries
from ..perception.oriented_search import (
    PoseSearch,
    alternative_matches,
    associate,
    choose_pairs,
    hypothesis_search,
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
    oc = cfg.oriented_points
    return oc.shared_rot_deg, oc.shared_trans_m


def prepare(frame: Frame, cfg: EstimateConfig) -> _Shared:
    """No per-frame work: scene points depend on each object's region and voxel."""
    return _Shared()


def search(frame: Frame, model, cfg: EstimateConfig, region) -> tuple[PoseSearch | None, object]:
    """Steps 1-3 of the module docstring: the model's shape features (``ShapeFeatures``: coarse
    and dense oriented points, point-pair table, voxel) and the configuration unpacked for
    :func:`mpgpose.perception.oriented_search.hypothesis_search` (None: too few depth points).
    """
    oc = cfg.oriented_points
    sf = shape_features(model, oc.voxel_frac, oc.fpfh_radius_frac,
                        oc.ppf_angle_deg, oc.ppf_max_per_bin)  # fmt: skip
    d = float(model.info.diameter)
    found = hypothesis_search(
        frame.depth, frame.K, region, sf.coarse, sf.dense, sf.ppf, sf.voxel, d,
        normal_radius=oc.normal_radius_vox * sf.voxel,
        fpfh_radius=oc.fpfh_radius_frac * d, min_points=oc.min_points,
        ref_step=oc.ref_step, fpfh_knn=oc.fpfh_knn,
        alpha_bins=oc.ppf_alpha_bins, peaks=oc.peaks,
        support_tol_m=oc.support_tol_m,
        violation_weight=oc.violation_weight, n_refine=oc.refine,
        icp_iterations=oc.icp_iterations,
    )  # fmt: skip
    return found, sf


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


def _noise(frame: Frame, cfg: EstimateConfig, P: np.ndarray, n_cam: np.ndarray, voxel: float):
    """Pixels ``uv (a,2)``, covariances ``(a,3,3)`` and normal sds ``(a,)`` (rad) of the matched
    scene points ``P (a,3)`` with normals ``n_cam``: depth sd along the normal (at least
    ``oriented_points.point_sd_m``), ``oriented_points.tangent_sd_frac`` voxels across, all
    inflated by ``shared_error.covariance_inflation``."""
    oc = cfg.oriented_points
    uv = project(frame.K, P)
    H, W = frame.depth.shape
    u = np.clip(np.rint(uv[:, 0]).astype(int), 0, W - 1)
    v = np.clip(np.rint(uv[:, 1]).astype(int), 0, H - 1)
    sd_z = frame.depth_sd[v, u]
    sd_z = np.where(np.isfinite(sd_z), sd_z, oc.point_sd_m)
    infl = cfg.shared_error.covariance_inflation
    sd_n = np.sqrt(infl) * np.maximum(sd_z, oc.point_sd_m)
    sd_t = np.sqrt(infl) * np.full(len(P), oc.tangent_sd_frac * voxel)
    normal_sd = np.full(len(P), np.deg2rad(oc.normal_sd_deg) * np.sqrt(infl))
    return uv, point_covariance(n_cam, sd_n, sd_t), normal_sd


def _hypotheses(dense, mi, first, second, rings, alt: list, syms: list) -> tuple:
    """Object-frame hypotheses of the pairs and rings: the best pose's matches ``mi``, those
    under each alternative pose (``alt``: ``(a,)`` dense model index per matched point, -1
    where unmatched) and their copies under the shape symmetries ``syms``.

    Returns ``(hp, p1, m1, p2)`` (owner pair, first point, its normal, second point) and
    ``(hr, pr, mr)`` (owner ring, point, normal).
    """
    p_obj, m_obj = dense.points[mi], dense.normals[mi]
    hp, hr = np.arange(len(first)), np.arange(len(rings))
    p1, m1, p2 = p_obj[first], m_obj[first], p_obj[second]
    pr, mr = p_obj[rings], m_obj[rings]
    for a_mi in alt:
        okp = (a_mi[first] >= 0) & (a_mi[second] >= 0)
        hp = np.concatenate([hp, np.nonzero(okp)[0]])
        p1 = np.concatenate([p1, dense.points[a_mi[first][okp]]])
        m1 = np.concatenate([m1, dense.normals[a_mi[first][okp]]])
        p2 = np.concatenate([p2, dense.points[a_mi[second][okp]]])
        okr = a_mi[rings] >= 0
        hr = np.concatenate([hr, np.nonzero(okr)[0]])
        pr = np.concatenate([pr, dense.points[a_mi[rings][okr]]])
        mr = np.concatenate([mr, dense.normals[a_mi[rings][okr]]])
    if syms:  # every hypothesis also under the shape's symmetries
        hp, p1, m1, p2 = _symmetric_copies(syms, hp, p1, m1, p2)
        hr, pr, mr = _symmetric_copies(syms, hr, pr, mr)
    return (hp, p1, m1, p2), (hr, pr, mr)


def features(
    frame: Frame, model, cfg: EstimateConfig, shared: _Shared, region: np.ndarray | None
) -> FeatureSet:
    """Object-pose mixtures of the matched oriented points of ``model`` (module docstring)."""
    oc = cfg.oriented_points
    hyp, sf = search(frame, model, cfg, region)
    if hyp is None:
        return FeatureSet.empty()
    tol = oc.assoc_tol_m
    si, mi, res = associate(hyp.R, hyp.t, hyp.scene, sf.dense, tol,
                            oc.assoc_normal_deg)  # fmt: skip
    if len(si) < 3:
        return FeatureSet.empty()
    P, n_cam = hyp.scene.points[si], hyp.scene.normals[si]
    uv, cov, normal_sd = _noise(frame, cfg, P, n_cam, sf.voxel)
    first, second, rings = choose_pairs(P, min(oc.max_features, len(si)),
                                        oc.pairs)  # fmt: skip
    # alternative hypotheses: the same scene points matched under other well-scoring poses
    syms = (model_shape_symmetries(model, cfg.shape_symmetry.tol_frac)
            if cfg.shape_symmetry.enabled else [])  # fmt: skip
    alt = alternative_matches(
        hyp, sf.dense, si, n_alternatives=int(oc.hypotheses) - 1,
        alt_score_frac=oc.alt_score_frac, assoc_tol_m=tol,
        assoc_normal_deg=oc.assoc_normal_deg, diameter=model.info.diameter, syms=syms,
    )  # fmt: skip
    (hp, p1, m1, p2), (hr, pr, mr) = _hypotheses(sf.dense, mi, first, second, rings, alt, syms)
    box = cfg.uniform_box()
    mixtures, labels, rank = [], [], []
    if len(first):
        pw = np.full(len(first), oc.p_wrong)
        mixtures += pair_mixtures(P[first], cov[first], n_cam[first], P[second], cov[second],
                                  normal_sd[first], p1, m1, p2, pw, box, hyp_pair=hp)  # fmt: skip
        labels += [f"opair:{int(mi[a])}-{int(mi[b])}" for a, b in zip(first, second, strict=True)]
        rank += list(0.5 * np.clip(0.5 * (res[first] + res[second]) / tol, 0, 0.999))
    if len(rings):
        pw = np.full(len(rings), oc.p_wrong)
        mixtures += ring_mixtures(P[rings], cov[rings], n_cam[rings], normal_sd[rings], hr, pr,
                                  mr, pw, box, oc.ring,
                                  oc.ring_sd_frac)  # fmt: skip
        labels += [f"opoint:{int(mi[k])}" for k in rings]
        rank += list(0.5 + 0.5 * np.arange(len(rings)) / max(len(rings), 1))
    rows = np.concatenate([first, rings]).astype(int)
    matches = {"uv": uv[rows], "p_obj": sf.dense.points[mi][rows], "p_cam": P[rows],
               "kind": np.full(len(rows), KIND_ORIENTED_POINT)}  # fmt: skip
    return FeatureSet(mixtures, labels, np.asarray(rank, float), matches)
