"""``mpgpose depth``: stereo pairs -> depth with per-pixel standard deviation (docs/stereo.md)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from ..errors import InputError
from ..units import MM
from ._app import app
from .options import out_option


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


# ---------------------------------------------------------------------- parse / validate
def stereo_config(config: Path | None, cli: dict):
    """The :class:`~mpgpose.perception.stereo.StereoConfig`: defaults < ``config`` < options.

    ``config`` is a YAML file holding a ``stereo:`` mapping (or the settings at top level, as
    before); every key and value is checked strictly (:mod:`mpgpose.pipeline.schema`: unknown
    key with the nearest valid one, type, then the matcher's ranges). ``cli`` maps field names
    to option values (None = not given). An error is one :class:`InputError` naming the file
    and key (or the option) and the value.
    """
    from ..perception.stereo import StereoConfig
    from ..pipeline.schema import check_keys, check_mapping, check_value, read_mapping, specs

    typed = specs(StereoConfig)
    d, prefix = {}, ""
    if config is not None:
        data = read_mapping(config)
        try:
            if "stereo" in data:
                d, prefix = check_mapping(data["stereo"], "stereo"), "stereo."
            else:
                d = data
            check_keys(d, typed, prefix=prefix)
            d = {k: check_value(v, typed[k].typ, typed[k].rule, prefix + k) for k, v in d.items()}
        except InputError as exc:
            raise exc.with_file(str(config)) from None
    given = {k: v for k, v in cli.items() if v is not None}
    try:
        return StereoConfig(**{**d, **given})
    except InputError as exc:
        if exc.field in given or config is None:
            fld = f"--{exc.field.replace('_', '-')}" if exc.field else None
            raise InputError(exc.message, field=fld) from None
        raise InputError(exc.message, file=str(config), field=prefix + exc.field) from None


def _pair_jobs(left, right, camera, im_id) -> list:
    """Single pair mode: one ``(im_id, left, right, camera dict)`` job."""
    for name, v in (("--left", left), ("--right", right), ("--camera", camera)):
        if v is None:
            raise InputError("single pair mode needs --left, --right and --camera", field=name)
    if im_id and len(im_id) > 1:
        raise InputError("single pair mode writes one image id", field="--im-id")
    return [(im_id[0] if im_id else 0, left, right, load_stereo_camera(camera))]


def _scene_jobs(scene_dir: Path | None, im_id) -> list:
    """Scene mode: one job per image id of ``scene_dir/scene_camera.json`` (or ``im_id``)."""
    from ..io.bop import image_path, read_scene_camera

    if scene_dir is None:
        raise InputError("need SCENE_DIR or --left/--right/--camera", field="SCENE_DIR")
    if not scene_dir.is_dir():
        raise InputError("scene folder not found", file=str(scene_dir))
    cam_path = scene_dir / "scene_camera.json"
    cams = read_scene_camera(cam_path)
    jobs = []
    for i in list(im_id) if im_id else sorted(cams):
        if i not in cams:
            raise InputError(f"no entry for image {i}", file=str(cam_path), field=str(i))
        c = cams[i]
        if c.baseline is None or not c.baseline > 0:
            raise InputError("missing or non-positive baseline (mm): not a stereo scene",
                             file=str(cam_path), field=f"{i}.baseline")  # fmt: skip
        cam = {"K": c.K, "baseline": c.baseline, "doffs": 0.0}
        jobs.append((i, image_path(scene_dir, "left", i), image_path(scene_dir, "right", i), cam))
    if not jobs:
        raise InputError("no images to process", file=str(scene_dir))
    return jobs


def depth_jobs(scene_dir, left, right, camera, im_id) -> list:
    """All ``(im_id, left path, right path, camera dict)`` jobs, every image checked (readable,
    left and right of one size) before anything is written."""
    if any(x is not None for x in (left, right, camera)):
        if scene_dir is not None:
            raise InputError("give either SCENE_DIR or --left/--right/--camera, not both",
                             field="SCENE_DIR")  # fmt: skip
        jobs = _pair_jobs(left, right, camera, im_id)
    else:
        jobs = _scene_jobs(scene_dir, im_id)
    for _i, lp, rp, _cam in jobs:
        a, b = _read_image(lp), _read_image(rp)
        if a.shape != b.shape:
            raise InputError(f"size {b.shape[1]}x{b.shape[0]} differs from the left image's "
                             f"{a.shape[1]}x{a.shape[0]}", file=str(rp))  # fmt: skip
    return jobs


# ---------------------------------------------------------------------- library calls
def depth_pair(i: int, lp: Path, rp: Path, cam: dict, cfg, alpha: float, depth_scale: float,
               npy: bool, out: Path):  # fmt: skip
    """Match one pair and write its files; return ``(CameraInfo, n valid, n filled, n px,
    n overflow, median depth or None)``."""
    from ..io.atomic import write_bytes_atomic
    from ..io.bop import CameraInfo
    from ..perception.stereo import rectify_pair, stereo_depth

    L, R = _read_image(lp), _read_image(rp)
    extra = {"depth_sd_scale": float(depth_scale)}
    if "calib" in cam:
        rect = rectify_pair(L, R, cam["calib"], alpha=alpha)
        L, R = rect.left, rect.right
        K, B, doffs = rect.K_rect, rect.baseline, 0.0
        extra["R_rect_left"] = [float(x) for x in rect.R_rect_left.reshape(-1)]
    else:
        K, B, doffs = cam["K"], cam["baseline"], cam["doffs"]
        if doffs:
            extra["doffs"] = float(doffs)
    res = stereo_depth(L, R, K, B, cfg, doffs=doffs)
    dpng, over = _to_png(res.depth, depth_scale)
    ok = dpng > 0
    spng, _ = _to_png(np.where(ok, res.depth_sd, np.nan), depth_scale)
    name = f"{i:06d}"
    write_bytes_atomic(out / "depth" / f"{name}.png", _png_bytes(dpng))
    write_bytes_atomic(out / "depth_sd" / f"{name}.png", _png_bytes(spng))
    filled = (ok & res.filled).astype(np.uint8) * 255
    write_bytes_atomic(out / "filled" / f"{name}.png", _png_bytes(filled))
    disp = np.where(ok, res.disparity, np.nan).astype(np.float32)
    write_bytes_atomic(out / "disparity" / f"{name}.npy", _npy_bytes(disp))
    if npy:
        for sub, a in (("depth", res.depth), ("depth_sd", res.depth_sd)):
            arr = np.where(ok, a, np.nan).astype(np.float32)
            write_bytes_atomic(out / sub / f"{name}.npy", _npy_bytes(arr))
    info = CameraInfo(K=np.asarray(K, np.float64), depth_scale=float(depth_scale),
                      baseline=float(B), extra=extra)  # fmt: skip
    zmed = float(np.median(res.depth[ok])) if ok.any() else None
    return info, int(ok.sum()), int((filled > 0).sum()), dpng.size, over, zmed


# ---------------------------------------------------------------------- command
_OUT_HELP = ("Output folder: depth/ and depth_sd/ (uint16 PNG), filled/ (uint8 PNG, 255 where the "
             "depth is a hole fill with a large sd), disparity/ (.npy, float32 px, NaN invalid), "
             "scene_camera.json (K, depth_scale, depth_sd_scale, baseline).")  # fmt: skip


@app.command("depth")
def depth_cmd(
    out: Annotated[Path, out_option(_OUT_HELP)],
    scene_dir: Annotated[Path | None, typer.Argument(
        help="BOP stereo scene: left/, right/ (rectified) and scene_camera.json with cam_K "
        "and baseline (mm). Omit when using --left/--right/--camera.")] = None,
    im_id: Annotated[list[int] | None, typer.Option(
        "--im-id", help="Process only these image ids (repeatable; default all in "
        "scene_camera.json). In pair mode: the id to write (default 0).")] = None,
    left: Annotated[Path | None, typer.Option("--left", help="Single pair mode: left image.")
                    ] = None,
    right: Annotated[Path | None, typer.Option("--right", help="Single pair mode: right image.")
                     ] = None,
    camera: Annotated[Path | None, typer.Option(
        "--camera", help="Single pair mode: JSON/YAML with cam_K + baseline (mm) [+ doffs "
        "px] for a rectified pair, or K1, D1, K2, D2, R, T (mm; p_right = R p_left + T) for a raw "
        "pair (rectified first); or a Middlebury calib.txt.")] = None,
    config: Annotated[Path | None, typer.Option(
        "--config", help="YAML with matcher parameters under stereo: (configs/stereo.yaml lists "
        "them, with the defaults; checked strictly); command-line options override it.")] = None,
    min_disparity: Annotated[int | None, typer.Option(
        "--min-disparity", help="Smallest disparity searched, px (default 0).")] = None,
    num_disparities: Annotated[int | None, typer.Option(
        "--num-disparities", help="Disparities searched, multiple of 16 (default 128).")] = None,
    block_size: Annotated[int | None, typer.Option(
        "--block-size", help="Odd block size, px (default 5).")] = None,
    p1: Annotated[float | None, typer.Option(
        "--p1", help="SGM 1-px step penalty factor (default 8).")] = None,
    p2: Annotated[float | None, typer.Option(
        "--p2", help="SGM larger-step penalty factor (default 32).")] = None,
    disp12_max_diff: Annotated[int | None, typer.Option(
        "--disp12-max-diff", help="OpenCV integer left-right check, px; -1 off (default 1).")
                               ] = None,
    uniqueness_ratio: Annotated[int | None, typer.Option(
        "--uniqueness-ratio", help="Uniqueness margin, percent (default 10).")] = None,
    speckle_window_size: Annotated[int | None, typer.Option(
        "--speckle-window-size", help="Largest speckle blob removed, px; 0 off (default 100).")
                                   ] = None,
    speckle_range: Annotated[int | None, typer.Option(
        "--speckle-range", help="Disparity variation inside a speckle, px (default 2).")] = None,
    pre_filter_cap: Annotated[int | None, typer.Option(
        "--pre-filter-cap", help="Prefilter clip (default 63).")] = None,
    mode: Annotated[str | None, typer.Option(
        "--mode", help="SGBM mode: sgbm, hh, sgbm3way, hh4 (default sgbm).")] = None,
    color: Annotated[bool | None, typer.Option(
        "--color/--gray", help="Match on colour or grey (default grey).")] = None,
    lr_check: Annotated[bool | None, typer.Option(
        "--lr-check/--no-lr-check", help="Explicit sub-pixel left-right check (default on).")
                        ] = None,
    lr_max_diff: Annotated[float | None, typer.Option(
        "--lr-max-diff", help="Largest left-right disagreement kept, px (default 1).")] = None,
    sigma_d: Annotated[float | None, typer.Option(
        "--sigma-d", help="Disparity sd floor, px (default 0.25).")] = None,
    lr_gain: Annotated[float | None, typer.Option(
        "--lr-gain", help="Weight of the left-right disagreement in the disparity sd (default "
        "1).")] = None,
    pad_border: Annotated[bool | None, typer.Option(
        "--pad-border/--no-pad-border", help="Pad by the search range so border columns get "
        "disparities too (default on).")] = None,
    refine_iterations: Annotated[int | None, typer.Option(
        "--refine-iterations", help="Gauss-Newton sub-pixel refinement steps after SGBM, 0 off "
        "(default 2).")] = None,
    refine_radius: Annotated[int | None, typer.Option(
        "--refine-radius", help="Refinement window half side, px (default 3).")] = None,
    edge_gain: Annotated[float | None, typer.Option(
        "--edge-gain", help="Weight of the 5x5 disparity spread (depth edges) in the disparity "
        "sd (default 0.1).")] = None,
    ambiguity_gain: Annotated[float | None, typer.Option(
        "--ambiguity-gain", help="Cost-curve confidence: sd += gain * max(0, ratio - peak "
        "ratio), px; 0 off (default 1).")] = None,
    ambiguity_ratio: Annotated[float | None, typer.Option(
        "--ambiguity-ratio", help="Peak ratio below which a match counts as ambiguous (default "
        "1.5).")] = None,
    fill_holes: Annotated[bool | None, typer.Option(
        "--fill-holes/--no-fill-holes", help="Fill occlusions and failed matches from the "
        "background side, with a large sd (default on).")] = None,
    fill_sd: Annotated[float | None, typer.Option(
        "--fill-sd", help="Disparity sd of a filled pixel next to its source, px (default 4).")
                       ] = None,
    fill_sd_gain: Annotated[float | None, typer.Option(
        "--fill-sd-gain", help="Growth of a filled pixel's sd per px of distance to its source "
        "(default 0.3).")] = None,
    alpha: Annotated[float, typer.Option(
        "--alpha", help="Raw pairs: rectification free scaling, 0 = valid pixels only, 1 = all "
        "pixels.")] = 0.0,
    depth_scale: Annotated[float, typer.Option(
        "--depth-scale", help="depth_mm = PNG value * depth_scale (also for depth_sd/); 0.1 "
        "covers 0-6.5 m. Depths beyond the range are written as 0 (missing).")] = 0.1,
    npy: Annotated[bool, typer.Option(
        "--npy/--no-npy", help="Also write depth/ and depth_sd/ as float32 .npy (m, NaN "
        "invalid).")] = False,
    progress: Annotated[bool, typer.Option(
        "--progress/--no-progress", help="Show a progress bar.")] = True,
) -> None:  # fmt: skip
    """Stereo depth with per-pixel uncertainty (SGBM, left-right check, hole filling, sigma_z =
    z^2 sigma_d / fB).

    Depth is along the optical axis of the rectified left camera. Every input is checked before
    anything is written; each output file is written atomically.
    """
    from tqdm import tqdm

    from ..io.bop import write_scene_camera
    from ..perception.stereo import StereoConfig

    loc = locals()
    cfg = stereo_config(config, {k: loc[k] for k in StereoConfig.field_names()})
    if not (depth_scale > 0):
        raise InputError(f"must be > 0, got {depth_scale}", field="--depth-scale")
    jobs = depth_jobs(scene_dir, left, right, camera, im_id)
    out_cams, n_valid, n_filled, n_total, n_over, z_med = {}, 0, 0, 0, 0, []
    for i, lp, rp, cam in tqdm(jobs, desc="depth", unit="pair", disable=not progress):
        info, nv, nf, nt, over, zm = depth_pair(i, lp, rp, cam, cfg, alpha, depth_scale, npy, out)
        out_cams[i] = info
        n_valid, n_filled = n_valid + nv, n_filled + nf
        n_total, n_over = n_total + nt, n_over + over
        z_med += [] if zm is None else [zm]
    write_scene_camera(out / "scene_camera.json", out_cams)
    if n_over:
        typer.echo(f"warning: {n_over} pixels deeper than {65535 * depth_scale / MM:.2f} m were "
                   "written as missing (raise --depth-scale)", err=True)  # fmt: skip
    zs = f", median depth {np.median(z_med):.3f} m" if z_med else ""
    typer.echo(f"wrote {len(jobs)} depth maps ({n_valid / n_total:.1%} of pixels valid, "
               f"{n_filled / n_total:.1%} hole fills{zs}) -> {out}")  # fmt: skip
