"""Random points on a triangle mesh's surface (area-weighted), with their face normals."""

from __future__ import annotations

import numpy as np


def sample_surface(
    vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted uniform samples of a triangle mesh with their face normals.

    ``vertices (V,3)`` metres, ``faces (F,3)``; returns ``points (n,3)``, ``normals (n,3)``
    (unit, outward for counter-clockwise faces).
    """
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cr = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cr, axis=1)
    keep = area > 0
    a, b, c, cr, area = a[keep], b[keep], c[keep], cr[keep], area[keep]
    tri = rng.choice(len(area), size=int(n), p=area / area.sum())
    r1, r2 = rng.random(int(n)), rng.random(int(n))
    s = np.sqrt(r1)
    pts = (1 - s)[:, None] * a[tri] + (s * (1 - r2))[:, None] * b[tri] + (s * r2)[:, None] * c[tri]
    nrm = cr[tri] / np.linalg.norm(cr[tri], axis=1, keepdims=True)
    return pts, nrm
