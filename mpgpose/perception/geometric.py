"""Geometric features from depth: oriented surface points, FPFH, point-pair features (PPF).

Oriented points ``(p, n)`` (position, unit outward normal) on the model and in the depth image,
their local shape descriptor (Open3D's FPFH), and the classical point-pair feature of Drost et
al. (2010) with its voting scheme, which turns pairs of oriented points into object-pose
hypotheses ``T_cam_obj``. Every array is in metres; scene points are in the camera frame
(``p_cam``), model points in the object frame (``p_obj``); normals are unit and point outwards
(model) or towards the camera (scene).

Point-pair feature of ``(p1, n1), (p2, n2)``, ``d = p2 - p1``::

    F = (|d|, ∠(n1, d), ∠(n2, d), ∠(n1, n2))

Alignment: ``T_g(p1, n1)`` translates ``p1`` to the origin and rotates ``n1`` onto ``+x``; the
angle ``α`` about ``x`` that brings the aligned ``d`` into the half plane ``y > 0, z = 0``
completes the frame. A scene pair matched to a model pair gives
``T_cam_obj = T_g(s)⁻¹ R_x(α_m − α_s) T_g(m)``.

This module may use Open3D and SciPy (perception layer); the sensor models do not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.camera import back_project
from ..geometry.quaternion import skew
from ..geometry.surface import sample_surface
from ..sensors.depth_check import project_surface

__all__ = [
    "OrientedPoints", "PPFModel", "align_to_x", "back_project_region", "build_ppf_model",
    "compute_fpfh", "depth_support_scores", "icp_refine", "model_oriented_points",
    "pair_features", "ppf_vote", "scene_oriented_points", "voxel_grid_mean",
]  # fmt: skip


@dataclass
class OrientedPoints:
    """Oriented points with descriptors.

    Attributes
    ----------
    points : (n,3)
        Positions (m; object frame for a model, camera frame for a scene).
    normals : (n,3)
        Unit normals (outward on a model, towards the camera in a scene).
    fpfh : (n,33) or None
        FPFH descriptors (Open3D), L1-normalized to sum 1 per row (None when not computed).
    """

    points: np.ndarray
    normals: np.ndarray
    fpfh: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.points)


def _o3d():
    import open3d as o3d

    return o3d


def compute_fpfh(points: np.ndarray, normals: np.ndarray, radius: float) -> np.ndarray:
    """FPFH descriptors ``(n,33)`` (Open3D), each row L1-normalized (zeros stay zeros)."""
    o3d = _o3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, float)))
    pc.normals = o3d.utility.Vector3dVector(np.asarray(normals, float))
    f = o3d.pipelines.registration.compute_fpfh_feature(
        pc, o3d.geometry.KDTreeSearchParamHybrid(radius=float(radius), max_nn=100)
    )
    d = np.asarray(f.data, float).T
    s = d.sum(axis=1, keepdims=True)
    return np.where(s > 0, d / np.maximum(s, 1e-12), 0.0)


def voxel_grid_mean(
    points: np.ndarray, normals: np.ndarray, voxel: float
) -> tuple[np.ndarray, np.ndarray]:
    """Voxel downsampling: mean position and renormalized mean normal per occupied voxel.

    Deterministic (voxels ordered by their integer coordinates).
    """
    key = np.floor(points / voxel).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    n = inv.max() + 1 if len(inv) else 0
    cnt = np.bincount(inv, minlength=n).astype(float)
    P = np.stack([np.bincount(inv, points[:, i], n) for i in range(3)], axis=1) / cnt[:, None]
    N = np.stack([np.bincount(inv, normals[:, i], n) for i in range(3)], axis=1)
    norm = np.linalg.norm(N, axis=1, keepdims=True)
    ok = norm[:, 0] > 1e-9
    return P[ok], N[ok] / norm[ok]


def model_oriented_points(
    vertices: np.ndarray, faces: np.ndarray, voxel: float, fpfh_radius: float | None,
    n_samples: int = 40_000, seed: int = 0,
) -> OrientedPoints:  # fmt: skip
    """Oriented points of a mesh (object frame): dense area-weighted samples, voxel-averaged.

    ``n_samples`` surface samples (seeded generator: deterministic) with their face normals are
    averaged per voxel of size ``voxel`` (m); FPFH at ``fpfh_radius`` (m; None: none).
    """
    pts, nrm = sample_surface(vertices, faces, int(n_samples), np.random.default_rng(seed))
    P, N = voxel_grid_mean(pts, nrm, voxel)
    return OrientedPoints(P, N, None if fpfh_radius is None else compute_fpfh(P, N, fpfh_radius))


def back_project_region(
    depth: np.ndarray, K: np.ndarray, region: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points ``(n,3)`` of the valid depth pixels inside ``region`` (``(H,W)`` bool;
    None: all), and their pixels ``uv (n,2)`` (:func:`mpgpose.geometry.camera.back_project`)."""
    mask = np.isfinite(depth) & (depth > 0)
    if region is not None:
        mask &= region
    v, u = np.nonzero(mask)
    uv = np.stack([u, v], axis=1).astype(float)
    return back_project(K, uv, depth[v, u]), uv


def scene_oriented_points(
    depth: np.ndarray, K: np.ndarray, region: np.ndarray | None, voxel: float,
    normal_radius: float, fpfh_radius: float,
) -> OrientedPoints:  # fmt: skip
    """Oriented points of the depth inside ``region`` (camera frame).

    Normals by Open3D's PCA over a ``normal_radius`` neighbourhood of the full-resolution
    points (oriented towards the camera), then voxel averaging at ``voxel`` and FPFH at
    ``fpfh_radius``.
    """
    o3d = _o3d()
    P, _ = back_project_region(depth, K, region)
    if len(P) < 10:
        return OrientedPoints(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 33)))
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    pc.estimate_normals(
        o3d.geometry.KDTreeSearchParamHybrid(radius=float(normal_radius), max_nn=60)
    )
    N = np.asarray(pc.normals)
    N = np.where((np.sum(N * P, axis=1) > 0)[:, None], -N, N)  # towards the camera (origin)
    Pd, Nd = voxel_grid_mean(P, N, voxel)
    return OrientedPoints(Pd, Nd, compute_fpfh(Pd, Nd, fpfh_radius))


# ---------------------------------------------------------------------- point-pair features
def align_to_x(n: np.ndarray) -> np.ndarray:
    """Rotations ``(n,3,3)`` taking unit vectors ``n (n,3)`` onto ``+x`` (minimal rotation)."""
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    ex = np.array([1.0, 0.0, 0.0])
    axis = np.cross(n, ex)
    s = np.linalg.norm(axis, axis=1)
    c = n[:, 0]
    out = np.empty((len(n), 3, 3))
    k = np.where(s[:, None] > 1e-12, axis / np.maximum(s, 1e-12)[:, None], np.array([0, 0, 1.0]))
    Kx = skew(k)
    ang = np.arctan2(s, c)
    out[:] = np.eye(3)
    out += np.sin(ang)[:, None, None] * Kx + (1 - np.cos(ang))[:, None, None] * (Kx @ Kx)
    return out


def pair_features(
    p1: np.ndarray, n1: np.ndarray, p2: np.ndarray, n2: np.ndarray, R1: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Point-pair features ``(m,4)`` (distance m, three angles rad) and angles ``α (m,)``.

    ``R1 (m,3,3)``: :func:`align_to_x` of ``n1``. ``α`` is the angle about ``x`` that brings
    ``R1 (p2 - p1)`` into the half plane ``y > 0, z = 0``.
    """
    d = p2 - p1
    dist = np.linalg.norm(d, axis=1)
    du = d / np.maximum(dist, 1e-12)[:, None]

    def ang(a, b):
        return np.arccos(np.clip(np.sum(a * b, axis=1), -1.0, 1.0))

    F = np.stack([dist, ang(n1, du), ang(n2, du), ang(n1, n2)], axis=1)
    v = np.einsum("mij,mj->mi", R1, d)
    return F, np.arctan2(-v[:, 2], v[:, 1])


@dataclass
class PPFModel:
    """Hash table of a model's point-pair features.

    Attributes
    ----------
    points, normals : (M,3)
        Model oriented points (object frame).
    R_g : (M,3,3)
        :func:`align_to_x` of each model normal.
    keys : (E,) int64
        Quantized feature of every stored pair, sorted.
    ref : (E,) int
        Model reference point of each stored pair.
    alpha : (E,) float
        Its angle ``α_m``.
    dist_step, angle_step : float
        Quantization (m, rad). ``max_dist``: longest stored pair (m).
    """

    points: np.ndarray
    normals: np.ndarray
    R_g: np.ndarray
    keys: np.ndarray
    ref: np.ndarray
    alpha: np.ndarray
    dist_step: float
    angle_step: float
    max_dist: float


def _quantize(F: np.ndarray, dist_step: float, angle_step: float) -> np.ndarray:
    na = int(np.ceil(np.pi / angle_step)) + 1
    qd = np.floor(F[:, 0] / dist_step).astype(np.int64)
    qa = np.floor(F[:, 1:] / angle_step).astype(np.int64)
    return ((qd * na + qa[:, 0]) * na + qa[:, 1]) * na + qa[:, 2]


def build_ppf_model(
    points: np.ndarray, normals: np.ndarray, dist_step: float, angle_step: float,
    max_per_bin: int = 256,
) -> PPFModel:  # fmt: skip
    """All ordered pairs ``(i, j), i ≠ j`` of the model points, hashed (Drost et al. 2010).

    Bins holding more than ``max_per_bin`` pairs (flat faces put thousands of pairs into the
    same few bins) keep an evenly strided, deterministic subset of that many: their votes carry
    little information per pair and would dominate the voting time.
    """
    M = len(points)
    R_g = align_to_x(normals)
    i, j = np.nonzero(~np.eye(M, dtype=bool))
    F, alpha = pair_features(points[i], normals[i], points[j], normals[j], R_g[i])
    keys = _quantize(F, dist_step, angle_step)
    order = np.argsort(keys, kind="stable")
    keys, i, alpha = keys[order], i[order], alpha[order]
    _, start, count = np.unique(keys, return_index=True, return_counts=True)
    rank = np.arange(len(keys)) - np.repeat(start, count)
    stride = np.repeat(np.maximum(1, -(-count // int(max_per_bin))), count)
    keep = (rank % stride == 0) & (rank // stride < max_per_bin)
    return PPFModel(points, normals, R_g, keys[keep], i[keep], alpha[keep], dist_step,
                    angle_step, float(F[:, 0].max()))  # fmt: skip


def ppf_vote(
    model: PPFModel, scene: OrientedPoints, ref_idx: np.ndarray, n_alpha: int = 30,
    allowed: np.ndarray | None = None, peaks: int = 1, chunk: int = 32,
) -> dict:  # fmt: skip
    """Pose hypotheses ``T_cam_obj`` by point-pair voting from the scene reference points.

    Each reference point ``r`` is paired with every scene point within the model's longest
    pair; each pair votes for the (model point, α) of every stored model pair in the same
    feature bin; the ``peaks`` best (model point, α) per reference point become hypotheses.

    Parameters
    ----------
    model : PPFModel
    scene : OrientedPoints
        Scene oriented points (camera frame).
    ref_idx : (r,) int
        Indices of the scene reference points.
    n_alpha : int
        Number of α bins over ``[-π, π)``.
    allowed : (r, M) bool, optional
        Model points a reference point may vote for (e.g. from descriptor matching).
    peaks : int
        Hypotheses per reference point.
    chunk : int
        Reference points voted at once (bounds the memory of the vote arrays).

    Returns
    -------
    dict
        ``R (h,3,3)``, ``t (h,3)`` (``T_cam_obj``), ``votes (h,)``, ``ref (h,)`` scene
        reference index, ``model_ref (h,)`` model point index.
    """
    S = scene.points
    nb = cKDTree(S).query_ball_point(S[ref_idx], model.max_dist)
    Rs = align_to_x(scene.normals[ref_idx])
    a_m = (model.alpha * (n_alpha / (2 * np.pi))).astype(np.float32)  # α_m in bins
    tops, votes_l = [], []
    for c0 in range(0, len(ref_idx), chunk):  # chunks of reference points bound the memory
        rc = np.arange(c0, min(c0 + chunk, len(ref_idx)))
        top, v = _vote_chunk(model, a_m, scene, ref_idx, nb, Rs, rc, n_alpha, allowed, peaks)
        tops.append(top)
        votes_l.append(v)
    r_h = np.repeat(np.arange(len(ref_idx)), peaks)
    flat = np.concatenate(tops).reshape(-1)
    votes = np.concatenate(votes_l).reshape(-1)
    m_h, a_h = flat // n_alpha, flat % n_alpha
    alpha_h = -np.pi + (a_h + 0.5) * 2 * np.pi / n_alpha
    ca, sa = np.cos(alpha_h), np.sin(alpha_h)
    Rx = np.zeros((len(r_h), 3, 3))
    Rx[:, 0, 0] = 1
    Rx[:, 1, 1], Rx[:, 1, 2], Rx[:, 2, 1], Rx[:, 2, 2] = ca, -sa, sa, ca
    # T = T_g(s)⁻¹ R_x(α) T_g(m): p_cam = Rsᵀ (Rx (Rm (p - m)) ) + s
    R = np.einsum("hji,hjk,hkl->hil", Rs[r_h], Rx, model.R_g[m_h])
    t = S[ref_idx[r_h]] - np.einsum("hij,hj->hi", R, model.points[m_h])
    return {"R": R, "t": t, "votes": votes, "ref": ref_idx[r_h], "model_ref": m_h}


def _vote_chunk(
    model: PPFModel, a_m: np.ndarray, scene: OrientedPoints, ref_idx: np.ndarray, nb: list,
    Rs: np.ndarray, rc: np.ndarray, n_alpha: int, allowed: np.ndarray | None, peaks: int,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The votes of the reference points ``rc`` (positions in ``ref_idx``) of :func:`ppf_vote`.

    ``a_m (E,)``: the model pairs' ``α_m`` in α bins; ``nb``: scene neighbours of every
    reference point; ``Rs (r,3,3)``: their alignments.
    Returns the ``peaks`` best accumulator cells ``(len(rc), peaks)`` (``model point × n_alpha
    + α bin``), best first, and their vote counts.
    """
    M = len(model.points)
    S = scene.points
    scale = n_alpha / (2 * np.pi)
    c0 = rc[0]
    lens = np.array([len(nb[r]) for r in rc], int)
    ri = np.repeat(rc, lens)
    sj = np.concatenate([np.asarray(nb[r], int) for r in rc])
    si = ref_idx[ri]
    keep = si != sj
    ri, si, sj = ri[keep], si[keep], sj[keep]
    F, alpha_s = pair_features(S[si], scene.normals[si], S[sj], scene.normals[sj], Rs[ri])
    keys = _quantize(F, model.dist_step, model.angle_step)
    lo = np.searchsorted(model.keys, keys, "left")
    cnt = np.searchsorted(model.keys, keys, "right") - lo
    owner = np.repeat(np.arange(len(keys), dtype=np.int32), cnt)
    e = np.arange(int(cnt.sum()), dtype=np.int64) - np.repeat(np.cumsum(cnt) - cnt - lo, cnt)
    mref = model.ref[e]
    if allowed is not None:
        ok = allowed[ri[owner], mref]
        owner, e, mref = owner[ok], e[ok], mref[ok]
    # α = α_m − α_s binned over [-π, π): bin = floor((α + π) n_alpha / 2π) mod n_alpha
    a_s = ((np.pi - alpha_s) * scale).astype(np.float32)
    abin = np.floor(a_m[e] + a_s[owner]).astype(np.int64) % n_alpha
    base = (ri - c0).astype(np.int64) * (M * n_alpha)
    acc = np.bincount(base[owner] + mref * n_alpha + abin, minlength=len(rc) * M * n_alpha)
    acc = acc.reshape(len(rc), M * n_alpha)
    top = np.argpartition(-acc, peaks - 1, axis=1)[:, :peaks]
    v = np.take_along_axis(acc, top, axis=1)
    o = np.argsort(-v, axis=1, kind="stable")
    return np.take_along_axis(top, o, axis=1), np.take_along_axis(v, o, axis=1)


def depth_support_scores(
    R: np.ndarray, t: np.ndarray, model_pts: np.ndarray, model_nrm: np.ndarray,
    depth: np.ndarray, K: np.ndarray, tol: float, region: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Agreement of pose hypotheses with the depth image.

    For each hypothesis ``(R (h,3,3), t (h,3))`` the model points whose normals face the camera
    are projected; a point is *supported* when the measured depth at its pixel is within
    ``tol`` (m) of its depth, a *violation* when the measured surface lies more than ``tol``
    behind it (the camera would see through the object there), and occluded otherwise. With a
    ``region`` (the object's evidence mask, e.g. its visible box), a point that would be
    visible (not occluded) outside the region is a violation too.

    Returns
    -------
    support, violation : (h,) int
    coverage : (h,) float
        With a ``region``: the fraction of the region's bounding box that the bounding box of
        the supported points covers (the region is where the object is *seen*, so the right
        pose's agreeing points span it; a pose hidden behind the visible surfaces with one
        face on them spans a part). 1 without a region.
    """
    z, u, v, _, inside = project_surface(R, t, model_pts, model_nrm, K, depth.shape)
    d = depth[v, u]
    valid = inside & np.isfinite(d) & (d > 0)
    sup = valid & (np.abs(d - z) < tol)
    vio = valid & (d > z + tol)
    cover = np.ones(len(sup))
    if region is not None:
        out = ~region[v, u]
        seen = inside & ~(valid & (d < z - tol))  # not occluded by a nearer surface
        vio |= out & seen
        sup &= ~out
        rows, cols = np.nonzero(region)
        if len(rows):
            area = (rows.max() - rows.min() + 1) * (cols.max() - cols.min() + 1)
            big = np.iinfo(np.int64).max
            u0 = np.where(sup, u, big).min(1)
            u1 = np.where(sup, u, -1).max(1)
            v0 = np.where(sup, v, big).min(1)
            v1 = np.where(sup, v, -1).max(1)
            w = np.clip(np.minimum(u1, cols.max()) - np.maximum(u0, cols.min()) + 1, 0, None)
            h = np.clip(np.minimum(v1, rows.max()) - np.maximum(v0, rows.min()) + 1, 0, None)
            cover = np.where(sup.any(1), w * h / area, 0.0)
    return sup.sum(1), vio.sum(1), cover


# Why not Open3D's registration_icp: it is not bit-reproducible (parallel sums; poses differ
# by 1e-18 between calls), and on a surface that leaves a direction unconstrained (the turn of a
# cylinder about its axis, a plane sliding in itself) ICP amplifies that to tens of degrees, so
# the LM-O / can_rgbd cans came out differently from one run to the next. This one is NumPy and
# a k-d tree: deterministic. The damping of the point-to-plane normal equations, relative to their
# mean diagonal, bounds the step along such a near-null direction.
ICP_DAMPING = 1e-6
# Convergence as Open3D's ICPConvergenceCriteria defaults: relative change of fitness and rmse.
ICP_RELATIVE_CHANGE = 1e-6


def _rodrigues(w: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(3,3)`` of the rotation vector ``w`` (rad)."""
    a = float(np.linalg.norm(w))
    if a < 1e-15:
        return np.eye(3) + skew(w)
    k = skew(w / a)
    return np.eye(3) + np.sin(a) * k + (1.0 - np.cos(a)) * (k @ k)


def _icp_step(p: np.ndarray, q: np.ndarray, n: np.ndarray | None) -> np.ndarray:
    """The rigid update ``(4,4)`` moving the points ``p (m,3)`` towards their matches ``q``:
    damped Gauss-Newton on the point-to-plane residuals ``(p - q)·n`` when the normals ``n`` are
    given, else the closed-form least-squares (Kabsch) fit."""
    dT = np.eye(4)
    if n is None:
        cp, cq = p.mean(0), q.mean(0)
        U, _, Vt = np.linalg.svd((p - cp).T @ (q - cq))
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
        dT[:3, :3] = Vt.T @ D @ U.T
        dT[:3, 3] = cq - dT[:3, :3] @ cp
        return dT
    J = np.concatenate([np.cross(p, n), n], axis=1)  # d residual / d (w, v) at the identity
    r = np.einsum("ij,ij->i", p - q, n)
    H = J.T @ J
    H += ICP_DAMPING * np.trace(H) / 6.0 * np.eye(6)
    x = np.linalg.solve(H, -(J.T @ r))
    dT[:3, :3] = _rodrigues(x[:3])
    dT[:3, 3] = x[3:]
    return dT


def icp_refine(
    R: np.ndarray,
    t: np.ndarray,
    scene_pts: np.ndarray,
    model_pts: np.ndarray,
    model_normals: np.ndarray | None,
    max_corr_m: float,
    iterations: int = 30,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """ICP of scene points (camera frame) onto the model surface (object frame).

    Registers ``scene_pts (n,3)`` to ``model_pts (m,3)`` starting from ``T_obj_cam = (R, t)⁻¹``:
    nearest model point within ``max_corr_m`` (m) as each scene point's match, then a
    point-to-plane step (when ``model_normals (m,3)`` is given; damped, see
    :data:`ICP_DAMPING`) or a point-to-point one, for at most ``iterations`` steps or until
    fitness and rmse change by less than :data:`ICP_RELATIVE_CHANGE` (Open3D's criteria).
    Deterministic (NumPy and a k-d tree): the same inputs give the same pose in every run.
    Returns the refined ``T_cam_obj`` as ``(R (3,3), t (3,), info)``; ``info`` has
    ``fitness`` (matched share of the scene points), ``inlier_rmse`` (m) and ``n_source``.
    """
    src = np.asarray(scene_pts, float)
    tgt = np.asarray(model_pts, float)
    nrm = None if model_normals is None else np.asarray(model_normals, float)
    tree = cKDTree(tgt)
    T_cam_obj = np.eye(4)
    T_cam_obj[:3, :3], T_cam_obj[:3, 3] = R, t
    T = np.linalg.inv(T_cam_obj)  # T_obj_cam

    def matches(T: np.ndarray):
        p = src @ T[:3, :3].T + T[:3, 3]
        d, j = tree.query(p, k=1, distance_upper_bound=float(max_corr_m))
        ok = np.isfinite(d)
        fit = float(ok.mean()) if len(ok) else 0.0
        rmse = float(np.sqrt(np.mean(d[ok] ** 2))) if ok.any() else 0.0
        return p[ok], j[ok], fit, rmse

    p, j, fitness, rmse = matches(T)
    for _ in range(int(iterations)):
        if len(j) < 6:
            break
        T = _icp_step(p, tgt[j], None if nrm is None else nrm[j]) @ T
        p, j, fit_new, rmse_new = matches(T)
        done = (abs(fit_new - fitness) < ICP_RELATIVE_CHANGE
                and abs(rmse_new - rmse) < ICP_RELATIVE_CHANGE)  # fmt: skip
        fitness, rmse = fit_new, rmse_new
        if done:
            break
    T_cam_obj = np.linalg.inv(T)
    info = {"fitness": fitness, "inlier_rmse": rmse, "n_source": int(len(src))}
    return T_cam_obj[:3, :3], T_cam_obj[:3, 3], info
