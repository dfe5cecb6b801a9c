"""Edge features: a measured 3-D line segment -> mixture over the model edges it may be.

Edge frame E of a model edge (object frame): origin at the edge's midpoint ``m``, ``x`` along
the edge direction ``d`` (one of its two senses), ``z`` along a reference direction ``r``
perpendicular to the edge (the bisector of the two adjacent outward face normals, or one of the
face normals, see below), ``y = z × x``; so ``T_obj_edge = ([d, r×d, r], m)``.

Measurement model (camera frame), per detected segment:

* the midpoint ``M`` of the visible segment with covariance ``Σ_M`` (depth noise along the
  ray, pixel noise across it);
* the unit direction ``D`` with a tilt standard deviation ``σ_d`` (from the end-point noise
  over the segment length);
* a reference direction ``B ⟂ D`` with a standard deviation ``σ_a`` of the rotation about the
  edge axis: the bisector of the two measured face normals when both faces are seen (a crease),
  the one measured face normal at a silhouette, or, without depth normals, the direction towards
  the camera with ``σ_a`` about 45° (an edge is visible only when a face adjacent to it faces
  the camera);
* the position along the edge: a visible segment of length ``ℓ`` may be any part of a model
  edge of length ``L ≥ ℓ`` (occlusion, broken detections), so its midpoint lies anywhere within
  ``±(L − ℓ)/2`` of the model midpoint: a Gaussian with that uniform's variance
  ``(L − ℓ)²/12`` (plus a floor for the end-point noise) ALONG the edge axis.

Hypothesis ``h`` (a model edge of a compatible length class, a sense of its direction, and for
a silhouette which of its two faces is the visible one) makes ``T_cam_edge`` a PG at
``([D, B×D, B], M)`` whose body-frame rotation covariance is
``diag(tan²(σ_a/2), tan²(σ_d/2), tan²(σ_d/2))`` (rotation about ``x`` = about the edge axis) and
whose translation covariance is ``Σ_M + σ_along,h² D Dᵀ``. Composing with the exactly known
``T_edge_obj = T_obj_edge⁻¹`` (:func:`mpgpose.mpg.composition.compose_each`) gives one component
of ``T_cam_obj`` per hypothesis; hypotheses share ``1 − p_wrong`` equally and the uniform
component carries ``p_wrong`` (wrong match, or not an edge of this object).

The two senses of a model edge are the two hypotheses ``(d, r)`` and ``(−d, r)``: together they
also cover the swap of which face lies on which side of the image edge. At a silhouette the
measured side of the visible face (``side_cam``) keeps, per face, only the sense that puts the
face there: two hypotheses per model edge, like a crease.
"""

from __future__ import annotations

import numpy as np

from ..geometry import matrix_to_quat
from ..mpg.mixture import MPG, Box
from .hypotheses import hypothesis_mixtures
from .keypoint import feature_frames

__all__ = ["edge_frames", "edge_hypotheses", "edge_pose_mixtures"]


def edge_frames(d: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Rotation matrices ``[d, r×d, r]`` ``(N,3,3)``: ``x`` along ``d``, ``z`` along ``r``.

    ``r`` is made orthogonal to ``d`` first (Gram-Schmidt); both are normalized.
    """
    # keypoint.feature_frames builds [x, z×x, z] from z (normal) and x (reference direction);
    # here x must stay exactly along the edge, so orthogonalize r against d first.
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    r = r - np.sum(r * d, axis=1, keepdims=True) * d
    return feature_frames(r, d)


def edge_hypotheses(
    length_vis: np.ndarray,
    n_faces_seen: np.ndarray,
    model_p0: np.ndarray,
    model_p1: np.ndarray,
    model_na: np.ndarray,
    model_nb: np.ndarray,
    *,
    length_tolerance: float = 0.15,
    length_slack_m: float = 0.005,
) -> dict:
    """Enumerate the model-edge hypotheses of ``N`` measured segments.

    A model edge of length ``L`` is compatible with a visible length ``ℓ`` when
    ``ℓ <= L (1 + length_tolerance) + length_slack_m`` (a visible segment is at most as long as
    its edge, up to measurement error). Each compatible edge gives both senses of its direction;
    a feature seen on one face only (``n_faces_seen == 1``: a silhouette) gives, per sense, one
    hypothesis per face (the visible face is ``normal_a`` or ``normal_b``), with that face's
    normal as reference direction; otherwise the reference is the normalized bisector
    ``normal_a + normal_b``.

    Parameters
    ----------
    length_vis : (N,)
        Visible 3-D lengths (m).
    n_faces_seen : (N,) int
        2 (crease: both faces measured), 1 (silhouette: one face), 0 (no depth normal).
    model_p0, model_p1, model_na, model_nb : (E,3)
        Model edges (object frame): end points and outward normals of the adjacent faces.

    Returns
    -------
    dict of arrays over hypotheses ``H``: ``feature (H,)``, ``edge (H,)``, ``sign (H,)``
    (+1: ``p0 → p1``), ``face (H,)`` (0 bisector, 1 face a, 2 face b), ``mid_obj (H,3)``,
    ``dir_obj (H,3)``, ``ref_obj (H,3)``, ``into_obj (H,3)`` (for a visible face: unit vector
    in it, ⟂ the edge, from the edge into the face; zeros otherwise), ``length (H,)`` (model
    edge length).
    """
    L = np.linalg.norm(model_p1 - model_p0, axis=1)
    ok = length_vis[:, None] <= L[None] * (1 + length_tolerance) + length_slack_m  # (N,E)
    f_idx, e_idx = np.nonzero(ok)
    # senses: (+1, -1); faces: bisector for creases / no normal, (a, b) for silhouettes
    one_face = n_faces_seen[f_idx] == 1
    n_face_opts = np.where(one_face, 2, 1)
    reps = 2 * n_face_opts
    feat = np.repeat(f_idx, reps)
    edge = np.repeat(e_idx, reps)
    k = np.arange(reps.sum()) - np.repeat(np.cumsum(reps) - reps, reps)  # 0..reps-1 per pair
    nfo = np.repeat(n_face_opts, reps)
    sign = np.where(k % 2 == 0, 1.0, -1.0)
    face = np.where(nfo == 2, 1 + k // 2, 0)
    d = (model_p1 - model_p0) / np.maximum(L[:, None], 1e-12)
    bis = model_na + model_nb
    bis /= np.maximum(np.linalg.norm(bis, axis=1, keepdims=True), 1e-12)
    na, nb = model_na[edge], model_nb[edge]
    ref = np.where((face == 1)[:, None], na, np.where((face == 2)[:, None], nb, bis[edge]))
    # direction from the edge into the visible face: away from the other face's normal
    other = np.where((face == 1)[:, None], nb, na)
    into = -(other - np.sum(other * ref, axis=1, keepdims=True) * ref)
    into /= np.maximum(np.linalg.norm(into, axis=1, keepdims=True), 1e-12)
    into = np.where((face == 0)[:, None], 0.0, into)
    return {
        "feature": feat, "edge": edge, "sign": sign, "face": face,
        "mid_obj": 0.5 * (model_p0[edge] + model_p1[edge]), "dir_obj": sign[:, None] * d[edge],
        "ref_obj": ref, "into_obj": into, "length": L[edge],
    }  # fmt: skip


def edge_pose_mixtures(
    mid_cam: np.ndarray,
    cov_mid: np.ndarray,
    dir_cam: np.ndarray,
    dir_sd: np.ndarray,
    ref_cam: np.ndarray,
    axis_sd: np.ndarray,
    length_vis: np.ndarray,
    hyp: dict,
    p_wrong: np.ndarray,
    box: Box,
    *,
    side_cam: np.ndarray | None = None,
    along_sd_min_m: float = 0.003,
    split_tolerance: float = 1e9,
) -> list[MPG]:
    """Object-pose mixtures ``T_cam_obj`` of ``N`` measured 3-D segments (module docstring).

    Parameters
    ----------
    mid_cam : (N,3)
        Midpoints of the visible segments (camera frame, m).
    cov_mid : (N,3,3)
        Their covariances (m²), without the along-edge position uncertainty (added here).
    dir_cam : (N,3)
        Unit directions (either sense: both are hypotheses).
    dir_sd : (N,)
        Tilt standard deviation of the direction (rad).
    ref_cam : (N,3)
        Reference direction ⟂ ``dir_cam`` (camera frame): measured face-normal bisector, the one
        measured face normal, or the direction towards the camera.
    axis_sd : (N,)
        Standard deviation of the rotation about the edge axis (rad).
    length_vis : (N,)
        Visible lengths (m).
    hyp
        :func:`edge_hypotheses` of these features.
    p_wrong : (N,)
        Weight of each feature's uniform component.
    box
        Translation box of the uniform components.
    side_cam : (N,3), optional
        For a silhouette: unit vector ⟂ the segment pointing from it into the visible face
        (camera frame; zeros: no constraint). A one-face hypothesis whose face would lie on the
        other side of the edge is dropped (it keeps one sense of the direction per face).
    along_sd_min_m
        Floor of the along-edge standard deviation (end-point noise).
    split_tolerance
        Passed to :func:`~mpgpose.mpg.composition.compose_each`.

    Returns
    -------
    list of MPG
        One mixture per feature; a feature with no compatible model edge is the uniform alone.
    """
    N = len(mid_cam)
    D = dir_cam / np.linalg.norm(dir_cam, axis=1, keepdims=True)
    if side_cam is not None and len(hyp["feature"]):
        f = hyp["feature"]
        R_ce = edge_frames(D[f], ref_cam[f])
        R_oe = edge_frames(hyp["dir_obj"], hyp["ref_obj"])
        # R_cam_obj = R_ce R_oeᵀ maps the object's into-face direction into the camera
        into_cam = np.einsum("hij,hkj,hk->hi", R_ce, R_oe, hyp["into_obj"])
        ok = np.sum(into_cam * side_cam[f], axis=1) >= 0.0  # zeros on either side: kept
        hyp = {k: v[ok] for k, v in hyp.items()}
    f = hyp["feature"]
    H = len(f)
    R_ce = edge_frames(D[f], ref_cam[f])  # (H,3,3), columns [D, B×D, B]
    q_ce = matrix_to_quat(R_ce)
    mean = np.concatenate([np.zeros((H, 3)), mid_cam[f]], axis=1)
    cov = np.zeros((H, 6, 6))
    cov[:, 0, 0] = np.tan(0.5 * axis_sd[f]) ** 2
    cov[:, 1, 1] = cov[:, 2, 2] = np.tan(0.5 * dir_sd[f]) ** 2
    along_var = (np.maximum(hyp["length"] - length_vis[f], 0.0) ** 2 / 12.0) + along_sd_min_m**2
    cov[:, 3:, 3:] = cov_mid[f] + along_var[:, None, None] * D[f][:, :, None] * D[f][:, None, :]
    # T_edge_obj = T_obj_edge⁻¹ = (R_oeᵀ, −R_oeᵀ m)
    R_oe = edge_frames(hyp["dir_obj"], hyp["ref_obj"])
    q_eo = matrix_to_quat(np.swapaxes(R_oe, 1, 2))
    t_eo = -np.einsum("hji,hj->hi", R_oe, hyp["mid_obj"])
    return hypothesis_mixtures(q_ce, mean, cov, f, q_eo, t_eo, p_wrong, box, N, split_tolerance)
