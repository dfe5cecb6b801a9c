"""Depth consistency of pose hypotheses: does the measured depth image agree with the object there?

A pose hypothesis ``T_cam_obj`` predicts where the object's surface is. Sample points ``s_j``
of the model surface (object frame) with their outward normals; under the hypothesis, a point
is *predicted visible* when it faces the camera (``n·(-p) > 0``, a convex approximation of
self-occlusion) and projects inside the image. For each such point the measured depth ``d`` at
its pixel, against its predicted depth ``z``, falls in one of three classes:

* consistent, ``|d - z| <= τ``: the surface is where the hypothesis says;
* occluded, ``d < z - τ``: something is in front (allowed: occlusion is common);
* violation, ``d > z + τ``: the camera sees *through* the place where the object should be —
  free space the hypothesis forbids.

A wrong match puts the object where the depth shows background or another object's surface
far behind it: many violations; a hypothesis hidden behind the scene has no violations but no
consistent points either. :func:`depth_log_factor` turns the fractions into a tempered log
likelihood ratio ``n_eff (a c - v)`` (``n_eff``: effective number of independent depth
observations, far fewer than the pixels since neighbouring pixels' errors are correlated);
forward reasoning adds it to each hypothesis' log weight before fusion.
"""

from __future__ import annotations

import numpy as np

from ..geometry import quat_to_matrix
from ..geometry.camera import project
from ..geometry.chart import from_chart


def component_poses(tangent: np.ndarray, mean: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation matrices ``(K,3,3)`` and translations ``(K,3)`` of component means."""
    q = from_chart(tangent, mean[:, :3])
    return quat_to_matrix(q), mean[:, 3:]


def project_surface(
    R: np.ndarray,
    t: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray,
    K: np.ndarray,
    shape: tuple[int, int],
    min_cos: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Model surface points under pose hypotheses, projected into the image.

    Parameters
    ----------
    R : (H,3,3), t : (H,3)
        Hypotheses ``T_cam_obj``.
    points, normals : (S,3)
        Model surface samples and their outward normals (object frame).
    K : (3,3)
        Camera intrinsics.
    shape : (h, w)
        Image size.
    min_cos : float
        A point faces the camera when ``cos(incidence) > min_cos`` (0: any front-facing point).

    Returns
    -------
    z : (H,S)
        Predicted depth (clamped at 1 mm, so pixels are finite).
    u, v : (H,S) int
        Rounded pixel (clipped into the image: use with ``inside``).
    front : (H,S) bool
        Facing the camera and in front of it.
    inside : (H,S) bool
        ``front`` and projecting inside the image.
    """
    h, w = shape
    p = np.einsum("hij,sj->hsi", R, points) + t[:, None, :]  # (H,S,3)
    n = np.einsum("hij,sj->hsi", R, normals)
    front = (-np.sum(n * p, axis=2) > min_cos * np.linalg.norm(p, axis=2)) & (p[..., 2] > 1e-3)
    z = np.maximum(p[..., 2], 1e-3)
    uv = np.rint(project(K, np.concatenate([p[..., :2], z[..., None]], axis=-1))).astype(np.int64)
    u, v = uv[..., 0], uv[..., 1]
    inside = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    return z, np.clip(u, 0, w - 1), np.clip(v, 0, h - 1), front, inside


def depth_agreement(
    R: np.ndarray,
    t: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray,
    K: np.ndarray,
    depth: np.ndarray,
    tol: float,
    depth_sd: np.ndarray | None = None,
    n_sd: float = 3.0,
    depth_near: np.ndarray | None = None,
    min_cos: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fractions of predicted-visible surface points that the depth contradicts / confirms.

    Parameters
    ----------
    R : (H,3,3), t : (H,3)
        Hypotheses ``T_cam_obj``.
    points, normals : (S,3)
        Model surface samples (object frame).
    K : (3,3)
        Camera intrinsics.
    depth : (h,w)
        Measured depth (m), NaN where missing.
    tol : float
        Consistency tolerance ``τ`` (m).
    depth_sd : (h,w), optional
        Standard deviation of ``depth`` (m); where given, a point's tolerance is
        ``max(τ, n_sd · sd)`` (stereo depth far away is much noisier than ``τ``).
    n_sd : float
        See ``depth_sd``.
    depth_near : (h,w), optional
        The nearest measured depth around each pixel (:func:`nearest_depth`); a violation then
        needs the camera to see through the object at *every* pixel of that window, so a
        silhouette misaligned by a few pixels (real depth-to-colour registration, GT and mesh
        errors) is not one.
    min_cos : float
        Only points seen at ``cos(incidence) > min_cos`` are checked: depth at grazing
        incidence is unreliable, and so is the prediction (a degree of rotation moves it a lot).

    Returns
    -------
    violation : (H,) float
        Violations over the predicted-visible points with a measured depth (0 when none).
    consistent : (H,) float
        Points within the tolerance of the measured depth, over the same count.
    n_observed : (H,) int
        How many predicted-visible points had a measured depth.
    """
    z, ui, vi, _, vis = project_surface(R, t, points, normals, K, depth.shape, min_cos)
    d = depth[vi, ui]
    obs = vis & np.isfinite(d) & (d > 0)
    if depth_sd is not None:
        sd = depth_sd[vi, ui]
        tol = np.maximum(tol, n_sd * np.where(np.isfinite(sd), sd, 0.0))
    d_near = d if depth_near is None else depth_near[vi, ui]
    viol = obs & (d_near > z + tol)
    cons = obs & (np.abs(d - z) <= tol)
    n_obs = obs.sum(axis=1)
    den = np.maximum(n_obs, 1)
    return viol.sum(axis=1) / den, cons.sum(axis=1) / den, n_obs


def nearest_depth(depth: np.ndarray, radius: int) -> np.ndarray:
    """Minimum measured depth in the ``(2r+1)²`` window of every pixel (NaN: no depth there)."""
    from scipy.ndimage import minimum_filter

    if radius <= 0:
        return depth
    filled = np.where(np.isfinite(depth), depth, np.inf)
    near = minimum_filter(filled, size=2 * radius + 1, mode="nearest")
    return np.where(np.isfinite(near), near, np.nan)


def depth_log_factor(
    violation: np.ndarray, n_eff: float, consistent: np.ndarray | None = None,
    support: float = 0.0,
) -> np.ndarray:  # fmt: skip
    """Tempered log likelihood ratio ``n_eff (a c - v)`` of hypotheses.

    ``v``: violation fraction (the depth shows free space where the object should be: very
    unlikely if the hypothesis is right); ``c``: consistent fraction (the depth shows a surface
    where the hypothesis puts one: more likely than under "the object is elsewhere"), weighted
    by ``a = support``. Occluded points count neither way.
    """
    out = -n_eff * np.asarray(violation, float)
    if consistent is not None and support:
        out = out + n_eff * support * np.asarray(consistent, float)
    return out
