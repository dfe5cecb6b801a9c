"""Per-frame estimation: feature sources -> per-feature object-pose mixtures -> forward reasoning.

For each object of a frame:

1. every feature source named in the config's ``features`` list (:data:`FEATURE_SOURCES`;
   SIFT keypoints: :mod:`mpgpose.pipeline.sift_source`) turns the evidence inside the object's
   region into one object-pose mixture per feature, each with a uniform component for a wrong
   match (:mod:`mpgpose.pipeline.feature_set`);
2. every hypothesis of every feature is checked against the depth image before fusion
   (:class:`DepthCheck`, :func:`depth_checked`);
3. forward reasoning (:func:`forward_reasoning`): fuse feature after feature, most distinctive
   first, reduce after each step, stop once the dominant mode is sharp enough or features run
   out. A trace records every step;
4. the fused mode is verified against the depth; a contradicted mode is rejected and reasoning
   runs again without the features that supported it (:func:`verified_reasoning`);
5. the errors all features share are added to the posterior (:func:`add_shared_error`).

docs/reasoning.md explains each step and how its defaults were measured.
"""

from __future__ import annotations

import time

import numpy as np

from ..geometry import compose_qt, matrix_to_quat, quat_distance
from ..geometry.chart import from_chart
from ..geometry.surface import sample_surface
from ..mpg.fusion import fuse
from ..mpg.mixture import LOG_PI2, MPG
from ..objects.shape_symmetry import model_shape_symmetries
from ..sensors.depth_check import (
    component_poses,
    depth_agreement,
    depth_log_factor,
    nearest_depth,
)
from . import edge_source, oriented_source, point_source, sift_source, source_choice
from .appearance_check import AppearanceCheck
from .config import FEATURE_SOURCE_NAMES, EstimateConfig
from .feature_set import FeatureSet, combine
from .texture_check import texture_check
from .twins import add_twins
from .types import Frame, ObjectEstimate

__all__ = ["FEATURE_SOURCES", "EstimateConfig", "estimate_frame", "estimate_object",
           "forward_reasoning", "mixture_spread"]  # fmt: skip

# name in the config's ``features`` list -> module with prepare(), features() and, where its
# features share more error than the frame-wide floor, shared_error()
FEATURE_SOURCES = {"sift": sift_source, "oriented_points": oriented_source,
                   "edges": edge_source, "points": point_source}  # fmt: skip
if set(FEATURE_SOURCES) != set(FEATURE_SOURCE_NAMES):  # the config validates against the names
    raise ImportError(f"FEATURE_SOURCES {sorted(FEATURE_SOURCES)} and config.FEATURE_SOURCE_NAMES "
                      f"{sorted(FEATURE_SOURCE_NAMES)} differ")  # fmt: skip


def mixture_spread(m: MPG) -> tuple[int, float, float, float]:
    """Dominant component, its weight, rotation sd (deg, from Σ_rr) and translation sd (m)."""
    k = int(np.argmax(m.log_weight))
    rot_sd = float(np.rad2deg(2 * np.arctan(np.sqrt(np.max(np.linalg.eigvalsh(m.cov[k, :3, :3]))))))
    trans_sd = float(np.sqrt(np.max(np.linalg.eigvalsh(m.cov[k, 3:, 3:]))))
    return k, float(np.exp(m.log_weight[k])), rot_sd, trans_sd


# a component is the mode's shape twin when its mean pose is within these of ``T_k ∘ S``: ten
# times the stop rule's own spreads (0.5°, 1 mm), far below the distance between two twins
# (a half-turn; a symmetry is a turn of at least 20°), and far above the offset fusion leaves
# between exact symmetric copies (they are fused from copies of the same hypotheses)
TWIN_ROT_TOL_DEG = 5.0
TWIN_TRANS_TOL_M = 0.01


def mode_family_weight(
    m: MPG, k: int, symmetries=None, rot_tol_deg: float = TWIN_ROT_TOL_DEG,
    trans_tol_m: float = TWIN_TRANS_TOL_M,
) -> float:  # fmt: skip
    """Weight of component ``k`` together with its shape twins.

    A twin is a component ``j ≠ k`` whose mean pose ``(q_j, t_j)`` (camera frame) lies within
    ``rot_tol_deg`` and ``trans_tol_m`` of ``T_k ∘ S`` for one of the ``symmetries``
    (``T_obj_obj (M,4,4)``, composition in the object frame: ``(q_k q_S, R_k t_S + t_k)``);
    each component counts once. ``symmetries`` empty or ``None``: ``w_k`` alone.
    """
    wk = float(np.exp(m.log_weight[k]))
    if symmetries is None or len(symmetries) == 0 or len(m) < 2:
        return wk
    S = np.asarray(symmetries, float).reshape(-1, 4, 4)
    q = from_chart(m.tangent, m.mean[:, :3])  # (K,4) component mean rotations
    qk, tk = q[k], m.mean[k, 3:]
    q_twin, t_twin = compose_qt(qk[None], tk[None], matrix_to_quat(S[:, :3, :3]), S[:, :3, 3])
    ang = quat_distance(q[:, None], q_twin[None])  # (K,M)
    dist = np.linalg.norm(m.mean[:, None, 3:] - t_twin[None], axis=2)
    twin = np.any((ang <= np.deg2rad(rot_tol_deg)) & (dist <= trans_tol_m), axis=1)
    twin[k] = False
    return wk + float(np.exp(m.log_weight[twin]).sum())


def forward_reasoning(
    features: list[MPG], cfg: EstimateConfig, labels=None, symmetries=None
) -> tuple[MPG, list]:
    """Fuse feature mixtures in the given order; stop when exact enough or out of features.

    Stop rule (after ``min_features``): the dominant component together with its shape twins
    (:func:`mode_family_weight` under ``symmetries``, the model's shape symmetries
    ``T_obj_obj (M,4,4)``; ``None``: the component alone) holds ``stop_mode_weight``, and the
    dominant component's own rotation and translation sds are below ``stop_rot_sd_deg`` /
    ``stop_trans_sd_m``. Depth cannot tell twins apart, so features with symmetric copies
    never move their split; waiting for one twin to reach the weight would fuse every feature.

    Returns the posterior and the trace (one dict per step: feature label, log evidence,
    components, uniform weight, mode weight, mode-and-twins weight, spreads, seconds).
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
        wfam = mode_family_weight(post, k, symmetries) if len(post) else 0.0
        trace.append({
            "step": i, "feature": None if labels is None else labels[i],
            "log_evidence": float(post.meta.get("log_evidence", 0.0)) if i else 0.0,
            "components": len(post), "uniform_weight": post.uniform_weight,
            "mode_weight": wk, "family_weight": wfam, "mode_rot_sd_deg": rsd,
            "mode_trans_sd_m": tsd, "seconds": time.perf_counter() - t0,
        })  # fmt: skip
        if (
            i + 1 >= cfg.min_features
            and wfam >= cfg.stop_mode_weight
            and rsd <= cfg.stop_rot_sd_deg
            and tsd <= cfg.stop_trans_sd_m
        ):
            break
    return post, trace


class DepthCheck:
    """Depth consistency of pose hypotheses of one object in one frame.

    Holds the model's surface samples (fixed seed: the same for every frame and run) and the
    frame's depth; see :mod:`mpgpose.sensors.depth_check`.
    """

    def __init__(self, frame: Frame, model, cfg: EstimateConfig):
        rng = np.random.default_rng(12345)
        # with shape symmetries: samples and their symmetric copies (same total), so poses the
        # shape cannot tell apart score exactly alike; random samples would favour one of them
        # a little, and the check, applied to every feature, would compound that
        syms = (model_shape_symmetries(model, cfg.shape_symmetry_tol_frac)
                if cfg.shape_symmetries else [])  # fmt: skip
        n = max(1, cfg.depth_check_samples // (1 + len(syms)))
        p, nrm = sample_surface(model.mesh.vertices, model.mesh.faces, n, rng)
        self.points = np.concatenate([p] + [p @ S[:3, :3].T + S[:3, 3] for S in syms])
        self.normals = np.concatenate([nrm] + [nrm @ S[:3, :3].T for S in syms])
        self.K, self.depth, self.tol = frame.K, frame.depth, cfg.depth_check_tol_m
        self.depth_sd = frame.depth_sd
        self.depth_near = nearest_depth(frame.depth, cfg.depth_check_window_px)
        self.min_cos = float(np.cos(np.deg2rad(cfg.depth_check_max_incidence_deg)))

    def fractions(self, tangent: np.ndarray, mean: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Violation and consistent fractions ``(K,)`` of components with these tangents/means."""
        R, t = component_poses(tangent, mean)
        v, c, _ = depth_agreement(R, t, self.points, self.normals, self.K, self.depth, self.tol,
                                  self.depth_sd, depth_near=self.depth_near,
                                  min_cos=self.min_cos)  # fmt: skip
        return v, c


def reweighted(m: MPG, dlog: np.ndarray) -> MPG:
    """``m`` with ``dlog (K,)`` added to its component log weights (uniform kept), renormalized."""
    return MPG.from_log_weights(m.tangent, m.mean, m.cov, m.log_weight + dlog,
                                m.uniform_log_weight, m.box, m.meta, validate=False)  # fmt: skip


def depth_checked(
    mixtures: list[MPG], check: DepthCheck, n_eff: float, support: float = 0.0
) -> list[MPG]:
    """Feature mixtures with each hypothesis reweighted by its depth consistency.

    All components of all features are checked in one batch; within each feature the component
    weights change by ``exp(n_eff (support c - v))`` (consistent / violation fractions) and the
    feature's uniform (wrong-match) component keeps its weight, so a feature whose hypotheses
    all contradict the depth becomes mostly "wrong".
    """
    sizes = np.array([len(m) for m in mixtures])
    if sizes.sum() == 0:
        return mixtures
    viol, cons = check.fractions(np.concatenate([m.tangent for m in mixtures]),
                                 np.concatenate([m.mean for m in mixtures]))  # fmt: skip
    dlog = np.split(depth_log_factor(viol, n_eff, cons, support), np.cumsum(sizes)[:-1])
    return [reweighted(m, d) for m, d in zip(mixtures, dlog, strict=True)]


def stack_features(mixtures: list[MPG]) -> tuple[MPG, np.ndarray, np.ndarray]:
    """All components of all features as one mixture, each component's feature ``(C,)`` and
    each feature's log uniform (wrong-match) density ``(F,)``."""
    sizes = np.array([len(m) for m in mixtures])
    owner = np.repeat(np.arange(len(mixtures)), sizes)
    allc = MPG(np.concatenate([m.tangent for m in mixtures]),
               np.concatenate([m.mean for m in mixtures]),
               np.concatenate([m.cov for m in mixtures]),
               np.concatenate([m.log_weight for m in mixtures]))  # fmt: skip
    log_u = np.array([m.uniform_log_weight - LOG_PI2 - np.log(m.box.volume) for m in mixtures])
    return allc, owner, log_u


def support_matrix(stacked: tuple, q: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Which features explain which poses better than a wrong match: ``(P,4),(P,3) -> (P,F)``.

    ``stacked``: :func:`stack_features` of the features. Feature ``f`` supports pose ``p``
    when its component density there (weight included) exceeds its uniform's density.
    """
    allc, owner, log_u = stacked
    comp = allc.component_log_pdf(q, t) + allc.log_weight  # (P, C)
    best = np.full((len(comp), len(log_u)), -np.inf)
    np.maximum.at(best.T, owner, comp.T)
    return best > log_u


def consensus_order(stacked: tuple, n_seed: int, max_candidates: int = 256) -> np.ndarray:
    """Fusion order of the features in ``stacked`` (:func:`stack_features`): the largest group
    of features that agree on one pose first.

    Every hypothesis (component) of the first ``n_seed`` features (the most distinctive), at
    most ``max_candidates`` of them in feature order, is a candidate pose; the one most
    features support (:func:`support_matrix`; ties: the most distinctive feature's) seeds the
    order: its supporters first, then the rest, each part in the given (distinctiveness)
    order. Both bounds bound the cost (candidates x all components): oriented-point rings
    with symmetric copies have ~100 components each.

    Why: fusion prunes and caps components after each step, so the result depends on the
    order although the exact product does not. Fused by distinctiveness alone, two or three
    wrong matches that agree (a distractor printed like the object) can, fused early, push
    the hypothesis of a larger correct group below the pruning threshold before the rest of
    that group arrives.
    """
    allc, owner, log_u = stacked
    if len(log_u) < 3 or n_seed <= 0:
        return np.arange(len(log_u))
    cand = np.nonzero(owner < n_seed)[0][:max_candidates]
    q = from_chart(allc.tangent[cand], allc.mean[cand, :3])
    sup = support_matrix(stacked, q, allc.mean[cand, 3:])
    sup[np.arange(len(cand)), owner[cand]] = True  # a feature supports its own hypotheses
    seed = sup[int(np.argmax(sup.sum(axis=1)))]
    return np.concatenate([np.nonzero(seed)[0], np.nonzero(~seed)[0]])


def verified_reasoning(
    mixtures: list[MPG], labels: list, check: DepthCheck | None, cfg: EstimateConfig,
    appearance: AppearanceCheck | None = None, symmetries=None,
) -> tuple[MPG, list, list]:  # fmt: skip
    """Forward reasoning whose dominant mode must agree with the depth (config ``verify_*``).

    ``appearance``: also weigh the modes by guided matching of the taught features at each
    (:mod:`mpgpose.pipeline.appearance_check`, config ``appearance``), before the dominant one
    is picked. ``symmetries``: the model's shape symmetries for the stop rule
    (:func:`forward_reasoning`).

    Returns the posterior, the trace of the last attempt and one record per rejected mode
    (its violation fraction and the labels of the features set aside with it).
    """
    active = np.arange(len(mixtures))
    rejected: list = []
    while True:
        # stacked once per attempt: for the fusion order and for the supporters of a rejection
        stacked = stack_features([mixtures[i] for i in active])
        members = active
        active = active[consensus_order(stacked, cfg.consensus_seed_features,
                                        cfg.consensus_max_candidates)]  # fmt: skip
        post, trace = forward_reasoning([mixtures[i] for i in active], cfg,
                                        [labels[i] for i in active], symmetries)  # fmt: skip
        if check is None or len(post) == 0:
            return post, trace, rejected
        # the depth weighs every mode, not only the dominant one: a mode pulled off by one
        # bad feature can lose to its neighbour without that feature, which then stands
        viol, _ = check.fractions(post.tangent, post.mean)
        dlog = depth_log_factor(viol, cfg.verify_n_eff)
        if appearance is not None:  # depth alone cannot reject a wrong pose on a background
            dlog = dlog + appearance.log_factor(post.tangent, post.mean, post.cov)
        checked = reweighted(post, dlog)
        k = int(np.argmax(checked.log_weight))
        if viol[k] <= cfg.verify_max_violation or len(rejected) >= cfg.verify_attempts:
            return checked, trace, rejected
        q = from_chart(post.tangent[k], post.mean[k, :3])
        # its supporters: features whose hypotheses explain it better than a wrong match
        out = members[np.nonzero(support_matrix(stacked, q[None], post.mean[k, 3:][None])[0])[0]]
        rejected.append({"violation": float(viol[k]), "features": [labels[i] for i in out]})
        active = np.setdiff1d(active, out)
        if not len(out) or not len(active):
            return checked, trace, rejected


def add_shared_error(m: MPG, rot_sd_deg: float, trans_sd_m: float) -> MPG:
    """``m`` with ``diag(tan²(σ_r/2) I₃, σ_t² I₃)`` added to every component's covariance.

    Models errors common to all fused features (they do not shrink as features are added):
    the convolution of each component with a small isotropic pose error, in its own chart.
    """
    if len(m) == 0 or (rot_sd_deg <= 0 and trans_sd_m <= 0):
        return m
    extra = np.diag([np.tan(0.5 * np.deg2rad(rot_sd_deg)) ** 2] * 3 + [trans_sd_m**2] * 3)
    return MPG(m.tangent, m.mean, m.cov + extra, m.log_weight, m.uniform_log_weight, m.box,
               dict(m.meta))  # fmt: skip


def shared_error(cfg: EstimateConfig, sources: list[str]) -> tuple[float, float]:
    """Shared-error sds (rotation deg, translation m) of a posterior fused from ``sources``:
    the frame-wide floor, or a contributing source's own (its optional ``shared_error(cfg)``)
    where larger."""
    rot, trans = cfg.shared_error_rot_deg, cfg.shared_error_trans_m
    for n in sources:
        own = getattr(FEATURE_SOURCES[n], "shared_error", None)
        if own is not None:
            r, t = own(cfg)
            rot, trans = max(rot, r), max(trans, t)
    return rot, trans


def _sources(cfg: EstimateConfig) -> dict:
    # the names were checked when cfg was made (config.FEATURE_SOURCE_NAMES); ``auto``: every
    # source its rule may choose (pipeline/source_choice.py), each prepared once per frame
    names = source_choice.AUTO_CANDIDATES if source_choice.is_auto(cfg.features) else cfg.features
    return {n: FEATURE_SOURCES[n] for n in names}


def prepare_frame(frame: Frame, cfg: EstimateConfig) -> dict:
    """Per-frame work of every configured source, shared by all objects: ``name -> shared``."""
    return {n: src.prepare(frame, cfg) for n, src in _sources(cfg).items()}


def object_features(
    frame: Frame, model, cfg: EstimateConfig, shared: dict
) -> tuple[FeatureSet, list[str], DepthCheck | None]:
    """Every configured source's features of one object (before the depth reweighting):
    the combined feature set, the names of the sources that gave features, and the object's
    :class:`DepthCheck` (``None`` when the check is off or there are no features).

    ``features: auto``: the sources of :mod:`mpgpose.pipeline.source_choice`'s rule (SIFT when
    taught; oriented points added when SIFT's matches are few and the region has depth). The
    choice and its reasons are ``fs.choice`` (a :class:`~.source_choice.SourceChoice`).
    """
    region = frame.regions.get(model.obj_id)
    srcs = _sources(cfg)

    def run(n: str) -> FeatureSet:
        return srcs[n].features(frame, model, cfg, shared[n], region)

    if source_choice.is_auto(cfg.features):
        choice = source_choice.first_sources(model)
        parts = {n: run(n) for n in choice.sources}
        if source_choice.add_depth_source(choice, frame, region, len(parts.get("sift", ()))):
            parts["oriented_points"] = run("oriented_points")
    else:
        choice = source_choice.listed(cfg.features)
        parts = {n: run(n) for n in srcs}
    fs: FeatureSet = combine(list(parts.values()))
    fs.choice = choice  # recorded in the posterior's meta (``sources``)
    check = DepthCheck(frame, model, cfg) if cfg.depth_check and len(fs) else None
    return fs, [n for n, p in parts.items() if len(p)], check


def apply_depth_check(mixtures: list[MPG], check: DepthCheck | None, cfg: EstimateConfig) -> list:
    """The feature mixtures reweighted by ``check`` (:func:`depth_checked` with the config's
    ``depth_check.n_eff`` and ``support``); unchanged when ``check`` is ``None``."""
    if check is None:
        return mixtures
    return depth_checked(mixtures, check, cfg.depth_check_n_eff, cfg.depth_check_support)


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
    fs, sources, check = object_features(frame, model, cfg, shared)
    fs.matches["K"] = frame.K
    fs.mixtures = apply_depth_check(fs.mixtures, check, cfg)
    t1 = time.perf_counter()
    # the frame's shared work (e.g. SIFT detection) is charged to the first object only
    shared_s = sum(getattr(s, "seconds", 0.0) for s in shared.values()) if charge_shared else 0.0
    features_s = shared_s + (t1 - t0)
    box = cfg.uniform_box()
    if len(fs):
        appearance = (AppearanceCheck(frame, model, cfg, shared.get("sift"))
                      if cfg.appearance.enabled else None)  # fmt: skip
        syms = (model_shape_symmetries(model, cfg.shape_symmetry_tol_frac)
                if cfg.shape_symmetries else None)  # the stop rule's twins  # fmt: skip
        post, trace, rejected = verified_reasoning(fs.mixtures, fs.labels, check, cfg, appearance,
                                                   syms)  # fmt: skip
        # shape twins the evidence cannot tell apart keep their weight (pipeline/twins.py)
        post = add_twins(post, model, check, fs.mixtures, fs.matches["kind"], cfg)
        # the rendered texture decides the turns and twins depth cannot (texture_check.py)
        post = texture_check(post, model, frame, check, fs.mixtures, fs.matches["kind"], cfg)
        post = add_shared_error(post, *shared_error(cfg, sources))
    else:
        post, trace, rejected = MPG.uniform(box), [], []
    reasoning_s = time.perf_counter() - t1
    timings = {"features_s": features_s, "reasoning_s": reasoning_s}
    post.meta.update({
        "features_used": [t["feature"] for t in trace], "trace": trace, "timings": timings,
        "n_matches": len(fs), "rejected_modes": rejected,
        "sources": fs.choice.as_meta(),  # which sources ran and why (pipeline/source_choice.py)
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
