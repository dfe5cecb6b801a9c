"""Oriented surface points from depth: a measured point with its normal -> object-pose MPG.

A scene oriented point ``(P, n)`` (camera frame: position from the depth, normal towards the
camera) matched to a model oriented point ``(p, m)`` (object frame: surface point, outward
normal) fixes the object pose up to the rotation ``φ`` about the normal:

    T_cam_obj(φ) = T_cam_feat(φ) ∘ T_feat_obj,
    T_cam_feat(φ) = ([e1, e2, n] R_z(φ), P),   T_obj_feat = ([f1, f2, m], p)

with ``(e1, e2)``, ``(f1, f2)`` any right-handed bases of the tangent planes
(:func:`tangent_basis`). The unknown ``φ`` is covered by a **ring** of ``K`` components at
``φ_k = 2πk/K``, each a feature-pose PG with rotation covariance (Gibbs chart, feature body
frame) ``diag(tan²(σ_n/2), tan²(σ_n/2), tan²(σ_φ/2))``, ``σ_φ = ring_sd_frac · 2π/K`` so that
neighbours overlap and the ring's marginal over ``φ`` is nearly flat, and the point covariance
``Σ_P``. Composition with the exactly known ``T_feat_obj`` is
:func:`mpgpose.sensors.keypoint.object_pose_mixtures` (the same construction as a SIFT keypoint,
whose reference direction is here swept around the normal instead of measured).

A **pair** of scene oriented points ``(P1, n1), (P2, n2)`` matched to ``(p1, m1), (p2, m2)``
pins ``φ``: the reference direction is the connecting line projected onto the tangent plane of
the first point, ``x = (P2 − P1)⊥n1`` (model side ``(p2 − p1)⊥m1``); its angular sd is
``atan(σ_⊥ / |d⊥|)`` with ``σ_⊥`` the combined lateral position sd of both points.

Every feature mixture carries a uniform component of weight ``p_wrong`` for a wrong match.
Pure NumPy (no Open3D/OpenCV): the engine layers stay free of perception libraries.
"""

from __future__ import annotations

import numpy as np

from ..mpg.mixture import MPG, Box
from .keypoint import object_pose_mixtures

__all__ = ["pair_mixtures", "point_covariance", "ring_mixtures", "tangent_basis"]


def tangent_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A deterministic right-handed tangent basis ``(e1, e2)``, each ``(N,3)``, of normals ``n``.

    ``e1`` is the axis least aligned with ``n`` made orthogonal to it; ``e2 = n × e1``.
    """
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    axis = np.eye(3)[np.argmin(np.abs(n), axis=1)]
    e1 = axis - np.sum(axis * n, axis=1, keepdims=True) * n
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(n, e1)


def point_covariance(n: np.ndarray, sd_normal: np.ndarray, sd_tangent: np.ndarray) -> np.ndarray:
    """Covariances ``(N,3,3)``: ``sd_normal²`` along ``n (N,3)``, ``sd_tangent²`` across it.

    The position of a scene oriented point is known well along its normal (depth noise) and
    poorly across it (which model point it is, within the sampling spacing): a
    point-to-plane-like model.
    """
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    nn = n[:, :, None] * n[:, None, :]
    sn = np.asarray(sd_normal, float).reshape(-1, 1, 1) ** 2
    st = np.asarray(sd_tangent, float).reshape(-1, 1, 1) ** 2
    return sn * nn + st * (np.eye(3)[None] - nn)


def ring_mixtures(
    P_cam: np.ndarray,
    cov_P: np.ndarray,
    n_cam: np.ndarray,
    normal_sd: np.ndarray,
    hyp_feature: np.ndarray,
    p_obj: np.ndarray,
    n_obj: np.ndarray,
    p_wrong: np.ndarray,
    box: Box,
    n_ring: int = 12,
    ring_sd_frac: float = 0.5,
    split_tolerance: float = 1e9,
) -> list[MPG]:
    """Object-pose ring mixtures ``T_cam_obj`` of ``N`` matched scene oriented points.

    Parameters
    ----------
    P_cam : (N,3)
        Measured points (camera frame, m).
    cov_P : (N,3,3)
        Their covariances (m²), e.g. :func:`point_covariance`.
    n_cam : (N,3)
        Measured unit normals (camera frame, towards the camera).
    normal_sd : (N,)
        Tilt sd of the normals (rad).
    hyp_feature : (H,)
        For each model hypothesis, the measured point it explains (a point matched to several
        model points has several hypotheses; they share ``1 - p_wrong`` equally).
    p_obj, n_obj : (H,3)
        Model point and outward unit normal of each hypothesis (object frame).
    p_wrong : (N,)
        Weight of each mixture's uniform component.
    box
        Translation box of the uniform component (camera frame).
    n_ring : int
        Components per hypothesis around the normal (spacing ``2π / n_ring``).
    ring_sd_frac : float
        Rotation sd about the normal as a fraction of the spacing.
    split_tolerance : float
        Passed to :func:`~mpgpose.mpg.composition.compose_each`.

    Returns
    -------
    list of MPG
        One mixture per measured point, ``H_f · n_ring`` components + uniform.
    """
    hyp_feature = np.asarray(hyp_feature, int)
    H = len(hyp_feature)
    K = int(n_ring)
    phi = 2.0 * np.pi * np.arange(K) / K
    f1, f2 = tangent_basis(n_obj)
    # model-side reference direction swept around the normal: r_k = cos φ_k f1 − sin φ_k f2
    r_obj = np.cos(phi)[None, :, None] * f1[:, None, :] - np.sin(phi)[None, :, None] * f2[:, None]
    e1, _ = tangent_basis(n_cam)
    spacing = 2.0 * np.pi / K
    N = len(P_cam)
    return object_pose_mixtures(
        P_cam, cov_P, n_cam, np.asarray(normal_sd, float), e1,
        np.full(N, ring_sd_frac * spacing), np.repeat(hyp_feature, K),
        np.repeat(p_obj, K, axis=0), np.repeat(n_obj, K, axis=0), r_obj.reshape(H * K, 3),
        np.asarray(p_wrong, float), box, split_tolerance,
    )  # fmt: skip


def pair_mixtures(
    P1_cam: np.ndarray,
    cov1: np.ndarray,
    n1_cam: np.ndarray,
    P2_cam: np.ndarray,
    cov2: np.ndarray,
    normal_sd: np.ndarray,
    p1_obj: np.ndarray,
    n1_obj: np.ndarray,
    p2_obj: np.ndarray,
    p_wrong: np.ndarray,
    box: Box,
    min_angle_sd: float = np.deg2rad(2.0),
    split_tolerance: float = 1e9,
    hyp_pair: np.ndarray | None = None,
) -> list[MPG]:
    """Object-pose mixtures of ``N`` matched pairs of oriented points (rotation pinned).

    The feature frame sits at the first point: ``z = n1``, ``x`` along ``(P2 − P1)`` projected
    onto the tangent plane (model side likewise), so each pair gives one PG component (+ the
    uniform component).

    Parameters
    ----------
    P1_cam, P2_cam : (N,3)
        The two measured points (camera frame, m); ``cov1, cov2 (N,3,3)`` their covariances.
    n1_cam : (N,3)
        Normal at the first point (camera frame); ``normal_sd (N,)`` its tilt sd (rad).
    p1_obj, n1_obj, p2_obj : (H,3)
        The matched model points and first normal (object frame), one row per hypothesis.
    p_wrong : (N,)
        Weight of each mixture's uniform component.
    box
        Translation box of the uniform component.
    min_angle_sd : float
        Floor of the rotation sd about the normal (rad).
    hyp_pair : (H,) int, optional
        The pair each model hypothesis explains (default: one hypothesis per pair, ``H = N``);
        a pair's hypotheses share ``1 - p_wrong`` equally, one component each.

    Returns
    -------
    list of MPG
        One mixture per pair.
    """
    n1 = n1_cam / np.linalg.norm(n1_cam, axis=1, keepdims=True)
    d = P2_cam - P1_cam
    d_perp = d - np.sum(d * n1, axis=1, keepdims=True) * n1
    L = np.linalg.norm(d_perp, axis=1)
    # lateral sd of the second point relative to the first (largest eigenvalues bound it)
    s_lat = np.sqrt(np.linalg.eigvalsh(cov1)[:, -1] + np.linalg.eigvalsh(cov2)[:, -1])
    angle_sd = np.maximum(np.arctan2(s_lat, np.maximum(L, 1e-9)), min_angle_sd)
    m1 = n1_obj / np.linalg.norm(n1_obj, axis=1, keepdims=True)
    dm = p2_obj - p1_obj
    r_obj = dm - np.sum(dm * m1, axis=1, keepdims=True) * m1
    N = len(P1_cam)
    hyp = np.arange(N) if hyp_pair is None else np.asarray(hyp_pair, int)
    return object_pose_mixtures(
        P1_cam, cov1, n1, np.asarray(normal_sd, float), d_perp, angle_sd, hyp,
        p1_obj, m1, r_obj, np.asarray(p_wrong, float), box, split_tolerance,
    )  # fmt: skip
