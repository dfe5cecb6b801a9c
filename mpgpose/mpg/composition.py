"""Composition ``X ∘ Y`` of pose distributions and the inverse of one.

With both inputs re-centred (rotation means zero) and Gibbs coordinates ``a`` (of X), ``b`` (of Y),
the result in the chart at ``p = p_X p_Y`` is exactly

    x = g(R(p_Y)ᵀ a, b),        t = R(p_X) R(a) t_Y + t_X.

Linearized (narrow components): mean ``[0; R(p_X) μ_Yt + μ_Xt]``, covariance
``A Σ_X Aᵀ + B Σ_Y Bᵀ`` with ``A = [[R(p_Y)ᵀ, 0], [−2 R(p_X)[μ_Yt]×, I]]`` and
``B = blkdiag(I, R(p_X))`` (from ``R(a) v ≈ v − 2 [v]× a``). Mixtures: all pairs, weights
``w_i v_j``.

Wide components of X (rotation spread × lever arm large against the translation spread) are split
first into narrower pieces (:mod:`mpgpose.mpg.splitting`), so the curvature of the arc that the
lever sweeps is kept. Where both rotations are wide, the sum of the tangent-space covariances
is too narrow (rms angle 14 % short at 45° per axis on both sides): the rotation block is
refitted so that the quaternion second moment ``E[q qᵀ]``, which composes exactly, is matched
(:mod:`mpgpose.mpg.rotation_moments`). An exactly known pose is an MPG-free argument: a tuple
``(q, t)`` or a 4×4 matrix.
"""

from __future__ import annotations

import numpy as np

from .. import linalg as la
from ..errors import ValidationError
from ..geometry import (
    gibbs_compose,
    gibbs_compose_jacobians,
    gibbs_rotate,
    gibbs_to_matrix,
    matrix_to_quat,
    qmul,
    quat_to_matrix,
    rotate,
)
from .mixture import MPG, Box
from .rotation_moments import compose_moments, fit_to_moment, quaternion_moment, sqrtm
from .splitting import COVERAGE_SD, MAX_PIECES_PER_AXIS, lever_split_factors, split_components

# Ratio of the lever's curvature displacement to the translation sd above which components are
# split. KL(exact || composed) grows about as 3 ρ² unsplit (ρ 0.19: 0.10; 0.12: 0.044); at 0.05
# (and the grid reaching 3 sd, splitting.COVERAGE_SD) it is 0.005-0.007 at rotation sd 10° with
# a 1 m lever over three geometries (tests/test_composition.py).
DEFAULT_SPLIT_TOLERANCE = 0.05


# Pairs whose rotation second moments e = tr Σ_rr + |μ_r|² (Gibbs) on both sides have
# e_X e_Y / (e_X + e_Y) above this get the quaternion moment correction (:func:`_moment_corrected`).
# The first-order sum of the covariances underestimates the composed rotation variance by about
# 4 times that figure (10° per axis on both sides, zero means: 5 %), so below 0.005 the error is
# under 2 % in variance (KL < 1e-3) and the fit's cost is saved; an exactly known side never
# needs it. The means count: split pieces sit away from their chart's origin, where Gibbs
# composition bends most (30° ∘ 30° with a 20 cm lever: KL 0.094 with the pieces left out).
MOMENT_CORRECTION_MIN = 0.005


def _as_exact_pose(x) -> tuple[np.ndarray, np.ndarray] | None:
    """``(q (4,), t (3,))`` if ``x`` is an exactly known pose, else ``None``."""
    if isinstance(x, MPG):
        return None
    if isinstance(x, tuple | list) and len(x) == 2:
        try:
            q = np.asarray(x[0], dtype=float).reshape(4)
            t = np.asarray(x[1], dtype=float).reshape(3)
        except (TypeError, ValueError) as exc:
            raise ValidationError("expected a pose (q (4,), t (3,))", field="pose") from exc
        n = np.linalg.norm(q)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(t)) and n > 0):
            raise ValidationError("pose must be finite with a non-zero quaternion", field="pose")
        return q / n, t
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError("expected an MPG, a (q, t) pair or a 4x4 pose matrix") from exc
    if arr.shape == (4, 4):
        R = arr[:3, :3]
        # A rigid transform: finite, orthonormal rotation block with det +1, last row 0 0 0 1.
        rigid = (
            np.all(np.isfinite(arr))
            and np.allclose(R.T @ R, np.eye(3), atol=1e-6)
            and np.linalg.det(R) > 0
            and np.allclose(arr[3], [0, 0, 0, 1], atol=1e-12)
        )
        if not rigid:
            raise ValidationError(
                "4x4 pose matrix must be rigid (orthonormal rotation, det +1, last row 0 0 0 1)",
                field="pose",
            )
        return matrix_to_quat(R), arr[:3, 3].copy()
    raise ValidationError("expected an MPG, a (q, t) pair or a 4x4 pose matrix")


def _split_wide(
    m_t, m_mean, m_cov, m_lw, lever: np.ndarray, extra_sd: np.ndarray, tolerance: float,
    max_pieces: int = 20_000,
):  # fmt: skip
    """Split wide components (per-component lever arms ``(K,3)``), re-centre the pieces."""
    trans_sd = np.sqrt(np.maximum(np.linalg.eigvalsh(m_cov[:, 3:, 3:])[:, 0], 0.0) + extra_sd**2)
    sig = lever_split_factors(m_cov, lever, trans_sd, tolerance)
    # Keep the total within a budget: relax the tolerance until the pieces fit.
    for _ in range(20):
        per_axis = np.minimum(2 * np.ceil(COVERAGE_SD / sig) + 1, MAX_PIECES_PER_AXIS)
        per_axis = np.where(sig < 1.0, per_axis, 1)
        if np.sum(np.prod(per_axis, axis=1)) <= max_pieces:
            break
        tolerance *= 2.0
        sig = lever_split_factors(m_cov, lever, trans_sd, tolerance)
    need = np.any(sig < 1.0, axis=1)
    if not need.any():
        return m_t, m_mean, m_cov, m_lw, np.arange(len(m_t))
    mean_s, cov_s, lw_s, parent = split_components(m_mean[need], m_cov[need], m_lw[need], sig[need])
    # Pieces stay in their parent's chart: re-centring them would linearize a chart change of a
    # still-wide Gaussian (the unsplit axes), which costs more accuracy than it buys.
    t_s = m_t[need][parent]
    keep = ~need
    return (
        np.concatenate([m_t[keep], t_s]),
        np.concatenate([m_mean[keep], mean_s]),
        np.concatenate([m_cov[keep], cov_s]),
        np.concatenate([m_lw[keep], lw_s]),
        np.concatenate([np.nonzero(keep)[0], np.nonzero(need)[0][parent]]),
    )


def unscented_in_rotation(a: np.ndarray, S_aa: np.ndarray, f) -> tuple:
    """Unscented moments of ``f(a)`` for ``a ~ N(a, S_aa)`` (3-D rotation part only).

    Sigma points ``a ± sqrt(3) L e_k`` (``L L ᵀ = S_aa``, weights 1/6) match the Gaussian's moments
    up to fourth order along the axes. Returns ``mean (P,d)``, ``cov (P,d,d)`` and the statistical
    linearization ``F = Cov(f, a) S_aa⁻¹`` ``(P,d,3)``. An exactly known rotation (``S_aa = 0``)
    gives ``f(a)``, zero covariance and ``F = 0``.
    """
    jitter = 1e-300 + 1e-18 * np.trace(S_aa, axis1=1, axis2=2)[:, None, None]
    L = la.cholesky(S_aa + jitter * np.eye(3))
    offsets = np.sqrt(3.0) * np.concatenate([np.swapaxes(L, 1, 2), -np.swapaxes(L, 1, 2)], axis=1)
    a_s = a[:, None, :] + offsets  # (P,6,3)
    y = f(a_s)  # (P,6,d)
    mean = y.mean(axis=1)
    dev = y - mean[:, None, :]
    cov = np.einsum("psi,psj->pij", dev, dev) / 6.0
    c_fa = np.einsum("psi,psj->pij", dev, offsets) / 6.0
    # F = C_fa S_aa⁻¹ via the Cholesky factor (jittered, so exact rotations give F = 0).
    F = np.swapaxes(la.cho_solve(L, np.swapaxes(c_fa, 1, 2)), 1, 2)
    return mean, cov, F


def _compose_uniform_box(X: MPG | None, Y: MPG | None, qX, tX, qY, tY) -> Box | None:
    """A box holding the translations reached when either side is uniform."""
    boxes = []
    if X is not None and X.uniform_log_weight > -np.inf:
        reach = np.max(np.linalg.norm(tY, axis=1)) if len(tY) else 0.0
        if Y is not None and Y.uniform_log_weight > -np.inf:
            reach = max(reach, np.max(np.abs(np.stack([Y.box.lo, Y.box.hi]))) * np.sqrt(3))
        boxes.append((X.box.lo - reach, X.box.hi + reach))
    if Y is not None and Y.uniform_log_weight > -np.inf:
        reach = np.max(np.linalg.norm(np.stack([Y.box.lo, Y.box.hi]), axis=1))
        if len(tX):
            boxes.append((tX.min(axis=0) - reach, tX.max(axis=0) + reach))
    if not boxes:
        return None
    lo = np.min([b[0] for b in boxes], axis=0)
    hi = np.max([b[1] for b in boxes], axis=0)
    return Box(lo, hi)


def _moment_corrected(pY, mX, SX, mY, SY, mean, cov):
    """Replace the rotation block of composed pairs by the PG with the exact quaternion moment.

    ``E[r rᵀ]`` of ``r = (p_Y* r_X p_Y) ⊗ r_Y`` follows exactly from those of X and Y
    (:mod:`mpgpose.mpg.rotation_moments`); the fitted Gibbs covariance ``Σ*`` replaces the
    first-order ``Σ``, and the rotation–translation block is carried by ``T = Σ*^½ Σ^-½``
    (as if the rotation coordinates were rescaled), which keeps the translation block and
    its conditional spread. Arrays as in :func:`compose_pair_arrays`; ``mean, cov`` are updated
    in place for the pairs whose spreads call for it (``MOMENT_CORRECTION_MIN``).
    """
    hX = np.trace(SX[:, :3, :3], axis1=1, axis2=2) + np.sum(mX[:, :3] ** 2, axis=1)
    hY = np.trace(SY[:, :3, :3], axis1=1, axis2=2) + np.sum(mY[:, :3] ** 2, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        need = np.nan_to_num(hX * hY / (hX + hY)) > MOMENT_CORRECTION_MIN
    if not need.any():
        return mean, cov
    Q = np.zeros((int(need.sum()), 4, 4))
    Q[:, 0, 0] = 1.0
    Q[:, 1:, 1:] = np.swapaxes(quat_to_matrix(pY[need]), 1, 2)  # vector part of p_Y* r p_Y
    MX = Q @ quaternion_moment(mX[need, :3], SX[need, :3, :3]) @ np.swapaxes(Q, 1, 2)
    MC = compose_moments(MX, quaternion_moment(mY[need, :3], SY[need, :3, :3]))
    c = cov[need]
    mean_r, S = fit_to_moment(MC, mean[need, :3], c[:, :3, :3])
    T = sqrtm(S) @ np.linalg.inv(sqrtm(c[:, :3, :3]))
    c[:, :3, :3] = S
    c[:, :3, 3:] = T @ c[:, :3, 3:]
    c[:, 3:, :3] = np.swapaxes(c[:, :3, 3:], 1, 2)
    mean[need, :3] = mean_r
    cov[need] = c
    return mean, cov


def compose_pair_arrays(
    pX: np.ndarray, mX: np.ndarray, SX: np.ndarray, pY: np.ndarray, mY: np.ndarray, SY: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Compose aligned component pairs ``X_p ∘ Y_p`` (``P`` pairs, batch first).

    Rotation of X by unscented moments (:func:`unscented_in_rotation`), X's translation
    linearly, Y to first order at X's rotation mean; where both rotations are wide, the
    rotation block is then refitted to the exact quaternion moment (:func:`_moment_corrected`).
    Returns ``tangent (P,4)``, ``mean (P,6)`` and ``cov (P,6,6)`` in the chart at ``p_X p_Y``.
    Zero covariances (exact poses) are allowed.
    """
    RX, RY = quat_to_matrix(pX), quat_to_matrix(pY)
    a, SX_p = mX[:, :3], SX
    b, muYt = mY[:, :3], mY[:, 3:]
    n = len(pX)

    def f(a_s: np.ndarray) -> np.ndarray:
        # Exact map of X's rotation at fixed Y means: [g(R(p_Y)ᵀ a, b); R(p_X) R(a) μ_Yt].
        u = np.einsum("pji,psj->psi", RY, a_s)
        x = gibbs_compose(u, b[:, None, :])
        t = np.einsum("pij,psj->psi", RX, gibbs_rotate(a_s, muYt[:, None, :]))
        return np.concatenate([x, t], axis=-1)

    f_mean, f_cov, F = unscented_in_rotation(a, SX_p[:, :3, :3], f)
    # X's translation enters linearly: y = f(a) + E t_X + B δY with E = [0; I]; the cross
    # covariance of f(a) with t_X follows exactly from the regression F (jointly Gaussian a, t_X).
    E = np.zeros((n, 6, 3))
    E[:, 3:, :] = np.eye(3)
    cross = F @ SX_p[:, :3, 3:] @ np.swapaxes(E, 1, 2)
    cov = f_cov + E @ SX_p[:, 3:, 3:] @ np.swapaxes(E, 1, 2) + cross + np.swapaxes(cross, 1, 2)
    # Y enters to first order at X's rotation mean.
    u_mean = np.einsum("pji,pj->pi", RY, a)
    _, J_b = gibbs_compose_jacobians(u_mean, b)
    B = np.zeros((n, 6, 6))
    B[:, :3, :3] = J_b
    B[:, 3:, 3:] = RX @ gibbs_to_matrix(a)
    cov = cov + B @ SY @ np.swapaxes(B, 1, 2)
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    tangent = qmul(pX, pY)
    mean = f_mean + np.concatenate([np.zeros((n, 3)), mX[:, 3:]], axis=1)
    mean, cov = _moment_corrected(pY, mX, SX, mY, SY, mean, cov)
    return tangent, mean, cov


def compose_each(
    x: MPG, q_y: np.ndarray, t_y: np.ndarray, *, split_tolerance: float = DEFAULT_SPLIT_TOLERANCE
) -> tuple[MPG, np.ndarray]:
    """Compose component ``k`` of ``x`` with its own exactly known pose ``(q_y[k], t_y[k])``.

    The batched form of ``compose(x_k, (q_y[k], t_y[k]))`` for many features at once (feature
    pose ∘ its taught feature-to-object transform). Wide components are split first.

    Returns
    -------
    MPG
        All resulting components (weights carried from ``x``, no uniform part).
    parent : (N,)
        Index of the component of ``x`` each result component came from.
    """
    K = len(x)
    q_y = np.asarray(q_y, dtype=float).reshape(K, 4)
    t_y = np.asarray(t_y, dtype=float).reshape(K, 3)
    tX, mX, SX, lwX, parent = _split_wide(
        x.tangent, x.mean, x.cov, x.log_weight, t_y, np.zeros(K), split_tolerance
    )
    mY = np.concatenate([np.zeros((len(parent), 3)), t_y[parent]], axis=1)
    tangent, mean, cov = compose_pair_arrays(
        tX, mX, SX, q_y[parent], mY, np.zeros((len(parent), 6, 6))
    )
    out = MPG(tangent, mean, cov, lwX - np.log(np.sum(np.exp(lwX))), -np.inf, None, {})
    return out, parent


def _operand(m, exact):
    """``(mixture or None, tangent, mean, cov, log_weight, uniform_log_weight)`` of an argument.

    An exactly known pose becomes one component with zero covariance and no uniform part.
    """
    if exact is None:
        return m, m.tangent, m.mean, m.cov, m.log_weight, m.uniform_log_weight
    mean = np.r_[np.zeros(3), exact[1]][None]
    return None, exact[0][None], mean, np.zeros((1, 6, 6)), np.zeros(1), -np.inf


def compose(x, y, *, split_tolerance: float = DEFAULT_SPLIT_TOLERANCE, reduce=False) -> MPG:
    """Distribution of ``T_X ∘ T_Y`` (``(q1 q2, R(q1) t2 + t1)``) for independent X and Y.

    Parameters
    ----------
    x, y
        :class:`MPG` or an exactly known pose: ``(q, t)`` (wxyz, metres) or a 4×4 matrix.
        Typical use: ``compose(T_cam_feat, T_feat_obj)`` gives ``T_cam_obj``.
    split_tolerance
        Allowed ratio of the lever-arm curvature to the translation spread before wide
        components of ``x`` are split (smaller = more pieces, more accurate).
    reduce
        ``False`` (default), ``True`` or a dict of :func:`mpgpose.mpg.reduction.reduce` settings.

    Returns
    -------
    MPG
        Re-centred mixture in the reference frame of ``x``. A uniform part of either input
        becomes a uniform part of the result (its box widened by the other side's reach).
    """
    ex, ey = _as_exact_pose(x), _as_exact_pose(y)
    if ex is not None and ey is not None:
        raise ValidationError("at least one argument of compose must be a mixture")
    X, tX_, mX, SX, lwX, luX = _operand(x, ex)
    Y, tY_, mY, SY, lwY, luY = _operand(y, ey)
    # Split wide X components against the largest lever arm (and its spread) they will swing.
    if X is not None and len(tX_) and len(tY_):
        jmax = np.argmax(np.linalg.norm(mY[:, 3:], axis=1))
        lever = np.broadcast_to(mY[jmax, 3:], (len(tX_), 3))
        extra = np.full(len(tX_), np.sqrt(np.min(np.linalg.eigvalsh(SY[:, 3:, 3:])[:, 0])))
        tX_, mX, SX, lwX, _ = _split_wide(tX_, mX, SX, lwX, lever, extra, split_tolerance)
    KX, KY = len(tX_), len(tY_)
    ii, jj = np.meshgrid(np.arange(KX), np.arange(KY), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    tangent, mean, cov = compose_pair_arrays(tX_[ii], mX[ii], SX[ii], tY_[jj], mY[jj], SY[jj])
    lw = lwX[ii] + lwY[jj]
    # Probability that neither side is the uniform: components get that mass (already in lw).
    log_u = -np.inf
    if luX > -np.inf or luY > -np.inf:
        p_comp = (1 - np.exp(luX)) * (1 - np.exp(luY))
        log_u = float(np.log1p(-p_comp)) if p_comp < 1 else -np.inf
    box = _compose_uniform_box(X, Y, tX_, mX[:, 3:], tY_, mY[:, 3:])
    out = MPG.from_log_weights(tangent, mean, cov, lw, log_u, box, validate=False)
    if reduce:
        from .reduction import reduce as reduce_fn

        out = reduce_fn(out, **(reduce if isinstance(reduce, dict) else {}))
    return out


def inverse(m: MPG, *, split_tolerance: float = DEFAULT_SPLIT_TOLERANCE) -> MPG:
    """Distribution of ``T⁻¹ = (q*, −R(q)ᵀ t)``.

    In the chart at ``p*`` the rotation is exact, ``x' = −R(p) a``; the translation
    ``t' = −R(a)ᵀ R(p)ᵀ t`` is linearized, after splitting components whose rotation spread swings
    their own translation (the lever) too far. The uniform part keeps its weight; its box
    ``[lo, hi]`` becomes ``[−hi, −lo]`` (a documented rule, not the exact inverse: see the
    comment in the code and docs/reasoning.md), so ``inverse`` is an involution on it.
    """
    if len(m) == 0:
        return m.copy()
    t_, mu, S = m.tangent, m.mean, m.cov
    lw = m.log_weight
    lever = rotate(t_ * np.array([1, -1, -1, -1]), mu[:, 3:])
    t_, mu, S, lw, _ = _split_wide(t_, mu, S, lw, lever, np.zeros(len(t_)), split_tolerance)
    pc = t_ * np.array([1.0, -1.0, -1.0, -1.0])
    Rp = quat_to_matrix(t_)
    a = mu[:, :3]
    v = np.einsum("kji,kj->ki", Rp, mu[:, 3:])  # R(p)ᵀ μ_t

    def f(a_s: np.ndarray) -> np.ndarray:
        # Exact map at the translation mean: [−R(p) a; −R(a)ᵀ R(p)ᵀ μ_t].
        x = -np.einsum("kij,ksj->ksi", Rp, a_s)
        t = -np.einsum("ksij,kj->ksi", gibbs_to_matrix(-a_s), v)
        return np.concatenate([x, t], axis=-1)

    f_mean, f_cov, F = unscented_in_rotation(a, S[:, :3, :3], f)
    # The translation enters linearly (first order at the rotation mean): E = [0; −R(a)ᵀR(p)ᵀ].
    E = np.zeros((len(t_), 6, 3))
    E[:, 3:, :] = -gibbs_to_matrix(-a) @ np.swapaxes(Rp, 1, 2)
    cross = F @ S[:, :3, 3:] @ np.swapaxes(E, 1, 2)
    cov = f_cov + E @ S[:, 3:, 3:] @ np.swapaxes(E, 1, 2) + cross + np.swapaxes(cross, 1, 2)
    mean = f_mean
    box = None
    if m.uniform_log_weight > -np.inf:
        # Rule for the uniform part: its box maps to the point reflection −box. The exact inverse
        # of "rotation uniform, t uniform in B" has t' = −R(q)ᵀ t spread over the union of
        # rotated boxes (a ball of radius max|t|), which no box represents; −B is exact
        # for the rotations near the identity, keeps the volume (the uniform's density) and is an
        # involution, so inverse(inverse(m)) gives back the box (a covering cube grew by √3 per
        # inversion: volume 0.08 -> 8.98 -> 46.7 -> 1260 after 4).
        box = Box(-m.box.hi.copy(), -m.box.lo.copy())
    return MPG.from_log_weights(
        pc, mean, 0.5 * (cov + np.swapaxes(cov, 1, 2)), lw, m.uniform_log_weight, box,
        dict(m.meta), validate=False,
    )  # fmt: skip
