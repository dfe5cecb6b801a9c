"""Guided matching: taught SIFT features predicted at a pose, looked for near their pixels.

Where an unguided match (:mod:`mpgpose.perception.matching`) asks "which taught feature is this
keypoint?", guided matching asks, for one candidate pose ``T_cam_obj`` of the object, "is
taught feature ``i`` seen where this pose puts it?":

1. :func:`predict_features` projects every taught feature at every candidate pose (pinhole
   ``K``, camera frame, metres) and decides which ones the pose says should be *seen*: inside
   the image, the surface facing the camera within the feature's taught view cone, the
   predicted keypoint diameter at least ``min_size_px`` (SIFT does not fire on smaller
   structures) and not hidden behind the measured depth (a measured depth more than
   ``occlusion_tol_m`` in front of the predicted point: something else is seen there; a missing
   depth counts as not hidden);
2. :func:`guided_match` then looks, for each expected feature, for a frame keypoint within a
   radius of its predicted pixel (and, where the keypoints' diameters are given, whose diameter
   agrees with the prediction within ``max_scale_ratio``) whose RootSIFT descriptor lies within
   ``max_desc_dist`` (L2) of the taught one. No ratio test: the pose already singles out one
   candidate feature per location, which is what the ratio test tries to guess without a pose.

Arrays only, no pipeline configuration (docs/architecture.md); the pipeline's
:mod:`mpgpose.pipeline.appearance_check` turns the counts into a likelihood ratio.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry.camera import project


@dataclass
class PredictedFeatures:
    """Taught features projected at ``M`` candidate poses (``N`` taught features).

    Attributes
    ----------
    uv : (M, N, 2)
        Predicted pixel (x right, y down; pixel centres at integers).
    z : (M, N)
        Predicted depth along the optical axis (m).
    size_px : (M, N)
        Predicted keypoint diameter (px): taught diameter on the surface (m) ``* f / z``.
    expected : (M, N) bool
        The pose says the feature should be seen (module docstring, step 1).
    """

    uv: np.ndarray
    z: np.ndarray
    size_px: np.ndarray
    expected: np.ndarray


def predict_features(
    R_cam_obj: np.ndarray, t_cam_obj: np.ndarray, positions: np.ndarray, normals: np.ndarray,
    scales: np.ndarray, view_cone_deg: np.ndarray, K: np.ndarray, depth: np.ndarray | None,
    occlusion_tol_m: float = 0.015, min_size_px: float = 2.0,
) -> PredictedFeatures:  # fmt: skip
    """Project taught features at candidate poses and flag the ones that should be seen.

    Parameters
    ----------
    R_cam_obj, t_cam_obj : (M, 3, 3), (M, 3)
        Candidate poses ``p_cam = R p_obj + t``.
    positions, normals : (N, 3)
        Feature points and outward unit normals (object frame, m).
    scales : (N,)
        Keypoint diameter on the surface (m).
    view_cone_deg : (N,)
        Largest taught angle between normal and viewing ray.
    K : (3, 3)
        Intrinsics.
    depth : (H, W) or None
        Measured depth (m, NaN missing); sets the image size. ``None``: no occlusion test and
        no image bounds (every facing, large enough feature is expected).
    """
    p = np.einsum("mij,nj->mni", R_cam_obj, positions) + t_cam_obj[:, None, :]
    n = np.einsum("mij,nj->mni", R_cam_obj, normals)
    z = p[..., 2]
    zs = np.where(z > 1e-6, z, np.nan)
    # the one camera model (skew included); NaN pixels for points behind the camera
    u, v = np.moveaxis(project(K, np.where((z > 1e-6)[..., None], p, np.nan)), -1, 0)
    # cos of the angle between the outward normal and the ray back to the camera
    cos_view = -np.sum(n * p, axis=-1) / np.maximum(np.linalg.norm(p, axis=-1), 1e-12)
    size_px = scales[None, :] * K[0, 0] / zs
    with np.errstate(invalid="ignore"):
        exp = (z > 1e-6) & (cos_view > np.cos(np.deg2rad(view_cone_deg))[None, :])
        exp &= size_px >= min_size_px
    if depth is not None:
        H, W = depth.shape
        with np.errstate(invalid="ignore"):
            exp &= (u >= -0.5) & (u < W - 0.5) & (v >= -0.5) & (v < H - 0.5)
        ui = np.clip(np.rint(np.nan_to_num(u)), 0, W - 1).astype(np.int64)
        vi = np.clip(np.rint(np.nan_to_num(v)), 0, H - 1).astype(np.int64)
        d = depth[vi, ui]
        with np.errstate(invalid="ignore"):
            exp &= ~(d < z - occlusion_tol_m)  # NaN (no depth): not hidden
    return PredictedFeatures(np.stack([u, v], axis=-1), z, size_px, exp)


def guided_match(
    uv_pred: np.ndarray, radius_px: np.ndarray, size_pred_px: np.ndarray | None,
    taught_desc: np.ndarray, frame_xy: np.ndarray, frame_size_px: np.ndarray | None,
    frame_desc: np.ndarray, max_desc_dist: float, max_scale_ratio: float = 2.0,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Is each predicted feature seen near its predicted pixel?

    Parameters
    ----------
    uv_pred : (P, 2)
        Predicted pixels (one per pose-feature pair).
    radius_px : (P,)
        Search radius around each (px, inclusive).
    size_pred_px : (P,) or None
        Predicted keypoint diameter (px); ``None`` (or ``frame_size_px`` None): no size test.
    taught_desc : (P, D)
        The taught descriptor of each pair (RootSIFT-normalized).
    frame_xy, frame_size_px, frame_desc : (Q, 2), (Q,) or None, (Q, D)
        Frame keypoints: pixel, diameter, RootSIFT descriptor.
    max_desc_dist
        A keypoint matches when its descriptor is within this L2 distance of the taught one.
    max_scale_ratio
        ... and its diameter within this factor of the predicted one (either way).

    Returns
    -------
    matched : (P,) bool
    best_dist : (P,) float
        Smallest descriptor distance among the keypoints passing the position and scale tests
        (``inf`` where none does).
    """
    P = len(uv_pred)
    best = np.full(P, np.inf)
    if P == 0 or len(frame_xy) == 0:
        return best < max_desc_dist, best
    from scipy.spatial import cKDTree

    tree = cKDTree(frame_xy)
    near = tree.query_ball_point(uv_pred, r=radius_px, return_sorted=False)
    counts = np.fromiter((len(x) for x in near), dtype=np.int64, count=P)
    if counts.sum() == 0:
        return best < max_desc_dist, best
    pi = np.repeat(np.arange(P), counts)
    qi = np.concatenate([x for x in near if len(x)]).astype(np.int64)
    if size_pred_px is not None and frame_size_px is not None:
        ratio = frame_size_px[qi] / size_pred_px[pi]
        ok = (ratio <= max_scale_ratio) & (ratio >= 1.0 / max_scale_ratio)
        pi, qi = pi[ok], qi[ok]
    diff = taught_desc[pi].astype(np.float64) - frame_desc[qi].astype(np.float64)
    np.minimum.at(best, pi, np.sqrt(np.einsum("pd,pd->p", diff, diff)))
    return best <= max_desc_dist, best
