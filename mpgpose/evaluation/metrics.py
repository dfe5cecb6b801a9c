"""Pose-error metrics: rotation/translation error, ADD, ADD-S, ADD(-S), and BOP's MSSD and MSPD.

Conventions (DESIGN §1): a pose ``(R, t)`` maps object to camera coordinates,
``p_cam = R p_obj + t``; lengths are **metres** in and out of every function here (the report
converts to mm); angles in degrees where the name says so; image errors in pixels.

BOP definitions (Hodaň et al., BOP challenge 2019+; ``bop_toolkit_lib.pose_error``)::

    MSSD(P̂, P̄) = min_{S ∈ S_M} max_{x ∈ V_M} ‖ P̂ x − P̄ S x ‖₂                  (metres)
    MSPD(P̂, P̄) = min_{S ∈ S_M} max_{x ∈ V_M} ‖ proj(P̂ x) − proj(P̄ S x) ‖₂      (pixels)

with ``S_M`` the model's symmetry transformations (identity, the discrete ones from
``models_info.json``, and the continuous ones discretized as in
``bop_toolkit_lib.misc.get_symmetry_transformations``: ``ceil(π / max_sym_disc_step)`` rotations
per continuous axis, default step 0.01, i.e. 315 rotations), and ``V_M`` the model vertices.
An estimate is correct at threshold θ if its error is **strictly below** θ; BOP thresholds are
θ_MSSD ∈ {0.05, 0.10, …, 0.50} × diameter and θ_MSPD ∈ {5, 10, …, 50} px × 640 / image width.
The average recall AR is the mean of the recalls over the ten thresholds.

Model points
------------
ADD and ADD-S run on **all** unique vertices (:attr:`ModelPoints.vertices`), as
``bop_toolkit_lib.pose_error.add`` / ``adi``; ADD-S's nearest-neighbour search uses a KD-tree
over the object-frame vertices, built once per model (an estimated point's distance to the
nearest GT point is unchanged by moving both into the object frame). A subset biases ADD-S
upwards, the nearest neighbour in a sparser set being further away: with the former 2000-point
subset, +0.39 to +0.95 mm (+20 % to +49 %) on the eight LM-O meshes at 1° / 2 mm errors
(measured, docs/evaluation.md).

MSSD and MSPD (maxima) run on a deterministic subset (:func:`model_points`): a fixed-seed random
subset of at most ``max_points`` (default 2000) vertices, **plus** the vertices of the convex
hull. ``‖A x + b‖`` is convex in ``x``, so its maximum over the mesh is attained at a hull
vertex: with the hull included MSSD is exact (equal to using all vertices); MSPD (a perspective
projection, not convex) is exact up to the sub-pixel differences that this can miss.

ADD(-S) (:func:`add_or_adds`) is ADD-S for objects with a symmetry in ``models_info.json``
(discrete or continuous) and ADD otherwise, the usual combined metric (Hinterstoisser et al.
2012; Xiang et al. 2018).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import quat_from_axis_angle, quat_to_matrix
from ..io.bop import ModelInfo

#: BOP 2019+ MSSD thresholds, as fractions of the object diameter.
MSSD_THRESHOLDS = np.round(np.arange(0.05, 0.501, 0.05), 2)
#: BOP 2019+ MSPD thresholds in pixels for a 640-pixel-wide image (scaled by 640 / width).
MSPD_THRESHOLDS_PX = np.arange(5.0, 50.01, 5.0)
#: Default discretization step of continuous symmetries (fraction of the diameter), as BOP.
MAX_SYM_DISC_STEP = 0.01


# ---------------------------------------------------------------------- model points
@dataclass(frozen=True)
class ModelPoints:
    """Points of one object model used by the metrics (object frame, metres).

    Attributes
    ----------
    pts : (n, 3)
        Deterministic random subset of the vertices (at most ``max_points``).
    extreme : (m, 3)
        ``pts`` plus the convex-hull vertices: MSSD and MSPD (maxima).
    diameter : float
        Object diameter (metres), from ``models_info`` when given, else from the vertices.
    vertices : (V, 3)
        All unique vertices: ADD, ADD-S.
    tree : scipy.spatial.cKDTree
        KD-tree over ``vertices`` (object frame), for ADD-S.
    """

    pts: np.ndarray
    extreme: np.ndarray
    diameter: float
    vertices: np.ndarray
    tree: object


def model_points(
    vertices: np.ndarray, max_points: int = 2000, seed: int = 0, diameter: float | None = None
) -> ModelPoints:
    """Deterministic metric points of a mesh: all unique vertices, a seeded subset plus the
    convex-hull vertices.

    Parameters
    ----------
    vertices : (V, 3)
        Mesh vertices ``p_obj`` (metres).
    max_points : int
        Size cap of the random subset (all vertices when ``V <= max_points``).
    seed : int
        Seed of the subset (fixed, so every run and method uses the same points).
    diameter : float, optional
        Object diameter (metres); computed from the hull vertices when omitted.
    """
    v = np.asarray(vertices, dtype=float).reshape(-1, 3)
    v = np.unique(v, axis=0)
    if len(v) > max_points:
        idx = np.sort(np.random.default_rng(seed).choice(len(v), max_points, replace=False))
        pts = v[idx]
    else:
        pts = v
    try:
        from scipy.spatial import ConvexHull

        hull = v[ConvexHull(v).vertices]
    except Exception:  # degenerate (flat) point sets: no 3-D hull, keep all vertices
        hull = v
    extreme = np.unique(np.concatenate([pts, hull]), axis=0)
    if diameter is None:
        d = hull[:, None, :] - hull[None, :, :]
        diameter = float(np.sqrt(np.max(np.einsum("ijk,ijk->ij", d, d))))
    from scipy.spatial import cKDTree

    return ModelPoints(pts, extreme, float(diameter), v, cKDTree(v))


# ---------------------------------------------------------------------- symmetries
def symmetry_transformations(
    info: ModelInfo | None, max_sym_disc_step: float = MAX_SYM_DISC_STEP
) -> tuple[np.ndarray, np.ndarray]:
    """Symmetry transformations ``T_obj_obj`` of a model, as BOP's ``get_symmetry_transformations``.

    The set is {identity} ∪ discrete symmetries, each composed with every discretized continuous
    rotation: for a continuous symmetry (axis ``a``, offset ``o``) there are
    ``n = ceil(π / max_sym_disc_step)`` rotations ``R_i`` by ``i·2π/n`` about ``a`` through ``o``
    (``t_i = o − R_i o``); combined ``R = R_c R_d``, ``t = R_c t_d + t_c``.

    Parameters
    ----------
    info : ModelInfo or None
        ``symmetries_discrete`` ((4,4) with translation in metres) and
        ``symmetries_continuous`` ({"axis", "offset" (m)}); ``None``: identity only.
    max_sym_disc_step : float
        Largest step, as a fraction of the diameter, that the vertex furthest from the axis
        travels between consecutive rotations (BOP default 0.01).

    Returns
    -------
    R_sym : (S, 3, 3)
        Rotations; ``R_sym[0]`` is the identity.
    t_sym : (S, 3)
        Translations (metres), object frame.
    """
    Rd = [np.eye(3)]
    td = [np.zeros(3)]
    if info is not None:
        for T in info.symmetries_discrete:
            T = np.asarray(T, dtype=float)
            Rd.append(T[:3, :3])
            td.append(T[:3, 3])
    Rd, td = np.stack(Rd), np.stack(td)
    if info is None or not info.symmetries_continuous:
        return Rd, td
    Rc, tc = [], []
    n = int(np.ceil(np.pi / max_sym_disc_step))
    angles = np.arange(n) * (2.0 * np.pi / n)
    for sym in info.symmetries_continuous:
        R = quat_to_matrix(quat_from_axis_angle(np.asarray(sym["axis"], dtype=float), angles))
        o = np.asarray(sym["offset"], dtype=float)
        Rc.append(R)
        tc.append(o[None] - R @ o)
    Rc, tc = np.concatenate(Rc), np.concatenate(tc)
    # Every discrete one composed with every continuous one (discrete-major, as BOP).
    R = np.einsum("cij,djk->dcik", Rc, Rd).reshape(-1, 3, 3)
    t = (np.einsum("cij,dj->dci", Rc, td) + tc[None]).reshape(-1, 3)
    return R, t


# ---------------------------------------------------------------------- basic errors
def rotation_error_deg(R_est: np.ndarray, R_gt: np.ndarray) -> np.ndarray:
    """Geodesic angle θ (degrees, [0, 180]) of ``R_estᵀ R_gt``; ``(..., 3, 3)`` broadcast.

    Computed as ``θ = 2 arcsin(‖R_est − R_gt‖_F / (2√2))`` (equal to
    ``arccos((trace(R_estᵀ R_gt) − 1) / 2)`` for rotations, but accurate near 0 too).
    """
    R_est = np.asarray(R_est, dtype=float)
    R_gt = np.asarray(R_gt, dtype=float)
    f = np.linalg.norm(R_est - R_gt, axis=(-2, -1)) / (2.0 * np.sqrt(2.0))
    return np.degrees(2.0 * np.arcsin(np.clip(f, 0.0, 1.0)))


def translation_error(t_est: np.ndarray, t_gt: np.ndarray) -> np.ndarray:
    """Euclidean distance (metres) of translations ``(..., 3)`` (camera frame)."""
    return np.linalg.norm(np.asarray(t_est, float) - np.asarray(t_gt, float), axis=-1)


def transform_points(R: np.ndarray, t: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``R p + t`` for ``pts (n, 3)``; ``R (..., 3, 3)``, ``t (..., 3)`` -> ``(..., n, 3)``."""
    return np.einsum("...ij,nj->...ni", R, pts) + np.asarray(t, float)[..., None, :]


def project(K: np.ndarray, p_cam: np.ndarray) -> np.ndarray:
    """Pinhole projection ``(..., 3)`` camera points -> ``(..., 2)`` pixels (OpenCV axes)."""
    p = np.einsum("ij,...j->...i", np.asarray(K, float), p_cam)
    return p[..., :2] / p[..., 2:3]


def add(R_est, t_est, R_gt, t_gt, pts: np.ndarray) -> float:
    """ADD: mean distance (metres) of the model points under the two poses.

    ``ADD = mean_x ‖(R̂ x + t̂) − (R̄ x + t̄)‖``, ``pts (n, 3)`` object frame.
    """
    d = transform_points(R_est, t_est, pts) - transform_points(R_gt, t_gt, pts)
    return float(np.mean(np.linalg.norm(d, axis=-1)))


def adds(R_est, t_est, R_gt, t_gt, pts: np.ndarray, tree=None) -> float:
    """ADD-S (BOP's ``adi``): mean over GT points of the distance to the closest estimated point.

    ``ADD-S = mean_{x1} min_{x2} ‖(R̄ x1 + t̄) − (R̂ x2 + t̂)‖`` (metres) over the model points
    ``pts (n, 3)`` (object frame; pass all unique vertices, :attr:`ModelPoints.vertices`); always
    ``≤ ADD``. Computed in the object frame of the estimate,
    ``min_{x2} ‖R̂ᵀ(R̄ x1 + t̄ − t̂) − x2‖`` (a rigid motion keeps distances), so a KD-tree over
    ``pts`` serves every pose pair.

    Parameters
    ----------
    tree : scipy.spatial.cKDTree, optional
        KD-tree over exactly ``pts`` (:attr:`ModelPoints.tree`); built here when omitted.
    """
    pts = np.asarray(pts, dtype=float)
    if tree is None:
        from scipy.spatial import cKDTree

        tree = cKDTree(pts)
    R_est = np.asarray(R_est, dtype=float)
    g = transform_points(R_gt, t_gt, pts) - np.asarray(t_est, float)  # (n,3) camera frame - t̂
    d, _ = tree.query(g @ R_est, k=1)  # rows R̂ᵀ g
    return float(np.mean(d))


def add_or_adds(R_est, t_est, R_gt, t_gt, pts: np.ndarray, symmetric: bool, tree=None) -> float:
    """ADD(-S) (metres): :func:`adds` when the object has symmetries, else :func:`add`."""
    if symmetric:
        return adds(R_est, t_est, R_gt, t_gt, pts, tree)
    return add(R_est, t_est, R_gt, t_gt, pts)


def _sym_gt(R_gt, t_gt, R_sym, t_sym) -> tuple[np.ndarray, np.ndarray]:
    """GT poses composed with the symmetries: ``(R̄ R_s, R̄ t_s + t̄)`` -> ``(S,3,3), (S,3)``."""
    R_gt = np.asarray(R_gt, float)
    t_gt = np.asarray(t_gt, float)
    return R_gt[None] @ R_sym, t_sym @ R_gt.T + t_gt[None]


def mssd(R_est, t_est, R_gt, t_gt, pts: np.ndarray, R_sym=None, t_sym=None) -> float:
    """Maximum Symmetry-aware Surface Distance (metres), BOP 2019+.

    Parameters
    ----------
    R_est, t_est : (3, 3), (3,)
        Estimated ``T_cam_obj`` (metres).
    R_gt, t_gt : (3, 3), (3,)
        Ground truth ``T_cam_obj``.
    pts : (n, 3)
        Model points (object frame, metres); use :attr:`ModelPoints.extreme`.
    R_sym, t_sym : (S, 3, 3), (S, 3), optional
        Symmetries from :func:`symmetry_transformations` (identity only when omitted).
    """
    if R_sym is None:
        R_sym, t_sym = np.eye(3)[None], np.zeros((1, 3))
    e = transform_points(R_est, t_est, pts)  # (n,3)
    Rs, ts = _sym_gt(R_gt, t_gt, R_sym, t_sym)
    best = np.inf
    for s in range(0, len(Rs), 64):  # chunks over symmetries bound memory; points vectorized
        g = transform_points(Rs[s : s + 64], ts[s : s + 64], pts)  # (c,n,3)
        best = min(best, float(np.min(np.max(np.linalg.norm(g - e[None], axis=-1), axis=1))))
    return best


def mspd(R_est, t_est, R_gt, t_gt, K, pts: np.ndarray, R_sym=None, t_sym=None) -> float:
    """Maximum Symmetry-aware Projection Distance (pixels), BOP 2019+.

    Same arguments as :func:`mssd` plus ``K (3, 3)`` (pixels). Points behind the camera make
    the projection meaningless: they are not filtered (as in BOP).
    """
    if R_sym is None:
        R_sym, t_sym = np.eye(3)[None], np.zeros((1, 3))
    e = project(K, transform_points(R_est, t_est, pts))
    Rs, ts = _sym_gt(R_gt, t_gt, R_sym, t_sym)
    best = np.inf
    for s in range(0, len(Rs), 64):
        g = project(K, transform_points(Rs[s : s + 64], ts[s : s + 64], pts))
        best = min(best, float(np.min(np.max(np.linalg.norm(g - e[None], axis=-1), axis=1))))
    return best


def symmetric_rotation_error_deg(R_est, R_gt, R_sym) -> float:
    """Smallest geodesic angle (degrees) between ``R_est`` and any ``R_gt R_s``."""
    return float(
        np.min(rotation_error_deg(np.asarray(R_est)[None], np.asarray(R_gt)[None] @ R_sym))
    )


# ---------------------------------------------------------------------- recalls
def mssd_thresholds(diameter: float) -> np.ndarray:
    """BOP MSSD thresholds (metres): ``[0.05, …, 0.5] × diameter``."""
    return MSSD_THRESHOLDS * float(diameter)


def mspd_thresholds(image_width: float) -> np.ndarray:
    """BOP MSPD thresholds (pixels): ``[5, …, 50] × 640 / image_width``."""
    return MSPD_THRESHOLDS_PX * (640.0 / float(image_width))


def recalls(errors: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """Fraction of errors strictly below each threshold; NaN errors (no estimate) count as wrong.

    Parameters
    ----------
    errors : (n,)
        One error per ground-truth instance (NaN where nothing was estimated).
    thresholds : (m,) or (n, m)
        Thresholds, shared or per instance (e.g. per-object diameters).

    Returns
    -------
    (m,) recall per threshold (NaN when ``n == 0``).
    """
    e = np.asarray(errors, dtype=float).reshape(-1)
    th = np.asarray(thresholds, dtype=float)
    if e.size == 0:
        return np.full(th.shape[-1], np.nan)
    th = np.broadcast_to(th, (e.size, th.shape[-1]))
    with np.errstate(invalid="ignore"):
        ok = np.where(np.isfinite(e)[:, None], e[:, None] < th, False)
    return ok.mean(axis=0)


__all__ = [
    "MAX_SYM_DISC_STEP",
    "MSPD_THRESHOLDS_PX",
    "MSSD_THRESHOLDS",
    "ModelPoints",
    "add",
    "add_or_adds",
    "adds",
    "model_points",
    "mspd",
    "mspd_thresholds",
    "mssd",
    "mssd_thresholds",
    "project",
    "recalls",
    "rotation_error_deg",
    "symmetric_rotation_error_deg",
    "symmetry_transformations",
    "transform_points",
    "translation_error",
]
