"""Per-frame estimation: feature sources -> per-feature object-pose mixtures -> forward reasoning.

For each object of a frame:

1. every feature source named in the config's ``features`` list (:data:`FEATURE_SOURCES`;
   SIFT keypoints: :mod:`mpgpose.pipeline.sift_source`) turns the evidence inside the object's
   region into one object-pose mixture per feature, each with a uniform component for a wrong
   match (:mod:`mpgpose.pipeline.feature_set`);
2. forward reasoning (:func:`forward_reasoning`): fuse feature after feature, most distinctive
   first, reduce after each step, stop once the dominant mode is sharp enough or features run
   out. A trace records every step.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import InputError
from ..mpg.fusion import fuse
from ..mpg.mixture import MPG, Box
from . import edge_source, point_source, sift_source
from .config import EstimateConfig
from .feature_set import FeatureSet, combine
from .types import Frame, ObjectEstimate

__all__ = ["FEATURE_SOURCES", "EstimateConfig", "estimate_frame", "estimate_object",
           "forward_reasoning", "mixture_spread"]  # fmt: skip

# name in the config's ``features`` list -> module with prepare() and features()
FEATURE_SOURCES = {"sift": sift_source, "edges": edge_source, "points": point_source}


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


def _sources(cfg: EstimateConfig) -> dict:
    unknown = [n for n in cfg.features if n not in FEATURE_SOURCES]
    if unknown:
        raise InputError(
            f"unknown feature source {unknown[0]!r}; expected one of {sorted(FEATURE_SOURCES)}",
            field="features",
        )
    return {n: FEATURE_SOURCES[n] for n in cfg.features}


def prepare_frame(frame: Frame, cfg: EstimateConfig) -> dict:
    """Per-frame work of every configured source, shared by all objects: ``name -> shared``."""
    return {n: src.prepare(frame, cfg) for n, src in _sources(cfg).items()}


def estimate_object(
    frame: Frame, model, cfg: EstimateConfig, shared: dict | None = None,
    charge_shared: bool = True,
) -> ObjectEstimate:  # fmt: skip
    """The posterior of one object in one frame (see the module docstring).

    ``shared``: the frame's :func:`prepare_frame` result when already computed (else computed
    here); ``charge_shared``: add its time to this object's ``features_s``.
    """
    t0 = time.perf_counter()
    shared = prepare_frame(frame, cfg) if shared is None else shared
    region = frame.regions.get(model.obj_id)
    fs: FeatureSet = combine(
        [src.features(frame, model, cfg, shared[n], region) for n, src in _sources(cfg).items()]
    )
    fs.matches["K"] = frame.K
    t1 = time.perf_counter()
    # the frame's shared work (e.g. SIFT detection) is charged to the first object only
    shared_s = sum(getattr(s, "seconds", 0.0) for s in shared.values()) if charge_shared else 0.0
    features_s = shared_s + (t1 - t0)
    box = Box(np.asarray(cfg.box_min, float), np.asarray(cfg.box_max, float))
    if len(fs):
        post, trace = forward_reasoning(fs.mixtures, cfg, fs.labels)
    else:
        post, trace = MPG.uniform(box), []
    reasoning_s = time.perf_counter() - t1
    timings = {"features_s": features_s, "reasoning_s": reasoning_s}
    post.meta.update({
        "features_used": [t["feature"] for t in trace], "trace": trace, "timings": timings,
        "n_matches": len(fs),
    })  # fmt: skip
    return ObjectEstimate(model.obj_id, post, fs.mixtures, fs.matches, timings)


def estimate_frame(
    frame: Frame, models: dict, cfg: EstimateConfig, rng: np.random.Generator
) -> list[ObjectEstimate]:
    """Posteriors of every object of ``frame`` with a model in ``models`` (``obj_id -> model``).

    ``rng`` is accepted for estimators that sample; this one is deterministic.
    """
    objs = [o for o in (frame.objects or sorted(models)) if o in models]
    if not objs:
        return []
    shared = prepare_frame(frame, cfg)
    return [estimate_object(frame, models[o], cfg, shared, i == 0) for i, o in enumerate(objs)]
