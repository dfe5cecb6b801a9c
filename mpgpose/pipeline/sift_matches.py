"""SIFT keypoints of a frame matched to a model and measured in 3-D (camera frame).

Shared by the SIFT source (:mod:`mpgpose.pipeline.sift_source`: feature poses with normals and
directions) and the point-only source (:mod:`mpgpose.pipeline.point_source`: bare points):
detection once per frame (:func:`detect_keypoints`), matching to the taught descriptors in an
object's region, measurement from the depth (:func:`measure_keypoints`, the configuration
unpacked for :mod:`mpgpose.perception.keypoint_geometry`: point, covariance, plane-fit normal,
direction of the keypoint angle) and the cap ``sift.max_features``
(:func:`matched_keypoints`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..objects.model import model_cached
from ..perception.keypoint_geometry import measure_keypoints as measure_keypoint_geometry
from ..perception.matching import match_sift, sift_index
from ..perception.sift import detect_sift
from .config import EstimateConfig
from .source_common import in_region
from .types import Frame


@dataclass
class FrameKeypoints:
    """SIFT keypoints of one frame: ``xy (n,2)`` px, ``angle (n,)`` rad, ``desc (n,128)``, and
    the ``seconds`` their detection took (shared by all objects of the frame)."""

    xy: np.ndarray
    angle: np.ndarray
    desc: np.ndarray
    seconds: float


def detect_keypoints(frame: Frame, cfg: EstimateConfig) -> FrameKeypoints:
    """Detect the frame's SIFT keypoints (once per frame; every object uses them)."""
    t0 = time.perf_counter()
    kp, desc = detect_sift(frame.rgb, contrast_threshold=cfg.sift.contrast_threshold)
    return FrameKeypoints(kp.xy, np.deg2rad(kp.angle_deg), desc, time.perf_counter() - t0)


def measure_keypoints(
    frame: Frame, uv: np.ndarray, angle: np.ndarray, cfg: EstimateConfig
) -> tuple[dict, np.ndarray]:
    """3-D points, covariances, normals and directions of keypoints at ``uv (n,2)`` with image
    angles ``angle (n,)`` in ``frame`` (camera frame): the configuration's keypoint sensor
    settings unpacked for :func:`mpgpose.perception.keypoint_geometry.measure_keypoints`.

    Returns a dict of arrays for the kept keypoints and ``keep`` (bool mask over the input).
    """
    ks = cfg.keypoints
    return measure_keypoint_geometry(
        frame.depth, frame.depth_sd, frame.K, uv, angle,
        depth_window_px=ks.depth_window_px, max_depth_spread_m=ks.max_depth_spread_m,
        pixel_sd_px=ks.pixel_sd_px, normal_window_px=ks.normal_window_px,
        normal_fit_iterations=ks.normal_fit_iterations, normal_sd_margin=ks.normal_sd_margin,
        normal_max_tilt_deg=ks.normal_max_tilt_deg, normal_sd_min_deg=ks.normal_sd_min_deg,
        cone_prior_deg=ks.cone_prior_deg,
    )  # fmt: skip


def inject_wrong_matches(
    taught: np.ndarray, positions: np.ndarray, fraction: float, rng: np.random.Generator,
    min_distance: float = 0.02,
) -> np.ndarray:  # fmt: skip
    """Replace ``round(fraction n)`` of the matched taught indices by wrong ones.

    Each replaced match points to a random taught feature at least ``min_distance`` (m) from
    the original one (so it is surely wrong, not a near-duplicate); the ratio-test value is
    kept, so the wrong match is as "distinctive" as the one it replaces.
    """
    taught = taught.copy()
    n = len(taught)
    m = int(round(fraction * n))
    if m == 0 or len(positions) < 2:
        return taught
    which = rng.choice(n, size=m, replace=False)
    new = rng.integers(0, len(positions), size=(m, 16))  # candidates; the first far one is used
    far = np.linalg.norm(positions[new] - positions[taught[which]][:, None], axis=2) >= min_distance
    ok = far.any(axis=1)
    taught[which[ok]] = new[ok, np.argmax(far[ok], axis=1)]
    return taught


def taught_search(model, cfg: EstimateConfig):
    """What :func:`match_sift` searches: the taught descriptors (``match_method: exact``) or
    a FLANN index over them (``flann``), built once per model and cached on it."""
    if cfg.sift.match_method != "flann":
        return model.features.descriptors
    return model_cached(model, "_sift_index", (cfg.sift.flann_trees, cfg.sift.flann_checks),
                        lambda: sift_index(model.features.descriptors, cfg.sift.flann_trees,
                                           cfg.sift.flann_checks))  # fmt: skip


def matched_keypoints(
    frame: Frame, model, cfg: EstimateConfig, kps: FrameKeypoints, region: np.ndarray | None
) -> tuple[dict, np.ndarray, np.ndarray] | None:
    """The measured SIFT matches of ``model`` in ``region``, most distinctive first.

    Matching (ratio test), measurement (:func:`measure_keypoints`), the optional injection of
    wrong matches (``sift.outlier_fraction``) and the cap ``sift.max_features``. Returns
    ``(measurements, taught index (n,), ratio (n,))`` or None when nothing matched.
    """
    sel = in_region(kps.xy, region)
    feats = model.features
    if not len(sel) or not len(feats):
        return None
    mt = match_sift(kps.desc[sel], taught_search(model, cfg), feats.positions,
                    ratio=cfg.sift.match_ratio, taught_groups=feats.sym_group)  # fmt: skip
    q_idx = sel[mt.query]
    meas, keep = measure_keypoints(frame, kps.xy[q_idx], kps.angle[q_idx], cfg)
    taught = mt.train[keep]
    ratio = mt.ratio[keep]
    if cfg.sift.outlier_fraction > 0:  # robustness experiments only (configs/estimate.yaml)
        rng = np.random.default_rng([frame.scene_id, frame.im_id, 7 + cfg.sift.outlier_seed])
        taught = inject_wrong_matches(taught, feats.positions, cfg.sift.outlier_fraction, rng)
    order = np.argsort(ratio, kind="stable")[: cfg.sift.max_features]  # most distinctive first
    if not len(order):
        return None
    return {k: v[order] for k, v in meas.items()}, taught[order], ratio[order]
