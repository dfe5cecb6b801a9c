"""Rotational symmetries of a mesh's *shape* (print and colour ignored), exact and near.

Depth sees the shape only: a box-shaped object whose print tells its sides apart is, to a depth
camera, the same in every pose its box symmetries map onto each other. BOP's ``models_info``
lists the symmetries of the *textured* object (none for the printed salt box); features that
use depth alone (oriented surface points) need the shape's own, found here.

Candidates are the half-turns about the three principal axes through the area centroid (the
symmetries of a box, of a cylinder's cross-section pair, of most man-made shapes with a
two-fold axis) and the discrete symmetries ``models_info`` already lists. A candidate ``T`` is
a symmetry when it maps the surface onto itself: the mean distance from ``T(A)`` to the nearest
point of ``B`` (``A``, ``B``: two independent area-weighted samplings of the surface) is within
``tol_frac × diameter`` of the same distance for ``T = I`` (the sampling's own spacing), and so
is the 95th percentile, with normals mapped onto normals.

Near-symmetries (:func:`near_twins`): rigid maps that leave a small part of the surface off
(a can's different ends, a mug's handle, a mustard bottle's cap), the *twins* that
pipeline/twins.py keeps in the posterior.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..geometry.surface import sample_surface
from .model import model_cached


def surface_moments(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact area centroid ``(3,)`` and area-weighted covariance ``(3,3)`` of a mesh surface.

    Per triangle ``(a, b, c)`` of area ``A``: first moment ``A (a+b+c)/3``, second moment
    ``A/12 (aaᵀ + bbᵀ + ccᵀ + ssᵀ)`` with ``s = a+b+c`` (exact for the uniform density on it).
    Exact moments put a symmetry's axis exactly through the centre: an axis a fraction of a
    millimetre off makes every symmetric copy slightly worse than the original, and fusing
    ~100 features compounds that into a confident choice between poses depth cannot tell apart.
    """
    tri = np.asarray(vertices, float)[np.asarray(faces)]  # (F,3,3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = area.sum()
    s = tri.sum(axis=1)
    centroid = (area[:, None] * s).sum(axis=0) / (3 * total)
    second = np.einsum("f,fki,fkj->ij", area, tri, tri) + np.einsum("f,fi,fj->ij", area, s, s)
    cov = second / (12 * total) - np.outer(centroid, centroid)
    return centroid, cov


def _half_turns(vertices: np.ndarray, faces: np.ndarray) -> list[np.ndarray]:
    """``T (4,4)`` of the half-turns about the principal axes through the area centroid."""
    c, cov = surface_moments(vertices, faces)
    _, vecs = np.linalg.eigh(cov)
    out = []
    for a in vecs.T:
        R = 2.0 * np.outer(a, a) - np.eye(3)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, c - R @ c
        out.append(T)
    return out


def _residuals(T, pa, na, tree, nb) -> tuple[float, float, float]:
    q = pa @ T[:3, :3].T + T[:3, 3]
    d, j = tree.query(q)
    cos = np.sum((na @ T[:3, :3].T) * nb[j], axis=1)
    return float(np.mean(d)), float(np.percentile(d, 95)), float(np.mean(cos > 0.5))


def shape_symmetries(
    vertices: np.ndarray, faces: np.ndarray, diameter: float,
    known: list[np.ndarray] | None = None, tol_frac: float = 0.01, n_samples: int = 6000,
) -> list[np.ndarray]:  # fmt: skip
    """The shape's rotational symmetries other than the identity, as ``T_obj_obj (4,4)``.

    Parameters
    ----------
    vertices : (V,3), faces : (F,3)
        The mesh (object frame, metres).
    diameter : float
        Object diameter (m): the tolerance scale.
    known : list of (4,4), optional
        Symmetries known already (``models_info``'s ``symmetries_discrete``, metres); tested
        like the candidates and kept when the shape has them.
    tol_frac : float
        Tolerance on the mean and 95th-percentile surface distance beyond the sampling's own,
        as a fraction of the diameter.
    n_samples : int
        Surface samples per sampling (fixed seeds: the result is deterministic).

    Returns
    -------
    list of (4,4)
        Distinct symmetries (no two within 10° and 0.05 d of each other), known ones first.
    """
    from scipy.spatial import cKDTree

    pa, na = sample_surface(vertices, faces, n_samples, np.random.default_rng(101))
    pb, nb = sample_surface(vertices, faces, n_samples, np.random.default_rng(202))
    tree = cKDTree(pb)
    base_mean, base_p95, _ = _residuals(np.eye(4), pa, na, tree, nb)
    tol = tol_frac * diameter
    out: list[np.ndarray] = []
    for T in [np.asarray(S, float) for S in (known or [])] + _half_turns(vertices, faces):
        if np.allclose(T, np.eye(4), atol=1e-9):
            continue
        mean, p95, normals_ok = _residuals(T, pa, na, tree, nb)
        if mean > base_mean + tol or p95 > base_p95 + 2 * tol or normals_ok < 0.9:
            continue
        # the same symmetry found twice (a models_info one and the principal axis near it)
        # would count its pose twice in every feature: keep the first
        dup = any(
            np.arccos(np.clip((np.trace(T[:3, :3].T @ S[:3, :3]) - 1) / 2, -1, 1)) < np.deg2rad(10)
            and np.linalg.norm(T[:3, 3] - S[:3, 3]) < 0.05 * diameter
            for S in out
        )
        if not dup:
            out.append(T)
    return out


def _stored(model, params: dict):
    """``(symmetries, near_twins)`` from the taught folder's ``shape_twins.json`` when it was
    stored for these ``params`` and this mesh (:func:`mpgpose.objects.twin_store.load_twins`),
    else None (no taught folder, no file, or stale: the caller searches)."""
    from . import twin_store
    from .shape_features import mesh_digest

    tdir = getattr(model, "taught_dir", None)
    if tdir is None or not (Path(tdir) / twin_store.FILE_NAME).is_file():
        return None
    return twin_store.load_twins(Path(tdir) / twin_store.FILE_NAME, params,
                                 float(model.info.diameter), mesh_digest(model.mesh),
                                 model.info.symmetries_discrete)  # fmt: skip


def model_shape_symmetries(model, tol_frac: float = 0.01) -> list[np.ndarray]:
    """:func:`shape_symmetries` of an ObjectModel (its models_info symmetries as candidates),
    computed once per tolerance and cached on the model; read from the taught folder's
    ``shape_twins.json`` when it matches (:mod:`mpgpose.objects.twin_store`)."""

    def make() -> list[np.ndarray]:
        got = _stored(model, {"tol_frac": tol_frac})
        if got is not None:
            return got[0]
        return shape_symmetries(model.mesh.vertices, model.mesh.faces, float(model.info.diameter),
                                model.info.symmetries_discrete, tol_frac)  # fmt: skip

    return model_cached(model, "_shape_symmetries", float(tol_frac), make)


# ---------------------------------------------------------------------------------------------
# Near-symmetries ("twins"): poses depth can barely tell apart
# ---------------------------------------------------------------------------------------------


def _axis_rotation(axis: np.ndarray, angle: float, centre: np.ndarray) -> np.ndarray:
    """``T (4,4)``: rotation by ``angle`` (rad) about the line through ``centre`` along ``axis``."""
    a = axis / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, centre - R @ centre
    return T


def _kabsch(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``T (N,4,4)`` minimizing ``Σ_i w_ni |T_n(src_i) − dst_ni|²`` (rigid, det +1) for each
    of ``N`` point sets: ``src (n,3)``, ``dst (N,n,3)``, weights ``w (N,n)``."""
    w = w / w.sum(axis=1, keepdims=True)
    cs = w @ src  # (N,3)
    cd = np.einsum("Ni,Nik->Nk", w, dst)
    H = np.swapaxes(w[:, :, None] * (src[None] - cs[:, None]), 1, 2) @ (dst - cd[:, None])
    U, _, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, 1, 2)
    D = np.tile(np.eye(3), (len(H), 1, 1))
    D[:, 2, 2] = np.sign(np.linalg.det(V @ np.swapaxes(U, 1, 2)))
    R = V @ D @ np.swapaxes(U, 1, 2)
    T = np.tile(np.eye(4), (len(H), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, cd - np.einsum("Nij,Nj->Ni", R, cs)
    return T


def _refine(T: np.ndarray, pa: np.ndarray, tree, pb: np.ndarray, iters: int, trim: float):
    """Trimmed ICP from each of ``T (N,4,4)`` at once: each step aligns the ``trim`` fraction
    of ``T(pa)`` nearest to the surface ``pb``. A near-symmetry's best alignment puts the bulk
    of the shape on itself and leaves the small distinguishing feature (a handle, a cap) out,
    so the trim keeps it from pulling the axis off."""
    for _ in range(iters):
        q = pa @ np.swapaxes(T[:, :3, :3], 1, 2) + T[:, None, :3, 3]
        d, j = tree.query(q.reshape(-1, 3))
        d, j = d.reshape(q.shape[:2]), j.reshape(q.shape[:2])
        keep = d <= np.quantile(d, trim, axis=1, keepdims=True)
        T = _kabsch(pa, pb[j], keep.astype(float))
    return T


def _rot_angle(R: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))


def _candidates(vertices, faces, ring_step_deg: float) -> list[tuple[np.ndarray, int]]:
    """Candidate twins ``(T, axis index)``: turns by every multiple of 90° and of
    ``ring_step_deg`` about the three principal axes through the area centroid."""
    c, cov = surface_moments(vertices, faces)
    _, vecs = np.linalg.eigh(cov)
    angles = sorted(set(np.round(np.r_[np.arange(90.0, 360.0, 90.0),
                                       np.arange(ring_step_deg, 360.0 - 1e-9, ring_step_deg)],
                                 6)))  # fmt: skip
    return [(_axis_rotation(vecs[:, i], np.deg2rad(a), c), i) for i in range(3) for a in angles]


def near_twins(
    vertices: np.ndarray, faces: np.ndarray, diameter: float, exact: list[np.ndarray],
    near_tol_frac: float = 0.012, ring_step_deg: float = 30.0, n_samples: int = 3000,
    min_angle_deg: float = 20.0,
) -> dict:  # fmt: skip
    """The shape's near-symmetries: rigid ``T_obj_obj`` that map the surface *almost* onto
    itself, beyond its exact symmetries (``exact``, e.g. :func:`shape_symmetries`).

    Candidates (:func:`_candidates`) are refined by trimmed ICP (:func:`_refine`) and kept
    when the mean distance from ``T(A)`` to the surface ``B`` (two independent area-weighted
    samplings) exceeds the sampling's own by at most ``near_tol_frac × diameter`` and the
    share of mapped normals that agree with the nearest one's is at most 0.15 below the
    identity's (thin walls, a mug's inside, make that share low even for ``T = I``). Twins
    within ``min_angle_deg`` of the identity (the posterior's own spread covers those), or
    within 10° and 0.05 d of an exact symmetry or of an earlier twin, are dropped. An axis
    with twins at two or more ``ring_step_deg`` turns (not quarter turns) is a *ring* (a
    mug's body, a can with a knob): its twins stand for the continuum of turns about it, each
    covering ``± ring_step_deg / 2``.

    ``near_tol_frac = 0.012``: on the YCB-V meshes it keeps the potted-meat can's and the
    foam brick's half- and quarter-turns (excess 0.001-0.006), the mustard bottle's turn about
    its long axis (0.008) and the mug's ±30°/±60° turns (0.007-0.009), and drops what ICP
    finds when it slides a box along itself (0.014 and more).

    Returns
    -------
    dict
        ``T (J,4,4)`` the twins; ``excess (J,)`` their mean-distance excess over the
        sampling's own, as a fraction of the diameter (0: an exact twin); ``ring (J,)`` bool;
        ``axis (J,3)`` the unit rotation axis of each twin (object frame); ``centre (J,3)``
        a point on it (m); ``step (J,)`` the ring step (rad; 0 for a discrete twin).
    """
    from scipy.spatial import cKDTree

    pa, na = sample_surface(vertices, faces, n_samples, np.random.default_rng(303))
    pb, nb = sample_surface(vertices, faces, n_samples, np.random.default_rng(404))
    tree = cKDTree(pb)
    base, _, base_normals = _residuals(np.eye(4), pa, na, tree, nb)
    seen = [np.asarray(S, float) for S in exact]
    kept, per_axis = [], {}
    cands = _candidates(vertices, faces, ring_step_deg)
    # ICP on a fifth of the samples (the queries dominate the cost); residuals on all
    refined = _refine(np.array([T0 for T0, _ in cands]), pa[::5], tree, pb, iters=8, trim=0.9)
    for (T0, axis_i), T in zip(cands, refined, strict=True):
        mean, _, normals_ok = _residuals(T, pa, na, tree, nb)
        passed = mean <= base + near_tol_frac * diameter and normals_ok >= base_normals - 0.15
        # a ring-step candidate counts for a ring when ICP kept it near its own turn (a 150°
        # candidate of a box slides to the box's 180° twin: not a ring)
        stayed = _rot_angle(T[:3, :3].T @ T0[:3, :3]) < np.deg2rad(ring_step_deg / 2)
        if not np.isclose(np.rad2deg(_rot_angle(T0[:3, :3])) % 90.0, 0.0, atol=1e-3):
            per_axis.setdefault(axis_i, []).append(passed and stayed)
        small = _rot_angle(T[:3, :3]) < np.deg2rad(min_angle_deg)
        if not passed or small or any(_same(T, S, diameter) for S in seen):
            continue
        seen.append(T)
        kept.append((T, max(0.0, (mean - base) / diameter), axis_i))
    # an axis with two or more twins at ring steps (not quarter turns) is a (partial) ring
    ring_axes = {i for i, ok in per_axis.items() if sum(ok) >= 2}
    return _twin_table(kept, ring_axes, np.deg2rad(ring_step_deg))


def _same(T: np.ndarray, S: np.ndarray, diameter: float) -> bool:
    return (_rot_angle(T[:3, :3].T @ S[:3, :3]) < np.deg2rad(10)
            and np.linalg.norm(T[:3, 3] - S[:3, 3]) < 0.05 * diameter)  # fmt: skip


def _twin_table(kept: list, ring_axes: set, step: float) -> dict:
    """Arrays of :func:`near_twins` from its ``(T, excess, axis index)`` list."""
    J = len(kept)
    out = {"T": np.zeros((J, 4, 4)), "excess": np.zeros(J), "ring": np.zeros(J, bool),
           "axis": np.zeros((J, 3)), "centre": np.zeros((J, 3)), "step": np.zeros(J)}  # fmt: skip
    for j, (T, excess, axis_i) in enumerate(kept):
        R, t = T[:3, :3], T[:3, 3]
        w, v = np.linalg.eig(R)  # the rotation axis: eigenvector of eigenvalue 1
        a = np.real(v[:, np.argmin(np.abs(w - 1))])
        a /= np.linalg.norm(a)
        # a point on the axis: (I − R) c = t, solved in the plane normal to a (least squares)
        c = np.linalg.lstsq(np.eye(3) - R, t, rcond=None)[0]
        c -= a * (a @ c)
        ring = axis_i in ring_axes
        out["T"][j], out["excess"][j], out["ring"][j] = T, excess, ring
        out["axis"][j], out["centre"][j], out["step"][j] = a, c, step if ring else 0.0
    return out


def model_near_twins(model, tol_frac: float = 0.01, near_tol_frac: float = 0.03,
                     ring_step_deg: float = 30.0) -> dict:  # fmt: skip
    """:func:`near_twins` of an ObjectModel beyond its shape symmetries
    (:func:`model_shape_symmetries` at ``tol_frac``), cached on the model; read from the
    taught folder's ``shape_twins.json`` when it was stored for these parameters and this mesh
    (:mod:`mpgpose.objects.twin_store`; ``mpgpose teach`` writes it)."""
    key = (float(tol_frac), float(near_tol_frac), float(ring_step_deg))

    def make() -> dict:
        got = _stored(model, dict(zip(("tol_frac", "near_tol_frac", "ring_step_deg"), key,
                                      strict=True)))  # fmt: skip
        if got is not None:
            return got[1]
        return near_twins(model.mesh.vertices, model.mesh.faces, float(model.info.diameter),
                          model_shape_symmetries(model, tol_frac), near_tol_frac,
                          ring_step_deg)  # fmt: skip

    return model_cached(model, "_near_twins", key, make)


def store_model_twins(folder, mesh, diameter: float, known=None, params: dict | None = None):
    """Search the shape symmetries and near twins of ``mesh`` (m) for ``params`` (default: the
    estimator's, :data:`mpgpose.objects.twin_store.DEFAULT_PARAMS`) and store them in
    ``folder/shape_twins.json``; ``known``: the models_info discrete symmetries (m).

    Returns ``(path, symmetries, near_twins)``.
    """
    from . import twin_store
    from .shape_features import mesh_digest

    p = dict(twin_store.DEFAULT_PARAMS if params is None else params)
    syms = shape_symmetries(mesh.vertices, mesh.faces, float(diameter), known, p["tol_frac"])
    near = near_twins(mesh.vertices, mesh.faces, float(diameter), syms, p["near_tol_frac"],
                      p["ring_step_deg"])  # fmt: skip
    path = twin_store.save_twins(folder, syms, near, p, diameter, mesh_digest(mesh), known)
    return path, syms, near
