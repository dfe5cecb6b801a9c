"""Baseline pose estimators run on the same matches as mpgpose (``obj_*.matches.npz``).

- ``pnp``: OpenCV ``solvePnPRansac`` (EPnP minimal solver, reprojection threshold in pixels)
  on ``(p_obj, uv)``, then ``solvePnPRefineLM`` on its inliers. OpenCV's RANSAC draws from
  OpenCV's own generator; it is seeded with ``cv2.setRNGSeed`` from the given
  ``numpy.random.Generator``, so results are reproducible.
- ``kabsch_icp``: 3-D/3-D RANSAC on ``(p_obj, p_cam)`` (rows with depth only): minimal samples of
  3 correspondences drawn from a seeded ``numpy.random.Generator``, a batched Kabsch/Umeyama
  solve (rotation + translation, no scale), inliers within ``inlier_m`` metres, refit on the
  best inlier set; then Open3D ICP. ICP registers **scene points** to the **model surface**:
  the source is the frame's depth points inside the object's region (pixels inside the box of
  the model projected with the RANSAC pose, widened by ``margin_px``, whose back-projected points
  lie within ``0.6 × diameter`` of the predicted object centre), the target is
  ``n_surface`` area-weighted samples of the mesh with their face normals, so point-to-plane
  ICP uses exact model normals. When no depth image is available (e.g. stereo-only datasets) the
  source is the matched ``p_cam`` inliers instead (``icp_source = "matches"`` in the result).

Poses are ``T_cam_obj`` (``p_cam = R p_obj + t``, metres). Each result carries its wall-clock
time (``time.perf_counter``) for the estimation itself (file reading excluded).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..geometry.camera import back_project, project
from ..geometry.surface import sample_surface
from ..perception.geometric import icp_refine


# ---------------------------------------------------------------------- matches
@dataclass
class Matches:
    """Feature matches of one object in one frame (see docs/outputs.md).

    Attributes
    ----------
    uv : (n, 2)
        Pixel coordinates in the image.
    p_obj : (n, 3)
        Matched model points, object frame (metres).
    p_cam : (n, 3)
        Camera-frame points from depth/stereo (metres), NaN where missing.
    K : (3, 3)
        Camera matrix (pixels).
    kind : (n,) int
        0 SIFT, 1 edge midpoint, 2 oriented point (zeros when the file has none).
    """

    uv: np.ndarray
    p_obj: np.ndarray
    p_cam: np.ndarray
    K: np.ndarray
    kind: np.ndarray


def load_matches(path: str | Path) -> Matches:
    """Read ``obj_*.matches.npz`` (keys ``uv``, ``p_obj``, ``p_cam``, ``K``, optional ``kind``).

    Raises
    ------
    InputError
        Missing file or key, or inconsistent shapes (naming the file and key).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("matches file not found", file=str(path))
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: np.asarray(z[k]) for k in z.files}
    except Exception as exc:  # zip/format errors from numpy
        raise InputError(f"cannot read npz: {exc}", file=str(path)) from None
    for k in ("uv", "p_obj", "p_cam", "K"):
        if k not in data:
            raise InputError("missing array", file=str(path), field=k)
    uv = data["uv"].astype(float).reshape(-1, 2)
    n = len(uv)
    p_obj = data["p_obj"].astype(float)
    p_cam = data["p_cam"].astype(float)
    K = data["K"].astype(float)
    for k, a, shape in (("p_obj", p_obj, (n, 3)), ("p_cam", p_cam, (n, 3)), ("K", K, (3, 3))):
        if a.shape != shape:
            raise InputError(f"expected shape {shape}, got {a.shape}", file=str(path), field=k)
    kind = data.get("kind", np.zeros(n, dtype=np.int64)).reshape(-1)
    if kind.shape != (n,):
        raise InputError(f"expected shape ({n},), got {kind.shape}", file=str(path), field="kind")
    return Matches(uv, p_obj, p_cam, K, kind.astype(np.int64))


@dataclass
class BaselineResult:
    """Outcome of one baseline on one object in one frame.

    ``R (3,3)``, ``t (3,)`` metres: ``T_cam_obj`` (NaN when ``success`` is False);
    ``inliers (n,)`` bool over the input matches; ``time_s`` wall clock; ``info`` diagnostics.
    """

    success: bool
    R: np.ndarray
    t: np.ndarray
    inliers: np.ndarray
    time_s: float
    info: dict = field(default_factory=dict)


def _failed(n: int, t0: float, reason: str) -> BaselineResult:
    return BaselineResult(
        False,
        np.full((3, 3), np.nan),
        np.full(3, np.nan),
        np.zeros(n, bool),
        time.perf_counter() - t0,
        {"reason": reason},
    )


# ---------------------------------------------------------------------- PnP
def pnp_ransac(
    uv: np.ndarray,
    p_obj: np.ndarray,
    K: np.ndarray,
    rng: np.random.Generator,
    reproj_px: float = 4.0,
    iterations: int = 1000,
    confidence: float = 0.999,
) -> BaselineResult:
    """OpenCV ``solvePnPRansac`` (EPnP) then ``solvePnPRefineLM`` on the inliers.

    Parameters
    ----------
    uv : (n, 2)
        Pixels. ``p_obj (n, 3)``: model points (object frame, metres). ``K (3, 3)``.
    rng : numpy.random.Generator
        Seeds OpenCV's RANSAC generator (``cv2.setRNGSeed``).
    reproj_px, iterations, confidence
        RANSAC inlier threshold (pixels), iteration cap and confidence.
    """
    import cv2

    t0 = time.perf_counter()
    uv = np.ascontiguousarray(uv, dtype=np.float64).reshape(-1, 2)
    p_obj = np.ascontiguousarray(p_obj, dtype=np.float64).reshape(-1, 3)
    n = len(uv)
    ok = np.isfinite(uv).all(1) & np.isfinite(p_obj).all(1)
    if ok.sum() < 6:
        return _failed(n, t0, f"{int(ok.sum())} matches (need 6)")
    idx = np.flatnonzero(ok)
    cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
    K = np.asarray(K, dtype=np.float64)
    success, rvec, tvec, inl = cv2.solvePnPRansac(
        p_obj[idx],
        uv[idx],
        K,
        None,
        iterationsCount=int(iterations),
        reprojectionError=float(reproj_px),
        confidence=float(confidence),
        flags=cv2.SOLVEPNP_EPNP,
    )
    if not success or inl is None or len(inl) < 4:
        return _failed(n, t0, "solvePnPRansac found no pose")
    sel = idx[np.asarray(inl).reshape(-1)]
    rvec, tvec = cv2.solvePnPRefineLM(p_obj[sel], uv[sel], K, None, rvec, tvec)
    R = cv2.Rodrigues(rvec)[0]
    t = np.asarray(tvec, float).reshape(3)
    # Final inlier set under the refined pose.
    pc = p_obj @ R.T + t
    with np.errstate(invalid="ignore", divide="ignore"):
        proj = (pc @ K.T)[:, :2] / (pc @ K.T)[:, 2:3]
        err = np.linalg.norm(proj - uv, axis=1)
        inliers = ok & (err < reproj_px) & (pc[:, 2] > 0)
    return BaselineResult(
        True,
        R,
        t,
        inliers,
        time.perf_counter() - t0,
        {"n_matches": int(ok.sum()), "n_inliers": int(inliers.sum())},
    )


# ---------------------------------------------------------------------- Kabsch RANSAC
def kabsch(P: np.ndarray, Q: np.ndarray, w: np.ndarray | None = None):
    """Least-squares rigid transform with ``Q ≈ R P + t`` (Kabsch/Umeyama, no scale), batched.

    Parameters
    ----------
    P, Q : (..., n, 3)
        Source (object frame) and target (camera frame) points.
    w : (..., n), optional
        Non-negative weights (e.g. an inlier mask).

    Returns
    -------
    R : (..., 3, 3) proper rotations, ``t : (..., 3)``.
    """
    P = np.asarray(P, dtype=float)
    Q = np.asarray(Q, dtype=float)
    if w is None:
        w = np.ones(P.shape[:-1])
    w = np.asarray(w, dtype=float)
    ws = np.maximum(w.sum(-1, keepdims=True), 1e-300)
    cp = (w[..., None] * P).sum(-2) / ws
    cq = (w[..., None] * Q).sum(-2) / ws
    H = np.einsum("...n,...ni,...nj->...ij", w, P - cp[..., None, :], Q - cq[..., None, :])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    d = np.where(d == 0, 1.0, d)
    D = np.zeros(H.shape)
    D[..., 0, 0] = 1.0
    D[..., 1, 1] = 1.0
    D[..., 2, 2] = d
    R = np.swapaxes(Vt, -1, -2) @ D @ np.swapaxes(U, -1, -2)
    t = cq - np.einsum("...ij,...j->...i", R, cp)
    return R, t


def kabsch_ransac(
    p_obj: np.ndarray,
    p_cam: np.ndarray,
    rng: np.random.Generator,
    inlier_m: float = 0.01,
    iterations: int = 500,
) -> BaselineResult:
    """3-D/3-D RANSAC: 3-point Kabsch hypotheses (seeded), best inlier count, refit on inliers.

    Parameters
    ----------
    p_obj, p_cam : (n, 3)
        Model points (object frame) and their camera-frame points (metres); rows with NaN in
        ``p_cam`` are ignored.
    rng : numpy.random.Generator
        Draws the minimal samples.
    inlier_m : float
        Inlier distance ``‖R p_obj + t − p_cam‖`` (metres).
    iterations : int
        Number of hypotheses (all solved at once, vectorized).
    """
    t0 = time.perf_counter()
    p_obj = np.asarray(p_obj, dtype=float).reshape(-1, 3)
    p_cam = np.asarray(p_cam, dtype=float).reshape(-1, 3)
    n = len(p_obj)
    ok = np.isfinite(p_cam).all(1) & np.isfinite(p_obj).all(1)
    idx = np.flatnonzero(ok)
    if len(idx) < 3:
        return _failed(n, t0, f"{len(idx)} matches with depth (need 3)")
    A, B = p_obj[idx], p_cam[idx]
    m = len(idx)
    # Three distinct indices per hypothesis (draw extra triples, drop those with repeats).
    if m == 3:
        samples = np.arange(3)[None]
    else:
        draw = rng.integers(0, m, size=(3 * int(iterations), 3))
        distinct = (
            (draw[:, 0] != draw[:, 1]) & (draw[:, 0] != draw[:, 2]) & (draw[:, 1] != draw[:, 2])
        )
        samples = draw[distinct][: int(iterations)]
    R, t = kabsch(A[samples], B[samples])  # (H,3,3), (H,3)
    res = np.linalg.norm(np.einsum("hij,nj->hni", R, A) + t[:, None, :] - B[None], axis=-1)
    inl = res < inlier_m  # (H, m)
    count = inl.sum(1)
    score = count - 1e-6 * np.where(inl, res, 0).sum(1) / inlier_m  # ties: smaller residual
    best = int(np.argmax(score))
    mask = inl[best]
    if mask.sum() < 3:
        return _failed(n, t0, "no hypothesis with 3 inliers")
    for _ in range(3):  # refit on inliers, re-select (converges in 1-2 steps)
        Rr, tr = kabsch(A[mask], B[mask])
        new = np.linalg.norm(A @ Rr.T + tr - B, axis=1) < inlier_m
        if new.sum() < 3 or np.array_equal(new, mask):
            break
        mask = new
    inliers = np.zeros(n, bool)
    inliers[idx[mask]] = True
    return BaselineResult(
        True,
        Rr,
        tr,
        inliers,
        time.perf_counter() - t0,
        {"n_matches": m, "n_inliers": int(mask.sum())},
    )


# ---------------------------------------------------------------------- ICP
def depth_region_points(
    depth: np.ndarray,
    K: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    model_pts: np.ndarray,
    diameter: float,
    margin_px: int = 10,
    radius_factor: float = 0.6,
) -> np.ndarray:
    """Camera-frame depth points in the region of an object at pose ``(R, t)``.

    The region is the bounding box of the projected ``model_pts`` widened by ``margin_px``;
    points farther than ``radius_factor × diameter`` from the predicted model centre are dropped.

    Parameters
    ----------
    depth : (H, W)
        Depth in metres, 0 or NaN where missing.
    K : (3, 3)
        Camera matrix. ``R (3,3)``, ``t (3,)``: pose ``T_cam_obj`` (metres).
    model_pts : (m, 3)
        Model points (object frame). ``diameter``: metres.

    Returns
    -------
    (k, 3) points ``p_cam`` (metres).
    """
    H, W = depth.shape
    pc = model_pts @ R.T + t
    front = pc[:, 2] > 1e-6
    if not front.any():
        return np.zeros((0, 3))
    uv = project(K, pc[front])
    u0, v0 = np.floor(uv.min(0)).astype(int) - margin_px
    u1, v1 = np.ceil(uv.max(0)).astype(int) + margin_px
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, W - 1), min(v1, H - 1)
    if u1 < u0 or v1 < v0:
        return np.zeros((0, 3))
    z = depth[v0 : v1 + 1, u0 : u1 + 1]
    vv, uu = np.mgrid[v0 : v1 + 1, u0 : u1 + 1]
    good = np.isfinite(z) & (z > 0)
    z, uu, vv = z[good], uu[good], vv[good]
    p = back_project(K, np.stack([uu, vv], axis=1), z)
    centre = model_pts.mean(0) @ R.T + t
    return p[np.linalg.norm(p - centre, axis=1) < radius_factor * diameter]


def kabsch_icp(
    matches: Matches,
    rng: np.random.Generator,
    model_surface: tuple[np.ndarray, np.ndarray],
    diameter: float,
    depth: np.ndarray | None = None,
    inlier_m: float = 0.01,
    iterations: int = 500,
    icp_iterations: int = 30,
    max_corr_factor: float = 0.05,
) -> BaselineResult:
    """3-D/3-D RANSAC (:func:`kabsch_ransac`) refined by ICP (:func:`icp_refine`).

    Parameters
    ----------
    matches : Matches
        The frame's matches of one object.
    rng : numpy.random.Generator
        Draws the RANSAC samples.
    model_surface : (points (m,3), normals (m,3))
        Model surface samples (object frame, metres), see :func:`sample_surface`.
    diameter : float
        Object diameter (metres): region radius and ICP correspondence distance
        (``max_corr_factor × diameter``).
    depth : (H, W), optional
        The frame's depth (metres). Without it ICP uses the matched ``p_cam`` inliers.
    """
    import open3d  # noqa: F401  (loaded lazily; its one-time import is not the method's time)

    t0 = time.perf_counter()
    init = kabsch_ransac(matches.p_obj, matches.p_cam, rng, inlier_m, iterations)
    if not init.success:
        init.time_s = time.perf_counter() - t0
        return init
    pts, nrm = model_surface
    if depth is not None:
        scene = depth_region_points(depth, matches.K, init.R, init.t, pts, diameter)
        source = "depth"
    else:
        scene = np.zeros((0, 3))
    if len(scene) < 10:
        scene = matches.p_cam[init.inliers]
        source = "matches"
    info = dict(init.info, icp_source=source)
    R, t = init.R, init.t
    if len(scene) >= 3:
        R, t, icp_info = icp_refine(
            R, t, scene, pts, nrm, max_corr_factor * diameter, icp_iterations
        )
        info.update(icp_info)
    return BaselineResult(True, R, t, init.inliers, time.perf_counter() - t0, info)


__all__ = [
    "BaselineResult",
    "Matches",
    "depth_region_points",
    "icp_refine",
    "kabsch",
    "kabsch_icp",
    "kabsch_ransac",
    "load_matches",
    "pnp_ransac",
    "sample_surface",
]
