"""Exponential-sum approximations of ``f(r) = (1 + r²)⁻²`` on ``r ∈ [0, ∞)``.

The normalizer of a projected Gaussian (DESIGN §3) is the expectation of ``f(|x|)`` under a
Gaussian. Written as ``g(r) = Σ_i a_i exp(−b_i r²)`` (``a_i, b_i > 0``), every term has a closed
form, so the quality of ``g`` bounds the error of the normalizer: ``|Z − Σ I_i| ≤ sup |g − f|``.

Two families are provided:

* :func:`sinc_rule` — the trapezoid rule in ``v = log s`` of the exact identity
  ``(1 + u)⁻² = ∫₀^∞ s e^(−s) e^(−s u) ds`` (``u = r²``). Its error falls geometrically with the
  step, so it reaches ``1e-9`` with a few tens of terms; it is the engine's default set.
* :func:`fit_minimax` — the best (minimax, sup-norm) ``n``-term sum, found by a linear-programming
  start, a least-p-th descent and a Remez exchange on the ``2n + 1`` equioscillation points.

Everything works in ``u = r²``: ``f`` and ``g`` are functions of ``u`` alone, and ``u`` is sampled
on a logarithmic grid, because the error lives on all scales between ``1/b_max`` and ``1/b_min``.
Sup errors are always *measured* (dense grid plus local maximization, :func:`sup_error`), never
taken from the optimizer's own objective.

Coefficient sets are stored as YAML (format ``mpgpose.expfit/1``, see ``docs/normalizer.md``) in
the package data folder ``mpgpose/mpg/coefficients/`` (installed with the package, found through
:mod:`importlib.resources`) and read with :func:`load_coefficients`.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError

__all__ = [
    "FORMAT",
    "SINC_DEFAULT",
    "ExpFit",
    "clear_cache",
    "coefficient_dir",
    "error_extrema",
    "fit_minimax",
    "load_coefficients",
    "sinc_rule",
    "sup_error",
    "to_yaml",
]

#: Identifier written as ``format:`` in every coefficient file.
FORMAT = "mpgpose.expfit/1"

#: Default sinc-rule parameters: 41 terms, measured sup error ~2.3e-10 (target 1e-9).
#: Why these: the rule's discretization error is relative (in ``v`` the integrand only shifts
#: with ``u``), so it is worst at ``u = 0``: ~2e-10 at ``h = 0.35`` (5e-9 at 0.4). The nodes
#: dropped below ``v_min = −11`` sum to ``≈ e^(2 v_min)/2 ≈ 1.4e-10``; the first node dropped
#: above ``v_max = 3`` weighs ``h e^(2v) e^(−e^v) ≈ 1.2e-10`` at ``v = 3.35`` and the rest
#: vanish doubly exponentially.
SINC_DEFAULT: dict[str, float] = {"h": 0.35, "v_min": -11.0, "v_max": 3.0}

# Grid density of the error scans, points per unit of log u. The sinc rule's error oscillates
# with period ~h in log u and the minimax error has its extrema >= ~0.3 apart in log u, so 256
# points per unit resolve every extremum; local maximization then pins each one down.
_PTS_PER_LOG_U = 256


# --------------------------------------------------------------------------------------------
# Result type
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ExpFit:
    """An exponential sum ``g(r) = Σ_i a_i exp(−b_i r²)`` approximating ``(1 + r²)⁻²``.

    Attributes
    ----------
    a, b
        Weights and exponents, shape ``(n,)``, all positive and finite (read-only arrays).
    sup_error
        Measured ``sup_{r ≥ 0} |g(r) − (1 + r²)⁻²|`` (see :func:`sup_error`).
    r_at_sup
        Where that maximum occurs (``r``, not ``u = r²``).
    method
        ``"minimax"`` or ``"sinc"`` (free text for hand-made sets).
    n_terms
        ``len(a)``.
    iterations
        Remez exchange iterations of the final run (0 for the sinc rule).
    converged
        Whether the iteration met its tolerance (always ``True`` for the closed-form sinc rule).
    objective
        Final value of the optimizer's objective: the levelled error ``E`` of the Remez system for
        minimax fits (the measured ``sup_error`` agrees with it when converged); for the sinc
        rule the same as ``sup_error``.
    extrema_r, extrema_error
        The ``2n + 1`` alternating extrema of ``g − f`` (positions in ``r`` and signed errors)
        for minimax fits; empty for the sinc rule.
    params
        Generation parameters and diagnostics (plain scalars), e.g. ``h, v_min, v_max`` of the
        sinc rule or ``seed``, ``starts_tried``, ``pth_evaluations`` of a minimax fit.
    """

    a: np.ndarray
    b: np.ndarray
    sup_error: float
    r_at_sup: float
    method: str
    n_terms: int
    iterations: int = 0
    converged: bool = True
    objective: float = math.nan
    extrema_r: np.ndarray = field(default_factory=lambda: np.zeros(0))
    extrema_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    params: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # Freeze the arrays: a loaded set is cached and shared, nobody may edit it in place.
        for name in ("a", "b", "extrema_r", "extrema_error"):
            arr = np.array(getattr(self, name), dtype=float).reshape(-1)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __call__(self, r: np.ndarray | float) -> np.ndarray:
        """Evaluate ``g(r)`` (any shape)."""
        r = np.asarray(r, dtype=float)
        return _g(self.a, self.b, r * r)

    def error(self, r: np.ndarray | float) -> np.ndarray:
        """Signed error ``g(r) − (1 + r²)⁻²`` (any shape)."""
        u = np.asarray(r, dtype=float) ** 2
        return _g(self.a, self.b, u) - _f(u)

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python representation (the YAML file's content)."""
        return {
            "format": FORMAT,
            "method": self.method,
            "n_terms": int(self.n_terms),
            "sup_error": float(self.sup_error),
            "r_at_sup": float(self.r_at_sup),
            "iterations": int(self.iterations),
            "converged": bool(self.converged),
            "objective": float(self.objective),
            "params": dict(self.params),
            "a": [float(x) for x in self.a],
            "b": [float(x) for x in self.b],
            "extrema_r": [float(x) for x in self.extrema_r],
            "extrema_error": [float(x) for x in self.extrema_error],
        }

    @classmethod
    def from_dict(cls, d: Any) -> ExpFit:
        """Build and validate from :meth:`to_dict` output (or a parsed YAML file).

        Only ``a`` and ``b`` are required; ``sup_error`` / ``r_at_sup`` default to NaN (unknown)
        when absent. Raises :class:`~mpgpose.errors.InputError` naming the bad field.
        """
        if not isinstance(d, dict):
            raise InputError(f"expected a mapping, got {type(d).__name__}")
        fmt = d.get("format", FORMAT)
        if fmt != FORMAT:
            raise InputError(f"unsupported format {fmt!r}, expected {FORMAT!r}", field="format")
        a = _float_list(d, "a", positive=True, required=True)
        b = _float_list(d, "b", positive=True, required=True)
        if len(a) == 0:
            raise InputError("needs at least one term", field="a")
        if len(a) != len(b):
            raise InputError(f"a has {len(a)} entries but b has {len(b)}", field="b")
        n_terms = d.get("n_terms", len(a))
        if not isinstance(n_terms, int) or isinstance(n_terms, bool) or n_terms != len(a):
            raise InputError(f"must equal the number of terms ({len(a)}), got {n_terms!r}",
                             field="n_terms")  # fmt: skip
        sup = _float_scalar(d, "sup_error", default=math.nan, nonneg=True)
        r_at = _float_scalar(d, "r_at_sup", default=math.nan, nonneg=True)
        method = d.get("method", "unknown")
        if not isinstance(method, str):
            raise InputError("must be a string", field="method")
        iterations = d.get("iterations", 0)
        if not isinstance(iterations, int) or isinstance(iterations, bool) or iterations < 0:
            raise InputError("must be a non-negative integer", field="iterations")
        converged = d.get("converged", True)
        if not isinstance(converged, bool):
            raise InputError("must be true or false", field="converged")
        objective = _float_scalar(d, "objective", default=math.nan, nonneg=False)
        ext_r = _float_list(d, "extrema_r", positive=False, required=False)
        ext_e = _float_list(d, "extrema_error", positive=False, required=False)
        if len(ext_r) != len(ext_e):
            raise InputError("extrema_r and extrema_error differ in length", field="extrema_error")
        params = d.get("params", {}) or {}
        if not isinstance(params, dict):
            raise InputError("must be a mapping", field="params")
        return cls(
            a=np.array(a),
            b=np.array(b),
            sup_error=sup,
            r_at_sup=r_at,
            method=method,
            n_terms=len(a),
            iterations=iterations,
            converged=converged,
            objective=objective,
            extrema_r=np.array(ext_r),
            extrema_error=np.array(ext_e),
            params=params,
        )


def _to_float(x: Any) -> float:
    # PyYAML (YAML 1.1) reads "1e-05" without a dot as a string; accept such strings too.
    if isinstance(x, bool):
        raise TypeError
    if isinstance(x, (int, float)):
        return float(x)
    if isinstance(x, str):
        return float(x)
    raise TypeError


def _float_list(d: dict, key: str, *, positive: bool, required: bool) -> list[float]:
    if key not in d or d[key] is None:
        if required:
            raise InputError("missing (a list of numbers is required)", field=key)
        return []
    seq = d[key]
    if not isinstance(seq, (list, tuple)):
        raise InputError(f"must be a list of numbers, got {type(seq).__name__}", field=key)
    out = []
    for i, x in enumerate(seq):
        try:
            v = _to_float(x)
        except (TypeError, ValueError):
            raise InputError(f"not a number: {x!r}", field=f"{key}[{i}]") from None
        if not math.isfinite(v):
            raise InputError(f"must be finite, got {v!r}", field=f"{key}[{i}]")
        if positive and not v > 0.0:
            raise InputError(f"must be > 0, got {v!r}", field=f"{key}[{i}]")
        out.append(v)
    return out


def _float_scalar(d: dict, key: str, *, default: float, nonneg: bool) -> float:
    if key not in d or d[key] is None:
        return default
    try:
        v = _to_float(d[key])
    except (TypeError, ValueError):
        raise InputError(f"not a number: {d[key]!r}", field=key) from None
    if math.isnan(v):
        return v
    if not math.isfinite(v) or (nonneg and v < 0.0):
        raise InputError(f"must be a finite{' non-negative' if nonneg else ''} number", field=key)
    return v


# --------------------------------------------------------------------------------------------
# Evaluation and measured sup error
# --------------------------------------------------------------------------------------------


def _f(u: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + u) ** 2


def _g(a: np.ndarray, b: np.ndarray, u: np.ndarray) -> np.ndarray:
    u = np.asarray(u, dtype=float)
    return (np.exp(-u.reshape(-1, 1) * b.reshape(1, -1)) @ a).reshape(u.shape)


def _check_ab(a: Any, b: Any) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(a, dtype=float).reshape(-1)
    b = np.asarray(b, dtype=float).reshape(-1)
    if a.size == 0 or a.shape != b.shape:
        raise InputError(f"a and b must be non-empty and of equal length, got {a.size}, {b.size}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(a > 0) and np.all(b > 0)):
        raise InputError("a and b must be positive and finite")
    return a, b


def _scan_grid(b: np.ndarray) -> np.ndarray:
    """Grid in ``t = log u`` covering every scale where ``g − f`` can have an extremum.

    Below ``u ≈ 1e-9 / b_max`` both ``f`` and ``g`` are linear in ``u`` to ~1e-18, and above
    ``u ≈ 1e4 / b_min`` (and ``u ≥ 1e8``) ``g`` has vanished and ``g − f ≈ −f`` is monotone and
    below 1e-16; the scan therefore covers ``[min(1e-12, 1e-9/b_max), max(1e8, 1e4/b_min)]``.
    """
    t_lo = min(math.log(1e-12), math.log(1e-9 / float(b.max())))
    t_hi = max(math.log(1e8), math.log(1e4 / float(b.min())))
    m = int(math.ceil((t_hi - t_lo) * _PTS_PER_LOG_U)) + 1
    return np.linspace(t_lo, t_hi, m)


def _refined_extrema(
    a: np.ndarray, b: np.ndarray, rel_floor: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """Local maxima of ``|g − f|`` over ``u ∈ [0, ∞)``, each refined by a bounded 1-D search.

    Returns ``(u, e, tail_bound)``: positions (ascending, ``u = 0`` first if it is one), signed
    errors, and a bound of ``|g − f|`` beyond the scanned range. Only maxima with
    ``|e| ≥ rel_floor · max|e|`` are refined and returned.
    """
    from scipy import optimize  # the offline fitter's alone: not paid by `mpgpose --help`

    t = _scan_grid(b)
    u = np.concatenate([[0.0], np.exp(t)])
    e = _g(a, b, u) - _f(u)
    ae = np.abs(e)
    # Local maxima of |e| on the grid (index 0 is the end point u = 0).
    interior = np.flatnonzero((ae[1:-1] >= ae[:-2]) & (ae[1:-1] >= ae[2:])) + 1
    cand = list(interior)
    if ae[0] >= ae[1]:
        cand.insert(0, 0)
    floor = rel_floor * ae.max()
    us, es = [], []
    for k in cand:
        if ae[k] < floor or ae[k] == 0.0:
            continue
        if k == 0:
            us.append(0.0)
            es.append(float(e[0]))
            continue
        lo = t[k - 2] if k >= 2 else t[0] - 1.0
        hi = t[k] if k < len(t) else t[-1]
        sgn = 1.0 if e[k] > 0 else -1.0

        def neg(tt: float, sgn: float = sgn) -> float:
            uu = np.array([math.exp(tt)])
            return -sgn * float((_g(a, b, uu) - _f(uu))[0])

        res = optimize.minimize_scalar(
            neg, bounds=(lo, hi), method="bounded", options={"xatol": 1e-11}
        )
        # Keep the grid value if the search did worse (it cannot, but be safe).
        if -res.fun >= ae[k]:
            us.append(math.exp(res.x))
            es.append(-sgn * float(res.fun))
        else:
            us.append(float(u[k]))
            es.append(float(e[k]))
    u_hi = math.exp(t[-1])
    # Beyond u_hi both f and g are positive and decreasing, so |g − f| ≤ max(f(u_hi), g(u_hi)).
    tail = max(float(_f(np.array(u_hi))), float(_g(a, b, np.array([u_hi]))[0]))
    return np.array(us), np.array(es), tail


def sup_error(a: Any, b: Any) -> tuple[float, float]:
    """Measured ``sup_{r ≥ 0} |Σ a_i exp(−b_i r²) − (1 + r²)⁻²|`` and the ``r`` where it occurs.

    The error is scanned on a dense logarithmic grid in ``u = r²`` (plus ``u = 0``) spanning
    every scale of the exponents, each grid maximum of ``|error|`` within half of the largest is
    refined with :func:`scipy.optimize.minimize_scalar`, and the part beyond the grid is bounded
    analytically (both functions are positive and decreasing there).

    Parameters
    ----------
    a, b
        Weights and exponents, positive, shape ``(n,)``.

    Returns
    -------
    (float, float)
        The sup error and ``r`` at the maximum (``inf`` if the analytic tail bound dominates,
        which happens only for absurd coefficient sets).
    """
    a, b = _check_ab(a, b)
    us, es, tail = _refined_extrema(a, b, rel_floor=0.5)
    k = int(np.argmax(np.abs(es)))
    sup, u_at = float(abs(es[k])), float(us[k])
    if tail > sup:
        return tail, math.inf
    return sup, math.sqrt(u_at)


def _alternating(us: np.ndarray, es: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Collapse runs of same-signed extrema to their largest member (the exchange rule)."""
    out_u: list[float] = []
    out_e: list[float] = []
    for uu, ee in zip(us, es, strict=True):
        if out_e and np.sign(out_e[-1]) == np.sign(ee):
            if abs(ee) > abs(out_e[-1]):
                out_u[-1], out_e[-1] = uu, ee
        else:
            out_u.append(uu)
            out_e.append(ee)
    return np.array(out_u), np.array(out_e)


def error_extrema(a: Any, b: Any, rel_floor: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Alternating extrema of ``g − f``: positions ``r`` and signed errors.

    Consecutive extrema of equal sign are collapsed to the largest; extrema smaller than
    ``rel_floor`` times the largest are ignored (they are round-off or far-tail wiggles). For a
    minimax ``n``-term fit this yields ``2n + 1`` points of (nearly) equal magnitude.
    """
    a, b = _check_ab(a, b)
    us, es, _ = _refined_extrema(a, b, rel_floor=rel_floor)
    us, es = _alternating(us, es)
    return np.sqrt(us), es


# --------------------------------------------------------------------------------------------
# Sinc (trapezoid) rule
# --------------------------------------------------------------------------------------------


def sinc_rule(
    h: float = SINC_DEFAULT["h"],
    v_min: float = SINC_DEFAULT["v_min"],
    v_max: float = SINC_DEFAULT["v_max"],
) -> ExpFit:
    """Trapezoid rule in ``v = log s`` of ``(1 + u)⁻² = ∫₀^∞ s e^(−s) e^(−s u) ds``.

    With ``s = e^v`` the integrand is ``e^(2v) e^(−e^v) e^(−e^v u)``, analytic in a strip and
    doubly-exponentially decaying for ``v → ∞``, so the trapezoid rule converges geometrically
    in ``1/h``. The nodes are ``v_i = v_min + i h`` for ``i = 0 … ⌊(v_max − v_min)/h⌋``, giving
    ``a_i = h e^(2 v_i) e^(−e^(v_i))`` and ``b_i = e^(v_i)``.

    Parameters
    ----------
    h
        Step in ``v`` (> 0). The (relative) discretization error is about 2e-10 at 0.35,
        5e-9 at 0.4 and 5e-7 at 0.5.
    v_min, v_max
        First and last node; truncation drops about ``e^(2 v_min)/2`` at small ``s`` and about
        ``(1 + e^v_max) e^(−e^v_max)`` at large ``s``.

    Returns
    -------
    ExpFit
        With the measured sup error. The defaults (:data:`SINC_DEFAULT`) give 41 terms and a sup
        error of about 2.3e-10.
    """
    for name, val in (("h", h), ("v_min", v_min), ("v_max", v_max)):
        if not isinstance(val, (int, float)) or not math.isfinite(val):
            raise InputError(f"must be a finite number, got {val!r}", field=name)
    if not h > 0:
        raise InputError(f"must be > 0, got {h!r}", field="h")
    if not v_max > v_min:
        raise InputError(f"must exceed v_min ({v_min!r}), got {v_max!r}", field="v_max")
    # The 1e-9 guard keeps a node that lands on v_max up to round-off (e.g. 14 / 0.35).
    m = int(math.floor((v_max - v_min) / h + 1e-9))
    if m + 1 > 10_000:
        raise InputError(f"would need {m + 1} terms (> 10000); enlarge h", field="h")
    v = v_min + h * np.arange(m + 1)
    a = h * np.exp(2.0 * v - np.exp(v))
    b = np.exp(v)
    # Very negative v_max / large v could underflow a weight to 0: drop such terms, they carry
    # nothing and would violate a > 0.
    keep = a > 0
    a, b = a[keep], b[keep]
    if a.size == 0:
        raise InputError(
            "all weights underflow to zero; choose v in a sensible range", field="v_max"
        )
    sup, r_at = sup_error(a, b)
    return ExpFit(
        a=a,
        b=b,
        sup_error=sup,
        r_at_sup=r_at,
        method="sinc",
        n_terms=int(a.size),
        iterations=0,
        converged=True,
        objective=sup,
        params={"h": float(h), "v_min": float(v_min), "v_max": float(v_max)},
    )


# --------------------------------------------------------------------------------------------
# Minimax fit
# --------------------------------------------------------------------------------------------

# Fitting grid in u (for the LP start and the least-p-th stage). 1e-6 .. 1e7 covers the
# exponents of every n <= ~12 (b from ~1e-3 to ~10) with room to spare.
_FIT_U = np.concatenate([[0.0], np.logspace(-6.0, 7.0, 800)])
_FIT_F = _f(_FIT_U)
_LP_U = np.concatenate([[0.0], np.logspace(-6.0, 7.0, 400)])
_LP_F = _f(_LP_U)


def _lp_weights(b: np.ndarray) -> tuple[np.ndarray, float]:
    """Best weights ``a ≥ 0`` for fixed exponents: a linear Chebyshev problem, solved as an LP."""
    from scipy import optimize  # the offline fitter's alone: not paid by `mpgpose --help`

    n = b.size
    X = np.exp(-np.outer(_LP_U, b))
    one = np.ones((_LP_U.size, 1))
    c = np.zeros(n + 1)
    c[-1] = 1.0
    A_ub = np.block([[X, -one], [-X, -one]])
    b_ub = np.concatenate([_LP_F, -_LP_F])
    res = optimize.linprog(c, A_ub=A_ub, b_ub=b_ub, bounds=[(0, None)] * (n + 1), method="highs")
    if res.status != 0:
        return np.full(n, 1.0 / n), math.inf
    return res.x[:n], float(res.x[-1])


def _graded_exponents(n: int, l_min: float, l_max: float, gamma: float) -> np.ndarray:
    # Optimal exponents are roughly geometric with wider gaps at the small end; gamma > 1 grades.
    if n == 1:
        return np.array([math.exp(0.5 * (l_min + l_max))])
    s = np.linspace(0.0, 1.0, n)
    return np.exp(l_max - (l_max - l_min) * (1.0 - s) ** gamma)


def _starts(n: int, rng: np.random.Generator, n_random: int) -> list[np.ndarray]:
    """Starting points ``x = (log a, log b)``, best first.

    A small family of graded exponent sets is scored by the linear minimax error with optimal
    weights (an LP). The family's centre follows the trend of optimal exponents for n = 2..10
    (log b_min ≈ 0.1 − 0.6 n, log b_max ≈ 1.4 + 0.5 log(n/4)); it is only a starting guess, the
    LP scan and the descent that follows do the work. Random perturbations of the best start
    (from ``rng``) are appended as fall-backs.
    """
    l_min0 = 0.1 - 0.6 * n
    l_max0 = 1.4 + 0.5 * math.log(n / 4.0)
    scored = []
    for gamma in (1.0, 1.3, 1.6):
        for dl in (-0.5, 0.0, 0.5):
            for du in (-0.3, 0.0, 0.3):
                if n == 1 and gamma != 1.0:
                    continue
                b = _graded_exponents(n, l_min0 + dl, l_max0 + du, gamma)
                a, err = _lp_weights(b)
                scored.append((err, b, a))
    scored.sort(key=lambda s: s[0])
    out = []
    for _, b, a in scored[:3]:
        # An LP vertex may set weights to exactly 0; lift them so log a exists and the term can
        # still move (a zero-weight term has zero gradient with respect to its exponent).
        a = np.maximum(a, 1e-3 * max(a.max(), 1e-12))
        out.append(np.concatenate([np.log(a), np.log(b)]))
    base = out[0]
    for _ in range(n_random):
        out.append(base + rng.normal(scale=0.3, size=base.size))
    return out


def _least_pth(x0: np.ndarray, p: float, max_nfev: int) -> tuple[np.ndarray, int]:
    """Minimize ``Σ |e_k / M|^p`` on the fitting grid by Levenberg–Marquardt.

    As ``p`` grows the minimizer approaches the minimax one while the problem stays smooth;
    residuals ``sign(e)|e/M|^(p/2)`` make it a least-squares problem, and LM copes with the
    notorious ill-conditioning of exponential fitting far better than quasi-Newton methods.
    ``M`` is the current max error, fixed per stage, to keep residuals O(1).
    """
    from scipy import optimize  # the offline fitter's alone: not paid by `mpgpose --help`

    n = x0.size // 2
    a0, b0 = np.exp(x0[:n]), np.exp(x0[n:])
    M = float(np.max(np.abs(np.exp(-np.outer(_FIT_U, b0)) @ a0 - _FIT_F)))
    q = 0.5 * p

    def parts(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        aa, bb = np.exp(x[:n]), np.exp(np.clip(x[n:], -50.0, 50.0))
        X = np.exp(-np.outer(_FIT_U, bb))
        return aa, bb, X, (X @ aa - _FIT_F) / M

    def res(x: np.ndarray) -> np.ndarray:
        e = parts(x)[3]
        return np.sign(e) * np.abs(e) ** q

    def jac(x: np.ndarray) -> np.ndarray:
        aa, bb, X, e = parts(x)
        de = np.hstack([X * aa, -X * aa * bb * _FIT_U[:, None]]) / M
        return (q * np.abs(e) ** (q - 1.0))[:, None] * de

    with np.errstate(over="ignore", invalid="ignore"):
        r = optimize.least_squares(
            res, x0, jac=jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=max_nfev
        )
    return r.x, int(r.nfev)


def _remez(
    a: np.ndarray, b: np.ndarray, max_iter: int, tol: float
) -> tuple[np.ndarray, np.ndarray, float, int, bool]:
    """Remez exchange for the nonlinear family of exponential sums.

    Each iteration takes the ``2n + 1`` alternating extrema ``u_j`` of the current error and
    solves ``g(u_j) − f(u_j) = σ (−1)^j E`` for ``(log a, log b, E)`` (``2n + 1`` equations and
    unknowns, analytic Jacobian); the extrema of the new error are the next reference. It stops
    when the extrema's magnitudes agree to ``tol`` (relative): then the error equioscillates,
    which characterizes the best approximation.

    Returns ``(a, b, E, iterations, converged)``; on failure the best iterate seen is returned.
    """
    from scipy import optimize  # the offline fitter's alone: not paid by `mpgpose --help`

    n = a.size
    m = 2 * n + 1
    best = (a, b, math.inf)
    for it in range(1, max_iter + 1):
        us, es, _ = _refined_extrema(a, b, rel_floor=1e-3)
        us, es = _alternating(us, es)
        if us.size < m:
            return best[0], best[1], best[2], it, False
        # More alternations than needed: drop the smaller end (never the largest extremum).
        while us.size > m:
            if abs(es[0]) < abs(es[-1]):
                us, es = us[1:], es[1:]
            else:
                us, es = us[:-1], es[:-1]
        mags = np.abs(es)
        emax = float(mags.max())
        if emax < best[2]:
            best = (a, b, emax)
        spread = (emax - float(mags.min())) / emax
        if spread <= tol:
            return a, b, emax, it, True
        sig = np.sign(es[0]) * (-1.0) ** np.arange(m)
        scale = float(mags.mean())

        def F(x: np.ndarray, us=us, sig=sig, scale=scale) -> np.ndarray:
            aa, bb = np.exp(x[:n]), np.exp(x[n : 2 * n])
            return (_g(aa, bb, us) - _f(us) - sig * x[-1]) / scale

        def J(x: np.ndarray, us=us, sig=sig, scale=scale) -> np.ndarray:
            aa, bb = np.exp(x[:n]), np.exp(x[n : 2 * n])
            X = np.exp(-np.outer(us, bb))
            return np.hstack([X * aa, -X * aa * bb * us[:, None], -sig[:, None]]) / scale

        x0 = np.concatenate([np.log(a), np.log(b), [scale]])
        with np.errstate(over="ignore", invalid="ignore"):
            sol = optimize.root(F, x0, jac=J, method="hybr", options={"xtol": 1e-14})
        x = sol.x
        # hybr reports "no progress" once the system is solved to round-off: judge by the
        # residual instead (scaled units: relative to the levelled error).
        ok = np.all(np.isfinite(x)) and np.all(np.abs(x[: 2 * n]) < 50)
        if not ok or not np.linalg.norm(F(x)) < max(np.linalg.norm(F(x0)), 1e-6):
            return best[0], best[1], best[2], it, False
        a, b = np.exp(x[:n]), np.exp(x[n : 2 * n])
    return best[0], best[1], best[2], max_iter, False


def _best_remez(starts, n: int, max_iter: int, tol: float) -> tuple:
    """Remez runs from the starts in turn (each first polished by least-p-th fits, p = 2 ... 256),
    until one converges; returns ``(best, starts tried, least-p-th evaluations)`` with ``best =
    (a, b, E, iterations, converged, sup error)`` preferring converged runs, then the smaller sup
    error (``None`` when every start diverged)."""
    best: tuple | None = None
    tried = 0
    nfev_total = 0
    for x in starts:
        tried += 1
        for p in (2, 4, 8, 16, 32, 64, 128, 256):
            x, nfev = _least_pth(x, p, max_nfev=2000)
            nfev_total += nfev
        a0, b0 = np.exp(x[:n]), np.exp(x[n:])
        if not (np.all(np.isfinite(a0)) and np.all(np.isfinite(b0))):
            continue
        a, b, E, its, ok = _remez(a0, b0, max_iter=max_iter, tol=tol)
        sup, _ = sup_error(a, b)
        if best is None or (ok and not best[4]) or (ok == best[4] and sup < best[5]):
            best = (a, b, E, its, ok, sup)
        if ok:
            break
    return best, tried, nfev_total


def fit_minimax(
    n_terms: int,
    *,
    rng: np.random.Generator | None = None,
    max_iter: int = 50,
    tol: float = 1e-8,
    max_starts: int = 6,
) -> ExpFit:
    """Best ``n``-term exponential sum for ``(1 + r²)⁻²`` in the sup norm over ``r ∈ [0, ∞)``.

    Steps: (1) exponents from a small graded family scored by the linear minimax problem in the
    weights (an LP); (2) least-p-th descent in ``(log a, log b)`` with ``p = 2, 4, …, 256``
    (Levenberg–Marquardt), which lands near the minimax solution with the right ``2n + 1``
    alternations; (3) Remez exchange to exact equioscillation. Working in log space keeps every
    ``a_i, b_i > 0``. If a start fails to converge the next one is tried (the next LP-ranked
    start, then random perturbations from ``rng``); the best result is returned either way,
    with ``converged`` telling which.

    Parameters
    ----------
    n_terms
        Number of terms, ``≥ 1``. Converges reliably for 1–10 (tested); larger ``n`` is attempted.
    rng
        Source of the random fall-back starts; ``None`` means ``numpy.random.default_rng(0)``,
        so results are reproducible. The deterministic starts are tried first, so the seed
        usually has no effect at all.
    max_iter
        Iteration cap of the Remez exchange (per start).
    tol
        Relative spread ``(max − min)/max`` of the extremal error magnitudes at which the
        exchange stops.
    max_starts
        Maximum number of starting points tried.

    Returns
    -------
    ExpFit
        ``method="minimax"``, measured ``sup_error`` / ``r_at_sup``, ``iterations`` and
        ``converged`` of the Remez run, ``objective`` (the levelled error ``E``) and the
        ``2n + 1`` alternating extrema.
    """
    if isinstance(n_terms, bool) or not isinstance(n_terms, (int, np.integer)) or n_terms < 1:
        raise InputError(f"n_terms must be an integer >= 1, got {n_terms!r}", field="n_terms")
    if max_iter < 1:
        raise InputError(f"max_iter must be >= 1, got {max_iter!r}", field="max_iter")
    if not tol > 0:
        raise InputError(f"tol must be > 0, got {tol!r}", field="tol")
    n = int(n_terms)
    rng = np.random.default_rng(0) if rng is None else rng
    starts = _starts(n, rng, n_random=max(0, max_starts - 3))[:max_starts]
    best, tried, nfev_total = _best_remez(starts, n, max_iter, tol)
    if best is None:  # every start diverged: not expected, but report it rather than crash
        raise InputError(f"minimax fit with {n} terms failed from every start", field="n_terms")
    a, b, E, its, ok, _ = best
    order = np.argsort(b)
    a, b = a[order], b[order]
    sup, r_at = sup_error(a, b)
    ext_r, ext_e = error_extrema(a, b)
    return ExpFit(
        a=a,
        b=b,
        sup_error=sup,
        r_at_sup=r_at,
        method="minimax",
        n_terms=n,
        iterations=int(its),
        converged=bool(ok),
        objective=float(E),
        extrema_r=ext_r,
        extrema_error=ext_e,
        params={
            "tol": float(tol),
            "max_iter": int(max_iter),
            "starts_tried": tried,
            "pth_evaluations": nfev_total,
        },
    )


# --------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------


def _yaml_float(x: float) -> str:
    """``repr`` (round-trips exactly) in a form PyYAML reads back as a float.

    PyYAML follows YAML 1.1, whose float pattern needs a dot: ``1e-05`` would be read as a
    string, so it is written ``1.0e-05``.
    """
    x = float(x)
    if math.isnan(x):
        return ".nan"
    if math.isinf(x):
        return ".inf" if x > 0 else "-.inf"
    s = repr(x)
    if "e" in s and "." not in s:
        mant, exp = s.split("e")
        s = f"{mant}.0e{exp}"
    return s


def to_yaml(fit: ExpFit, *, generated_by: str | None = None) -> str:
    """Text of a coefficient file (format ``mpgpose.expfit/1``) for ``fit``.

    Parameters
    ----------
    fit
        The coefficient set.
    generated_by
        The command line that produced it, written into the header comment.
    """
    from .. import __version__

    lines = [
        "# mpgpose normalizer coefficients: (1+r^2)^-2 ~= sum_i a_i exp(-b_i r^2) on r in [0, inf)",
        f"# format {FORMAT} (docs/normalizer.md). Fields: method (minimax | sinc), n_terms,",
        "# sup_error = measured max |g - f| over r >= 0 (dense log grid in u = r^2 + local",
        "# maximization), r_at_sup = where it occurs, iterations / converged / objective of the",
        "# fit, params = generation parameters, a and b = weights and exponents (positive, repr",
        "# floats that round-trip exactly), extrema_r / extrema_error = alternating extrema of",
        "# the error (minimax fits: 2n+1 of equal magnitude).",
        f"# generated by: {generated_by or '(library call)'}  [mpgpose {__version__}]",
        f"format: {FORMAT}",
        f"method: {fit.method}",
        f"n_terms: {int(fit.n_terms)}",
        f"sup_error: {_yaml_float(fit.sup_error)}",
        f"r_at_sup: {_yaml_float(fit.r_at_sup)}",
        f"iterations: {int(fit.iterations)}",
        f"converged: {'true' if fit.converged else 'false'}",
        f"objective: {_yaml_float(fit.objective)}",
    ]
    if fit.params:
        lines.append("params:")
        for k, v in fit.params.items():
            if isinstance(v, bool):
                val = "true" if v else "false"
            elif isinstance(v, (int, np.integer)):
                val = str(int(v))
            elif isinstance(v, (float, np.floating)):
                val = _yaml_float(v)
            else:
                val = repr(str(v))
            lines.append(f"  {k}: {val}")
    else:
        lines.append("params: {}")
    for name in ("a", "b", "extrema_r", "extrema_error"):
        vals = getattr(fit, name)
        if vals.size == 0:
            lines.append(f"{name}: []")
            continue
        lines.append(f"{name}:")
        lines.extend(f"  - {_yaml_float(v)}" for v in vals)
    return "\n".join(lines) + "\n"


def coefficient_dir() -> Path:
    """Folder holding the named coefficient sets ``<name>.yaml``.

    ``$MPGPOSE_COEFFICIENT_DIR`` if set, else the package data folder ``mpgpose/mpg/coefficients``
    (wherever the package is installed: a wheel, an editable install or the source tree).
    """
    env = os.environ.get("MPGPOSE_COEFFICIENT_DIR")
    if env:
        return Path(env)
    from importlib.resources import files

    # Regular (non-zipped) installs give a real folder; the loader stats the files for its cache.
    return Path(str(files("mpgpose.mpg") / "coefficients"))


_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_CACHE: dict[tuple[str, int, int], ExpFit] = {}


def clear_cache() -> None:
    """Forget every loaded coefficient set."""
    _CACHE.clear()


def _resolve(name_or_path: str) -> Path:
    s = str(name_or_path)
    looks_like_path = (
        os.sep in s or "/" in s or s.endswith((".yaml", ".yml")) or not _NAME_RE.match(s)
    )
    if looks_like_path:
        p = Path(s).expanduser()
        if not p.is_file():
            raise InputError("coefficient file not found", file=s)
        return p
    folder = coefficient_dir()
    p = folder / f"{s}.yaml"
    if not p.is_file():
        avail = sorted(q.stem for q in folder.glob("*.yaml")) if folder.is_dir() else []
        raise InputError(
            f"no coefficient set named {s!r} in {folder} (available: {', '.join(avail) or 'none'};"
            " or pass a path to a YAML file)",
            file=str(p),
        )
    return p


def load_coefficients(name_or_path: str = "default") -> ExpFit:
    """Load a coefficient set by name (``mpgpose/mpg/coefficients/<name>.yaml``) or a YAML path.

    Parameters
    ----------
    name_or_path
        A set name (``default``, ``minimax2``, ``minimax4``, ``minimax6``, ...) looked up in
        :func:`coefficient_dir`, or a path to a file written by
        ``mpgpose fit-approx`` (anything containing a path separator or ending in ``.yaml``).

    Returns
    -------
    ExpFit
        Validated (``a``, ``b`` positive, finite, equal length). Cached per file, keyed on the
        resolved path, modification time and size, so an edited file is re-read.

    Raises
    ------
    mpgpose.errors.InputError
        Unknown name, unreadable file, invalid YAML, or a bad field (named in the error).
    """
    import yaml

    path = _resolve(name_or_path)
    try:
        st = path.stat()
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", file=str(path)) from None
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    hit = _CACHE.get(key)
    if hit is not None:
        return hit
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read: {exc}", file=str(path)) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputError(f"invalid YAML: {exc}".replace("\n", " "), file=str(path)) from None
    try:
        fit = ExpFit.from_dict(data)
    except InputError as exc:
        raise exc.with_file(str(path)) from None
    _CACHE[key] = fit
    return fit
