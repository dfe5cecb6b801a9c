"""Synthetic BOP scenes: object poses, clutter, lighting, rendering, sensor noise, ground truth.

Per frame ``im_id`` (its own generator seeded by ``(seed, im_id)``, so frames are independent and
the whole scene is reproducible byte for byte on one machine and lock, in value elsewhere):

1. each model object gets a uniformly random rotation and a position whose depth is uniform in
   ``[dist_min, dist_max]`` (m) and whose projection is uniform in the central image region;
2. a textured, slightly tilted background plane behind everything; ``distractors`` random
   printed boxes around; with probability ``occlusion_prob`` one more box is put between the
   camera and a target so that it hides part of it;
3. a directional light from a random direction in front, random ambient and diffuse weights;
4. ray-cast rendering with supersampling; image blur and noise; depth noise and holes
   (:mod:`mpgpose.synth.noise`); for stereo, the right camera is the left one moved by
   ``+baseline`` along its x axis (rectified, same K);
5. ground truth: ``scene_gt.json`` (model-to-camera, mm), ``scene_gt_info.json`` (boxes, pixel
   counts, visible fraction = visible / unoccluded pixels), ``mask_visib/`` optional.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.bop import (
    CameraInfo,
    GtPose,
    depth_to_png_values,
    write_scene_camera,
    write_scene_gt,
    write_scene_gt_info,
)
from ..objects.mesh import TexturedMesh, load_mesh, write_png
from ..objects.model import find_models
from ..objects.render import RenderItem, render
from ..objects.shipped import make_salt_box
from ..objects.textures import background
from .noise import camera_image, noisy_depth


@dataclass
class SynthConfig:
    """Parameters of ``mpgpose synth`` (documented defaults: configs/synth.yaml)."""

    models: str = "models"
    obj_ids: list[int] = field(default_factory=lambda: [1])
    frames: int = 6
    seed: int = 0
    width: int = 640
    height: int = 480
    fx: float = 600.0
    fy: float = 600.0
    cx: float = 319.5
    cy: float = 239.5
    dist_min: float = 0.4
    dist_max: float = 1.2
    center_region: float = 0.6
    distractors: int = 3
    occlusion_prob: float = 0.5
    ambient_min: float = 0.25
    ambient_max: float = 0.55
    diffuse_min: float = 0.4
    diffuse_max: float = 0.9
    supersample: int = 2
    blur_max: float = 0.8
    noise_min: float = 1.0
    noise_max: float = 3.0
    depth: bool = True
    depth_scale: float = 0.1
    depth_noise_a: float = 0.0005
    depth_noise_b: float = 0.0015
    grazing_deg: float = 78.0
    edge_jump: float = 0.02
    edge_drop: float = 0.7
    dropout: float = 0.003
    max_range: float = 3.0
    rgb: bool = True
    stereo: bool = False
    baseline: float = 0.06
    masks: bool = True
    image_format: str = "png"
    jpg_quality: int = 92

    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def validate(self) -> None:
        def bad(f, msg):
            raise InputError(msg, field=f)

        if self.frames < 1:
            bad("frames", "must be >= 1")
        if not 0 < self.dist_min <= self.dist_max:
            bad("dist_min", "need 0 < dist_min <= dist_max")
        if self.width < 16 or self.height < 16:
            bad("width", "image too small")
        if self.image_format not in ("png", "jpg"):
            bad("image_format", "must be png or jpg")
        if not (self.rgb or self.stereo):
            bad("rgb", "nothing to write: enable rgb or stereo")
        if self.depth_scale <= 0:
            bad("depth_scale", "must be positive")


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.standard_normal(4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def _pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def _plane(rng: np.random.Generator, half: float, tex_px: int) -> TexturedMesh:
    v = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0.0]])
    uv = np.array([[0, 1], [1, 1], [1, 0], [0, 0.0]])  # image rows run along +y (down)
    return TexturedMesh(v, np.array([[0, 1, 2], [0, 2, 3]]), uv=uv,
                        texture=background(tex_px, tex_px, rng), name="background")  # fmt: skip


def _box(rng: np.random.Generator) -> TexturedMesh:
    size = tuple(float(s) for s in rng.uniform(30, 120, 3))
    return make_salt_box(rng, size_mm=size)


def _bbox(mask: np.ndarray) -> list[int]:
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [-1, -1, -1, -1]
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1),
            int(ys.max() - ys.min() + 1)]  # fmt: skip


def generate_scene(
    cfg: SynthConfig, out_dir: str | Path, progress: Callable[[int], None] | None = None
) -> dict:
    """Render ``cfg.frames`` frames into the BOP scene folder ``out_dir``; returns a summary."""
    import cv2

    cfg.validate()
    out = Path(out_dir)
    srcs = find_models(cfg.models, list(cfg.obj_ids))
    meshes = [load_mesh(s.mesh_path, unit=s.unit) for s in srcs]
    K = cfg.K()
    W, H = cfg.width, cfg.height
    cams: dict[int, CameraInfo] = {}
    gts: dict[int, list[GtPose]] = {}
    infos: dict[int, list[dict]] = {}
    ext = ".png" if cfg.image_format == "png" else ".jpg"

    def write_color(kind: str, im_id: int, img: np.ndarray) -> None:
        p = out / kind / f"{im_id:06d}{ext}"
        if ext == ".png":
            write_png(p, img)
        else:
            from ..io.atomic import write_bytes_atomic

            ok, data = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                                    [cv2.IMWRITE_JPEG_QUALITY, cfg.jpg_quality])  # fmt: skip
            write_bytes_atomic(p, data.tobytes())

    for im_id in range(cfg.frames):
        rng = np.random.default_rng([cfg.seed, im_id])
        items: list[RenderItem] = []
        gt = []
        zs = []
        for s, mesh in zip(srcs, meshes, strict=True):
            R = _random_rotation(rng)
            centre = 0.5 * (mesh.vertices.min(0) + mesh.vertices.max(0))
            z = rng.uniform(cfg.dist_min, cfg.dist_max)
            u = cfg.cx + (rng.random() - 0.5) * cfg.center_region * W
            v = cfg.cy + (rng.random() - 0.5) * cfg.center_region * H
            c_cam = np.array([(u - cfg.cx) / cfg.fx * z, (v - cfg.cy) / cfg.fy * z, z])
            T = _pose(R, c_cam - R @ centre)
            items.append(RenderItem(mesh, T))
            gt.append(GtPose(s.obj_id, R, T[:3, 3].copy()))
            zs.append(z)
        n_targets = len(items)
        # occluder between the camera and a target
        if rng.random() < cfg.occlusion_prob:
            j = int(rng.integers(n_targets))
            tc = gt[j].t_cam_obj + gt[j].R_cam_obj @ (
                0.5 * (meshes[j].vertices.min(0) + meshes[j].vertices.max(0))
            )
            frac = rng.uniform(0.55, 0.85)
            occ = _box(rng)
            r_o = 0.5 * float((occ.vertices.max(0) - occ.vertices.min(0)).max())
            r_t = 0.4 * meshes[j].diameter()
            ang = rng.uniform(0, 2 * np.pi)
            # lateral offset at the target's depth: the two silhouettes overlap partly
            off = rng.uniform(0.3, 0.9) * (r_t + r_o / frac)
            p = frac * (tc + off * np.array([np.cos(ang), np.sin(ang), 0.0]))
            items.append(RenderItem(occ, _pose(_random_rotation(rng), p)))
        for _ in range(cfg.distractors):
            d = _box(rng)
            z = rng.uniform(cfg.dist_min, cfg.dist_max + 0.2)
            u = rng.uniform(0, W)
            v = rng.uniform(0, H)
            p = np.array([(u - cfg.cx) / cfg.fx * z, (v - cfg.cy) / cfg.fy * z, z])
            items.append(RenderItem(d, _pose(_random_rotation(rng), p)))
        z_bg = max(zs) + rng.uniform(0.2, 0.6)
        half = z_bg * max(W / cfg.fx, H / cfg.fy) * 1.2 + cfg.baseline
        tilt = _random_rotation(rng)
        ax = tilt[:, 0] * rng.uniform(-0.35, 0.35)  # small rotation about a random axis
        from scipy.spatial.transform import Rotation

        Rp = Rotation.from_rotvec(ax).as_matrix()
        items.append(RenderItem(_plane(rng, half, 1024), _pose(Rp, np.array([0, 0, z_bg]))))
        ld = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), -rng.uniform(0.5, 1.5)])
        amb = rng.uniform(cfg.ambient_min, cfg.ambient_max)
        dif = rng.uniform(cfg.diffuse_min, cfg.diffuse_max)
        blur = rng.uniform(0, cfg.blur_max)
        nsig = rng.uniform(cfg.noise_min, cfg.noise_max)
        shade = {"light_dir_cam": ld, "ambient": amb, "diffuse": dif,
                 "supersample": cfg.supersample}  # fmt: skip
        r = render(items, K, W, H, **shade)
        img = camera_image(r.rgb, rng, blur_sigma=blur, noise_sigma=nsig)
        if cfg.rgb:
            write_color("rgb", im_id, img)
        if cfg.stereo:
            write_color("left", im_id, img)
            T_rl = _pose(np.eye(3), np.array([-cfg.baseline, 0.0, 0.0]))
            items_r = [RenderItem(it.mesh, T_rl @ it.T_cam_obj) for it in items]
            rr = render(items_r, K, W, H, **shade)
            write_color("right", im_id,
                        camera_image(rr.rgb, rng, blur_sigma=blur, noise_sigma=nsig))  # fmt: skip
        dmeas = None
        if cfg.depth:
            dmeas = noisy_depth(
                r.depth, r.cos_incidence, rng, a=cfg.depth_noise_a, b=cfg.depth_noise_b,
                grazing_deg=cfg.grazing_deg, edge_jump=cfg.edge_jump, edge_drop=cfg.edge_drop,
                dropout=cfg.dropout, max_range=cfg.max_range,
            )  # fmt: skip
            write_png(out / "depth" / f"{im_id:06d}.png",
                      depth_to_png_values(dmeas, cfg.depth_scale))  # fmt: skip
        cam = CameraInfo(K=K, depth_scale=cfg.depth_scale,
                         baseline=cfg.baseline if cfg.stereo else None)  # fmt: skip
        cams[im_id] = cam
        gts[im_id] = gt
        frame_info = []
        for j in range(n_targets):
            alone = render([items[j]], K, W, H, shade=False)
            m_all = alone.item == 0
            m_vis = r.item == j
            n_all, n_vis = int(m_all.sum()), int(m_vis.sum())
            n_valid = int((m_vis & (dmeas > 0)).sum()) if dmeas is not None else n_vis
            frame_info.append({
                "bbox_obj": _bbox(m_all), "bbox_visib": _bbox(m_vis), "px_count_all": n_all,
                "px_count_valid": n_valid, "px_count_visib": n_vis,
                "visib_fract": float(n_vis / n_all) if n_all else 0.0,
            })  # fmt: skip
            if cfg.masks:
                write_png(out / "mask_visib" / f"{im_id:06d}_{j:06d}.png",
                          (m_vis * 255).astype(np.uint8))  # fmt: skip
        infos[im_id] = frame_info
        if progress:
            progress(1)
    write_scene_camera(out / "scene_camera.json", cams)
    write_scene_gt(out / "scene_gt.json", gts)
    write_scene_gt_info(out / "scene_gt_info.json", infos)
    vis = [i["visib_fract"] for v in infos.values() for i in v]
    dist = [float(np.linalg.norm(g.t_cam_obj)) for v in gts.values() for g in v]
    return {"frames": cfg.frames, "instances": len(vis), "visib_fract_min": min(vis),
            "distance_min": min(dist), "distance_max": max(dist)}  # fmt: skip
