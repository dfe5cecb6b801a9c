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
from ..objects.render import Render, RenderItem, render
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


def _place_targets(
    rng: np.random.Generator, cfg: SynthConfig, srcs: list, meshes: list[TexturedMesh]
) -> tuple[list[RenderItem], list[GtPose], list[float]]:
    """Draw the pose of every model object (step 1 of the module docstring).

    Per object, in this order of draws: a uniform rotation, the depth of its bounding-box centre
    uniform in ``[dist_min, dist_max]`` (m), and the centre's pixel uniform in the central
    ``center_region`` fraction of the image.

    Parameters
    ----------
    rng
        The frame's generator (advanced by the draws).
    cfg
        Image size, intrinsics (pixels) and placement ranges.
    srcs
        Model sources (``obj_id``), one per mesh.
    meshes
        Their meshes (object frame, m).

    Returns
    -------
    items : list of RenderItem
        One per object, ``T_cam_obj`` (4, 4), camera frame, metres.
    gt : list of GtPose
        The same poses as ground truth (``R_cam_obj`` (3, 3), ``t_cam_obj`` (3,) m).
    depths : list of float
        Depth of each bounding-box centre in the camera frame (m).
    """
    W, H = cfg.width, cfg.height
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
    return items, gt, zs


def _place_occluder(
    rng: np.random.Generator, cfg: SynthConfig, gt: list[GtPose], meshes: list[TexturedMesh]
) -> RenderItem | None:
    """With probability ``occlusion_prob``, a box between the camera and one target.

    The box sits at a fraction ``frac`` in [0.55, 0.85] of the way from the camera to the
    target's bounding-box centre ``c`` (camera frame), shifted sideways at the target's depth by
    ``off`` in ``[0.3, 0.9] * (r_t + r_o / frac)`` (``r_t`` 0.4 target diameter, ``r_o`` half the
    box's largest extent, m) so that the two silhouettes overlap only partly.

    Parameters
    ----------
    rng
        The frame's generator; one uniform is always drawn (the coin), the rest only when the
        coin says so.
    cfg
        ``occlusion_prob``.
    gt, meshes
        Target poses (camera frame, m) and meshes (object frame, m), one per target.

    Returns
    -------
    RenderItem or None
        The occluder box with ``T_cam_obj`` (4, 4, m), or None when no occluder is drawn.
    """
    if not rng.random() < cfg.occlusion_prob:
        return None
    n_targets = len(gt)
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
    return RenderItem(occ, _pose(_random_rotation(rng), p))


def _place_distractors(rng: np.random.Generator, cfg: SynthConfig) -> list[RenderItem]:
    """``cfg.distractors`` random printed boxes anywhere in the view.

    Each box: size uniform in [30, 120] mm per side, depth uniform in
    ``[dist_min, dist_max + 0.2]`` (m), centre pixel uniform over the whole image, uniform
    rotation.

    Parameters
    ----------
    rng
        The frame's generator.
    cfg
        Count, image size, intrinsics (pixels), depth range.

    Returns
    -------
    list of RenderItem
        The boxes with ``T_cam_obj`` (4, 4), camera frame, metres.
    """
    W, H = cfg.width, cfg.height
    items = []
    for _ in range(cfg.distractors):
        d = _box(rng)
        z = rng.uniform(cfg.dist_min, cfg.dist_max + 0.2)
        u = rng.uniform(0, W)
        v = rng.uniform(0, H)
        p = np.array([(u - cfg.cx) / cfg.fx * z, (v - cfg.cy) / cfg.fy * z, z])
        items.append(RenderItem(d, _pose(_random_rotation(rng), p)))
    return items


def _place_background(
    rng: np.random.Generator, cfg: SynthConfig, target_depths: list[float]
) -> RenderItem:
    """A textured plane behind everything, tilted by up to 0.35 rad about a random axis.

    Parameters
    ----------
    rng
        The frame's generator.
    cfg
        Image size, intrinsics (pixels), stereo ``baseline`` (m, widens the plane).
    target_depths
        Depths of the targets' centres (m); the plane lies 0.2 to 0.6 m behind the farthest.

    Returns
    -------
    RenderItem
        Square plane (1024 px texture) centred on the optical axis, ``T_cam_obj`` (4, 4, m),
        large enough to fill both views.
    """
    from scipy.spatial.transform import Rotation

    W, H = cfg.width, cfg.height
    z_bg = max(target_depths) + rng.uniform(0.2, 0.6)
    half = z_bg * max(W / cfg.fx, H / cfg.fy) * 1.2 + cfg.baseline
    tilt = _random_rotation(rng)
    ax = tilt[:, 0] * rng.uniform(-0.35, 0.35)  # small rotation about a random axis
    Rp = Rotation.from_rotvec(ax).as_matrix()
    return RenderItem(_plane(rng, half, 1024), _pose(Rp, np.array([0, 0, z_bg])))


def _sample_lighting(rng: np.random.Generator, cfg: SynthConfig) -> tuple[dict, float, float]:
    """Draw the light and the camera degradations of a frame (step 3 of the module docstring).

    Parameters
    ----------
    rng
        The frame's generator; draws in order: light direction (3), ambient, diffuse, blur, noise.
    cfg
        Ranges of the weights, blur and noise; ``supersample``.

    Returns
    -------
    shade : dict
        Keyword arguments of :func:`mpgpose.objects.render.render`: ``light_dir_cam`` (3,)
        towards the light in the camera frame (in front: negative z), ``ambient``, ``diffuse``,
        ``supersample``.
    blur : float
        Gaussian blur sigma (pixels).
    noise : float
        Image noise sigma (grey levels of 255).
    """
    ld = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), -rng.uniform(0.5, 1.5)])
    amb = rng.uniform(cfg.ambient_min, cfg.ambient_max)
    dif = rng.uniform(cfg.diffuse_min, cfg.diffuse_max)
    blur = rng.uniform(0, cfg.blur_max)
    nsig = rng.uniform(cfg.noise_min, cfg.noise_max)
    shade = {"light_dir_cam": ld, "ambient": amb, "diffuse": dif,
             "supersample": cfg.supersample}  # fmt: skip
    return shade, blur, nsig


def _write_color(cfg: SynthConfig, out: Path, kind: str, im_id: int, img: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 RGB image as ``out/kind/{im_id:06d}.png`` or ``.jpg``."""
    if cfg.image_format == "png":
        write_png(out / kind / f"{im_id:06d}.png", img)
        return
    import cv2

    from ..io.atomic import write_bytes_atomic

    ok, data = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, cfg.jpg_quality])  # fmt: skip
    write_bytes_atomic(out / kind / f"{im_id:06d}.jpg", data.tobytes())


def _render_images(
    rng: np.random.Generator,
    cfg: SynthConfig,
    items: list[RenderItem],
    shade: dict,
    blur: float,
    noise: float,
    out: Path,
    im_id: int,
) -> Render:
    """Render the left (or only) view, degrade and write it; the right view too for stereo.

    The right camera is the left one moved by ``+baseline`` (m) along its x axis (rectified,
    same K), so the scene moves by ``-baseline`` in its frame.

    Parameters
    ----------
    rng
        The frame's generator (image noise: left image first, then right).
    cfg
        Image size, intrinsics, which images to write.
    items
        Everything in the scene, ``T_cam_obj`` in the left camera frame (m).
    shade, blur, noise
        As returned by :func:`_sample_lighting`.
    out, im_id
        Scene folder and frame id.

    Returns
    -------
    Render
        The left view's render: ``depth`` (H, W) m, ``item`` (H, W) index into ``items``
        (-1 none), ``cos_incidence`` (H, W), ``rgb``.
    """
    K, W, H = cfg.K(), cfg.width, cfg.height
    r = render(items, K, W, H, **shade)
    img = camera_image(r.rgb, rng, blur_sigma=blur, noise_sigma=noise)
    if cfg.rgb:
        _write_color(cfg, out, "rgb", im_id, img)
    if cfg.stereo:
        _write_color(cfg, out, "left", im_id, img)
        T_rl = _pose(np.eye(3), np.array([-cfg.baseline, 0.0, 0.0]))
        items_r = [RenderItem(it.mesh, T_rl @ it.T_cam_obj) for it in items]
        rr = render(items_r, K, W, H, **shade)
        _write_color(cfg, out, "right", im_id,
                     camera_image(rr.rgb, rng, blur_sigma=blur, noise_sigma=noise))  # fmt: skip
    return r


def _write_depth(
    rng: np.random.Generator, cfg: SynthConfig, r: Render, out: Path, im_id: int
) -> np.ndarray | None:
    """Measured depth of the left view: noise and holes, written as ``depth/{im_id:06d}.png``.

    Parameters
    ----------
    rng
        The frame's generator.
    cfg
        Depth noise parameters, ``depth_scale`` (mm per PNG unit); nothing when ``depth`` is off.
    r
        The left view's render (``depth`` (H, W) m, ``cos_incidence`` (H, W)).
    out, im_id
        Scene folder and frame id.

    Returns
    -------
    (H, W) float or None
        Measured depth (m, 0 where missing), None when depth is off.
    """
    if not cfg.depth:
        return None
    dmeas = noisy_depth(
        r.depth, r.cos_incidence, rng, a=cfg.depth_noise_a, b=cfg.depth_noise_b,
        grazing_deg=cfg.grazing_deg, edge_jump=cfg.edge_jump, edge_drop=cfg.edge_drop,
        dropout=cfg.dropout, max_range=cfg.max_range,
    )  # fmt: skip
    write_png(out / "depth" / f"{im_id:06d}.png",
              depth_to_png_values(dmeas, cfg.depth_scale))  # fmt: skip
    return dmeas


def _target_info(
    cfg: SynthConfig,
    items: list[RenderItem],
    n_targets: int,
    r: Render,
    dmeas: np.ndarray | None,
    out: Path,
    im_id: int,
) -> list[dict]:
    """Ground-truth info of each target (step 5): boxes, pixel counts, visible fraction.

    Each target is rendered alone (geometry only) for its unoccluded mask; its visible mask is
    where it wins in the full render. Visible masks are written to ``mask_visib/`` when
    ``cfg.masks``.

    Parameters
    ----------
    cfg
        Image size, intrinsics, ``masks``.
    items
        Scene items; the first ``n_targets`` are the targets (camera frame, m).
    n_targets
        Number of targets.
    r
        The left view's render (``item`` (H, W) index into ``items``).
    dmeas
        (H, W) measured depth (m, 0 missing) or None: ``px_count_valid`` counts visible pixels
        with a depth.
    out, im_id
        Scene folder and frame id.

    Returns
    -------
    list of dict
        One per target, BOP ``scene_gt_info`` fields (boxes ``[x, y, w, h]`` in pixels).
    """
    K, W, H = cfg.K(), cfg.width, cfg.height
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
    return frame_info


def _generate_frame(
    cfg: SynthConfig, srcs: list, meshes: list[TexturedMesh], out: Path, im_id: int
) -> tuple[list[GtPose], list[dict]]:
    """Draw, render and write frame ``im_id`` with its own generator seeded by ``(seed, im_id)``.

    Parameters
    ----------
    cfg
        Validated configuration.
    srcs, meshes
        Model sources and their meshes (object frame, m).
    out
        Scene folder.
    im_id
        Frame id.

    Returns
    -------
    gt : list of GtPose
        Target poses (camera frame, m).
    info : list of dict
        Their ``scene_gt_info`` entries.
    """
    rng = np.random.default_rng([cfg.seed, im_id])
    items, gt, zs = _place_targets(rng, cfg, srcs, meshes)
    n_targets = len(items)
    occ = _place_occluder(rng, cfg, gt, meshes)
    if occ is not None:
        items.append(occ)
    items += _place_distractors(rng, cfg)
    items.append(_place_background(rng, cfg, zs))
    shade, blur, nsig = _sample_lighting(rng, cfg)
    r = _render_images(rng, cfg, items, shade, blur, nsig, out, im_id)
    dmeas = _write_depth(rng, cfg, r, out, im_id)
    return gt, _target_info(cfg, items, n_targets, r, dmeas, out, im_id)


def generate_scene(
    cfg: SynthConfig, out_dir: str | Path, progress: Callable[[int], None] | None = None
) -> dict:
    """Render ``cfg.frames`` frames into the BOP scene folder ``out_dir``; returns a summary.

    Parameters
    ----------
    cfg
        Configuration; validated here (:class:`mpgpose.errors.InputError` naming the field).
    out_dir
        BOP scene folder (created): ``rgb/`` or ``left/`` and ``right/``, ``depth/``,
        ``mask_visib/``, ``scene_camera.json``, ``scene_gt.json``, ``scene_gt_info.json``.
    progress
        Called with 1 after each frame.

    Returns
    -------
    dict
        ``frames``, ``instances``, ``visib_fract_min``, ``distance_min`` and ``distance_max``
        (camera-to-object-origin distance, m).
    """
    cfg.validate()
    out = Path(out_dir)
    srcs = find_models(cfg.models, list(cfg.obj_ids))
    meshes = [load_mesh(s.mesh_path, unit=s.unit) for s in srcs]
    cams: dict[int, CameraInfo] = {}
    gts: dict[int, list[GtPose]] = {}
    infos: dict[int, list[dict]] = {}
    for im_id in range(cfg.frames):
        gts[im_id], infos[im_id] = _generate_frame(cfg, srcs, meshes, out, im_id)
        cams[im_id] = CameraInfo(K=cfg.K(), depth_scale=cfg.depth_scale,
                                 baseline=cfg.baseline if cfg.stereo else None)  # fmt: skip
        if progress:
            progress(1)
    write_scene_camera(out / "scene_camera.json", cams)
    write_scene_gt(out / "scene_gt.json", gts)
    write_scene_gt_info(out / "scene_gt_info.json", infos)
    vis = [i["visib_fract"] for v in infos.values() for i in v]
    dist = [float(np.linalg.norm(g.t_cam_obj)) for v in gts.values() for g in v]
    return {"frames": cfg.frames, "instances": len(vis), "visib_fract_min": min(vis),
            "distance_min": min(dist), "distance_max": max(dist)}  # fmt: skip
