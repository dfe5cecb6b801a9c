"""Rendering many pose candidates of one textured model into one image crop, for the texture check.

One Open3D ray-casting scene holds the mesh in its **object** frame (built once per mesh);
a candidate ``T_cam_obj = (R, t)`` is rendered by casting the crop's viewing rays moved into
the object frame (origin ``−Rᵀ t``, direction ``Rᵀ d``), all candidates in one call. The
colour is the mesh's albedo (texture, mip-mapped by the pixel's footprint, or vertex colours:
:meth:`~mpgpose.objects.mesh.TexturedMesh.colors_at`) shaded as
:func:`mpgpose.objects.render.render` does by default (a directional light along the
camera's view axis, ``albedo (0.45 + 0.6 max(0, n·l))``). ``ss × ss`` samples per pixel
are averaged; a pixel counts as rendered only when all its samples hit the object (pixels
on the silhouette mix in the background).
"""

from __future__ import annotations

import weakref

import numpy as np

from ..geometry.camera import pixel_rays
from .render import RenderItem, build_scene, cast, texel_size

__all__ = ["render_candidates"]

_SCENES: dict = {}  # id(mesh) -> (weakref to the mesh, its object-frame scene, texel sizes)
_AMBIENT, _DIFFUSE = 0.45, 0.6  # objects.render.render's default shading


def _scene(mesh):
    """The mesh's object-frame scene and texel sizes, built once per mesh (kept while it lives;
    not on the model: an Open3D scene does not pickle)."""
    key = id(mesh)
    hit = _SCENES.get(key)
    if hit is None or hit[0]() is not mesh:
        for k in [k for k, v in _SCENES.items() if v[0]() is None]:
            del _SCENES[k]
        hit = (weakref.ref(mesh), build_scene([RenderItem(mesh, np.eye(4))]), texel_size(mesh))
        _SCENES[key] = hit
    return hit[1], hit[2]


def render_candidates(
    mesh, R_cam_obj: np.ndarray, t_cam_obj: np.ndarray, K: np.ndarray,
    box: tuple[int, int, int, int], ss: int = 2,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Shaded colour, depth and coverage of ``C`` candidate poses in one crop.

    Parameters
    ----------
    mesh : TexturedMesh
        The object (object frame, metres).
    R_cam_obj : (C, 3, 3), t_cam_obj : (C, 3)
        Candidate poses (``p_cam = R p_obj + t``).
    K : (3, 3)
        Intrinsics (px).
    box : (x0, y0, w, h)
        The crop (px): pixel ``(x0 + i, y0 + j)`` is ``[:, j, i]``.
    ss : int
        Samples per pixel side.

    Returns
    -------
    rgb : (C, h, w, 3) float32
        Shaded colour in [0, 255] (0 where not rendered).
    depth : (C, h, w) float
        Camera z (m) of the surface, mean over the samples (0 where not rendered).
    covered : (C, h, w) bool
        All samples of the pixel hit the object.
    """
    x0, y0, w, h = (int(v) for v in box)
    scene, texel = _scene(mesh)
    off = (np.arange(ss) + 0.5) / ss - 0.5
    xs = (x0 + np.arange(w))[:, None] + off[None, :]
    ys = (y0 + np.arange(h))[:, None] + off[None, :]
    gx, gy = np.meshgrid(xs.ravel(), ys.ravel())  # (h ss, w ss)
    d_cam = pixel_rays(K, np.stack([gx, gy], axis=-1).reshape(-1, 2))  # (N, 3), z = 1
    R = np.asarray(R_cam_obj, float)
    t = np.asarray(t_cam_obj, float)
    C, N = len(R), len(d_cam)
    origins = np.repeat(-np.einsum("cji,cj->ci", R, t), N, axis=0)  # −Rᵀ t
    dirs = np.einsum("nj,cji->cni", d_cam, R).reshape(-1, 3)  # Rᵀ d
    hits = cast(scene, origins.astype(np.float32), dirs.astype(np.float32), 1)
    col = np.zeros((C * N, 3), np.float32)
    sel = np.nonzero(hits.hit)[0]
    dn = dirs[sel] / np.linalg.norm(dirs[sel], axis=1, keepdims=True)
    nrm = hits.normal_cam[sel]  # object frame here (the rays were moved into it)
    facing = np.sum(nrm * dn, axis=1)
    cos_i = np.abs(facing)
    nrm = np.where(facing[:, None] > 0, -nrm, nrm)  # towards the camera, as render() does
    light = -R[sel // N, 2, :]  # render()'s default light (0, 0, -1) in the object frame
    lam = np.maximum(np.sum(nrm * light, axis=1), 0.0)
    z = hits.t[sel]  # the camera ray has z = 1: the ray parameter is the depth
    fp = None
    if texel is not None:
        f = 0.5 * (K[0, 0] + K[1, 1]) * ss
        fp = z / (f * np.sqrt(np.maximum(cos_i, 0.05)) * texel[hits.tri[sel]])
    albedo = mesh.colors_at(hits.tri[sel], hits.bary[sel], fp)
    col[sel] = albedo * (_AMBIENT + _DIFFUSE * lam)[:, None].astype(np.float32)
    depth = np.where(hits.hit, hits.t, 0.0)

    def pool(a: np.ndarray) -> np.ndarray:  # (C*N, ...) -> (C, h, w, ...) mean over samples
        a = a.reshape((C, h, ss, w, ss) + a.shape[1:])
        return a.mean(axis=(2, 4))

    covered = pool(hits.hit.astype(np.float32)) > 0.999
    rgb = np.where(covered[..., None], pool(col), 0.0).astype(np.float32)
    return rgb, np.where(covered, pool(depth), 0.0), covered
