"""Loading frames into :class:`~mpgpose.pipeline.types.Frame`: RGB-D, stereo, single files.

Sources (all lengths in metres once loaded):

* **RGB-D** (BOP scene folder): ``rgb/IIIIII.png|jpg`` (or ``left/`` when there is no ``rgb/``:
  the left camera is the colour camera), ``depth/IIIIII.png`` (uint16, ``depth_mm = value *
  depth_scale``; 0 = missing -> NaN). The depth standard deviation comes from the range-dependent
  noise model ::

      sigma_z(z) = sigma0_m + k_per_m * z**2          (metres; z in metres)

  with ``depth_noise: {sigma0_m: 0.0005, k_per_m: 0.0015}`` by default, the model the synthetic
  data is made with (:func:`mpgpose.synth.noise.depth_sigma`, ``configs/synth.yaml``): 0.74 mm
  at 0.4 m, 2 mm at 1 m.
* **Stereo**: ``left/``, ``right/`` and ``scene_camera.json`` with ``cam_K`` and ``baseline``
  (mm) for rectified pairs -> :func:`mpgpose.perception.stereo.stereo_depth` (depth and its sd
  from the disparity error model). An entry with a raw calibration (``K1``, ``D1``, ``K2``,
  ``D2``, ``R``, ``T`` (mm), ``p_right = R p_left + T``) is rectified first with
  :func:`~mpgpose.perception.stereo.rectify_pair`; the frame then lives in the rectified left
  camera, and :attr:`LoadedFrame.R_out_cam` rotates it back to the raw left (= colour) camera.
* **Single files**: ``--rgb --depth --camera`` or ``--left --right --camera``
  (:func:`load_single_frame`).

Which objects a frame holds: the ``scene_gt.json`` ids of the image when there are any, else the
ids of its detections, else every loaded model; intersected with the loaded models and with
``--obj-id`` (see :class:`SceneFrames`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.bop import (
    CameraInfo,
    check_intrinsics,
    image_path,
    positive_number,
    read_depth,
    read_scene_camera,
)
from ..io.camera_file import read_camera_mapping
from ..io.images import check_image_file
from ..perception.stereo import StereoCalibration, StereoConfig
from ..units import MM
from .config import FRAME_KEYS
from .regions import Detection, regions_from_detections, regions_from_gt_info
from .schema import (
    check_fields,
    check_keys,
    check_mapping,
    check_value,
    read_mapping,
    setting,
    specs,
)
from .types import Frame

SOURCES = ("auto", "rgbd", "stereo")
RAW_STEREO_KEYS = ("K1", "K2", "R", "T")
FOCAL_KEYS = ("fx", "fy", "cx", "cy")


# ---------------------------------------------------------------------- configuration
@dataclass
class DepthNoise:
    """Range-dependent depth noise of an RGB-D sensor: ``sigma_z = sigma0_m + k_per_m z^2``.

    Attributes
    ----------
    sigma0_m
        Noise floor (m). Default 0.0005.
    k_per_m
        Quadratic growth (1/m). Default 0.0015.
    """

    sigma0_m: float = setting(0.0005, gt=0)
    k_per_m: float = setting(0.0015, ge=0)

    def __post_init__(self) -> None:
        check_fields(self, prefix="depth_noise.")  # mpgpose/pipeline/schema.py

    def sd(self, depth: np.ndarray) -> np.ndarray:
        """(H, W) standard deviation (m) of ``depth`` (m); NaN where ``depth`` is NaN."""
        z = np.asarray(depth, np.float64)
        return self.sigma0_m + self.k_per_m * z * z


@dataclass
class FrameConfig:
    """How frames are loaded: depth noise model, stereo matcher, rectification, regions.

    Attributes
    ----------
    depth_noise
        :class:`DepthNoise` of RGB-D depth.
    stereo
        :class:`~mpgpose.perception.stereo.StereoConfig` for stereo sources.
    rectify_alpha
        Free scaling of :func:`~mpgpose.perception.stereo.rectify_pair` for raw pairs (0 keeps
        valid pixels only). Default 0.
    min_detection_score
        Detections scoring below this are ignored. Default 0.
    """

    depth_noise: DepthNoise = field(default_factory=DepthNoise)
    stereo: StereoConfig = field(default_factory=StereoConfig)
    rectify_alpha: float = setting(0.0, ge=0, le=1)
    min_detection_score: float = setting(0.0)

    KEYS = FRAME_KEYS

    def __post_init__(self) -> None:
        check_fields(self)  # the scalar settings; the sections check themselves

    @classmethod
    def from_dict(cls, d: dict | None, file: str | None = None) -> FrameConfig:
        """Build from a mapping holding any of :attr:`KEYS` (other keys are ignored: they
        belong to the estimator's configuration in the same file, its ``features`` and
        sections, which :class:`~mpgpose.pipeline.config.EstimateConfig` checks). The frame
        keys stay at the top level of the file, beside the estimator's sections.

        Every value is checked by :mod:`mpgpose.pipeline.schema` (types strictly; the stereo
        matcher's ranges by :class:`~mpgpose.perception.stereo.StereoConfig`); an error is one
        :class:`InputError` naming ``file``, the key, the value and what was expected.
        """
        d = dict(d or {})
        try:
            dn = check_mapping(d.get("depth_noise"), "depth_noise")
            st = check_mapping(d.get("stereo"), "stereo")
            check_keys(dn, specs(DepthNoise), prefix="depth_noise.")
            check_keys(st, specs(StereoConfig), prefix="stereo.")
            typed = specs(StereoConfig)
            st = {k: check_value(v, typed[k].typ, typed[k].rule, f"stereo.{k}")
                  for k, v in st.items()}  # fmt: skip
            try:
                stereo = StereoConfig(**st)
            except InputError as exc:
                raise InputError(exc.message, field=f"stereo.{exc.field}") from None
            scalars = {k: d[k] for k in ("rectify_alpha", "min_detection_score") if k in d}
            return cls(depth_noise=DepthNoise(**dn), stereo=stereo, **scalars)
        except InputError as exc:
            raise (exc if file is None else exc.with_file(file)) from None

    @classmethod
    def from_yaml(cls, path: str | Path | None) -> FrameConfig:
        """Read the frame keys of a YAML file (``configs/estimate.yaml``); None: defaults."""
        if path is None:
            return cls()
        return cls.from_dict(read_mapping(path), file=str(path))

    def to_dict(self) -> dict:
        """Plain settings (for ``summary.json``)."""
        from dataclasses import asdict

        return {
            "depth_noise": asdict(self.depth_noise),
            "stereo": asdict(self.stereo),
            "rectify_alpha": self.rectify_alpha,
            "min_detection_score": self.min_detection_score,
        }


# ---------------------------------------------------------------------- loaded frame
@dataclass
class LoadedFrame:
    """A :class:`Frame` plus what the run loop needs to place its results.

    Attributes
    ----------
    frame
        The frame handed to the estimator.
    R_out_cam
        (3, 3) rotation from the frame's camera (rectified left for raw stereo) to the camera
        the results are reported in (the raw left / colour camera); identity almost always.
    image
        Path of the colour image (for plots), or None.
    """

    frame: Frame
    R_out_cam: np.ndarray = field(default_factory=lambda: np.eye(3))
    image: Path | None = None


# ---------------------------------------------------------------------- low-level readers
def read_color(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 BGR image (OpenCV order); a truncated file is an :class:`InputError`."""
    import cv2

    check_image_file(path)  # OpenCV would decode a truncated JPEG with only a warning
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError("cannot read image", file=str(path))
    return img


def _bgr_to_rgb(img: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(img[..., ::-1])


def read_depth_m(path: Path, depth_scale: float) -> np.ndarray:
    """(H, W) float64 depth in metres, NaN where missing; PNG (``* depth_scale`` mm) or .npy (m)."""
    path = Path(path)
    if not path.is_file():
        raise InputError("depth image not found", file=str(path))
    if path.suffix.lower() == ".npy":
        try:
            d = np.load(path, allow_pickle=False).astype(np.float64)
        except (ValueError, OSError) as exc:
            raise InputError(f"cannot read .npy: {exc}", file=str(path)) from None
        if d.ndim != 2:
            raise InputError(f"expected an (H, W) array, got {d.shape}", file=str(path))
    else:
        d = read_depth(path, depth_scale)
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(d) & (d > 0), d, np.nan)


def raw_calibration(entry: dict, where: str, file: str | None) -> StereoCalibration | None:
    """A :class:`StereoCalibration` from ``K1, D1, K2, D2, R, T (mm)`` keys, or None if absent."""
    if not any(k in entry for k in RAW_STEREO_KEYS):
        return None

    def nums(key: str, n: int | None) -> np.ndarray:
        if key not in entry:
            raise InputError(f"missing {key} (raw stereo calibration needs K1, K2, R, T)",
                             file=file, field=f"{where}{key}")  # fmt: skip
        try:
            a = np.asarray(entry[key], np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise InputError("expected numbers", file=file, field=f"{where}{key}") from None
        if (n is not None and a.size != n) or not np.all(np.isfinite(a)):
            raise InputError(f"expected {n or 'some'} finite numbers", file=file,
                             field=f"{where}{key}")  # fmt: skip
        return a

    opt = {k: (nums(k, None) if k in entry else np.zeros(0)) for k in ("D1", "D2")}
    return StereoCalibration(
        K1=check_intrinsics(nums("K1", 9), file, f"{where}K1"),
        D1=opt["D1"],
        K2=check_intrinsics(nums("K2", 9), file, f"{where}K2"),
        D2=opt["D2"],
        R=nums("R", 9).reshape(3, 3),
        T=nums("T", 3) / MM,
    )


def read_camera_file(path: str | Path) -> tuple[CameraInfo, StereoCalibration | None]:
    """Read a single-frame ``--camera`` file (JSON or YAML).

    Keys: ``cam_K`` (9 numbers, row-major) or ``fx, fy, cx, cy`` (pixels), optional
    ``depth_scale`` (default 1), ``baseline`` (mm, rectified stereo) or ``K1, D1, K2, D2, R, T``
    (raw stereo; T in mm). A BOP ``scene_camera.json`` holding one entry is accepted too. The
    pinhole matrix is checked by :func:`~mpgpose.io.bop.check_intrinsics` (fx, fy > 0).
    """
    path = Path(path)
    data, prefix = read_camera_mapping(path)
    calib = raw_calibration(data, prefix, str(path))
    focal = [k for k in FOCAL_KEYS if k in data]
    if "cam_K" in data:
        K = check_intrinsics(data["cam_K"], str(path), prefix + "cam_K")
    elif focal:
        if len(focal) < len(FOCAL_KEYS):
            missing = [k for k in FOCAL_KEYS if k not in data]
            raise InputError(f"missing {', '.join(missing)} (the intrinsics are fx, fy, cx, cy "
                             f"in pixels, or cam_K)", file=str(path),
                             field=prefix + missing[0])  # fmt: skip
        try:
            fx, fy, cx, cy = (float(data[k]) for k in FOCAL_KEYS)
        except (TypeError, ValueError):
            raise InputError("fx, fy, cx, cy must be numbers (pixels)", file=str(path),
                             field=prefix + "fx") from None  # fmt: skip
        K = check_intrinsics([fx, 0, cx, 0, fy, cy, 0, 0, 1], str(path), prefix + "fx/fy/cx/cy")
    elif calib is not None:
        K = calib.K1
    else:
        raise InputError(f"missing cam_K: expected cam_K (9 numbers, row-major) or fx, fy, cx, "
                         f"cy (pixels); found keys {sorted(map(str, data))}", file=str(path),
                         field=prefix + "cam_K")  # fmt: skip
    ds = positive_number(data.get("depth_scale", 1.0), path, prefix + "depth_scale")
    b = data.get("baseline")
    b = None if b is None else positive_number(b, path, prefix + "baseline", " (mm)") / MM
    return CameraInfo(K=K, depth_scale=ds, baseline=b), calib


# ---------------------------------------------------------------------- building frames
def rgbd_frame(
    rgb_path: Path,
    depth_path: Path,
    cam: CameraInfo,
    cfg: FrameConfig,
    scene_id: int = 0,
    im_id: int = 0,
) -> LoadedFrame:
    """Frame from a colour image and a depth image (depth sd from ``cfg.depth_noise``)."""
    bgr, depth = _rgbd_images(Path(rgb_path), Path(depth_path), cam)
    frame = Frame(scene_id=scene_id, im_id=im_id, rgb=_bgr_to_rgb(bgr), depth=depth,
                  depth_sd=cfg.depth_noise.sd(depth), K=np.array(cam.K, np.float64),
                  source="rgbd")  # fmt: skip
    return LoadedFrame(frame, np.eye(3), Path(rgb_path))


def stereo_frame(
    left_path: Path,
    right_path: Path,
    cam: CameraInfo,
    calib: StereoCalibration | None,
    cfg: FrameConfig,
    scene_id: int = 0,
    im_id: int = 0,
) -> LoadedFrame:
    """Frame from a stereo pair: rectified (``cam.K``, ``cam.baseline``) or raw (``calib``)."""
    from ..perception.stereo import rectify_pair, stereo_depth

    L, R = _stereo_images(Path(left_path), Path(right_path))
    R_out = np.eye(3)
    if calib is not None:
        rp = rectify_pair(L, R, calib, alpha=cfg.rectify_alpha)
        L, R, K, B = rp.left, rp.right, rp.K_rect, rp.baseline
        R_out = rp.R_rect_left.T  # p_left = R_rect_leftᵀ p_rect
        image = None  # the rectified image is not a file
    else:
        if cam.baseline is None or not cam.baseline > 0:
            raise InputError("stereo needs a baseline (mm) or a raw calibration K1/K2/R/T",
                             field="baseline")  # fmt: skip
        K, B = np.array(cam.K, np.float64), cam.baseline
        image = Path(left_path)
    res = stereo_depth(L, R, K, B, cfg.stereo)
    depth = res.depth.astype(np.float64)
    frame = Frame(scene_id=scene_id, im_id=im_id, rgb=_bgr_to_rgb(L), depth=depth,
                  depth_sd=res.depth_sd.astype(np.float64), K=np.array(K, np.float64),
                  source="stereo")  # fmt: skip
    return LoadedFrame(frame, R_out, image)


def load_single_frame(
    camera: Path,
    cfg: FrameConfig,
    *,
    rgb: Path | None = None,
    depth: Path | None = None,
    left: Path | None = None,
    right: Path | None = None,
    scene_id: int = 0,
    im_id: int = 0,
) -> LoadedFrame:
    """One frame from files: ``rgb`` + ``depth`` or ``left`` + ``right``, and a camera file."""
    kind, cam, calib = _single_camera(camera, rgb, depth, left, right)
    if kind == "rgbd":
        return rgbd_frame(Path(rgb), Path(depth), cam, cfg, scene_id, im_id)
    return stereo_frame(Path(left), Path(right), cam, calib, cfg, scene_id, im_id)


def check_single_frame(
    camera: Path,
    *,
    rgb: Path | None = None,
    depth: Path | None = None,
    left: Path | None = None,
    right: Path | None = None,
) -> None:
    """Every check of :func:`load_single_frame` without building the frame (no stereo
    matching): which files are given, the camera file, the images (decoded) and their sizes.
    Raises :class:`InputError`; run before anything is written."""
    kind, cam, _ = _single_camera(camera, rgb, depth, left, right)
    if kind == "rgbd":
        _rgbd_images(Path(rgb), Path(depth), cam)
    else:
        _stereo_images(Path(left), Path(right))


def single_frame_kind(rgb, depth, left, right) -> str:
    """``"rgbd"`` (``rgb`` and ``depth`` given) or ``"stereo"`` (``left`` and ``right``); any
    other combination of the single-frame files is an :class:`InputError`."""
    if (rgb is not None or depth is not None) and (left is not None or right is not None):
        raise InputError("give --rgb/--depth (RGB-D) or --left/--right (stereo), not both",
                         field="--left" if left is not None else "--right")  # fmt: skip
    if rgb is not None or depth is not None:
        if rgb is None or depth is None:
            raise InputError("an RGB-D frame needs both --rgb and --depth",
                             field="--rgb" if rgb is None else "--depth")  # fmt: skip
        return "rgbd"
    if left is None or right is None:
        raise InputError("a single frame needs --rgb and --depth or --left and --right",
                         field="--left" if left is None else "--right")  # fmt: skip
    return "stereo"


def _single_camera(camera, rgb, depth, left, right):
    """``(kind, CameraInfo, StereoCalibration or None)`` of a single frame, checked."""
    kind = single_frame_kind(rgb, depth, left, right)
    cam, calib = read_camera_file(camera)
    if kind == "stereo" and calib is None and cam.baseline is None:
        raise InputError("stereo needs baseline (mm) or K1/K2/R/T", file=str(camera),
                         field="baseline")  # fmt: skip
    return kind, cam, calib


def _rgbd_images(rgb_path: Path, depth_path: Path, cam: CameraInfo):
    """``(bgr (H, W, 3) uint8, depth (H, W) m)`` of an RGB-D pair of the same size."""
    bgr = read_color(rgb_path)
    depth = read_depth_m(depth_path, cam.depth_scale)
    if depth.shape != bgr.shape[:2]:
        raise InputError(f"depth is {depth.shape[1]}x{depth.shape[0]} but the colour image "
                         f"{bgr.shape[1]}x{bgr.shape[0]}", file=str(depth_path))  # fmt: skip
    return bgr, depth


def _stereo_images(left_path: Path, right_path: Path):
    """``(left, right)`` BGR images of a stereo pair of the same size."""
    L, R = read_color(left_path), read_color(right_path)
    if L.shape != R.shape:
        raise InputError(f"right image is {R.shape[1]}x{R.shape[0]} but the left "
                         f"{L.shape[1]}x{L.shape[0]}", file=str(right_path))  # fmt: skip
    return L, R


# ---------------------------------------------------------------------- scene folders
def _has_images(scene: Path, kind: str) -> bool:
    d = scene / kind
    return d.is_dir() and any(d.iterdir())


def resolve_source(scene: Path, source: str = "auto") -> str:
    """``"rgbd"`` or ``"stereo"`` for a scene folder.

    ``auto``: RGB-D when ``depth/`` holds images (colour from ``rgb/``, else ``left/``), else
    stereo when ``left/`` and ``right/`` do. An explicit choice is checked against the folder.
    """
    if source not in SOURCES:
        raise InputError(f"must be one of {', '.join(SOURCES)}, got {source!r}", field="--source")
    color = _has_images(scene, "rgb") or _has_images(scene, "left")
    rgbd_ok = _has_images(scene, "depth") and color
    stereo_ok = _has_images(scene, "left") and _has_images(scene, "right")
    if source == "auto":
        if rgbd_ok:
            return "rgbd"
        if stereo_ok:
            return "stereo"
        raise InputError("neither depth/ with rgb/ (RGB-D) nor left/ and right/ (stereo)",
                         file=str(scene))  # fmt: skip
    if source == "rgbd" and not rgbd_ok:
        raise InputError("--source rgbd needs depth/ and rgb/ (or left/)", file=str(scene))
    if source == "stereo" and not stereo_ok:
        raise InputError("--source stereo needs left/ and right/", file=str(scene))
    return source


class SceneFrames:
    """Frames of one BOP scene folder, with their objects and regions.

    Parameters
    ----------
    scene_dir
        The scene folder (``scene_camera.json``, images, optional ``scene_gt.json`` and
        ``scene_gt_info.json``).
    scene_id
        Its BOP id.
    source
        ``auto``, ``rgbd`` or ``stereo`` (see :func:`resolve_source`).
    cfg
        :class:`FrameConfig`.
    detections
        Detections of the whole dataset (filtered to this scene here), or None.
    gt_boxes
        Use ``bbox_visib`` of ``scene_gt_info.json`` as regions.
    """

    def __init__(
        self,
        scene_dir: Path,
        scene_id: int,
        source: str = "auto",
        cfg: FrameConfig | None = None,
        detections: list[Detection] | None = None,
        gt_boxes: bool = False,
    ):
        from ..io.bop import read_scene_gt, read_scene_gt_info

        self.dir = Path(scene_dir)
        self.scene_id = int(scene_id)
        self.cfg = cfg or FrameConfig()
        self.source = resolve_source(self.dir, source)
        self.cameras = read_scene_camera(self.dir / "scene_camera.json")
        gt_path = self.dir / "scene_gt.json"
        self.gt = read_scene_gt(gt_path) if gt_path.is_file() else {}
        self.gt_boxes = bool(gt_boxes)
        self.gt_info: dict[int, list[dict]] = {}
        if gt_boxes:
            info_path = self.dir / "scene_gt_info.json"
            if not info_path.is_file():
                raise InputError("--gt-boxes needs scene_gt_info.json", file=str(info_path))
            if not gt_path.is_file():
                raise InputError("--gt-boxes needs scene_gt.json", file=str(gt_path))
            self.gt_info = read_scene_gt_info(info_path)
        self.detections: dict[int, list[Detection]] = {}
        self.use_detections = detections is not None
        for d in detections or []:
            if d.scene_id == self.scene_id:
                self.detections.setdefault(d.im_id, []).append(d)
        self._color_kind = "rgb" if _has_images(self.dir, "rgb") else "left"

    @property
    def im_ids(self) -> list[int]:
        """Image ids of the scene (the keys of ``scene_camera.json``), ascending."""
        return sorted(self.cameras)

    def input_paths(self, im_id: int) -> list[Path]:
        """Image files frame ``im_id`` is read from (for validation before a run)."""
        if self.source == "rgbd":
            return [image_path(self.dir, self._color_kind, im_id),
                    image_path(self.dir, "depth", im_id)]  # fmt: skip
        return [image_path(self.dir, "left", im_id), image_path(self.dir, "right", im_id)]

    def check_inputs(self, im_id: int) -> None:
        """Check, without decoding, the files frame ``im_id`` reads (exist, complete, 16-bit
        depth: :func:`~mpgpose.io.images.check_image_file`) and, for stereo, its geometry."""
        paths = self.input_paths(im_id)
        for p, is_depth in zip(paths, (False, self.source == "rgbd"), strict=True):
            check_image_file(p, depth=is_depth)
        if self.source == "stereo":
            self._stereo_calibration(im_id)

    def _stereo_calibration(self, im_id: int):
        """The raw calibration of image ``im_id`` (None for a rectified pair with a baseline)."""
        cam = self.cameras[im_id]
        file = str(self.dir / "scene_camera.json")
        calib = raw_calibration(cam.extra, f"{im_id}.", file)
        if calib is None and (cam.baseline is None or not cam.baseline > 0):
            raise InputError("stereo needs baseline (mm) or K1/K2/R/T", file=file,
                             field=f"{im_id}.baseline")  # fmt: skip
        return calib

    def objects(self, im_id: int, available: list[int], only: list[int] | None = None) -> list[int]:
        """Objects to estimate in image ``im_id``: scene_gt ids, else detection ids, else all
        ``available``; intersected with ``available`` and ``only``; ascending, unique."""
        ids = sorted({p.obj_id for p in self.gt.get(im_id, [])})
        if not ids and self.detections.get(im_id):
            ids = sorted({d.obj_id for d in self.detections[im_id]})
        if not ids:
            ids = sorted(available)
        keep = set(available) & (set(only) if only else set(available))
        return [i for i in ids if i in keep]

    def regions(self, im_id: int, shape: tuple[int, int]) -> dict[int, np.ndarray]:
        """``obj_id -> (H, W) bool``: from detections or GT boxes (empty dict otherwise)."""
        if self.use_detections:
            return regions_from_detections(
                self.detections.get(im_id, []), shape, self.cfg.min_detection_score
            )
        if self.gt_boxes:
            ids = [p.obj_id for p in self.gt.get(im_id, [])]
            try:
                return regions_from_gt_info(ids, self.gt_info.get(im_id, []), shape)
            except InputError as exc:
                raise InputError(exc.message, file=str(self.dir / "scene_gt_info.json"),
                                 field=f"{im_id}{exc.field or ''}") from None  # fmt: skip
        return {}

    def load(self, im_id: int, available: list[int], only: list[int] | None = None) -> LoadedFrame:
        """Load frame ``im_id`` with its objects and regions."""
        if im_id not in self.cameras:
            raise InputError(f"no entry for image {im_id}",
                             file=str(self.dir / "scene_camera.json"))  # fmt: skip
        cam = self.cameras[im_id]
        if self.source == "rgbd":
            lf = rgbd_frame(*self.input_paths(im_id), cam, self.cfg, self.scene_id, im_id)
        else:
            calib = self._stereo_calibration(im_id)
            lf = stereo_frame(*self.input_paths(im_id), cam, calib, self.cfg, self.scene_id, im_id)
        f = lf.frame
        f.objects = self.objects(im_id, available, only)
        regions = self.regions(im_id, f.depth.shape)
        f.regions = {k: v for k, v in regions.items() if k in f.objects}
        return lf
