"""Calibration of the estimator's noise parameters on frames with GT (``mpgpose calibrate``).

The estimator's posteriors are honest when the GT poses look like draws from them. For a
sensor, the parameters that set their width are fitted by **maximizing the GT poses' log
density** under the posteriors of a calibration set (BOP scenes with ``scene_gt.json``):

* the **shared error** (rotation sd in degrees, translation sd in metres) that all features of
  a posterior have in common (:func:`mpgpose.pipeline.estimator.add_shared_error`): one pair per
  group of posteriors that get their shared error from the same config keys
  (:data:`SHARED_KEYS`: the frame-wide floor, or a source's own such as oriented points');
  continuous, by Nelder-Mead on the logarithms after a coarse grid;
* any other setting over a small **grid** of values (default :data:`DEFAULT_GRID`: the
  per-feature ``covariance_inflation`` and the depth check's tempering ``depth_check_n_eff``
  and ``verify_n_eff``). Settings the reasoning alone reads (:data:`REASONING_KEYS`) re-run
  only the depth check, forward reasoning and the twins step (pipeline/twins.py; its
  ``twins.*`` keys, e.g. ``twins.n_eff``, are named ``section.key``) on each object's cached
  feature mixtures; the others re-run feature extraction too. The best grid point is the
  one whose fitted shared error gives the largest total log density.

Cost: every (frame, object) runs the feature sources once per distinct value of the feature
keys and the reasoning once per grid point; the shared-error fit is a few hundred evaluations
of the log density at the GT, all posteriors at once (:class:`TwinTable`).

Densities and coverage follow :mod:`mpgpose.mpg.scoring` (same units: w.r.t.
``dS dt``, SO(3) volume π²): for an object with symmetry transformations ``{S_s}`` (identity
first; models_info, e.g. :func:`mpgpose.evaluation.metrics.symmetry_transformations`) the score
is the symmetrized density ``p̄(T) = (1/S) Σ_s p(T ∘ S_s)`` at the GT; the GT lies inside the
α highest-density region when ``p̄(T_gt)`` exceeds the ``1 − α`` quantile of ``p̄`` over exact
samples of ``p``. They are re-implemented here because the layer contract (.importlinter) keeps
pipeline and evaluation apart; tests/test_calibrate.py checks both against evaluation's.

Poses are ``T_cam_obj`` (object -> camera), quaternions wxyz, metres, degrees where named.
"""

from __future__ import annotations

import copy
import itertools
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import minimize

from ..errors import InputError
from ..geometry import matrix_to_quat, qmul, rotate
from ..geometry.chart import to_chart
from ..mpg.mixture import LOG_PI2, MPG
from ..mpg.normalization import log_normalizer
from ..mpg.scoring import hdr_coverage
from ..objects.shape_symmetry import model_shape_symmetries
from ..perception.sift import detect_sift
from . import estimator as est
from .appearance_check import AppearanceCheck
from .config import AppearanceSettings, EstimateConfig, TextureSettings
from .schema import specs
from .texture_check import texture_check
from .twins import add_twins

#: Nominal levels of the reported coverage.
LEVELS = (0.5, 0.9, 0.95)

#: Config keys of each shared-error group: ``None`` the frame-wide floor, else the feature
#: source whose own ``shared_error(cfg)`` reads them (estimator.shared_error takes the larger).
SHARED_KEYS: dict = {
    None: ("shared_error_rot_deg", "shared_error_trans_m"),
    "oriented_points": ("oriented_shared_rot_deg", "oriented_shared_trans_m"),
}
_own = {n for n, m in est.FEATURE_SOURCES.items() if getattr(m, "shared_error", None)}
if _own != set(SHARED_KEYS) - {None}:  # a new source with its own shared error needs its keys
    raise ImportError(f"sources with shared_error() {sorted(_own)} != SHARED_KEYS "
                      f"{sorted(k for k in SHARED_KEYS if k)}")  # fmt: skip

#: Settings read only by the depth check's reweighting and forward reasoning (after feature
#: extraction): varying them re-runs only the reasoning on cached feature mixtures.
REASONING_KEYS = frozenset({
    "depth_check_n_eff", "depth_check_support", "verify_max_violation", "verify_attempts",
    "verify_n_eff", "consensus_seed_features", "consensus_max_candidates", "min_features",
    "stop_mode_weight", "stop_rot_sd_deg", "stop_trans_sd_m", "prune_mass", "merge_distance",
    "max_components",
    # the twins step (pipeline/twins.py) runs after verification, on the posterior
    "twins.enabled", "twins.near_tol_frac", "twins.ring_step_deg", "twins.n_eff",
    "twins.max_modes", "twins.min_weight", "twins.sift",
}) | {f"appearance.{k}" for k in specs(AppearanceSettings)} | {
    f"texture.{k}" for k in specs(TextureSettings)}  # fmt: skip
# (the appearance check weighs the modes inside verified_reasoning: pipeline/appearance_check.py;
# the texture check reweighs the posterior after the twins step: pipeline/texture_check.py)

#: Default grid (the base config's own values are always added).
DEFAULT_GRID = {
    "covariance_inflation": [1.0, 3.0],
    "depth_check_n_eff": [10.0, 3.0, 1.0],
    "verify_n_eff": [100.0, 10.0, 1.0],
}


def setting_names() -> set:
    """Every estimator setting by its flat name (``covariance_inflation``, ...), and those of
    sections that never had flat names by ``section.key`` (``twins.n_eff``)."""
    from . import config

    flat = getattr(config, "FLAT_KEYS", {})
    dotted = {f"{n}.{k}" for n, c in getattr(config, "SECTIONS", {}).items() for k in specs(c)}
    return set(specs(EstimateConfig)) | set(flat) | (dotted - set(flat.values()))


def get_setting(cfg: EstimateConfig, name: str):
    """The value of setting ``name`` (flat, or ``section.key``) in ``cfg``."""
    if "." in name:
        sec, key = name.split(".", 1)
        return getattr(getattr(cfg, sec), key)
    return getattr(cfg, name)


def with_settings(cfg: EstimateConfig, changes: dict) -> EstimateConfig:
    """A checked copy of ``cfg`` with ``changes`` (flat setting names -> values).

    Through the flat attributes and ``to_dict``, so it works whether the config is flat or in
    sections (a flat attribute then writes its section); the copy is made anew from its plain
    settings, so every value is checked (InputError) and no deprecation warning is raised.
    """
    c = copy.deepcopy(cfg)
    for k, v in changes.items():
        if "." in k:
            sec, key = k.split(".", 1)
            setattr(getattr(c, sec), key, v)
        else:
            setattr(c, k, v)
    return type(cfg)(**c.to_dict())


# bounds of the shared-error fit: degrees and metres
_ROT_BOUNDS = (1e-3, 60.0)
_TRANS_BOUNDS = (1e-5, 0.3)


@dataclass
class Instance:
    """One GT object instance of one frame and its posteriors under every grid point.

    Attributes
    ----------
    scene : str
        Scene label (``dataset-index/scene-id``): the unit of leave-one-scene-out.
    im_id, obj_id : int
    q_gt, t_gt : (4,), (3,)
        GT pose ``T_cam_obj`` (wxyz, metres).
    R_sym, t_sym : (S, 3, 3), (S, 3)
        Symmetry transformations ``T_obj_obj`` (identity first).
    posteriors : dict
        Grid point (tuple of values in :attr:`Grid.keys` order) -> posterior **without** the
        shared error.
    sources : dict
        Grid point -> names of the sources that gave features (their shared-error keys apply).
    """

    scene: str
    im_id: int
    obj_id: int
    q_gt: np.ndarray
    t_gt: np.ndarray
    R_sym: np.ndarray
    t_sym: np.ndarray
    posteriors: dict = field(default_factory=dict)
    sources: dict = field(default_factory=dict)

    def twins(self) -> tuple[np.ndarray, np.ndarray]:
        """The GT composed with each symmetry, ``T_gt ∘ S_s``: ``q (S,4)``, ``t (S,3)``."""
        q_s = matrix_to_quat(self.R_sym)
        q = qmul(np.broadcast_to(self.q_gt, q_s.shape), q_s)
        t = rotate(np.broadcast_to(self.q_gt, q_s.shape), self.t_sym) + self.t_gt
        return q, t

    def group(self, point: tuple):
        """Shared-error group (a :data:`SHARED_KEYS` key) of this instance's posterior."""
        own = [n for n in self.sources.get(point, []) if n in SHARED_KEYS]
        return own[0] if own else None

    def with_gt(self, R_gt: np.ndarray, t_gt: np.ndarray) -> Instance:
        """The same posteriors scored against another GT pose (tests inject known errors)."""
        return replace(self, q_gt=matrix_to_quat(R_gt), t_gt=np.asarray(t_gt, float))


@dataclass
class Grid:
    """The grid of settings tried: ``values[k]`` for each key ``k`` of ``keys``."""

    keys: tuple
    values: dict

    @classmethod
    def make(cls, grid: dict, base: EstimateConfig) -> Grid:
        """Grid over ``grid`` (key -> values) with the base config's own values added.

        Raises
        ------
        InputError
            A key that is no estimator setting, a shared-error key (fitted, not gridded) or a
            value the setting does not accept.
        """
        known = setting_names()
        shared = {k for v in SHARED_KEYS.values() for k in v}
        from . import config

        dotted = {v: k for k, v in getattr(config, "FLAT_KEYS", {}).items()}
        values = {}
        for k, vals in grid.items():
            k = dotted.get(k, k)  # "depth_check.n_eff" (sections) -> its flat name
            if k not in known or k in shared:
                raise InputError("expected an estimator setting other than the shared-error "
                                 "keys (those are fitted)", field=f"--grid {k}")  # fmt: skip
            base_v = get_setting(base, k)
            vs = [base_v] + [v for v in vals if v != base_v]
            for v in vs:  # the config's own checks: type and range
                try:
                    with_settings(base, {k: v})
                except InputError as exc:
                    raise InputError(exc.message, field=f"--grid {k}") from None
            values[k] = vs
        return cls(tuple(values), values)

    def points(self) -> list[tuple]:
        """Every grid point (the first is the base config's)."""
        return list(itertools.product(*(self.values[k] for k in self.keys)))

    def feature_part(self, point: tuple) -> tuple:
        """The values of the keys that feature extraction reads."""
        return tuple(v for k, v in zip(self.keys, point, strict=True) if k not in REASONING_KEYS)

    def config(self, base: EstimateConfig, point: tuple) -> EstimateConfig:
        return with_settings(base, dict(zip(self.keys, point, strict=True)))


# ---------------------------------------------------------------------- posteriors
class LazyKeypoints:
    """A frame's SIFT keypoints for the appearance check, detected once and only when asked.

    Stands in for the SIFT source's shared detection (``.xy``, ``.desc``) when no SIFT source
    is configured: :class:`~mpgpose.pipeline.appearance_check.AppearanceCheck` then detects
    them itself, once per check, i.e. once per object and grid point here; this detects them
    as it does (``detect_sift`` with ``sift.contrast_threshold``) once per frame.
    """

    def __init__(self, frame, contrast_threshold: float):
        self.frame, self.contrast_threshold = frame, contrast_threshold
        self._v = None

    def _get(self):
        if self._v is None:
            kp, desc = detect_sift(self.frame.rgb, contrast_threshold=self.contrast_threshold)
            self._v = (kp.xy, desc)
        return self._v

    @property
    def xy(self) -> np.ndarray:
        return self._get()[0]

    @property
    def desc(self) -> np.ndarray:
        return self._get()[1]


def appearance_for(frame, model, cfg: EstimateConfig, keypoints) -> AppearanceCheck | None:
    """The appearance check ``estimate_object`` makes for ``model`` with ``cfg`` (``None`` when
    config ``appearance.enabled`` is off); ``keypoints``: the frame's SIFT keypoints."""
    return AppearanceCheck(frame, model, cfg, keypoints) if cfg.appearance.enabled else None


def reasoned(
    mixtures: list, labels: list, check, cfg: EstimateConfig, model=None, kinds=None,
    appearance: AppearanceCheck | None = None, frame=None,
) -> MPG:  # fmt: skip
    """What ``estimate_object`` does after feature extraction, on cached feature mixtures:
    the depth check's reweighting, verified forward reasoning (with the ``appearance`` check,
    :func:`appearance_for`, weighing the modes, and the model's shape symmetries for the stop
    rule), the twins step (:func:`~mpgpose.pipeline.twins.add_twins`, when ``model`` and the
    features' match ``kinds`` are given) and the texture check
    (:func:`~mpgpose.pipeline.texture_check.texture_check`, when the ``frame`` is given too):
    the posterior without the shared error (the uniform when there are no features).
    tests/test_calibrate.py checks it against ``estimate_object``."""
    if not mixtures:
        return MPG.uniform(cfg.uniform_box())
    mixtures = est.apply_depth_check(mixtures, check, cfg)
    # the stop rule counts a mode with its shape twins (as estimate_object)
    syms = (model_shape_symmetries(model, cfg.shape_symmetry_tol_frac)
            if model is not None and cfg.shape_symmetries else None)  # fmt: skip
    post, _, _ = est.verified_reasoning(mixtures, labels, check, cfg, appearance, syms)
    if model is not None:
        post = add_twins(post, model, check, mixtures, kinds, cfg)
        if frame is not None:
            post = texture_check(post, model, frame, check, mixtures, kinds, cfg)
    return post


def collect(
    frames: Iterable, base: EstimateConfig, grid: Grid, symmetries: Callable,
    progress: Callable | None = None,
) -> list[Instance]:  # fmt: skip
    """Posteriors of every GT instance of every frame under every grid point.

    Parameters
    ----------
    frames : iterable of ``(scene label, Frame, models, gts)``
        ``models``: ``obj_id -> ObjectModel``; ``gts``: the frame's GT poses (``GtPose``).
        Instances of objects without a model are skipped.
    base : EstimateConfig
        The configuration calibrated (its features, everything not in the grid).
    grid : Grid
    symmetries : callable
        ``model -> (R_sym (S,3,3), t_sym (S,3))`` (identity first).
    progress : callable, optional
        Called with 1 after each frame and feature-grid value.
    """
    points = grid.points()
    by_feat: dict = {}
    for p in points:
        by_feat.setdefault(grid.feature_part(p), []).append(p)
    out: list[Instance] = []
    for scene, frame, models, gts in frames:
        insts = []
        for g in gts:
            if g.obj_id in models:
                R_sym, t_sym = symmetries(models[g.obj_id])
                insts.append(Instance(scene, frame.im_id, g.obj_id, g.quaternion_wxyz(),
                                      np.asarray(g.t_cam_obj, float), R_sym, t_sym))  # fmt: skip
        for pts in by_feat.values():
            cfg_f = grid.config(base, pts[0])
            shared = est.prepare_frame(frame, cfg_f)
            # the keypoints the appearance check looks in: the SIFT source's, else detected
            kp = shared.get("sift")
            kp = LazyKeypoints(frame, cfg_f.sift.contrast_threshold) if kp is None else kp
            for oid in sorted({i.obj_id for i in insts}):
                fs, sources, check = est.object_features(frame, models[oid], cfg_f, shared)
                fs.matches["K"] = frame.K  # as estimate_object
                mix, labels = fs.mixtures, fs.labels
                for p in pts:
                    cfg_p = grid.config(base, p)
                    post = reasoned(mix, labels, check, cfg_p, models[oid], fs.matches["kind"],
                                    appearance_for(frame, models[oid], cfg_p, kp),
                                    frame)  # fmt: skip
                    for i in insts:
                        if i.obj_id == oid:
                            i.posteriors[p], i.sources[p] = post, sources
            if progress is not None:
                progress(1)
        out += insts
    return out


def dataset_frames(
    datasets: list, gt_boxes: bool = True, min_visib: float = 0.0, folds: list | None = None
) -> tuple:
    """The frames of calibration datasets, for :func:`collect`.

    ``datasets``: ``(path, models)`` pairs: a BOP scene folder or a folder of numeric scene
    folders, each with ``scene_gt.json``, and its ``obj_id -> ObjectModel``. Returns the number
    of frames and an iterator of ``(scene label, Frame, models, GT poses)``; the label (the
    unit of leave-one-scene-out) is ``"<fold>/<scene id>"``, the fold being ``folds[d]`` of
    dataset ``d`` (default: its index), so that datasets given the same fold (e.g. one frame
    of a video each, taught differently) share their scenes' folds; GT instances below
    ``min_visib`` visible fraction (``scene_gt_info.json``) are left out.

    Raises
    ------
    InputError
        A folder that is no BOP scene, or a scene without ``scene_gt.json``.
    """
    from ..io.bop import read_scene_gt_info
    from ..io.dataset import list_scenes
    from .frames import SceneFrames

    jobs = []
    if folds is not None and len(folds) != len(datasets):
        raise InputError(f"expected one fold per dataset ({len(datasets)}), got {len(folds)}",
                         field="--fold")  # fmt: skip
    for d, (path, models) in enumerate(datasets):
        fold = str(d) if folds is None else str(folds[d])
        for sc in list_scenes(path):
            if not (sc.path / "scene_gt.json").is_file():
                raise InputError(
                    "calibration needs the GT poses", file=str(sc.path / "scene_gt.json")
                )
            sf = SceneFrames(sc.path, sc.scene_id, gt_boxes=gt_boxes)
            info_p = sc.path / "scene_gt_info.json"
            info = read_scene_gt_info(info_p) if min_visib > 0 and info_p.is_file() else {}
            jobs += [(f"{fold}/{sc.scene_id}", sf, im, models, info.get(im, []))
                     for im in sf.im_ids]  # fmt: skip

    def frames():
        for label, sf, im, models, info in jobs:
            lf = sf.load(im, sorted(models))
            vis = [float(e.get("visib_fract", 1.0)) for e in info]
            gts = [g for j, g in enumerate(sf.gt.get(im, []))
                   if j >= len(vis) or vis[j] >= min_visib]  # fmt: skip
            yield label, lf.frame, models, gts

    return len(jobs), frames()


POSTERIORS_FORMAT = "mpgpose.calibrate_posteriors/1"


def save_posteriors(path, key: dict, instances: list[Instance]) -> None:
    """Write the collected posteriors (a pickle, atomically) with the ``key`` that made them
    (datasets, models, base config, grid, options, mpgpose version): ``--posteriors``."""
    import pickle

    from ..io.atomic import write_bytes_atomic

    doc = {"format": POSTERIORS_FORMAT, "key": key, "instances": instances}
    write_bytes_atomic(path, pickle.dumps(doc, protocol=pickle.HIGHEST_PROTOCOL))


def load_posteriors(path, key: dict) -> list[Instance] | None:
    """The posteriors :func:`save_posteriors` wrote, or ``None`` when the file is absent or was
    made with another ``key`` (the caller then collects them anew). A pickle: load only files
    you made.

    Raises
    ------
    InputError
        A file that is no posteriors file of this format.
    """
    import pickle
    from pathlib import Path

    p = Path(path)
    if not p.is_file():
        return None
    try:
        doc = pickle.loads(p.read_bytes())
    except Exception as exc:  # any unpickling failure is a bad file
        raise InputError(f"not a posteriors file ({type(exc).__name__})", file=str(p)) from None
    if not isinstance(doc, dict) or doc.get("format") != POSTERIORS_FORMAT:
        raise InputError(f"expected format {POSTERIORS_FORMAT}", file=str(p))
    return doc["instances"] if doc.get("key") == key else None


# ---------------------------------------------------------------------- log density at the GT
def shared_cov(rot_deg: np.ndarray, trans_m: np.ndarray) -> np.ndarray:
    """``diag(tan²(σ_r/2) I₃, σ_t² I₃)`` per entry ``(n,) -> (n,6,6)`` (as add_shared_error)."""
    d = np.zeros((len(rot_deg), 6, 6))
    r2 = np.tan(0.5 * np.deg2rad(np.asarray(rot_deg, float))) ** 2
    t2 = np.asarray(trans_m, float) ** 2
    for j in range(3):
        d[:, j, j], d[:, 3 + j, 3 + j] = r2, t2
    return d


class TwinTable:
    """``log p̄(T_gt)`` of many posteriors for any shared error, all at once.

    Holds, for every instance, each component's residuals ``[x; t] − μ_k`` at the GT's
    symmetric twins (chart of the component); the shared error only changes the covariances,
    so an evaluation is one batched Cholesky of ``(C, 6, 6)`` and a quadratic form per residual.
    """

    def __init__(self, instances: list[Instance], point: tuple):
        res, comp, uni, n_twins = [], [], [], []
        mean, cov, logw = [], [], []
        c0 = 0
        for inst in instances:
            m = inst.posteriors[point]
            q, t = inst.twins()
            n_twins.append(len(q))
            inside = int(np.sum(m.box.contains(t))) if m.uniform_log_weight > -np.inf else 0
            # the uniform's part of Σ_s p(T_s): its density times the twins inside its box
            uni.append(m.uniform_log_weight - LOG_PI2 - np.log(m.box.volume) + np.log(inside)
                       if inside else -np.inf)  # fmt: skip
            if len(m):
                with np.errstate(divide="ignore", invalid="ignore"):
                    x = to_chart(m.tangent[None], q[:, None])  # (S, K, 3)
                r = np.concatenate([x, np.broadcast_to(t[:, None], x.shape)], axis=-1)
                r[..., 3:] -= m.mean[None, :, 3:]
                r[..., :3] -= m.mean[None, :, :3]
                ok = np.isfinite(r).all(axis=-1)  # 180° from a tangent point: density 0
                s_idx, k_idx = np.nonzero(ok)
                res.append(r[s_idx, k_idx])
                comp.append(c0 + k_idx)
                c0 += len(m)
                mean.append(m.mean)
                cov.append(m.cov)
                logw.append(m.log_weight)
        self.n = len(instances)
        self.log_s = np.log(np.asarray(n_twins, float))
        self.uniform = np.asarray(uni, float)  # log Σ_s u(T_s)
        self.comp_inst = np.concatenate(
            [np.full(len(inst.posteriors[point]), i) for i, inst in enumerate(instances)]
        ).astype(int)
        self.res = np.concatenate(res) if res else np.zeros((0, 6))
        self.res_comp = np.concatenate(comp) if comp else np.zeros(0, int)
        self.mean = np.concatenate(mean) if mean else np.zeros((0, 6))
        self.cov = np.concatenate(cov) if cov else np.zeros((0, 6, 6))
        self.logw = np.concatenate(logw) if logw else np.zeros(0)

    def log_density(self, rot_deg, trans_m) -> np.ndarray:
        """``log p̄(T_gt)`` per instance ``(n,)`` with shared error ``rot_deg``, ``trans_m``
        (scalars or ``(n,)`` per instance)."""
        rot = np.broadcast_to(np.asarray(rot_deg, float), (self.n,))
        trans = np.broadcast_to(np.asarray(trans_m, float), (self.n,))
        out = self.uniform.copy()
        if len(self.cov):
            cov = self.cov + shared_cov(rot[self.comp_inst], trans[self.comp_inst])
            L = np.linalg.cholesky(cov)
            log_det = 2.0 * np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)
            const = (-0.5 * (6 * np.log(2 * np.pi) + log_det)
                     - log_normalizer(self.mean[:, :3], cov[:, :3, :3]) + self.logw)  # fmt: skip
            z = np.einsum("qij,qj->qi", np.linalg.inv(L)[self.res_comp], self.res)
            val = const[self.res_comp] - 0.5 * np.sum(z * z, axis=1)
            inst = self.comp_inst[self.res_comp]
            top = np.full(self.n, -np.inf)
            np.maximum.at(top, inst, val)
            top = np.maximum(top, out)
            ok = np.isfinite(top)
            acc = np.zeros(self.n)
            np.add.at(acc, inst, np.exp(val - top[inst]))
            with np.errstate(divide="ignore", invalid="ignore"):
                acc += np.exp(out - np.where(ok, top, 0.0))
                out = np.where(ok, top + np.log(acc), -np.inf)
        return out - self.log_s


def fit_shared_error(table: TwinTable, mask: np.ndarray, start=(0.5, 0.002)) -> tuple:
    """Shared error ``(rot_deg, trans_m)`` maximizing ``Σ log p̄(T_gt)`` over ``mask``'s
    instances, and that maximum.

    A 7 x 7 log-spaced grid inside the bounds, then Nelder-Mead on ``(log σ_r, log σ_t)`` from
    its best point (the objective is smooth but can have a plateau where a far GT sits on the
    uniform component).
    """
    mask = np.asarray(mask, bool)
    if not mask.any():
        return float(start[0]), float(start[1]), 0.0
    lo = np.log([_ROT_BOUNDS[0], _TRANS_BOUNDS[0]])
    hi = np.log([_ROT_BOUNDS[1], _TRANS_BOUNDS[1]])

    def neg(x):
        x = np.clip(x, lo, hi)
        v = np.sum(table.log_density(math.exp(x[0]), math.exp(x[1]))[mask])
        return -v if np.isfinite(v) else 1e300

    rs = np.geomspace(0.05, 20.0, 7)
    ts = np.geomspace(2e-4, 0.05, 7)
    cands = [np.log([start[0], start[1]])] + [np.log([r, t]) for r in rs for t in ts]
    x0 = min(cands, key=neg)
    res = minimize(neg, x0, method="Nelder-Mead",
                   options={"xatol": 1e-3, "fatol": 1e-4, "maxiter": 400})  # fmt: skip
    x = np.clip(res.x, lo, hi)
    return float(math.exp(x[0])), float(math.exp(x[1])), float(-neg(x))


# ---------------------------------------------------------------------- coverage
def _inside(m: MPG, inst: Instance, levels, n_samples: int,
            rng: np.random.Generator) -> np.ndarray:  # fmt: skip
    """Whether ``inst``'s GT lies inside each level's highest-density region of ``m`` ``(L,)``
    (:func:`mpgpose.mpg.scoring.hdr_coverage`, as ``mpgpose evaluate`` scores it)."""
    return hdr_coverage(m, inst.q_gt, inst.t_gt, levels, n_samples, rng, inst.R_sym,
                        inst.t_sym)[0][0]  # fmt: skip


def with_shared_error(inst: Instance, point: tuple, cfg: EstimateConfig) -> MPG:
    """The posterior ``estimate`` writes with ``cfg``: grid point's, plus its shared error."""
    return est.add_shared_error(inst.posteriors[point],
                                *est.shared_error(cfg, inst.sources[point]))  # fmt: skip


def effective_shared(instances: list[Instance], point: tuple, cfg: EstimateConfig) -> tuple:
    """Per-instance shared error ``(rot_deg (n,), trans_m (n,))`` that ``cfg`` gives (the
    estimator's rule: the floor or a contributing source's own, whichever is larger)."""
    rt = np.array([est.shared_error(cfg, i.sources[point]) for i in instances]).reshape(-1, 2)
    return rt[:, 0], rt[:, 1]


# ---------------------------------------------------------------------- fitting
def fit_point(instances: list[Instance], table: TwinTable, point: tuple, cfg: EstimateConfig,
              mask: np.ndarray) -> tuple[EstimateConfig, float]:  # fmt: skip
    """``cfg`` (the grid point's config) with the shared error of each group fitted on
    ``mask``'s instances, and their total log density under the estimator's rule.

    A group without instances keeps its keys, except the floor, which is lowered to the fitted
    own values where it would exceed them (it applies to every posterior: the larger wins).
    When the floor's group (posteriors of sources without their own keys, e.g. SIFT alone)
    and a source's own group both have instances, the groups are first fitted apart, then
    together under the estimator's rule (:func:`fit_jointly`): the floor reaches the other
    groups' posteriors too.
    """
    groups = [i.group(point) for i in instances]
    fitted = {}
    for g in SHARED_KEYS:
        m = mask & np.array([x == g for x in groups], bool)
        if m.any():
            start = est.shared_error(cfg, [] if g is None else [g])
            r, t, _ = fit_shared_error(table, m, start)
            fitted[g] = (r, t)
    if None in fitted and len(fitted) > 1:
        fitted = fit_jointly(table, groups, mask, fitted)
    new = {}
    for g, (r, t) in fitted.items():
        new.update(dict(zip(SHARED_KEYS[g], (r, t), strict=True)))
    if None not in fitted and fitted:
        fr, ft = SHARED_KEYS[None]
        new[fr] = min([getattr(cfg, fr)] + [r for r, _ in fitted.values()])
        new[ft] = min([getattr(cfg, ft)] + [t for _, t in fitted.values()])
    cfg = with_settings(cfg, new)
    ld = table.log_density(*effective_shared(instances, point, cfg))
    return cfg, float(np.sum(ld[mask]))


def rule_shared(groups: list, values: dict) -> tuple[np.ndarray, np.ndarray]:
    """Per-instance ``(rot_deg (n,), trans_m (n,))`` under the estimator's rule
    (:func:`~mpgpose.pipeline.estimator.shared_error`): the floor ``values[None]``, or the
    instance's own group's values where larger."""
    fr, ft = values[None]
    own = [values.get(g, (0.0, 0.0)) if g is not None else (0.0, 0.0) for g in groups]
    o = np.asarray(own, float).reshape(-1, 2)
    return np.maximum(fr, o[:, 0]), np.maximum(ft, o[:, 1])


def fit_jointly(table: TwinTable, groups: list, mask: np.ndarray, start: dict) -> dict:
    """The shared errors of every group (``start``: group -> ``(rot_deg, trans_m)``, the floor
    ``None`` among them) maximizing ``Σ log p̄(T_gt)`` over ``mask`` under the estimator's
    rule (:func:`rule_shared`): Nelder-Mead on the logarithms of all of them from ``start``."""
    names = list(start)
    lo = np.tile(np.log([_ROT_BOUNDS[0], _TRANS_BOUNDS[0]]), len(names))
    hi = np.tile(np.log([_ROT_BOUNDS[1], _TRANS_BOUNDS[1]]), len(names))

    def values(x):
        e = np.exp(np.clip(x, lo, hi)).reshape(-1, 2)
        return {g: (float(r), float(t)) for g, (r, t) in zip(names, e, strict=True)}

    def neg(x):
        v = np.sum(table.log_density(*rule_shared(groups, values(x)))[mask])
        return -v if np.isfinite(v) else 1e300

    x0 = np.log(np.array([start[g] for g in names], float)).ravel()
    res = minimize(neg, x0, method="Nelder-Mead",
                   options={"xatol": 1e-3, "fatol": 1e-4, "maxiter": 300 * len(x0)})  # fmt: skip
    return values(res.x) if res.fun <= neg(x0) else dict(start)


def select(instances: list[Instance], tables: dict, base: EstimateConfig, grid: Grid,
           mask: np.ndarray) -> tuple[tuple, EstimateConfig, dict]:  # fmt: skip
    """The grid point (and its fitted config) with the largest total log density over
    ``mask``; also ``point -> total`` of every point."""
    best, totals = None, {}
    for p in grid.points():
        cfg, tot = fit_point(instances, tables[p], p, grid.config(base, p), mask)
        totals[p] = tot
        if best is None or tot > best[2]:
            best = (p, cfg, tot)
    return best[0], best[1], totals


def _scores(instances, tables, point, cfg, levels, n_samples, seed, idx) -> tuple:
    """Coverage ``(m, L)`` and log density ``(m,)`` of the instances ``idx`` (seeded each)."""
    ld = tables[point].log_density(*effective_shared(instances, point, cfg))[idx]
    inside = np.array([_inside(with_shared_error(instances[i], point, cfg), instances[i],
                               levels, n_samples, np.random.default_rng([seed, int(i)]))
                       for i in idx]).reshape(len(idx), len(levels))  # fmt: skip
    return inside, ld


# ---------------------------------------------------------------------- the whole calibration
@dataclass
class Result:
    """What :func:`calibrate` found.

    Attributes
    ----------
    cfg : EstimateConfig
        Fitted on every instance (what the overlay holds).
    settings : dict
        The fitted keys and values: the grid's and every shared-error key.
    rows : list of dict
        One per held-out scene (leave-one-scene-out; none with a single scene), the pooled
        held-out instances (``"held-out (all)"``) and ``"in-sample"``; each with ``label``,
        ``n``, ``before`` and ``after`` (``coverage`` per level, mean ``log_density``), and the
        ``settings`` fitted without that scene.
    levels : tuple
    totals : list of dict
        Each grid point's values and its fitted total ``log_density`` on every instance.
    held_out : list of dict
        Per held-out instance (leave-one-scene-out): ``scene, im_id, obj_id`` and, before and
        after, ``inside`` (per level) and ``log_density``.
    """

    cfg: EstimateConfig
    settings: dict
    rows: list
    levels: tuple
    totals: list
    held_out: list = field(default_factory=list)


def fitted_settings(cfg: EstimateConfig, grid: Grid) -> dict:
    """The grid keys and all shared-error keys of ``cfg`` (rounded to 4 significant digits)."""
    keys = list(grid.keys) + [k for v in SHARED_KEYS.values() for k in v]
    out = {}
    for k in keys:
        v = get_setting(cfg, k)
        out[k] = float(f"{v:.4g}") if isinstance(v, float) else v
    return out


def _row(label, idx, before, after, settings) -> dict:
    def part(s):
        inside, ld = s
        return {"coverage": inside.mean(axis=0).tolist() if len(idx) else [],
                "log_density": float(np.mean(ld)) if len(idx) else math.nan}  # fmt: skip

    return {"label": label, "n": len(idx), "before": part(before), "after": part(after),
            "settings": settings}  # fmt: skip


def calibrate(
    instances: list[Instance], base: EstimateConfig, grid: Grid, levels=LEVELS,
    n_samples: int = 1000, seed: int = 0, progress: Callable | None = None,
) -> Result:  # fmt: skip
    """Fit on every instance, and leave-one-scene-out: for each scene, fit on the others and
    score its instances before (``base``) and after (the fit). ``progress(1)`` per fit.

    Scores: GT inside the α-HDR (``n_samples`` exact samples, generator seeded by
    ``(seed, instance index)``) and ``log p̄(T_gt)``; "before" is the posterior the base config
    gives (its own shared error), "after" the fitted config's.
    """
    if not instances:
        raise InputError("no GT instance with a model in the calibration set", field="DATASET")
    tables = {p: TwinTable(instances, p) for p in grid.points()}
    p0 = grid.points()[0]
    scenes = np.array([i.scene for i in instances])
    every = np.ones(len(instances), bool)
    point, cfg, totals = select(instances, tables, base, grid, every)
    if progress:
        progress(1)
    rows, pooled = [], ([], [], [])
    for h in sorted(set(scenes)) if len(set(scenes)) > 1 else []:
        point_h, cfg_h, _ = select(instances, tables, base, grid, scenes != h)
        idx = np.nonzero(scenes == h)[0]
        b = _scores(instances, tables, p0, base, levels, n_samples, seed, idx)
        a = _scores(instances, tables, point_h, cfg_h, levels, n_samples, seed, idx)
        rows.append(_row(h, idx, b, a, fitted_settings(cfg_h, grid)))
        for lst, x in zip(pooled, (idx, b, a), strict=True):
            lst.append(x)
        if progress:
            progress(1)
    if rows:
        cat = [np.concatenate(x) for x in zip(*pooled[1], strict=True)]
        cat_a = [np.concatenate(x) for x in zip(*pooled[2], strict=True)]
        rows.append(_row("held-out (all)", np.concatenate(pooled[0]), cat, cat_a, {}))
    idx = np.arange(len(instances))
    b = _scores(instances, tables, p0, base, levels, n_samples, seed, idx)
    a = _scores(instances, tables, point, cfg, levels, n_samples, seed, idx)
    rows.append(_row("in-sample", idx, b, a, fitted_settings(cfg, grid)))
    tot = [{**dict(zip(grid.keys, p, strict=True)), "log_density": v} for p, v in totals.items()]
    res = Result(cfg, fitted_settings(cfg, grid), rows, tuple(levels), tot)
    if pooled[0]:  # leave-one-scene-out ran (more than one scene)
        res.held_out = _per_instance(instances, np.concatenate(pooled[0]), cat, cat_a)
    return res


def _per_instance(instances, idx, before, after) -> list[dict]:
    out = []
    for j, i in enumerate(idx):
        inst = instances[i]
        out.append({"scene": inst.scene, "im_id": int(inst.im_id), "obj_id": int(inst.obj_id),
                    "before": {"inside": before[0][j].tolist(),
                               "log_density": float(before[1][j])},
                    "after": {"inside": after[0][j].tolist(),
                              "log_density": float(after[1][j])}})  # fmt: skip
    return out


def format_table(res: Result) -> str:
    """The coverage table of ``res`` (plain text, one row per :attr:`Result.rows` entry)."""
    head = ["scored", "n"] + [f"{round(a * 100)}% before->after" for a in res.levels]
    head.append("mean log p before->after")
    lines = ["  ".join(f"{h:>20}" if j else f"{h:<16}" for j, h in enumerate(head))]
    for r in res.rows:
        cells = [f"{r['label']:<16}", f"{r['n']:>20}"]
        for j in range(len(res.levels)):
            cb, ca = r["before"]["coverage"], r["after"]["coverage"]
            cells.append(f"{cb[j]:>9.2f} -> {ca[j]:<7.2f}" if r["n"] else f"{'-':>20}")
        cells.append(f"{r['before']['log_density']:>9.2f} -> {r['after']['log_density']:<7.2f}")
        lines.append("  ".join(cells))
    return "\n".join(lines)


def overlay_mapping(base_mapping: dict, settings: dict) -> dict:
    """The base config file's mapping with ``settings`` (flat names) on top, spelled as the
    config reads it without a warning: flat keys, or sections where the config has them
    (``config.FLAT_KEYS`` maps each flat name to its ``section.key``)."""
    from . import config

    flat = getattr(config, "FLAT_KEYS", None)
    if flat is None:
        return {**base_mapping, **settings}
    frame = {k: v for k, v in base_mapping.items() if k in config.FRAME_KEYS}
    nested, _ = config.nest_flat_keys(
        {k: v for k, v in base_mapping.items() if k not in config.FRAME_KEYS}
    )
    for k, v in settings.items():
        sec, key = (k if "." in k else flat[k]).split(".")
        nested.setdefault(sec, {})[key] = v
    return {**nested, **frame}


def overlay_text(base_mapping: dict, res: Result, header: list[str]) -> str:
    """YAML overlay for ``estimate --config``: ``# `` header lines (dataset, date, objective,
    coverage table), then the base config's keys with the fitted ones on top."""
    import yaml

    body = overlay_mapping(base_mapping, res.settings)
    lines = [f"# {h}".rstrip() for h in header]
    lines += [f"#   {t}".rstrip() for t in format_table(res).splitlines()]
    return "\n".join(lines) + "\n" + yaml.safe_dump(body, sort_keys=False, default_flow_style=None)
