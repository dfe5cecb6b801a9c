"""``mpgpose depth``: stereo pairs -> depth with per-pixel standard deviation (docs/stereo.md)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import typer

from ..errors import InputError
from ._app import app
from .teach_cmd import load_yaml_config

MM = 1000.0


# ---------------------------------------------------------------------- camera files
def _nums(v, n: int, file: Path, fld: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InputError("expected numbers", file=str(file), field=fld) from exc
    if (n and a.size != n) or not np.all(np.isfinite(a)):
        raise InputError(f"expected {n or 'some'} finite numbers, got {a.size}", file=str(file),
                         field=fld)  # fmt: skip
    return a


def load_stereo_camera(path: Path) -> dict:
    """Read a ``--camera`` file; return ``{"K", "baseline" (m), "doffs"}`` or ``{"calib"}``.

    Accepted: a Middlebury ``calib.txt``; or JSON/YAML holding either a rectified camera
    (``cam_K`` 9 numbers, ``baseline`` mm, optional ``doffs`` px) or a raw calibration
    (``K1``, ``K2`` 9 numbers, optional ``D1``, ``D2``, ``R`` 9 numbers, ``T`` 3 numbers mm with
    ``p_right = R p_left + T``); a BOP ``scene_camera.json`` with one entry is accepted too.
    """
    from ..io.camera_file import read_camera_mapping
    from ..pipeline.frames import raw_calibration

    if not path.is_file():
        raise InputError("camera file not found", file=str(path))
    if path.suffix.lower() == ".txt":
        from ..io.middlebury import read_middlebury_calib

        c = read_middlebury_calib(path)
        return {"K": c.K0, "baseline": c.baseline, "doffs": c.doffs}
    data, prefix = read_camera_mapping(path)
    if "K1" in data:
        return {"calib": raw_calibration(data, prefix, str(path))}
    if "cam_K" not in data:
        raise InputError("missing cam_K (rectified) or K1/K2/R/T (raw calibration)",
                         file=str(path), field=prefix + "cam_K")  # fmt: skip
    K = _nums(data["cam_K"], 9, path, prefix + "cam_K").reshape(3, 3)
    if "baseline" not in data:
        raise InputError("missing baseline (mm)", file=str(path), field=prefix + "baseline")
    b = float(_nums(data["baseline"], 1, path, prefix + "baseline")[0]) / MM
    if b <= 0:
        raise InputError("must be > 0 (mm)", file=str(path), field=prefix + "baseline")
    doffs = float(_nums(data.get("doffs", 0.0), 1, path, prefix + "doffs")[0])
    return {"K": K, "baseline": b, "doffs": doffs}


def _read_image(path: Path):
    import cv2

    if not path.is_file():
        raise InputError("image not found", file=str(path))
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError("cannot read image", file=str(path))
    return img


def _png_bytes(values: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", values)
    if not ok:
        raise InputError("PNG encoding failed")
    return buf.tobytes()


def _npy_bytes(a: np.ndarray) -> bytes:
    b = io.BytesIO()
    np.save(b, a, allow_pickle=False)
    return b.getvalue()


def _to_png(x_m: np.ndarray, scale: float) -> tuple[np.ndarray, int]:
    """metres -> uint16 (mm / scale), 0 where NaN or out of range; also the overflow count."""
    v = np.asarray(x_m, np.float64) * MM / scale
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(v) & (v >= 0.5)
        over = ok & (v > 65535.0)
    out = np.where(ok & ~over, np.rint(np.where(ok, v, 0.0)), 0.0).astype(np.uint16)
    return out, int(over.sum())


# ---------------------------------------------------------------------- command
@app.command("depth")
def depth_cmd(
    scene_dir: Path = typer.Argument(
        None, help="BOP stereo scene: left/, right/ (rectified) and scene_camera.json with cam_K "
        "and baseline (mm). Omit when using --left/--right/--camera."),
    out: Path = typer.Option(
        ..., "--out", help="Output folder: depth/ and depth_sd/ (uint16 PNG), disparity/ (.npy, "
        "float32 px, NaN invalid), scene_camera.json (K, depth_scale, depth_sd_scale, baseline)."),
    im_id: list[int] = typer.Option(
        None, "--im-id", help="Process only these image ids (repeatable; default all in "
        "scene_camera.json). In pair mode: the id to write (default 0)."),
    left: Path = typer.Option(None, "--left", help="Single pair mode: left image."),
    right: Path = typer.Option(None, "--right", help="Single pair mode: right image."),
    camera: Path = typer.Option(
        None, "--camera", help="Single pair mode: JSON/YAML with cam_K + baseline (mm) [+ doffs "
        "px] for a rectified pair, or K1, D1, K2, D2, R, T (mm; p_right = R p_left + T) for a raw "
        "pair (rectified first); or a Middlebury calib.txt."),
    config: Path = typer.Option(
        None, "--config", help="YAML with matcher parameters (configs/stereo.yaml lists all, with "
        "the defaults); command-line options override it."),
    min_disparity: int = typer.Option(
        None, "--min-disparity", help="Smallest disparity searched, px (default 0)."),
    num_disparities: int = typer.Option(
        None, "--num-disparities", help="Disparities searched, multiple of 16 (default 128)."),
    block_size: int = typer.Option(None, "--block-size", help="Odd block size, px (default 5)."),
    p1: float = typer.Option(None, "--p1", help="SGM 1-px step penalty factor (default 8)."),
    p2: float = typer.Option(None, "--p2", help="SGM larger-step penalty factor (default 32)."),
    disp12_max_diff: int = typer.Option(
        None, "--disp12-max-diff", help="OpenCV integer left-right check, px; -1 off (default 1)."),
    uniqueness_ratio: int = typer.Option(
        None, "--uniqueness-ratio", help="Uniqueness margin, percent (default 10)."),
    speckle_window_size: int = typer.Option(
        None, "--speckle-window-size", help="Largest speckle blob removed, px; 0 off (default "
        "100)."),
    speckle_range: int = typer.Option(
        None, "--speckle-range", help="Disparity variation inside a speckle, px (default 2)."),
    pre_filter_cap: int = typer.Option(
        None, "--pre-filter-cap", help="Prefilter clip (default 63)."),
    mode: str = typer.Option(
        None, "--mode", help="SGBM mode: sgbm, hh, sgbm3way, hh4 (default sgbm)."),
    color: bool = typer.Option(
        None, "--color/--gray", help="Match on colour or grey (default grey)."),
    lr_check: bool = typer.Option(
        None, "--lr-check/--no-lr-check", help="Explicit sub-pixel left-right check (default on)."),
    lr_max_diff: float = typer.Option(
        None, "--lr-max-diff", help="Largest left-right disagreement kept, px (default 1)."),
    sigma_d: float = typer.Option(
        None, "--sigma-d", help="Disparity sd floor, px (default 0.25)."),
    lr_gain: float = typer.Option(
        None, "--lr-gain", help="Weight of the left-right disagreement in the disparity sd "
        "(default 1)."),
    pad_border: bool = typer.Option(
        None, "--pad-border/--no-pad-border", help="Pad by the search range so border columns "
        "get disparities too (default on)."),
    refine_iterations: int = typer.Option(
        None, "--refine-iterations", help="Gauss-Newton sub-pixel refinement steps after SGBM, "
        "0 off (default 2)."),
    refine_radius: int = typer.Option(
        None, "--refine-radius", help="Refinement window half side, px (default 3)."),
    alpha: float = typer.Option(
        0.0, "--alpha", help="Raw pairs: rectification free scaling, 0 = valid pixels only, 1 = "
        "all pixels."),
    depth_scale: float = typer.Option(
        0.1, "--depth-scale", help="depth_mm = PNG value * depth_scale (also for depth_sd/); "
        "0.1 covers 0-6.5 m. Depths beyond the range are written as 0 (missing)."),
    npy: bool = typer.Option(
        False, "--npy/--no-npy", help="Also write depth/ and depth_sd/ as float32 .npy (m, NaN "
        "invalid)."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:  # fmt: skip
    """Stereo depth with per-pixel uncertainty (SGBM, left-right check, sigma_z = z^2 sigma_d/fB).

    Depth is along the optical axis of the rectified left camera. Every input is checked before
    anything is written; each output file is written atomically.
    """
    from tqdm import tqdm

    from ..io.atomic import write_bytes_atomic
    from ..io.bop import CameraInfo, image_path, read_scene_camera, write_scene_camera
    from ..perception.stereo import StereoConfig, rectify_pair, stereo_depth

    allowed = StereoConfig.field_names()
    cfgd = load_yaml_config(config, allowed, "stereo")
    loc = dict(locals())
    cfgd.update({k: loc[k] for k in allowed if loc.get(k) is not None})
    try:
        cfg = StereoConfig(**cfgd)
    except TypeError as exc:
        raise InputError(str(exc), file=None if config is None else str(config)) from exc
    except InputError as exc:
        fld = f"--{exc.field.replace('_', '-')}" if exc.field else None
        raise InputError(exc.message, file=None if config is None else str(config),
                         field=fld) from exc  # fmt: skip
    if not (depth_scale > 0):
        raise InputError(f"must be > 0, got {depth_scale}", field="--depth-scale")

    pair_mode = any(x is not None for x in (left, right, camera))
    jobs = []  # (im_id, left path, right path, camera dict)
    if pair_mode:
        if scene_dir is not None:
            raise InputError("give either SCENE_DIR or --left/--right/--camera, not both",
                             field="SCENE_DIR")  # fmt: skip
        for name, v in (("--left", left), ("--right", right), ("--camera", camera)):
            if v is None:
                raise InputError("single pair mode needs --left, --right and --camera",
                                 field=name)  # fmt: skip
        if im_id and len(im_id) > 1:
            raise InputError("single pair mode writes one image id", field="--im-id")
        cam = load_stereo_camera(camera)
        jobs.append((im_id[0] if im_id else 0, left, right, cam))
    else:
        if scene_dir is None:
            raise InputError("need SCENE_DIR or --left/--right/--camera", field="SCENE_DIR")
        if not scene_dir.is_dir():
            raise InputError("scene folder not found", file=str(scene_dir))
        cam_path = scene_dir / "scene_camera.json"
        cams = read_scene_camera(cam_path)
        ids = list(im_id) if im_id else sorted(cams)
        for i in ids:
            if i not in cams:
                raise InputError(f"no entry for image {i}", file=str(cam_path), field=str(i))
            c = cams[i]
            if c.baseline is None or not c.baseline > 0:
                raise InputError("missing or non-positive baseline (mm): not a stereo scene",
                                 file=str(cam_path), field=f"{i}.baseline")  # fmt: skip
            cam = {"K": c.K, "baseline": c.baseline, "doffs": 0.0}
            jobs.append((i, image_path(scene_dir, "left", i), image_path(scene_dir, "right", i),
                         cam))  # fmt: skip
    if not jobs:
        raise InputError("no images to process", file=str(scene_dir))
    # validate every input before writing anything
    for _i, lp, rp, _cam in jobs:
        a, b = _read_image(lp), _read_image(rp)
        if a.shape != b.shape:
            raise InputError(f"size {b.shape[1]}x{b.shape[0]} differs from the left image's "
                             f"{a.shape[1]}x{a.shape[0]}", file=str(rp))  # fmt: skip

    out_cams: dict[int, CameraInfo] = {}
    n_valid = n_total = n_over = 0
    z_med = []
    for i, lp, rp, cam in tqdm(jobs, desc="depth", unit="pair", disable=not progress):
        L, R = _read_image(lp), _read_image(rp)
        extra = {"depth_sd_scale": float(depth_scale)}
        if "calib" in cam:
            rp_ = rectify_pair(L, R, cam["calib"], alpha=alpha)
            L, R = rp_.left, rp_.right
            K, B, doffs = rp_.K_rect, rp_.baseline, 0.0
            extra["R_rect_left"] = [float(x) for x in rp_.R_rect_left.reshape(-1)]
        else:
            K, B, doffs = cam["K"], cam["baseline"], cam["doffs"]
            if doffs:
                extra["doffs"] = float(doffs)
        res = stereo_depth(L, R, K, B, cfg, doffs=doffs)
        dpng, over = _to_png(res.depth, depth_scale)
        spng, _ = _to_png(np.where(dpng > 0, res.depth_sd, np.nan), depth_scale)
        disp = np.where(dpng > 0, res.disparity, np.nan).astype(np.float32)
        write_bytes_atomic(out / "depth" / f"{i:06d}.png", _png_bytes(dpng))
        write_bytes_atomic(out / "depth_sd" / f"{i:06d}.png", _png_bytes(spng))
        write_bytes_atomic(out / "disparity" / f"{i:06d}.npy", _npy_bytes(disp))
        if npy:
            ok = dpng > 0
            write_bytes_atomic(
                out / "depth" / f"{i:06d}.npy",
                _npy_bytes(np.where(ok, res.depth, np.nan).astype(np.float32)),
            )
            write_bytes_atomic(
                out / "depth_sd" / f"{i:06d}.npy",
                _npy_bytes(np.where(ok, res.depth_sd, np.nan).astype(np.float32)),
            )
        out_cams[i] = CameraInfo(K=np.asarray(K, np.float64), depth_scale=float(depth_scale),
                                 baseline=float(B), extra=extra)  # fmt: skip
        n_valid += int((dpng > 0).sum())
        n_total += dpng.size
        n_over += over
        if (dpng > 0).any():
            z_med.append(float(np.median(res.depth[dpng > 0])))
    write_scene_camera(out / "scene_camera.json", out_cams)
    if n_over:
        typer.echo(f"warning: {n_over} pixels deeper than {65535 * depth_scale / MM:.2f} m were "
                   "written as missing (raise --depth-scale)", err=True)  # fmt: skip
    zs = f", median depth {np.median(z_med):.3f} m" if z_med else ""
    typer.echo(f"wrote {len(jobs)} depth maps ({n_valid / n_total:.1%} of pixels valid{zs}) "
               f"-> {out}")  # fmt: skip
