"""SIFT keypoint feature source: detect, match to the taught descriptors, measure, -> mixtures.

For each object of a frame:

1. SIFT keypoints of the frame (detected once per frame, :func:`prepare`) inside the object's
   region;
2. matched to the taught descriptors (RootSIFT, ratio test in which symmetric copies and
   near-duplicates of the best feature are not rivals);
3. for each match, the 3-D point from the depth (median of a small window; keypoints on a depth
   discontinuity are dropped) with its covariance, the surface normal from a plane fit of the
   local depth (or the visibility-cone prior where no plane fits), and the direction of the
   keypoint angle on that plane (:mod:`mpgpose.perception.keypoint_geometry`) -> a feature-pose
   PG -> the object-pose mixture (:mod:`mpgpose.sensors.keypoint`), with a uniform component
   for a wrong match.
"""

from __future__ import annotations

import numpy as np

from ..sensors.keypoint import object_pose_mixtures
from .config import EstimateConfig
from .feature_set import KIND_SIFT, FeatureSet
from .sift_matches import FrameKeypoints, detect_keypoints, matched_keypoints
from .source_common import symmetric_hypotheses, widen
from .types import Frame


def prepare(frame: Frame, cfg: EstimateConfig) -> FrameKeypoints:
    """The frame's keypoints, shared by every object (:func:`detect_keypoints`)."""
    return detect_keypoints(frame, cfg)


def features(
    frame: Frame, model, cfg: EstimateConfig, kps: FrameKeypoints, region: np.ndarray | None
) -> FeatureSet:
    """Object-pose mixtures of the SIFT matches of ``model`` in ``frame`` (module docstring).

    ``rank`` is the ratio-test value of each match (most distinctive first).
    """
    found = matched_keypoints(frame, model, cfg, kps, region)
    if found is None:
        return FeatureSet.empty()
    meas, taught, ratio = found
    feats = model.features
    box = cfg.uniform_box()
    n = len(taught)
    hyp_f, hyp_p, hyp_n, hyp_r = symmetric_hypotheses(model, taught)
    # Features share error sources (depth bias, texture aliasing); treating them as independent
    # makes the fused posterior too sharp. Inflating each feature's covariance by κ (tempering
    # its likelihood by 1/κ) accounts for that.
    ks = cfg.keypoints
    infl = cfg.shared_error.covariance_inflation
    mixtures = object_pose_mixtures(
        meas["P"], infl * meas["cov_P"], meas["normal"], widen(meas["normal_sd"], infl),
        meas["dir"], np.full(n, widen(np.deg2rad(ks.angle_sd_deg), infl)),
        hyp_f, hyp_p, hyp_n, hyp_r, np.full(n, ks.p_wrong), box, ks.split_tolerance,
    )  # fmt: skip
    matches = {"uv": meas["uv"], "p_obj": feats.positions[taught], "p_cam": meas["P"],
               "kind": np.full(n, KIND_SIFT)}  # fmt: skip
    return FeatureSet(mixtures, [f"sift:{int(j)}" for j in taught], ratio, matches)
