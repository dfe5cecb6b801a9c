"""SIFT-type keypoint features: measured 3-D point, surface normal and in-image angle -> MPG.

Feature frame F (taught, object coordinates): origin at the feature's point ``p``, ``z`` along
the outward surface normal ``n``, ``x`` along the reference direction ``r`` (the 3-D direction
the keypoint orientation points along), ``y = z × x``; so ``T_obj_feat = ([r, n×r, n], p)``.

Measurement model (camera frame): the matched keypoint gives

* the point ``P`` (from depth or stereo) with covariance ``Σ_P`` (depth noise along the ray,
  pixel noise across it);
* the surface normal ``n_cam`` (plane fit on the local depth, or, where none can be measured,
  the prior that the feature faces the camera within its visibility cone) with a tilt standard
  deviation ``σ_n``;
* the direction ``x_cam`` on the tangent plane along the keypoint angle, with standard
  deviation ``σ_α`` about the normal.

The feature pose ``T_cam_feat`` is then a PG at ``([x_cam, n_cam × x_cam, n_cam], P)`` whose
rotation covariance, in the feature's body frame (Gibbs chart, ``|x| = tan(θ/2)``), is
``diag(tan²(σ_n/2), tan²(σ_n/2), tan²(σ_α/2))``. The object pose follows by composition with
the exactly known ``T_feat_obj = T_obj_feat⁻¹`` (:func:`mpgpose.mpg.composition.compose_each`);
a feature with several symmetric copies (the can's repeated label) gives one component per
copy, and every feature mixture carries a uniform component of weight ``p_wrong`` for a wrong
match.
"""

from __future__ import annotations

import numpy as np

from ..geometry import matrix_to_quat
from ..mpg.mixture import MPG, Box
from .hypotheses import hypothesis_mixtures


def feature_frames(normals: np.ndarray, ref_dirs: np.ndarray) -> np.ndarray:
    """Rotation matrices ``[x, z×x, z]`` ``(N,3,3)`` from normals (z) and directions (x).

    ``x`` is made orthogonal to ``z`` first (Gram-Schmidt), both are normalized.
    """
    z = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    x = ref_dirs - np.sum(ref_dirs * z, axis=1, keepdims=True) * z
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def feature_pose_pgs(
    P_cam: np.ndarray,
    cov_P: np.ndarray,
    n_cam: np.ndarray,
    normal_sd: np.ndarray,
    dir_cam: np.ndarray,
    angle_sd: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Feature-pose PGs ``T_cam_feat`` (centred: rotation mean 0).

    Parameters
    ----------
    P_cam : (N,3)
        Measured points (camera frame, m).
    cov_P : (N,3,3)
        Their covariances (m²).
    n_cam : (N,3)
        Surface normals (camera frame), pointing towards the camera.
    normal_sd : (N,)
        Tilt standard deviation of the normal (rad).
    dir_cam : (N,3)
        Direction along the keypoint angle on the tangent plane (camera frame).
    angle_sd : (N,)
        Standard deviation of the rotation about the normal (rad).

    Returns
    -------
    tangent (N,4), mean (N,6), cov (N,6,6)
    """
    N = len(P_cam)
    R = feature_frames(n_cam, dir_cam)
    tangent = matrix_to_quat(R)
    mean = np.concatenate([np.zeros((N, 3)), P_cam], axis=1)
    cov = np.zeros((N, 6, 6))
    sn = np.tan(0.5 * normal_sd) ** 2
    cov[:, 0, 0] = sn
    cov[:, 1, 1] = sn
    cov[:, 2, 2] = np.tan(0.5 * angle_sd) ** 2
    cov[:, 3:, 3:] = cov_P
    return tangent, mean, cov


def object_pose_mixtures(
    P_cam: np.ndarray,
    cov_P: np.ndarray,
    n_cam: np.ndarray,
    normal_sd: np.ndarray,
    dir_cam: np.ndarray,
    angle_sd: np.ndarray,
    hyp_feature: np.ndarray,
    p_obj: np.ndarray,
    n_obj: np.ndarray,
    r_obj: np.ndarray,
    p_wrong: np.ndarray,
    box: Box,
    split_tolerance: float = 0.5,
) -> list[MPG]:
    """Object-pose mixtures ``T_cam_obj`` of ``N`` measured keypoints.

    Parameters
    ----------
    P_cam, cov_P, n_cam, normal_sd, dir_cam, angle_sd
        The measurements, see :func:`feature_pose_pgs` (``N`` features).
    hyp_feature : (H,)
        For each taught hypothesis, the index of the measured feature it explains (a feature
        with ``G`` symmetric copies has ``G`` hypotheses).
    p_obj, n_obj, r_obj : (H,3)
        Taught position, normal and reference direction of each hypothesis (object frame).
    p_wrong : (N,)
        Probability that the match is wrong (weight of the uniform component).
    box
        Translation box of the uniform component (camera frame).
    split_tolerance
        Passed to :func:`~mpgpose.mpg.composition.compose_each`.

    Returns
    -------
    list of MPG
        One mixture per feature (hypotheses share ``1 - p_wrong`` equally).
    """
    N = len(P_cam)
    t_cf, m_cf, S_cf = feature_pose_pgs(P_cam, cov_P, n_cam, normal_sd, dir_cam, angle_sd)
    # T_feat_obj = T_obj_feat⁻¹ = (R_ofᵀ, −R_ofᵀ p) for every hypothesis.
    R_of = feature_frames(n_obj, r_obj)
    q_fo = matrix_to_quat(np.swapaxes(R_of, 1, 2))
    t_fo = -np.einsum("hji,hj->hi", R_of, p_obj)
    return hypothesis_mixtures(
        t_cf[hyp_feature],
        m_cf[hyp_feature],
        S_cf[hyp_feature],
        hyp_feature,
        q_fo,
        t_fo,
        p_wrong,
        box,
        N,
        split_tolerance,
    )
