"""Per-frame estimation: SIFT features -> per-feature object-pose mixtures -> forward reasoning.

For each object of a frame:

1. SIFT keypoints of the frame (detected once per frame) inside the object's region;
2. matched to the taught descriptors (RootSIFT, ratio test in which symmetric copies and
   near-duplicates of the best feature are not rivals);
3. for each match, the 3-D point from the depth (median of a small window; keypoints on a depth
   discontinuity are dropped) with its covariance, the surface normal from a plane fit of the
   local depth (or the visibility-cone prior where no plane fits), and the direction of the
   keypoint angle on that plane -> a feature-pose PG -> the object-pose mixture
   (:mod:`mpgpose.sensors.keypoint`), with a uniform component for a wrong match;
4. forward reasoning (:func:`forward_reasoning`): fuse feature after feature, most distinctive
   first, reduce after each step, stop once the dominant mode is sharp enough or features run
   out. A trace records every step.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import yaml

from ..errors import InputError
from ..mpg.fusion import fuse
from ..mpg.mixture import MPG, Box
from ..perception.matching import match_sift
from ..perception.sift import detect_sift
from ..sensors.keypoint import object_pose_mixtures
from .types import Frame, ObjectEstimate

# Keys of configs/estimate.yaml that belong to the frame loader, not to the estimator.
_FRAME_KEYS = {"depth_noise", "stereo", "rectify_alpha", "min_detection_score"}


@dataclass
class EstimateConfig:
    """Settings of the per-frame estimator (``configs/estimate.yaml`` documents each one).

    Lengths in metres, angles in degrees.
    """

    # SIFT and matching
    sift_contrast_threshold: float = 0.04
    match_ratio: float = 0.7
    # keypoint sensor model
    depth_window_px: int = 2
    max_depth_spread_m: float = 0.01
    pixel_sd_px: float = 1.0
    angle_sd_deg: float = 12.0
    normal_window_px: int = 6
    normal_sd_min_deg: float = 4.0
    normal_max_tilt_deg: float = 80.0
    cone_prior_deg: float = 20.0
    p_wrong: float = 0.25
    covariance_inflation: float = 1.0
    split_tolerance: float = 1e9  # no splitting: see configs/estimate.yaml
    box_min: list = field(default_factory=lambda: [-1.5, -1.5, 0.1])
    box_max: list = field(default_factory=lambda: [1.5, 1.5, 3.0])
    # forward reasoning
    max_features: int = 60
    min_features: int = 8
    stop_mode_weight: float = 0.9
    stop_rot_sd_deg: float = 0.5
    stop_trans_sd_m: float = 0.001
    prune_mass: float = 1e-3
    merge_distance: float = 0.5
    max_components: int = 32

    @classmethod
    def from_yaml(cls, path: str | Path) -> EstimateConfig:
        """Load from YAML; unknown keys are errors naming the file and key."""
        path = Path(path)
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except FileNotFoundError:
            raise InputError("config file not found", file=str(path)) from None
        except yaml.YAMLError as exc:
            raise InputError(f"not valid YAML: {exc}", file=str(path)) from None
        if not isinstance(data, dict):
            raise InputError("expected a mapping at the top level", file=str(path))
        known = {f.name: f for f in fields(cls)}
        kw = {}
        for key, val in data.items():
            if key in _FRAME_KEYS:
                continue
            if key not in known:
                raise InputError("unknown setting", file=str(path), field=key)
            default = getattr(cls(), key)
            try:
                kw[key] = (
                    [float(v) for v in val] if isinstance(default, list) else type(default)(val)
                )
            except (TypeError, ValueError):
                raise InputError(
                    f"expected {type(default).__name__}, got {val!r}", file=str(path), field=key
                ) from None
        return cls(**kw)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class FrameKeypoints:
    """SIFT keypoints of one frame: ``xy (n,2)`` px, ``angle (n,)`` rad, ``desc (n,128)``, and
    the ``seconds`` their detection took (shared by all objects of the frame)."""

    xy: np.ndarray
    angle: np.ndarray
    desc: np.ndarray
    seconds: float


def detect_keypoints(frame: Frame, cfg: EstimateConfig) -> FrameKeypoints:
    """Detect the frame's SIFT keypoints (once per frame; every object uses them)."""
    t0 = time.perf_counter()
    kp, desc = detect_sift(frame.rgb, contrast_threshold=cfg.sift_contrast_threshold)
    return FrameKeypoints(kp.xy, np.deg2rad(kp.angle_deg), desc, time.perf_counter() - t0)


def back_project(K: np.ndarray, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Camera-frame points ``(n,3)`` of pixels ``uv (n,2)`` at depths ``z (n,)``."""
    x = (uv[:, 0] - K[0, 2]) / K[0, 0]
    y = (uv[:, 1] - K[1, 2]) / K[1, 1]
    return np.stack([x * z, y * z, z], axis=1)


def _patches(img: np.ndarray, uv: np.ndarray, r: int) -> tuple[np.ndarray, np.ndarray]:
    """Values ``(n, (2r+1)²)`` of ``img`` around rounded pixels and their pixel coords."""
    H, W = img.shape
    off = np.arange(-r, r + 1)
    du, dv = np.meshgrid(off, off)
    u = np.clip(np.rint(uv[:, 0]).astype(int)[:, None] + du.ravel()[None], 0, W - 1)
    v = np.clip(np.rint(uv[:, 1]).astype(int)[:, None] + dv.ravel()[None], 0, H - 1)
    return img[v, u], np.stack([u, v], axis=-1).astype(float)


def measure_keypoints(frame: Frame, uv: np.ndarray, angle: np.ndarray, cfg: EstimateConfig):
    """3-D points, covariances, normals and directions of keypoints (camera frame).

    Returns a dict of arrays for the kept keypoints and ``keep`` (bool mask over the input).
    """
    K = frame.K
    z_patch, _ = _patches(frame.depth, uv, cfg.depth_window_px)
    sd_patch, _ = _patches(frame.depth_sd, uv, 0)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN windows: no depth there
        z = np.nanmedian(z_patch, axis=1)
        # robust spread (20-80 % range): a window across a depth edge is not one surface
        spread = np.nanpercentile(z_patch, 80, axis=1) - np.nanpercentile(z_patch, 20, axis=1)
    sd_z = np.where(np.isfinite(sd_patch[:, 0]), sd_patch[:, 0], 0.002)
    valid_frac = np.mean(np.isfinite(z_patch), axis=1)
    max_spread = np.maximum(cfg.max_depth_spread_m, 4.0 * sd_z)
    keep = np.isfinite(z) & (valid_frac >= 0.5) & (spread <= max_spread)
    uv, angle, z, sd_z = uv[keep], angle[keep], z[keep], sd_z[keep]
    P = back_project(K, uv, z)
    ray = P / z[:, None]  # dP/dz
    # Σ_P: depth noise along dP/dz plus pixel noise across (dP/du = z K⁻¹ e_u).
    du = np.array([z / K[0, 0], np.zeros_like(z), np.zeros_like(z)]).T
    dv = np.array([np.zeros_like(z), z / K[1, 1], np.zeros_like(z)]).T
    ps2 = cfg.pixel_sd_px**2
    cov_P = sd_z[:, None, None] ** 2 * ray[:, :, None] * ray[:, None, :] + ps2 * (
        du[:, :, None] * du[:, None, :] + dv[:, :, None] * dv[:, None, :]
    )
    # Normal: plane fit (PCA) of the local depth; fall back on the visibility-cone prior.
    zn, pix = _patches(frame.depth, uv, cfg.normal_window_px)
    n_pts = zn.shape[1]
    pts = back_project(K, pix.reshape(-1, 2), zn.reshape(-1)).reshape(len(uv), n_pts, 3)
    ok_pt = np.isfinite(pts).all(axis=2) & (
        np.abs(zn - z[:, None]) < 3 * np.maximum(cfg.max_depth_spread_m, 4 * sd_z)[:, None]
    )
    cnt = ok_pt.sum(axis=1)
    w = ok_pt[:, :, None].astype(float)
    pts0 = np.where(ok_pt[:, :, None], pts, 0.0)
    centroid = (pts0 * w).sum(axis=1) / np.maximum(cnt, 1)[:, None]
    d = (pts0 - centroid[:, None]) * w
    C = np.einsum("npi,npj->nij", d, d) / np.maximum(cnt, 1)[:, None, None]
    lam, U = np.linalg.eigh(C + 1e-18 * np.eye(3))
    normal = U[:, :, 0]
    normal = np.where((np.sum(normal * P, axis=1) > 0)[:, None], -normal, normal)  # face camera
    extent = np.sqrt(np.maximum(lam[:, 1], 1e-18))
    resid = np.sqrt(np.maximum(lam[:, 0], 0.0))
    # Tilt uncertainty of a least-squares plane: point scatter over (extent · sqrt(n)), with a
    # factor 2 of margin for correlated depth errors and curvature inside the window.
    fit_sd = 2.0 * np.arctan2(np.maximum(resid, sd_z), extent * np.sqrt(np.maximum(cnt, 1)))
    view = -P / np.linalg.norm(P, axis=1, keepdims=True)
    tilt = np.arccos(np.clip(np.sum(normal * view, axis=1), -1, 1))
    fitted = (cnt >= 0.5 * n_pts) & (tilt < np.deg2rad(cfg.normal_max_tilt_deg))
    normal = np.where(fitted[:, None], normal, view)
    normal_sd = np.where(
        fitted,
        np.maximum(fit_sd, np.deg2rad(cfg.normal_sd_min_deg)),
        np.deg2rad(cfg.cone_prior_deg),
    )
    # Direction of the keypoint angle on the tangent plane: a pixel along the angle, cast onto
    # the plane through P with that normal (the teaching used the same construction).
    uv2 = uv + 5.0 * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    ray2 = back_project(K, uv2, np.ones(len(uv2)))
    s = np.sum(P * normal, axis=1) / np.sum(ray2 * normal, axis=1)
    dir_cam = ray2 * s[:, None] - P
    dir_cam -= np.sum(dir_cam * normal, axis=1, keepdims=True) * normal
    good = np.isfinite(dir_cam).all(axis=1) & (np.linalg.norm(dir_cam, axis=1) > 1e-9) & (s > 0)
    idx = np.nonzero(keep)[0][good]
    keep = np.zeros(len(keep), bool)
    keep[idx] = True
    return {
        "uv": uv[good], "P": P[good], "cov_P": cov_P[good], "normal": normal[good],
        "normal_sd": normal_sd[good], "dir": dir_cam[good], "fitted": fitted[good],
    }, keep  # fmt: skip


def group_members(groups: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All members of the groups of ``idx``: ``(owner (H,), member (H,))``, members ascending.

    ``owner[h]`` is the position in ``idx`` whose group member ``member[h]`` is.
    """
    by_group = np.argsort(groups, kind="stable")
    starts = np.searchsorted(groups[by_group], groups[idx])
    counts = np.bincount(groups)[groups[idx]]
    owner = np.repeat(np.arange(len(idx)), counts)
    offset = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    return owner, by_group[np.repeat(starts, counts) + offset]


def mixture_spread(m: MPG) -> tuple[int, float, float, float]:
    """Dominant component, its weight, rotation sd (deg, from Σ_rr) and translation sd (m)."""
    k = int(np.argmax(m.log_weight))
    rot_sd = float(np.rad2deg(2 * np.arctan(np.sqrt(np.max(np.linalg.eigvalsh(m.cov[k, :3, :3]))))))
    trans_sd = float(np.sqrt(np.max(np.linalg.eigvalsh(m.cov[k, 3:, 3:]))))
    return k, float(np.exp(m.log_weight[k])), rot_sd, trans_sd


def forward_reasoning(features: list[MPG], cfg: EstimateConfig, labels=None) -> tuple[MPG, list]:
    """Fuse feature mixtures in the given order; stop when exact enough or out of features.

    Returns the posterior and the trace (one dict per step: feature label, log evidence,
    components, uniform weight, mode weight, spreads, seconds).
    """
    reduce_kw = {
        "prune_mass": cfg.prune_mass,
        "merge_distance": cfg.merge_distance,
        "max_components": cfg.max_components,
    }
    post = features[0]
    trace = []
    for i, f in enumerate(features):
        t0 = time.perf_counter()
        if i > 0:
            post = fuse(post, f, reduce=reduce_kw)
        k, wk, rsd, tsd = mixture_spread(post) if len(post) else (-1, 0.0, np.inf, np.inf)
        trace.append({
            "step": i, "feature": None if labels is None else labels[i],
            "log_evidence": float(post.meta.get("log_evidence", 0.0)) if i else 0.0,
            "components": len(post), "uniform_weight": post.uniform_weight,
            "mode_weight": wk, "mode_rot_sd_deg": rsd, "mode_trans_sd_m": tsd,
            "seconds": time.perf_counter() - t0,
        })  # fmt: skip
        if (
            i + 1 >= cfg.min_features
            and wk >= cfg.stop_mode_weight
            and rsd <= cfg.stop_rot_sd_deg
            and tsd <= cfg.stop_trans_sd_m
        ):
            break
    return post, trace


def estimate_object(
    frame: Frame, model, cfg: EstimateConfig, kps: FrameKeypoints | None = None,
    charge_detection: bool = True,
) -> ObjectEstimate:  # fmt: skip
    """The posterior of one object in one frame (see the module docstring).

    ``kps``: the frame's keypoints when already detected (else detected here);
    ``charge_detection``: add their detection time to this object's ``features_s``.
    """
    t0 = time.perf_counter()
    kps = detect_keypoints(frame, cfg) if kps is None else kps
    sel = np.arange(len(kps.xy))
    region = frame.regions.get(model.obj_id)
    if region is not None and len(sel):
        u = np.clip(np.rint(kps.xy[:, 0]).astype(int), 0, region.shape[1] - 1)
        v = np.clip(np.rint(kps.xy[:, 1]).astype(int), 0, region.shape[0] - 1)
        sel = sel[region[v, u]]
    feats = model.features
    box = Box(np.asarray(cfg.box_min, float), np.asarray(cfg.box_max, float))
    empty = {"uv": np.zeros((0, 2)), "p_obj": np.zeros((0, 3)), "p_cam": np.zeros((0, 3)),
             "kind": np.zeros(0, int), "K": frame.K}  # fmt: skip
    mixtures: list[MPG] = []
    labels: list = []
    matches = empty
    if len(sel) and len(feats):
        mt = match_sift(kps.desc[sel], feats.descriptors, feats.positions, ratio=cfg.match_ratio,
                        taught_groups=feats.sym_group)  # fmt: skip
        q_idx = sel[mt.query]
        meas, keep = measure_keypoints(frame, kps.xy[q_idx], kps.angle[q_idx], cfg)
        taught = mt.train[keep]
        ratio = mt.ratio[keep]
        order = np.argsort(ratio, kind="stable")[: cfg.max_features]  # most distinctive first
        if len(order):
            meas = {k: v[order] for k, v in meas.items()}
            taught, ratio = taught[order], ratio[order]
            # hypotheses: every symmetric copy of the matched taught feature
            n = len(order)
            hyp_f, hyp_t = group_members(feats.sym_group, taught)
            # Features share error sources (depth bias, texture aliasing); treating them as
            # independent makes the fused posterior too sharp. Inflating each feature's
            # covariance by κ (tempering its likelihood by 1/κ) accounts for that.
            infl = cfg.covariance_inflation

            def widen(sd):  # angle sd whose Gibbs variance is κ times larger
                return 2.0 * np.arctan(np.sqrt(infl) * np.tan(0.5 * sd))

            mixtures = object_pose_mixtures(
                meas["P"], infl * meas["cov_P"], meas["normal"], widen(meas["normal_sd"]),
                meas["dir"], np.full(n, widen(np.deg2rad(cfg.angle_sd_deg))),
                hyp_f, feats.positions[hyp_t],
                feats.normals[hyp_t], feats.ref_dirs[hyp_t], np.full(n, cfg.p_wrong), box,
                cfg.split_tolerance,
            )  # fmt: skip
            labels = [int(j) for j in taught]
            matches = {"uv": meas["uv"], "p_obj": feats.positions[taught], "p_cam": meas["P"],
                       "kind": np.zeros(n, int), "K": frame.K}  # fmt: skip
    t1 = time.perf_counter()
    # the frame's SIFT time is charged to the first object only (it is shared)
    features_s = (kps.seconds if charge_detection else 0.0) + (t1 - t0)
    if mixtures:
        post, trace = forward_reasoning(mixtures, cfg, labels)
    else:
        post, trace = MPG.uniform(box), []
    reasoning_s = time.perf_counter() - t1
    timings = {"features_s": features_s, "reasoning_s": reasoning_s}
    post.meta.update({
        "features_used": [t["feature"] for t in trace], "trace": trace, "timings": timings,
        "n_matches": len(labels),
    })  # fmt: skip
    return ObjectEstimate(model.obj_id, post, mixtures, matches, timings)


def estimate_frame(
    frame: Frame, models: dict, cfg: EstimateConfig, rng: np.random.Generator
) -> list[ObjectEstimate]:
    """Posteriors of every object of ``frame`` with a model in ``models`` (``obj_id -> model``).

    ``rng`` is accepted for estimators that sample; this one is deterministic.
    """
    objs = [o for o in (frame.objects or sorted(models)) if o in models]
    if not objs:
        return []
    kps = detect_keypoints(frame, cfg)
    # the shared detection time is charged to the first object only
    return [estimate_object(frame, models[o], cfg, kps, i == 0) for i, o in enumerate(objs)]
