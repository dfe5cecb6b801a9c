"""Point-only feature source: the SIFT matches as bare 3-D points (orientation unknown).

A point-only feature is a 3-D point matched to a model point with no usable orientation: e.g. a
SIFT match whose local depth gives no normal and whose angle is unreliable, or the output of
the user's own detector (for that, call :func:`mpgpose.sensors.point.point_mixtures` with
``(P, Σ_P, p_obj)`` arrays directly). This source uses the SIFT detection and matching of
the SIFT source (:mod:`mpgpose.pipeline.sift_matches`, not a copy) and keeps of each match only the
3-D point and its covariance; each becomes a covering mixture over SO(3)
(:func:`mpgpose.sensors.point.point_mixtures`, ``points.rotations`` components) with a uniform
component of weight ``keypoints.p_wrong``. A match with several symmetric copies of its taught
feature gets one covering per copy, sharing the weight: the copies are the same as the SIFT source's
(:func:`~mpgpose.pipeline.source_common.symmetric_hypotheses`: the discrete symmetries of
``models_info``, else the taught symmetry groups).

``rank`` is the SIFT ratio-test value; matches: kind
:data:`~mpgpose.pipeline.feature_set.KIND_POINT`. Selecting ``features: [sift, points]`` uses
every match twice (as a keypoint and as a point): the evidence is then counted twice.
"""

from __future__ import annotations

import numpy as np

from ..sensors.point import point_mixtures
from .config import EstimateConfig
from .feature_set import KIND_POINT, FeatureSet
from .sift_matches import FrameKeypoints, detect_keypoints, matched_keypoints
from .source_common import symmetric_hypotheses
from .types import Frame

# the frame's work is the SIFT source's: keypoint detection
prepare = detect_keypoints


def features(
    frame: Frame, model, cfg: EstimateConfig, kps: FrameKeypoints,
    region: np.ndarray | None,
) -> FeatureSet:  # fmt: skip
    """Point-only object-pose mixtures of the SIFT matches of ``model`` (module docstring)."""
    found = matched_keypoints(frame, model, cfg, kps, region)
    if found is None:
        return FeatureSet.empty()
    meas, taught, ratio = found
    feats = model.features
    P, cov_P, uv = meas["P"], meas["cov_P"], meas["uv"]
    box = cfg.uniform_box()
    hyp_f, p_hyp, _, _ = symmetric_hypotheses(model, taught)
    mixtures = point_mixtures(
        P, cfg.shared_error.covariance_inflation * cov_P, p_hyp, p_wrong=cfg.keypoints.p_wrong,
        box=box, n_rotations=cfg.points.rotations, hyp_feature=hyp_f,
    )  # fmt: skip
    n = len(taught)
    matches = {"uv": uv, "p_obj": feats.positions[taught], "p_cam": P,
               "kind": np.full(n, KIND_POINT)}  # fmt: skip
    return FeatureSet(mixtures, [f"point:{int(j)}" for j in taught], ratio, matches)
