"""CPU rendering by ray casting (Open3D ``RaycastingScene``): depth, labels, surface points, colour.

Camera model: :mod:`mpgpose.geometry.camera` (pinhole with intrinsics ``K`` in pixels, skew
included, OpenCV axes x right, y down, z forward, pixel centres at integer coordinates). A
rendered item is a mesh with its pose ``T_cam_obj`` (4x4, metres, ``p_cam = R p_obj + t``).
Depth is the z coordinate in the camera frame (metres), as in BOP depth images, 0 where no
surface was hit.

Colour is ``albedo * (ambient + diffuse * max(0, n . l))`` with a directional light, albedo from
the texture (trilinear mip-mapping by the pixel's footprint on the surface) or vertex colours;
optional supersampling anti-aliases edges.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

# The camera model is geometry/camera.py; rays_for_pixels and project stay importable from here
# for objects/teach.py, plots/overlay.py, objects/__init__.py and the tests.
from ..geometry.camera import pixel_rays
from ..geometry.camera import pixel_rays as rays_for_pixels  # noqa: F401
from ..geometry.camera import project as project
from .mesh import TexturedMesh

if TYPE_CHECKING:
    import open3d as o3d


@dataclass
class RenderItem:
    """A mesh placed in the camera frame by ``T_cam_obj`` (4x4, metres)."""

    mesh: TexturedMesh
    T_cam_obj: np.ndarray


@dataclass
class RayHits:
    """Per-ray results of :func:`cast`, flattened to (N,) / (N, k).

    Attributes
    ----------
    hit
        (N,) bool, ray hit a surface.
    item
        (N,) int32 index of the hit item (-1: none).
    tri
        (N,) int64 triangle index within that item's mesh (0 where no hit).
    bary
        (N, 2) barycentric coordinates (b1, b2) of the hit in its triangle.
    t
        (N,) ray parameter (distance along the *unnormalized* direction), inf where no hit.
    normal_cam
        (N, 3) unit geometric normal of the hit triangle, camera frame.
    """

    hit: np.ndarray
    item: np.ndarray
    tri: np.ndarray
    bary: np.ndarray
    t: np.ndarray
    normal_cam: np.ndarray


def pixel_grid(width: int, height: int, ss: int = 1) -> np.ndarray:
    """(height*ss, width*ss, 2) pixel coordinates of sub-pixel sample centres (x, y)."""
    off = (np.arange(ss) + 0.5) / ss - 0.5
    xs = (np.arange(width)[:, None] + off[None, :]).reshape(-1)
    ys = (np.arange(height)[:, None] + off[None, :]).reshape(-1)
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx, gy], axis=-1)


_RAY_CACHE: dict = {}


def image_rays(K: np.ndarray, width: int, height: int, ss: int = 1) -> np.ndarray:
    """(height*ss*width*ss, 3) float32 ray directions (z = 1) of all sample centres, cached."""
    key = (tuple(np.asarray(K, float).reshape(-1)), width, height, ss)
    r = _RAY_CACHE.get(key)
    if r is None:
        if len(_RAY_CACHE) > 8:
            _RAY_CACHE.clear()
        r = pixel_rays(K, pixel_grid(width, height, ss).reshape(-1, 2)).astype(np.float32)
        r.setflags(write=False)
        _RAY_CACHE[key] = r
    return r


def build_scene(items: list[RenderItem]) -> o3d.t.geometry.RaycastingScene:
    """A RaycastingScene with every item's triangles placed in the camera frame."""
    # Open3D costs ~1 s and 200 MB to import: only the ray casting needs it, not `import mpgpose`.
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    for it in items:
        T = np.asarray(it.T_cam_obj, float)
        v = it.mesh.vertices @ T[:3, :3].T + T[:3, 3]
        scene.add_triangles(
            o3d.core.Tensor(v.astype(np.float32)),
            o3d.core.Tensor(it.mesh.faces.astype(np.uint32)),
        )
    return scene


def cast(
    scene: o3d.t.geometry.RaycastingScene, origins: np.ndarray, dirs: np.ndarray, n_items: int
) -> RayHits:
    """Cast rays ``origin + t * dir`` (camera frame, (N,3) each) and return the first hits."""
    import open3d as o3d

    rays = np.empty((len(dirs), 6), np.float32)
    rays[:, :3] = origins
    rays[:, 3:] = dirs
    r = scene.cast_rays(o3d.core.Tensor(rays))
    gid = r["geometry_ids"].numpy()
    hit = gid < n_items  # INVALID_ID is the largest uint32
    item = np.where(hit, gid.astype(np.int64), -1).astype(np.int32)
    tri = np.where(hit, r["primitive_ids"].numpy(), 0).astype(np.int64)
    t = np.where(hit, r["t_hit"].numpy(), np.inf).astype(np.float64)
    bary = r["primitive_uvs"].numpy()
    n = r["primitive_normals"].numpy()  # unit face normals from Open3D
    return RayHits(hit=hit, item=item, tri=tri, bary=bary, t=t, normal_cam=n)


@dataclass
class Render:
    """A rendered view (native resolution unless stated).

    Attributes
    ----------
    depth
        (H, W) float64 z-depth in metres, 0 where nothing was hit.
    item
        (H, W) int32 item index per pixel (-1 background).
    tri, bary
        (H, W) triangle index and (H, W, 2) barycentric coordinates of the hit.
    normal_cam
        (H, W, 3) unit surface normal in the camera frame (geometric, facing the camera or not).
    cos_incidence
        (H, W) |cos| of the angle between the viewing ray and the normal (1 = head-on).
    rgb
        (H, W, 3) float32 shaded colour in [0, 255] (background 0), or None if not shaded.
    """

    depth: np.ndarray
    item: np.ndarray
    tri: np.ndarray
    bary: np.ndarray
    normal_cam: np.ndarray
    cos_incidence: np.ndarray
    rgb: np.ndarray | None = None


def texel_size(mesh: TexturedMesh) -> np.ndarray | None:
    """(F,) metres per texel per triangle (sqrt of 3-D area / texel area); None: no texture."""
    if mesh.texture is None:
        return None
    v = mesh.vertices[mesh.faces]
    a3 = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
    h, w = mesh.texture.shape[:2]
    t = mesh.uv[mesh.faces] * np.array([w, h])
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    a2 = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    return np.sqrt(a3 / np.maximum(a2, 1e-12))


def shade_hits(
    items: list[RenderItem],
    hits: RayHits,
    dirs: np.ndarray,
    K: np.ndarray,
    light_dir_cam: np.ndarray,
    ambient: float,
    diffuse: float,
    ss: int = 1,
) -> np.ndarray:
    """(N, 3) float32 shaded colours of the hits (0 where no hit).

    ``light_dir_cam`` (3,) points from the surface towards the light (camera frame).
    """
    out = np.zeros((len(hits.hit), 3), np.float32)
    ldir = np.asarray(light_dir_cam, float)
    ldir = ldir / np.linalg.norm(ldir)
    f = 0.5 * (K[0, 0] + K[1, 1]) * ss
    for i, it in enumerate(items):
        sel = np.nonzero(hits.item == i)[0]
        if len(sel) == 0:
            continue
        n = hits.normal_cam[sel]
        d = dirs[sel] / np.linalg.norm(dirs[sel], axis=1, keepdims=True)
        # orient normals towards the camera (thin or open meshes are lit from the seen side)
        n = np.where((n * d).sum(1, keepdims=True) > 0, -n, n)
        cos_i = np.abs((n * d).sum(1))
        ts = texel_size(it.mesh)
        fp = None
        if ts is not None:
            z = hits.t[sel] * dirs[sel, 2]
            fp = z / (f * np.sqrt(np.maximum(cos_i, 0.05)) * ts[hits.tri[sel]])
        albedo = it.mesh.colors_at(hits.tri[sel], hits.bary[sel], fp)
        lam = np.maximum((n @ ldir), 0.0)
        out[sel] = albedo * (ambient + diffuse * lam)[:, None].astype(np.float32)
    return out


def render(
    items: list[RenderItem],
    K: np.ndarray,
    width: int,
    height: int,
    *,
    light_dir_cam: np.ndarray | None = None,
    ambient: float = 0.45,
    diffuse: float = 0.6,
    shade: bool = True,
    supersample: int = 2,
    background: np.ndarray | None = None,
) -> Render:
    """Render items seen by a pinhole camera at the origin of the camera frame.

    Parameters
    ----------
    items
        Meshes with their poses ``T_cam_obj``.
    K
        (3, 3) intrinsics in pixels.
    width, height
        Image size in pixels.
    light_dir_cam
        (3,) direction towards a directional light, camera frame; default: from the camera.
    ambient, diffuse
        Shading weights (colour = albedo * (ambient + diffuse * max(0, n.l))).
    shade
        Compute ``rgb``; without it only geometry is cast (faster).
    supersample
        Samples per pixel side for colour (anti-aliasing); geometry uses pixel centres.
    background
        Optional (H, W, 3) image shown where no item was hit.
    """
    K = np.asarray(K, float)
    if light_dir_cam is None:
        light_dir_cam = np.array([0.0, 0.0, -1.0])
    scene = build_scene(items)
    dirs = image_rays(K, width, height, 1)
    hits = cast(scene, np.zeros(3, np.float32), dirs, len(items))
    depth = np.where(hits.hit, hits.t * dirs[:, 2], 0.0)
    dn = dirs / np.sqrt((dirs * dirs).sum(1, keepdims=True))
    cos_i = np.where(hits.hit, np.abs((hits.normal_cam * dn).sum(1)), 0.0)
    res = Render(
        depth=depth.reshape(height, width),
        item=hits.item.reshape(height, width),
        tri=hits.tri.reshape(height, width),
        bary=hits.bary.reshape(height, width, 2),
        normal_cam=hits.normal_cam.reshape(height, width, 3),
        cos_incidence=cos_i.reshape(height, width),
    )
    if not shade:
        return res
    if supersample > 1:
        dirs_s = image_rays(K, width, height, supersample)
        hits_s = cast(scene, np.zeros(3, np.float32), dirs_s, len(items))
    else:
        dirs_s, hits_s = dirs, hits
    col = shade_hits(
        items, hits_s, dirs_s, K, light_dir_cam, ambient, diffuse, ss=max(1, supersample)
    )
    if background is not None:
        bg = np.asarray(background, np.float32)
        if supersample > 1:
            bg = cv2.resize(bg, (width * supersample, height * supersample), cv2.INTER_LINEAR)
        col = np.where(hits_s.hit[:, None], col, bg.reshape(-1, 3))
    img = col.reshape(height * supersample, width * supersample, 3)
    if supersample > 1:
        img = cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)
    res.rgb = img
    return res


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(4, 4) ``T_cam_world`` of a camera at ``eye`` looking at ``target`` (OpenCV axes).

    The camera's -y axis points as close to ``up`` as possible.
    """
    eye, target, up = (np.asarray(a, float) for a in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R_world_cam = np.stack([x, y, z], axis=1)
    T = np.eye(4)
    T[:3, :3] = R_world_cam.T
    T[:3, 3] = -R_world_cam.T @ eye
    return T
