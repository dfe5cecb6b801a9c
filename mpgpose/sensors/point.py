"""Point-only features: a measured 3-D point without orientation -> covering mixture over SO(3).

A point ``P`` (camera frame) with covariance ``Σ_P`` matched to a model point ``p`` (object
frame) says ``T_cam_obj = (R, P − R p)`` for an unknown rotation ``R``. Its density is uniform in
``R``; it is written as a mixture of ``K`` PGs whose rotation means ``R_k`` form a near-uniform
covering of SO(3) (:func:`so3_covering`: by default the 60 rotations of the icosahedral group),
each with an isotropic
rotation covariance ``s² I`` (Gibbs chart, ``|x| = tan(θ/2)``) chosen so the union is nearly
flat over SO(3) (:func:`covering_sd`), equal weights, plus the uniform component of weight
``p_wrong`` for a wrong match.

Construction: the feature pose ``T_cam_feat`` (feature frame at the point, axes those of the
covering element) is a PG at ``(R_k, P)`` with covariance ``blkdiag(s² I, Σ_P)``; composing with
the exactly known ``T_feat_obj = (I, −p)`` (:func:`mpgpose.mpg.composition.compose_each`) gives
translation mean ``P − R_k p`` and covariance ``Σ_P`` plus the lever-arm spread of ``R p``
implied by the rotation covariance (unscented), correlated with the rotation as ``t = P − R p``
demands. A Gaussian in ``(x, t)`` cannot follow the arc that ``R p`` sweeps within one component
(its sagitta grows like ``s² |p|``): at the true pose the density would vary by a factor of
about 90 (sd 4.5 nats of the log density over random rotations, ``s = 0.27``, ``|p| = 76 mm``).
An extra isotropic translation sd ``κ s² |p|`` (``κ = 1.5`` by default: 8 mm at 76 mm) absorbs
that; the log density at the true pose then varies with sd 0.4 nats, about 1.6 nats below the
exact model's (the mixture is a little wider, never narrower, than the truth). The price of
60 wide components: at a fixed rotation the density tells translations apart only at a few
centimetres (for ``|p| = 76 mm`` it falls by a median 2.4 nats 3 cm off ``P − R p``, 6.4 at
5 cm, 14 at 10 cm), because each component extrapolates the arc linearly. Finer coverings
(``n_rotations`` of a few hundred, super-Fibonacci) sharpen this at a proportional cost in
fusion.

The flatness of the covering (measured by the tests, seeded): with the default ``K = 60`` and
``s`` from :func:`covering_sd` the rotation marginal varies by about 1.5 % (coefficient of
variation) over random rotations; a 72-element super-Fibonacci spiral needs wider components
for 7 %.
"""

from __future__ import annotations

import itertools

import numpy as np

from ..geometry import canonical
from ..mpg.mixture import MPG, Box
from .hypotheses import hypothesis_mixtures

__all__ = ["covering_sd", "icosahedral_group", "point_mixtures", "so3_covering"]

# ψ of Alexa's super-Fibonacci spirals: the real root of ψ⁴ = ψ + 4
_PSI = 1.533751168755204288118041
_PHI = np.sqrt(2.0)
# Gibbs sd of each component of the icosahedral covering: the rotation marginal's coefficient
# of variation over SO(3) is 1.1-1.8 % from 0.25 to 0.29 (tests/test_point_features.py).
ICOSAHEDRAL_SD = 0.27


def icosahedral_group() -> np.ndarray:
    """The 60 rotations of the icosahedral group as unit quaternions ``(60,4)`` (wxyz).

    The 120 vertices of the 600-cell (the binary icosahedral group) up to sign: ``(±1,0,0,0)``
    and permutations, ``½(±1,±1,±1,±1)``, and the even permutations of ``½(±φ,±1,±1/φ,0)``;
    the sign is chosen so that the first non-zero coordinate is positive. Neighbouring elements
    are 72° apart; the set is the most uniform 60-element covering of SO(3).
    """
    golden = (1 + np.sqrt(5.0)) / 2
    rows = [np.eye(4)[i] for i in range(4)]
    rows += [0.5 * np.array(s) for s in itertools.product((1, -1), repeat=4)]
    base = 0.5 * np.array([golden, 1.0, 1.0 / golden, 0.0])
    for perm in itertools.permutations(range(4)):
        inversions = sum(perm[a] > perm[b] for a in range(4) for b in range(a + 1, 4))
        if inversions % 2:
            continue
        for s in itertools.product((1, -1), repeat=3):
            v = np.zeros(4)
            v[list(perm)] = base * np.array([*s, 1.0])
            rows.append(v)
    q = np.array(rows)
    first = np.argmax(np.abs(q) > 1e-9, axis=1)
    q = q * np.sign(q[np.arange(len(q)), first])[:, None]
    return np.unique(np.round(q, 12), axis=0)


def so3_covering(n: int = 60) -> np.ndarray:
    """``n`` unit quaternions ``(n,4)`` (wxyz) spread near-uniformly over SO(3).

    ``n = 60``: the icosahedral group (:func:`icosahedral_group`, the default: far more uniform
    than a spiral of similar size). Otherwise a super-Fibonacci spiral (M. Alexa,
    "Super-Fibonacci Spirals: Fast, Low-Discrepancy Sampling of SO(3)", CVPR 2022):
    ``s = i + ½``, ``r = sqrt(s/n)``, ``R = sqrt(1 − s/n)``, ``α = 2π s/√2``, ``β = 2π s/ψ``,
    ``q = (r sin α, r cos α, R sin β, R cos β)``. Deterministic.
    """
    if n == 60:
        return icosahedral_group()
    s = np.arange(n) + 0.5
    r = np.sqrt(s / n)
    R = np.sqrt(1.0 - s / n)
    a = 2 * np.pi * s / _PHI
    b = 2 * np.pi * s / _PSI
    q = np.stack([r * np.sin(a), r * np.cos(a), R * np.sin(b), R * np.cos(b)], axis=1)
    return canonical(q / np.linalg.norm(q, axis=1, keepdims=True))


def covering_sd(n: int = 60) -> float:
    """Gibbs-chart standard deviation ``s`` of each component of :func:`so3_covering` ``(n)``.

    ``n = 60``: :data:`ICOSAHEDRAL_SD`. Otherwise from the cell size: the SO(3) ball of angle
    ``θ`` has measure ``π(θ − sin θ)`` (total ``π²``), a cell ``π²/n`` has the equivalent radius
    ``θ_n`` and ``s = tan(θ_n/2)`` (a spiral is less regular and needs this much overlap:
    coefficient of variation about 7 % for ``n = 72``).
    """
    if n == 60:
        return ICOSAHEDRAL_SD
    from scipy.optimize import brentq

    theta = brentq(lambda t: np.pi * (t - np.sin(t)) - np.pi**2 / n, 1e-6, np.pi)
    return float(np.tan(0.5 * theta))


def point_mixtures(
    P_cam: np.ndarray,
    cov_P: np.ndarray,
    p_obj: np.ndarray,
    *,
    p_wrong: float | np.ndarray = 0.25,
    box: Box | tuple = ((-1.5, -1.5, 0.1), (1.5, 1.5, 3.0)),
    n_rotations: int = 60,
    rot_sd: float | None = None,
    curvature_factor: float = 1.5,
    hyp_feature: np.ndarray | None = None,
) -> list[MPG]:
    """``T_cam_obj`` mixtures of ``N`` point-only features (module docstring).

    Parameters
    ----------
    P_cam : (N,3)
        Measured points (camera frame, m).
    cov_P : (N,3,3) or (3,3)
        Their covariances (m²).
    p_obj : (N,3) or (H,3)
        The matched model points (object frame, m); ``(H,3)`` with ``hyp_feature``.
    p_wrong : float or (N,)
        Weight of each uniform component (chance the match is wrong).
    box
        Translation box ``(lo, hi)`` (camera frame, m) of the uniform components.
    n_rotations
        Size ``K`` of the covering of SO(3).
    rot_sd
        Gibbs standard deviation of each component's rotation (default :func:`covering_sd`).
    curvature_factor
        ``κ`` of the extra isotropic translation sd ``κ s² |p|`` (module docstring).
    hyp_feature : (H,), optional
        Several model points per feature (e.g. symmetric copies): the feature each row of
        ``p_obj`` belongs to; a feature's hypotheses share its weight equally.

    Returns
    -------
    list of MPG
        ``N`` mixtures of ``K`` components each, equal weights, plus the uniform.

    Examples
    --------
    >>> import numpy as np
    >>> m = point_mixtures(np.array([[0.0, 0.0, 0.5]]), np.eye(3) * 1e-6,
    ...                    np.array([[0.0, 0.0, 0.065]]))
    >>> len(m), len(m[0])
    (1, 60)
    """
    P_cam = np.asarray(P_cam, dtype=float).reshape(-1, 3)
    N = len(P_cam)
    cov_P = np.broadcast_to(np.asarray(cov_P, dtype=float), (N, 3, 3))
    p_obj = np.asarray(p_obj, dtype=float).reshape(-1, 3)
    hyp = np.arange(N) if hyp_feature is None else np.asarray(hyp_feature, dtype=np.int64)
    if len(hyp) != len(p_obj):
        raise ValueError(f"p_obj has {len(p_obj)} rows, expected {len(hyp)}")
    if not isinstance(box, Box):
        box = Box(np.asarray(box[0], dtype=float), np.asarray(box[1], dtype=float))
    s = covering_sd(n_rotations) if rot_sd is None else float(rot_sd)
    qk = so3_covering(n_rotations)
    K, H = len(qk), len(hyp)
    h = np.repeat(np.arange(H), K)  # hypothesis of each component
    f = hyp[h]
    tangent = np.tile(qk, (H, 1))
    mean = np.concatenate([np.zeros((H * K, 3)), P_cam[f]], axis=1)
    cov = np.zeros((H * K, 6, 6))
    cov[:, :3, :3] = s**2 * np.eye(3)
    curv = curvature_factor * s**2 * np.linalg.norm(p_obj, axis=1)  # (H,) m
    cov[:, 3:, 3:] = cov_P[f] + (curv[h] ** 2)[:, None, None] * np.eye(3)
    q_fo = np.tile([1.0, 0.0, 0.0, 0.0], (H * K, 1))
    t_fo = -p_obj[h]
    pw = np.broadcast_to(np.asarray(p_wrong, dtype=float), (N,))
    return hypothesis_mixtures(tangent, mean, cov, f, q_fo, t_fo, pw, box, N)
