"""Twins stay twins: poses depth cannot tell apart keep their own modes (config ``twins``).

A posterior fused from depth-derived features (oriented points, the depth check) often
prefers one of two poses that the shape alone barely tells apart — a printed box turned 180°,
a can upside down, a mug turned about its axis with its handle hidden. Each feature sees the
same small shape difference (or the same sampling accident), and fusing ~100 of them turns a
difference well within the sensor's noise into a confident choice.

This step, run after :func:`~mpgpose.pipeline.estimator.verified_reasoning`, rebuilds that
choice from evidence counted once. For each of the posterior's heaviest components ``k``
(pose ``T_k``, weight ``w_k``) and each *twin* ``S_j`` of the model (``S_0 = I``; the shape's
exact symmetries that ``models_info`` does not list, and its near-symmetries,
:func:`mpgpose.objects.shape_symmetry.model_near_twins`), the family member is the component
composed with the twin **in the model frame**, ``T_k ∘ S_j`` (DESIGN.md §1, §6: the
rotation chart coordinates rotate by ``R(S_j)ᵀ``, the translation carries ``S_j``'s lever).
The family keeps ``w_k`` in total, split as

    w_kj = w_k softmax_j(ℓ_kj),   ℓ_kj = n_eff (a c_kj − v_kj) + Σ_f log p_f(T_k ∘ S_j),

the tempered depth likelihood (:func:`mpgpose.sensors.depth_check.depth_log_factor`:
violation / consistent fractions ``v``, ``c`` at the member's mean pose, ``a`` =
``depth_check.support``, ``n_eff`` = ``twins.n_eff``) plus the log density of every
non-depth feature mixture ``p_f`` (SIFT keypoints: texture, which tells printed sides apart)
at the member. With a uniform prior over the family this is the family's posterior under the
evidence counted once: small depth differences move the split by ``exp(n_eff Δ)``, texture
decides where it is matched.

Ring twins (turns about an axis the shape is nearly round about) stand for a continuum: each
gets, on top of the composed covariance, a rotation spread of ``step/√12`` (a uniform over
the step) about its axis, with the translation it moves by when the axis misses the origin.

The result is reduced with the reasoning's settings (merge, prune, cap); ``meta["twins"]``
records the families.
"""

from __future__ import annotations

import numpy as np

from ..geometry import matrix_to_quat
from ..mpg.composition import compose_pair_arrays
from ..mpg.mixture import LOG_PI2, MPG
from ..mpg.reduction import reduce
from ..objects.shape_symmetry import model_near_twins, model_shape_symmetries
from ..sensors.depth_check import depth_log_factor
from .feature_set import KIND_SIFT

__all__ = ["add_twins", "model_twins", "twin_operands"]

# covariance floor of a discrete twin (its pose is exact): keeps the composed covariance
# positive definite without widening it measurably (1e-6 rad, 1 µm)
_EPS = 1e-12


def _same_rotation(A: np.ndarray, B: np.ndarray, tol_deg: float = 10.0) -> bool:
    c = np.clip((np.trace(A[:3, :3].T @ B[:3, :3]) - 1) / 2, -1, 1)
    return bool(np.arccos(c) < np.deg2rad(tol_deg))


def model_twins(model, tw, tol_frac: float) -> dict:
    """The model's twin table: ``T (J,4,4)`` (identity first), ``axis (J,3)``,
    ``centre (J,3)`` (m, object frame), ``spread (J,)`` (rotation sd about the axis, rad).

    ``tw``: the ``twins`` config section; ``tol_frac``: ``shape_symmetry.tol_frac``.
    Members: the identity; the shape's exact symmetries (at ``tol_frac``) other than
    ``models_info``'s discrete ones (the evaluation already counts those as one pose); the
    near-twins, except turns about an axis of a ``models_info`` continuous symmetry.
    """
    info = model.info
    known = [np.asarray(S, float) for S in (info.symmetries_discrete or [])]
    exact = [
        S for S in model_shape_symmetries(model, tol_frac)
        if not any(_same_rotation(S, K) for K in known)
    ]  # fmt: skip
    near = model_near_twins(model, tol_frac, tw.near_tol_frac, tw.ring_step_deg)
    cont = [np.asarray(c["axis"], float) / np.linalg.norm(c["axis"])
            for c in (info.symmetries_continuous or [])]  # fmt: skip
    keep = [j for j in range(len(near["T"]))
            if not any(abs(near["axis"][j] @ a) > np.cos(np.deg2rad(5)) for a in cont)]  # fmt: skip
    T = np.concatenate([np.eye(4)[None], np.reshape(exact, (-1, 4, 4)), near["T"][keep]])
    n0 = 1 + len(exact)
    axis = np.concatenate([np.zeros((n0, 3)), near["axis"][keep]])
    centre = np.concatenate([np.zeros((n0, 3)), near["centre"][keep]])
    spread = np.concatenate([np.zeros(n0), near["step"][keep] / np.sqrt(12.0)])
    return {"T": T, "axis": axis, "centre": centre, "spread": spread}


def twin_operands(table: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The twins as right-hand composition operands: ``tangent (J,4)``, ``mean (J,6)``,
    ``cov (J,6,6)``.

    A ring twin ``S`` turned further by ``δ`` about its own axis ``a`` through ``c`` is
    ``S ∘ (R_a(δ), c − R_a(δ) c)`` (the axis is fixed by ``S``); in the chart at ``q_S``
    (body frame of ``S``) that is ``x ≈ δ/2 a``, ``t ≈ t_S + δ R_S (c × a)``: covariance
    ``σ² v vᵀ`` with ``v = [a/2; R_S (c × a)]``.
    """
    T = table["T"]
    J = len(T)
    tangent = matrix_to_quat(T[:, :3, :3])
    mean = np.concatenate([np.zeros((J, 3)), T[:, :3, 3]], axis=1)
    a, c = table["axis"], table["centre"]
    v = np.concatenate([0.5 * a, np.einsum("jik,jk->ji", T[:, :3, :3], np.cross(c, a))], axis=1)
    cov = table["spread"][:, None, None] ** 2 * np.einsum("ji,jk->jik", v, v)
    return tangent, mean, cov + _EPS * np.eye(6)


def _feature_log_density(mixtures: list[MPG], q: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``Σ_f log p_f(q, t)`` over the feature mixtures ``(P,4),(P,3) -> (P,)`` (uniform
    component included, so a wrong match costs a bounded amount).

    All features' components are evaluated in one batch (``(P, C)``, C = their total: a few
    tens of SIFT features of 1-3 components each); one ``log_pdf`` per feature cost ~0.1 s per
    saltbox frame in fixed per-call overhead.
    """
    sizes = np.array([len(m) for m in mixtures], dtype=int)
    out = np.zeros(len(q))
    if len(q) == 0 or not len(mixtures):
        return out
    # each feature's uniform: its density inside its box (the same as MPG.log_pdf's term)
    log_u = np.array([
        m.uniform_log_weight - LOG_PI2 - np.log(m.box.volume) if m.uniform_log_weight > -np.inf
        else -np.inf for m in mixtures
    ])  # fmt: skip
    inside = np.stack([m.box.contains(t) if m.box is not None else np.zeros(len(t), bool)
                       for m in mixtures], axis=1)  # fmt: skip
    lu = np.where(inside, log_u[None], -np.inf)  # (P,F)
    has = sizes > 0
    comp_part = np.full((len(q), len(mixtures)), -np.inf)
    if has.any():
        mm = [m for m in mixtures if len(m)]
        allc = MPG(np.concatenate([m.tangent for m in mm]), np.concatenate([m.mean for m in mm]),
                   np.concatenate([m.cov for m in mm]),
                   np.concatenate([m.log_weight for m in mm]))  # fmt: skip
        terms = allc.component_log_pdf(q, t) + allc.log_weight[None]  # (P,C)
        starts = np.r_[0, np.cumsum(sizes[has])[:-1]]
        owner = np.repeat(np.arange(int(has.sum())), sizes[has])
        top = np.maximum.reduceat(terms, starts, axis=1)  # (P,F') per-feature max
        safe = np.where(np.isfinite(top), top, 0.0)
        with np.errstate(divide="ignore"):
            comp_part[:, has] = safe + np.log(np.add.reduceat(np.exp(terms - safe[:, owner]),
                                                              starts, axis=1))  # fmt: skip
    return out + np.logaddexp(comp_part, lu).sum(axis=1)


def add_twins(post: MPG, model, check, mixtures: list[MPG], kinds: np.ndarray, cfg) -> MPG:
    """``post`` with each heavy component's twin family (module docstring).

    Parameters
    ----------
    post : MPG
        Posterior ``T_cam_obj`` after verified reasoning (camera frame).
    model : ObjectModel
        The object (mesh, models_info symmetries).
    check : DepthCheck or None
        The object's depth check (``None``: no depth term).
    mixtures : list of MPG
        The object's feature mixtures (after the depth reweighting), ``kinds (F,)`` their
        match kinds (:mod:`mpgpose.pipeline.feature_set`); the SIFT ones are the non-depth
        evidence.
    cfg : EstimateConfig
        ``twins`` section; reduction settings of ``reasoning``.

    Returns
    -------
    MPG
        The posterior with the families (same uniform weight before reduction).
    """
    tw = cfg.twins
    if not tw.enabled or len(post) == 0:
        return post
    table = model_twins(model, tw, cfg.shape_symmetry_tol_frac)
    J = len(table["T"])
    if J <= 1:
        return post
    w = post.weights
    order = np.argsort(-post.log_weight, kind="stable")
    sel = order[: tw.max_modes][w[order[: tw.max_modes]] >= tw.min_weight * w.max()]
    tY, mY, SY = twin_operands(table)
    ii, jj = np.repeat(sel, J), np.tile(np.arange(J), len(sel))
    tangent, mean, cov = compose_pair_arrays(post.tangent[ii], post.mean[ii], post.cov[ii],
                                             tY[jj], mY[jj], SY[jj])  # fmt: skip
    score = np.zeros(len(ii))
    if check is not None:
        viol, cons = check.fractions(tangent, mean)
        score += depth_log_factor(viol, tw.n_eff, cons, cfg.depth_check_support)
    sift = [m for m, k in zip(mixtures, kinds, strict=True) if k == KIND_SIFT and tw.sift]
    if sift:
        from ..geometry.chart import from_chart

        score += _feature_log_density(sift, from_chart(tangent, mean[:, :3]), mean[:, 3:])
    ell = score.reshape(len(sel), J)
    ell = ell - ell.max(axis=1, keepdims=True)
    log_split = ell - np.log(np.exp(ell).sum(axis=1, keepdims=True))
    lw = post.log_weight[ii] + log_split.ravel()
    rest = np.setdiff1d(np.arange(len(post)), sel)
    out = MPG(np.concatenate([tangent, post.tangent[rest]]),
              np.concatenate([mean, post.mean[rest]]), np.concatenate([cov, post.cov[rest]]),
              np.concatenate([lw, post.log_weight[rest]]), post.uniform_log_weight, post.box,
              dict(post.meta))  # fmt: skip
    out = reduce(out, prune_mass=cfg.prune_mass, merge_distance=cfg.merge_distance,
                 max_components=cfg.max_components)  # fmt: skip
    # the reasoning's own reduction report stays; this step's goes with the families
    out.meta["twins"] = {
        "members": int(J), "families": int(len(sel)),
        "split": np.exp(log_split).round(4).tolist(), "reduction": out.meta.pop("reduction"),
    }  # fmt: skip
    if "reduction" in post.meta:
        out.meta["reduction"] = post.meta["reduction"]
    return out
