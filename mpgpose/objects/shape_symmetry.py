"""Rotational symmetries of a mesh's *shape* (print and colour ignored).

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
"""

from __future__ import annotations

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


def model_shape_symmetries(model, tol_frac: float = 0.01) -> list[np.ndarray]:
    """:func:`shape_symmetries` of an ObjectModel (its models_info symmetries as candidates),
    computed once per tolerance and cached on the model."""
    return model_cached(model, "_shape_symmetries", float(tol_frac), lambda: shape_symmetries(
        model.mesh.vertices, model.mesh.faces, float(model.info.diameter),
        model.info.symmetries_discrete, tol_frac))  # fmt: skip
