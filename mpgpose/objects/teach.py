"""Teaching: SIFT keypoints from views of a mesh, back-projected to the surface and clustered.

Procedure (see docs/models.md):

1. Views: cameras on a Fibonacci sphere of ``n_views`` directions around the mesh centre, at
   each of ``distances`` (m), looking at the centre; rendered with a head light
   (:mod:`mpgpose.objects.render`). Real reference images with ground-truth poses can be added
   (:func:`observe_image`).
2. Per view, SIFT keypoints whose neighbourhood (radius ``max(min_margin_px, margin * size)``)
   lies on the unoccluded object are cast back onto the mesh (exact ray casting at the sub-pixel
   keypoint position): point ``p_obj``, normal, reference direction (the keypoint orientation
   carried to the tangent plane), scale (``size * z / f``), viewing angle.
3. Clustering: detections of the same point (within ``cluster_radius`` m), with similar
   descriptors (L2 between unit descriptors < ``desc_threshold``), orientations (< ``max_dir_deg``)
   and scales (ratio < ``max_scale_ratio``), are merged greedily, strongest first. A taught
   feature's view cone is the largest viewing angle among its detections; its detection rate is
   detections / views in which the point was visible within that cone. Clusters with fewer than
   ``min_obs`` detections are dropped.
4. Symmetry groups: features mapped onto each other by the model's discrete symmetries (same
   position after the transform, similar descriptor) share a ``sym_group``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import cv2
import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from ..perception.sift import detect_sift
from .features import TaughtFeatures
from .mesh import TexturedMesh
from .render import RenderItem, look_at, rays_for_pixels, render


@dataclass
class TeachConfig:
    """Parameters of teaching (defaults documented in configs/teach.yaml)."""

    n_views: int = 80
    distances: list[float] = field(default_factory=lambda: [0.45, 0.8])
    width: int = 640
    height: int = 480
    focal_px: float = 600.0
    supersample: int = 2
    ambient: float = 0.45
    diffuse: float = 0.6
    contrast_threshold: float = 0.03
    margin: float = 1.0
    min_margin_px: float = 4.0
    cluster_radius: float = 0.002
    desc_threshold: float = 0.45
    max_dir_deg: float = 30.0
    max_scale_ratio: float = 1.6
    min_obs: int = 2
    max_view_angle_deg: float = 85.0

    def K(self) -> np.ndarray:
        return np.array([[self.focal_px, 0, (self.width - 1) / 2],
                         [0, self.focal_px, (self.height - 1) / 2], [0, 0, 1.0]])  # fmt: skip


@dataclass
class Observations:
    """Individual keypoint detections back-projected to the mesh (object frame).

    Attributes (M detections): ``p_obj`` (M,3) m, ``normal`` (M,3), ``ref_dir`` (M,3),
    ``scale`` (M,) m, ``desc`` (M,128) float32, ``view_angle_deg`` (M,), ``response`` (M,),
    ``view`` (M,) int view index, ``source`` (M,) int (0 render, 1 image).
    """

    p_obj: np.ndarray
    normal: np.ndarray
    ref_dir: np.ndarray
    scale: np.ndarray
    desc: np.ndarray
    view_angle_deg: np.ndarray
    response: np.ndarray
    view: np.ndarray
    source: np.ndarray

    @staticmethod
    def concat(obs: list[Observations]) -> Observations:
        names = list(Observations.__dataclass_fields__)
        if not obs:
            z = np.zeros((0,))
            return Observations(z.reshape(0, 3), z.reshape(0, 3), z.reshape(0, 3), z,
                                np.zeros((0, 128), np.float32), z, z, z.astype(int),
                                z.astype(int))  # fmt: skip
        return Observations(**{n: np.concatenate([getattr(o, n) for o in obs]) for n in names})


def view_directions(n: int) -> np.ndarray:
    """(n, 3) unit vectors on a Fibonacci sphere (deterministic, nearly uniform)."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = i * np.pi * (3 - np.sqrt(5))
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


def teaching_poses(mesh: TexturedMesh, cfg: TeachConfig) -> list[np.ndarray]:
    """The ``T_cam_obj`` (4x4) of every teaching view: sphere directions x distances."""
    centre = 0.5 * (mesh.vertices.min(0) + mesh.vertices.max(0))
    dirs = view_directions(cfg.n_views)
    out = []
    for d in cfg.distances:
        for k, v in enumerate(dirs):
            up = np.array([0.0, 0.0, 1.0]) if abs(v[2]) < 0.99 else np.array([0.0, 1.0, 0.0])
            u0 = _unit(up - np.dot(up, v) * v)
            a = np.cross(v, u0)
            roll = k * 2.39996  # golden-angle roll varies the pixel grid between views
            up_r = np.cos(roll) * u0 + np.sin(roll) * a
            out.append(look_at(centre + d * v, centre, up_r))
    return out


class MeshCaster:
    """A RaycastingScene of one mesh in its object frame, for back-projection."""

    def __init__(self, mesh: TexturedMesh):
        self.mesh = mesh
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor(mesh.vertices.astype(np.float32)),
            o3d.core.Tensor(mesh.faces.astype(np.uint32)),
        )

    def cast(self, origin_obj: np.ndarray, dirs_obj: np.ndarray):
        """First hits of rays from (3,) origin along (N,3) dirs: (hit, t, tri, bary)."""
        rays = np.concatenate([np.broadcast_to(origin_obj, dirs_obj.shape), dirs_obj], 1)
        r = self.scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))
        t = r["t_hit"].numpy().astype(np.float64)
        hit = np.isfinite(t)
        tri = np.where(hit, r["primitive_ids"].numpy().astype(np.int64), 0)
        return hit, t, tri, r["primitive_uvs"].numpy().astype(np.float64)


def observe(
    caster: MeshCaster,
    image: np.ndarray,
    K: np.ndarray,
    T_cam_obj: np.ndarray,
    valid: np.ndarray,
    cfg: TeachConfig,
    view_index: int,
    source: int = 0,
) -> Observations:
    """Detect SIFT in ``image`` and back-project keypoints onto the mesh.

    Parameters
    ----------
    caster
        The mesh in its object frame.
    image
        (H, W, 3) RGB image.
    K
        (3, 3) intrinsics.
    T_cam_obj
        (4, 4) object-to-camera pose of the mesh in this image (metres).
    valid
        (H, W) bool: pixels showing the (unoccluded) object; keypoints need their neighbourhood
        inside it.
    """
    kp, desc = detect_sift(image, valid, contrast_threshold=cfg.contrast_threshold)
    if len(kp) == 0:
        return Observations.concat([])
    dist_in = cv2.distanceTransform(valid.astype(np.uint8), cv2.DIST_L2, 5)
    xi = np.clip(np.rint(kp.xy[:, 0]).astype(int), 0, valid.shape[1] - 1)
    yi = np.clip(np.rint(kp.xy[:, 1]).astype(int), 0, valid.shape[0] - 1)
    keep = dist_in[yi, xi] >= np.maximum(cfg.min_margin_px, cfg.margin * kp.size)
    kp, desc = kp.subset(np.nonzero(keep)[0]), desc[keep]
    if len(kp) == 0:
        return Observations.concat([])
    R, t = T_cam_obj[:3, :3], T_cam_obj[:3, 3]
    o_obj = -R.T @ t  # camera centre in the object frame
    d_cam = rays_for_pixels(K, kp.xy)
    d_obj = d_cam @ R  # = (R^T d)^T
    hit, tt, tri, bary = caster.cast(o_obj, d_obj)
    p_obj = o_obj + tt[:, None] * d_obj
    n_obj = caster.mesh.interpolated_normals(tri, bary)
    to_cam = o_obj - p_obj
    to_cam /= np.maximum(np.linalg.norm(to_cam, axis=1, keepdims=True), 1e-12)
    flip = (n_obj * to_cam).sum(1) < 0  # seen from the back side of a thin/open mesh
    n_obj = np.where(flip[:, None], -n_obj, n_obj)
    cosang = np.clip((n_obj * to_cam).sum(1), -1, 1)
    ang = np.degrees(np.arccos(cosang))
    # reference direction: a pixel half a keypoint size along the orientation, on the tangent plane
    xy2 = kp.xy + 0.5 * kp.size[:, None] * kp.directions()
    d2 = rays_for_pixels(K, xy2) @ R
    den = (d2 * n_obj).sum(1)
    s = ((p_obj - o_obj) * n_obj).sum(1) / np.where(np.abs(den) > 1e-12, den, 1e-12)
    q = o_obj + s[:, None] * d2 - p_obj
    q -= (q * n_obj).sum(1, keepdims=True) * n_obj
    qn = np.linalg.norm(q, axis=1)
    z = (p_obj @ R.T + t)[:, 2]
    ok = hit & (ang < cfg.max_view_angle_deg) & (qn > 1e-9) & (s > 0)
    idx = np.nonzero(ok)[0]
    return Observations(
        p_obj=p_obj[idx],
        normal=n_obj[idx],
        ref_dir=q[idx] / qn[idx, None],
        scale=kp.size[idx] * z[idx] / (0.5 * (K[0, 0] + K[1, 1])),
        desc=desc[idx],
        view_angle_deg=ang[idx],
        response=kp.response[idx],
        view=np.full(len(idx), view_index, np.int64),
        source=np.full(len(idx), source, np.int64),
    )


def _unit(a: np.ndarray) -> np.ndarray:
    return a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)


def cluster_observations(obs: Observations, cfg: TeachConfig) -> tuple[np.ndarray, int]:
    """Greedy clustering of detections (strongest first); returns (labels (M,), n_clusters)."""
    M = len(obs.scale)
    labels = np.full(M, -1, np.int64)
    if M == 0:
        return labels, 0
    order = np.lexsort((np.arange(M), -obs.response))
    tree = cKDTree(obs.p_obj)
    neigh = tree.query_ball_point(obs.p_obj, cfg.cluster_radius)
    du = _unit(obs.desc.astype(np.float64))
    cos_dir = np.cos(np.radians(cfg.max_dir_deg))
    lsr = np.log(cfg.max_scale_ratio)
    ls = np.log(obs.scale)
    k = 0
    for i in order:
        if labels[i] >= 0:
            continue
        nb = np.asarray(neigh[i], dtype=np.int64)
        nb = nb[labels[nb] < 0]
        ok = np.linalg.norm(du[nb] - du[i], axis=1) < cfg.desc_threshold
        ok &= (obs.ref_dir[nb] @ obs.ref_dir[i]) > cos_dir
        ok &= np.abs(ls[nb] - ls[i]) < lsr
        labels[nb[ok]] = k
        labels[i] = k
        k += 1
    return labels, k


def visible_counts(
    caster: MeshCaster,
    positions: np.ndarray,
    normals: np.ndarray,
    cone_deg: np.ndarray,
    poses: list[np.ndarray],
    K: np.ndarray,
    width: int,
    height: int,
    tol: float = 1e-3,
) -> np.ndarray:
    """(N,) number of views in which each point is in the image, unoccluded and inside its cone."""
    cnt = np.zeros(len(positions), np.int64)
    cos_cone = np.cos(np.radians(np.minimum(cone_deg, 89.9)))
    for T in poses:
        R, t = T[:3, :3], T[:3, 3]
        o = -R.T @ t
        v = positions - o
        dist = np.linalg.norm(v, axis=1)
        cosang = -(normals * v).sum(1) / np.maximum(dist, 1e-12)
        p_cam = positions @ R.T + t
        uv = p_cam[:, :2] / p_cam[:, 2:3] * np.array([K[0, 0], K[1, 1]]) + K[:2, 2]
        inside = (uv[:, 0] > 0) & (uv[:, 0] < width - 1) & (uv[:, 1] > 0) & (uv[:, 1] < height - 1)
        cand = np.nonzero(inside & (cosang >= cos_cone) & (p_cam[:, 2] > 0))[0]
        if len(cand) == 0:
            continue
        hit, tt, _, _ = caster.cast(o, v[cand] / dist[cand, None])
        vis = hit & (np.abs(tt - dist[cand]) < tol)
        cnt[cand[vis]] += 1
    return cnt


def symmetry_groups(
    positions: np.ndarray, desc: np.ndarray, symmetries: list[np.ndarray], radius: float,
    desc_threshold: float,
) -> np.ndarray:  # fmt: skip
    """(N,) group ids: features that a symmetry maps onto each other (union-find) share one."""
    n = len(positions)
    parent = np.arange(n)

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    if n and symmetries:
        tree = cKDTree(positions)
        du = _unit(desc.astype(np.float64))
        for T in symmetries:
            moved = positions @ np.asarray(T)[:3, :3].T + np.asarray(T)[:3, 3]
            for i, nb in enumerate(tree.query_ball_point(moved, radius)):
                for j in nb:
                    if np.linalg.norm(du[i] - du[j]) < desc_threshold:
                        a, b = find(i), find(j)
                        if a != b:
                            parent[max(a, b)] = min(a, b)
    roots = np.array([find(i) for i in range(n)], np.int64)
    _, g = np.unique(roots, return_inverse=True)
    return g.astype(np.int64)


def features_from_observations(
    obs: Observations,
    cfg: TeachConfig,
    caster: MeshCaster,
    poses: list[np.ndarray],
    symmetries: list[np.ndarray] | None = None,
) -> tuple[TaughtFeatures, dict]:
    """Cluster detections into taught features; returns (features, statistics)."""
    labels, k = cluster_observations(obs, cfg)
    counts = np.bincount(labels, minlength=k)
    keep = np.nonzero(counts >= cfg.min_obs)[0]
    remap = np.full(k, -1, np.int64)
    remap[keep] = np.arange(len(keep))
    lab = remap[labels]
    sel = lab >= 0
    lab, o = lab[sel], {n: getattr(obs, n)[sel] for n in Observations.__dataclass_fields__}
    nk = len(keep)

    def mean_of(a: np.ndarray) -> np.ndarray:
        s = np.zeros((nk,) + a.shape[1:], np.float64)
        np.add.at(s, lab, a)
        return s / np.bincount(lab, minlength=nk).reshape((nk,) + (1,) * (a.ndim - 1))

    pos = mean_of(o["p_obj"])
    nrm = _unit(mean_of(o["normal"]))
    ref = mean_of(o["ref_dir"])
    ref = _unit(ref - (ref * nrm).sum(1, keepdims=True) * nrm)
    desc_n = mean_of(np.linalg.norm(o["desc"], axis=1, keepdims=True).astype(np.float64))
    desc = _unit(mean_of(_unit(o["desc"].astype(np.float64)))) * desc_n
    scale = np.zeros(nk)
    cone = np.zeros(nk)
    order = np.argsort(lab, kind="stable")
    bounds = np.searchsorted(lab[order], np.arange(nk + 1))
    for c in range(nk):
        m = order[bounds[c] : bounds[c + 1]]
        scale[c] = np.median(o["scale"][m])
        cone[c] = o["view_angle_deg"][m].max()
    n_obs = np.bincount(lab, minlength=nk)
    n_rend = np.bincount(lab[o["source"] == 0], minlength=nk)
    cone_eval = np.maximum(cone, 5.0)
    K = cfg.K()
    vis = visible_counts(caster, pos, nrm, cone_eval, poses, K, cfg.width, cfg.height)
    rate = np.where(vis > 0, np.minimum(n_rend / np.maximum(vis, 1), 1.0), 0.0)
    src = np.zeros(nk, np.int64)
    np.maximum.at(src, lab, o["source"])
    groups = symmetry_groups(pos, desc, symmetries or [], 2 * cfg.cluster_radius,
                             cfg.desc_threshold)  # fmt: skip
    feats = TaughtFeatures(
        positions=pos, normals=nrm, ref_dirs=ref, scales=scale,
        descriptors=desc.astype(np.float32), view_cone_deg=cone, n_obs=n_obs.astype(np.int64),
        detect_rate=rate, sym_group=groups, source=src,
    )  # fmt: skip
    stats = {
        "detections": int(len(obs.scale)),
        "clusters": int(k),
        "features": int(nk),
        "median_view_cone_deg": float(np.median(cone)) if nk else 0.0,
        "median_n_obs": float(np.median(n_obs)) if nk else 0.0,
        "symmetry_groups": int(groups.max() + 1) if nk else 0,
    }
    return feats, stats


def teach_sources(path, obj_ids: list[int] | None = None, unit: str = "mm") -> list:
    """The objects ``mpgpose teach`` teaches: :func:`~mpgpose.objects.model.find_models` plus ids.

    BOP object ids are integers ``>= 1``; every id given must be one. A BOP ``models/`` folder
    gives its ``obj_XXXXXX`` meshes (all, or those in ``obj_ids``). A single mesh file gets
    ``obj_ids[0]`` (exactly one id) as its object id; without it, the id in its name
    ``obj_XXXXXX.*``; a mesh with neither is a user mistake (an id 0 is no BOP id). A mesh named
    ``obj_M`` given another id is a mistake too.

    Returns
    -------
    list of :class:`~mpgpose.objects.model.ModelSource` (``info`` from the mesh folder's
    ``models_info.json`` under the chosen id, when present).

    Raises
    ------
    InputError
        Naming ``--obj-id`` (or the file) and what was expected.
    """
    from pathlib import Path

    from ..errors import InputError
    from .model import _OBJ_RE, _maybe_info, find_models

    ids = list(obj_ids or [])
    bad = [i for i in ids if i < 1]
    if bad:
        raise InputError(f"BOP object ids start at 1, got {bad[0]}", field="--obj-id")
    srcs = find_models(path, ids or None, unit=unit)
    if not Path(path).is_file():
        return srcs
    src = srcs[0]
    named = _OBJ_RE.match(src.mesh_path.stem)
    if len(ids) > 1:
        raise InputError(f"a single mesh takes one object id, got {len(ids)}", field="--obj-id")
    if ids and named and int(named.group(1)) != ids[0]:
        raise InputError(f"the file name says object {int(named.group(1))}, --obj-id says "
                         f"{ids[0]}", file=str(path), field="--obj-id")  # fmt: skip
    if not ids and src.obj_id < 1:
        raise InputError("a mesh not named obj_XXXXXX needs its BOP object id: pass --obj-id N "
                         "(N >= 1)", file=str(path), field="--obj-id")  # fmt: skip
    if ids:
        src.obj_id = ids[0]
        src.info = _maybe_info(src.mesh_path.parent).get(ids[0])
    return [src]


def teach_from_renders(
    mesh: TexturedMesh,
    cfg: TeachConfig,
    symmetries: list[np.ndarray] | None = None,
    extra_observations: list[Observations] | None = None,
    progress: Callable[[int], None] | None = None,
) -> tuple[TaughtFeatures, dict]:
    """Teach ``mesh``: render the view sphere, detect, back-project, cluster.

    Parameters
    ----------
    mesh
        Coloured mesh in metres.
    cfg
        Teaching parameters.
    symmetries
        Discrete symmetries (4x4 ``T_obj_obj``, m) for the ``sym_group`` column.
    extra_observations
        Detections from real reference images (:func:`observe_image`), merged before clustering.
    progress
        Called with 1 after each view (e.g. a tqdm ``update``).

    Returns
    -------
    features, statistics
    """
    caster = MeshCaster(mesh)
    K = cfg.K()
    poses = teaching_poses(mesh, cfg) if cfg.n_views > 0 else []
    obs = []
    for i, T in enumerate(poses):
        r = render([RenderItem(mesh, T)], K, cfg.width, cfg.height, ambient=cfg.ambient,
                   diffuse=cfg.diffuse, supersample=cfg.supersample)  # fmt: skip
        img = np.clip(np.rint(r.rgb), 0, 255).astype(np.uint8)
        obs.append(observe(caster, img, K, T, r.item == 0, cfg, i))
        if progress:
            progress(1)
    obs += list(extra_observations or [])
    allobs = Observations.concat(obs)
    feats, stats = features_from_observations(allobs, cfg, caster, poses, symmetries)
    stats["views"] = len(poses)
    feats.meta["teach"] = {"config": asdict(cfg), "stats": stats}
    return feats, stats


def observe_scene(
    caster: MeshCaster,
    scene_dir,
    obj_id: int,
    cfg: TeachConfig,
    view_offset: int = 0,
    depth_tol: float = 0.01,
) -> tuple[list[Observations], int]:
    """Detections from real reference frames in BOP layout with ground-truth poses.

    For every frame of ``scene_dir`` annotated with ``obj_id``: the mesh is rendered at the GT
    pose; pixels count as the object where the render hits it and, when a depth image exists,
    the measured depth agrees within ``depth_tol + 2% z`` (or is missing) -- occluders are cut
    out. SIFT keypoints inside are back-projected like rendered ones (``source = 1``).

    Returns
    -------
    observations, number of frames used
    """
    from pathlib import Path

    from ..io.bop import image_path, read_depth, read_scene_camera, read_scene_gt
    from .mesh import read_image

    scene_dir = Path(scene_dir)
    cams = read_scene_camera(scene_dir / "scene_camera.json")
    gts = read_scene_gt(scene_dir / "scene_gt.json")
    out, used = [], 0
    for im_id in sorted(gts):
        for gt in gts[im_id]:
            if gt.obj_id != obj_id or im_id not in cams:
                continue
            rgb_p = image_path(scene_dir, "rgb", im_id)
            if not rgb_p.is_file():
                rgb_p = image_path(scene_dir, "left", im_id)
            img = read_image(rgb_p)
            h, w = img.shape[:2]
            K = cams[im_id].K
            T = gt.T_cam_obj
            U, _, Vt = np.linalg.svd(T[:3, :3])
            T[:3, :3] = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
            r = render([RenderItem(caster.mesh, T)], K, w, h, shade=False)
            valid = r.item == 0
            dp = image_path(scene_dir, "depth", im_id)
            if dp.is_file():
                dm = read_depth(dp, cams[im_id].depth_scale)
                ok = (dm <= 0) | (np.abs(dm - r.depth) < depth_tol + 0.02 * r.depth)
                valid &= ok
            valid = cv2.erode(valid.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
            out.append(observe(caster, img, K, T, valid, cfg, view_offset + used, source=1))
            used += 1
    return out, used
