"""Projected Gaussians (PG) and their mixtures (MPG) over poses ``(q, t)``.

A PG with tangent point ``p`` (unit quaternion), mean ``μ`` (6) and covariance ``Σ`` (6×6) has
density, with respect to ``dS dt`` (``dS`` the invariant measure, SO(3) volume π²),

    pg(q, t) = N([x_p(q); t]; μ, Σ) / Z,    Z = E_{x~N(μ_r, Σ_rr)}[(1+|x|²)⁻²]

with ``x_p`` the Gibbs chart at ``p`` (rotation first, translation in the reference frame, metres).
An MPG is ``w0 u + Σ_k w_k pg_k`` where ``u = 1/(π² V)`` is uniform on SO(3) × an axis-aligned
translation box of volume ``V``; weights are kept in log space.

Arrays are struct-of-arrays, batch first: ``tangent (K,4)``, ``mean (K,6)``, ``cov (K,6,6)``,
``log_weight (K,)``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from ..errors import ValidationError
from ..geometry import to_chart
from ..linalg import logsumexp
from .normalization import log_normalizer

LOG_PI2 = float(np.log(np.pi**2))
# Tangent quaternions within this of unit norm are normalized; farther off, they are rejected
# as a likely typo (tests/test_mixture_files.py rejects a norm off by 6.3e-5). Random unit
# quaternions rounded to 4 decimals: norm off by 2.9e-5 rms, 8 % of them by more than 5e-5.
_UNIT_TOL = 5e-5
_SYM_TOL = 1e-9
_LOG_PDF_ENTRIES = 1 << 21


@dataclass
class Box:
    """Axis-aligned translation box (metres, reference frame) of the uniform component."""

    lo: np.ndarray
    hi: np.ndarray

    @property
    def volume(self) -> float:
        return float(np.prod(self.hi - self.lo))

    def contains(self, t: np.ndarray) -> np.ndarray:
        """``(n,3) -> (n,)`` bool."""
        return np.all((t >= self.lo) & (t <= self.hi), axis=-1)

    def intersect(self, other: Box) -> Box:
        return Box(np.maximum(self.lo, other.lo), np.minimum(self.hi, other.hi))


def _as_rows(x, shape: tuple, field: str, K: int | None = None) -> np.ndarray:
    """``x`` as a float array ``(K, *shape)``; :class:`ValidationError` naming ``field`` if it
    is not numeric or its size does not fit (e.g. a 5-element mean)."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"expected numbers, got {type(x).__name__}", field=field) from exc
    size = int(np.prod(shape))
    if (size and arr.size % size) or (K is not None and arr.size != K * size):
        want = str((K, *shape)) if K is not None else "(K, " + ", ".join(map(str, shape)) + ")"
        raise ValidationError(f"expected shape {want}, got {arr.shape}", field=field)
    return arr.reshape((-1, *shape) if K is None else (K, *shape))


def _validate_arrays(tangent, mean, cov, where: str = "components") -> None:
    """Raise :class:`ValidationError` naming the first offending field."""
    K = tangent.shape[0]
    if tangent.shape != (K, 4):
        raise ValidationError(
            f"expected shape (K,4), got {tangent.shape}", field=f"{where}.tangent"
        )
    if mean.shape != (K, 6):
        raise ValidationError(f"expected shape ({K},6), got {mean.shape}", field=f"{where}.mean")
    if cov.shape != (K, 6, 6):
        raise ValidationError(f"expected shape ({K},6,6), got {cov.shape}", field=f"{where}.cov")
    if K == 0:
        return
    for name, arr in (("tangent_wxyz", tangent), ("mean", mean), ("cov", cov)):
        bad = ~np.isfinite(arr.reshape(K, -1)).all(axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            raise ValidationError("contains NaN or infinity", field=f"{where}[{k}].{name}")
    norms = np.linalg.norm(tangent, axis=1)
    bad = ~(np.abs(norms - 1.0) <= _UNIT_TOL)
    if bad.any():
        k = int(np.argmax(bad))
        raise ValidationError(
            f"tangent quaternion must have unit norm, got norm {norms[k]:.9g}",
            field=f"{where}[{k}].tangent_wxyz",
        )
    asym = np.abs(cov - np.swapaxes(cov, 1, 2)).reshape(K, -1).max(axis=1)
    scale = np.abs(cov).reshape(K, -1).max(axis=1)
    bad = asym > _SYM_TOL * np.maximum(scale, 1.0)
    if bad.any():
        k = int(np.argmax(bad))
        raise ValidationError("covariance must be symmetric", field=f"{where}[{k}].cov")
    eig_min = np.linalg.eigvalsh(cov)[:, 0]
    bad = eig_min <= 1e-14 * np.maximum(scale, 1e-300)
    if bad.any():
        k = int(np.argmax(bad))
        raise ValidationError(
            f"covariance must be positive definite (smallest eigenvalue {eig_min[k]:.3g})",
            field=f"{where}[{k}].cov",
        )


def _query_poses(q, t) -> tuple[np.ndarray, np.ndarray]:
    """Query poses as ``q (n,4)``, ``t (n,3)``: finite, same ``n``, quaternions non-zero."""
    q = _as_rows(q, (4,), "q")
    t = _as_rows(t, (3,), "t")
    if q.shape[0] != t.shape[0]:
        raise ValidationError(f"{q.shape[0]} quaternions but {t.shape[0]} translations", field="t")
    for name, arr in (("q", q), ("t", t)):
        bad = ~np.isfinite(arr).all(axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            raise ValidationError("contains NaN or infinity", field=f"{name}[{k}]")
    bad = ~(np.linalg.norm(q, axis=1) > 0)
    if bad.any():
        k = int(np.argmax(bad))
        raise ValidationError("zero quaternion is not a rotation", field=f"q[{k}]")
    return q, t


@dataclass
class MPG:
    """Mixture of projected Gaussians plus a uniform component.

    Prefer the constructors :meth:`from_weights`, :meth:`from_log_weights` and :class:`PG`; the
    raw constructor trusts its arguments (normalized log weights, validated arrays).

    Attributes
    ----------
    tangent : (K,4)
        Tangent points ``p_k`` (unit, wxyz).
    mean : (K,6)
        Means ``[x; t]`` in each component's chart (metres for ``t``).
    cov : (K,6,6)
        Covariances, rotation block first.
    log_weight : (K,)
        Log weights of the components.
    uniform_log_weight : float
        Log weight of the uniform component (``-inf`` when absent).
    box : Box or None
        Translation box of the uniform component (required when its weight is positive).
    meta : dict
        Free-form metadata carried into files (``log_evidence``, reduction report, trace, ...).
    """

    tangent: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    log_weight: np.ndarray
    uniform_log_weight: float = -np.inf
    box: Box | None = None
    meta: dict = field(default_factory=dict)
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_log_weights(
        cls,
        tangent,
        mean,
        cov,
        log_weight,
        uniform_log_weight: float = -np.inf,
        box: Box | tuple | None = None,
        meta: dict | None = None,
        validate: bool = True,
    ) -> MPG:
        """Build from unnormalized log weights (normalized here, uniform included).

        Tangent quaternions within 5e-5 of unit norm are normalized; shapes, finiteness,
        symmetry and positive definiteness are checked (``validate``), each error naming its
        field.
        """
        tangent = _as_rows(tangent, (4,), "components.tangent_wxyz")
        K = tangent.shape[0]
        mean = _as_rows(mean, (6,), "components.mean", K)
        cov = _as_rows(cov, (6, 6), "components.cov", K)
        log_weight = _as_rows(log_weight, (), "components.weight", K)
        if validate:
            _validate_arrays(tangent, mean, cov)
            tangent = tangent / np.linalg.norm(tangent, axis=1, keepdims=True)
        if box is not None and not isinstance(box, Box):
            lo = _as_rows(box[0], (), "uniform.box_min", 3)
            box = Box(lo, _as_rows(box[1], (), "uniform.box_max", 3))
        if box is not None and validate:
            for name, v in (("box_min", box.lo), ("box_max", box.hi)):
                if v.shape != (3,) or not np.all(np.isfinite(v)):
                    raise ValidationError(
                        f"expected 3 finite numbers (metres), got {v.tolist()}",
                        field=f"uniform.{name}",
                    )
        total = logsumexp(np.append(log_weight, uniform_log_weight))
        if not np.isfinite(total):
            raise ValidationError("mixture has no positive weight", field="weight")
        u = float(uniform_log_weight - total)
        if u > -np.inf:
            if box is None:
                raise ValidationError(
                    "uniform component has weight but no translation box", field="uniform.box_min"
                )
            if box.lo.shape != (3,) or box.hi.shape != (3,) or not np.all(box.hi > box.lo):
                raise ValidationError(
                    "box_max must exceed box_min in all three axes", field="uniform.box_max"
                )
        return cls(tangent, mean, cov, log_weight - total, u, box, dict(meta or {}))

    @classmethod
    def from_weights(
        cls,
        tangent,
        mean,
        cov,
        weight,
        uniform_weight: float = 0.0,
        box: Box | tuple | None = None,
        meta: dict | None = None,
        validate: bool = True,
    ) -> MPG:
        """Build from linear weights (non-negative, normalized together with the uniform)."""
        weight = np.asarray(weight, dtype=float).reshape(-1)
        if validate:
            bad = ~np.isfinite(weight) | (weight < 0)
            if bad.any():
                k = int(np.argmax(bad))
                raise ValidationError(
                    f"weight must be finite and >= 0, got {weight[k]!r}",
                    field=f"components[{k}].weight",
                )
            if not np.isfinite(uniform_weight) or uniform_weight < 0:
                raise ValidationError(
                    f"weight must be finite and >= 0, got {uniform_weight!r}",
                    field="uniform.weight",
                )
        with np.errstate(divide="ignore"):
            lw = np.log(weight)
            lu = float(np.log(uniform_weight)) if uniform_weight > 0 else -np.inf
        return cls.from_log_weights(tangent, mean, cov, lw, lu, box, meta, validate)

    @classmethod
    def uniform(cls, box: Box | tuple) -> MPG:
        """The uniform distribution alone on SO(3) × ``box``."""
        return cls.from_log_weights(
            np.zeros((0, 4)), np.zeros((0, 6)), np.zeros((0, 6, 6)), np.zeros(0), 0.0, box
        )

    def copy(self) -> MPG:
        return MPG(
            self.tangent.copy(),
            self.mean.copy(),
            self.cov.copy(),
            self.log_weight.copy(),
            self.uniform_log_weight,
            None if self.box is None else Box(self.box.lo.copy(), self.box.hi.copy()),
            copy.deepcopy(self.meta),
        )

    # ------------------------------------------------------------------ properties
    def __len__(self) -> int:
        return self.tangent.shape[0]

    @property
    def weights(self) -> np.ndarray:
        """Linear component weights ``(K,)`` (the uniform's is :attr:`uniform_weight`)."""
        return np.exp(self.log_weight)

    @property
    def uniform_weight(self) -> float:
        return float(np.exp(self.uniform_log_weight))

    @property
    def log_z(self) -> np.ndarray:
        """``log Z_k`` per component ``(K,)`` (cached)."""
        if "log_z" not in self._cache:
            self._cache["log_z"] = (
                log_normalizer(self.mean[:, :3], self.cov[:, :3, :3]) if len(self) else np.zeros(0)
            )
        return self._cache["log_z"]

    @property
    def chol(self) -> np.ndarray:
        """Lower Cholesky factors of ``cov`` ``(K,6,6)`` (cached)."""
        if "chol" not in self._cache:
            self._cache["chol"] = np.linalg.cholesky(self.cov)
        return self._cache["chol"]

    # ------------------------------------------------------------------ density
    def component_log_pdf(self, q: np.ndarray, t: np.ndarray) -> np.ndarray:
        """``log pg_k(q_n, t_n)`` for every query and component: ``(n,4),(n,3) -> (n,K)``."""
        q, t = _query_poses(q, t)
        n, K = q.shape[0], len(self)
        out = np.empty((n, K))
        if K == 0 or n == 0:
            return out
        L = self.chol
        if "chol_inv" not in self._cache:
            self._cache["chol_inv"] = np.linalg.inv(L)
        L_inv = self._cache["chol_inv"]
        log_det = 2.0 * np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)
        const = -0.5 * (6 * np.log(2 * np.pi) + log_det) - self.log_z  # (K,)
        chunk = max(1, 500_000 // max(K, 1))
        for s in range(0, n, chunk):  # chunks over queries bound memory; components vectorized
            qs, ts = q[s : s + chunk], t[s : s + chunk]
            with np.errstate(divide="ignore", invalid="ignore"):
                x = to_chart(self.tangent[None, :, :], qs[:, None, :])  # (m,K,3)
            # z = L⁻¹ (y − μ) without materializing y = [x; t] (the copy dominated the time)
            r_x = x - self.mean[None, :, :3]
            r_t = ts[:, None, :] - self.mean[None, :, 3:]
            with np.errstate(invalid="ignore"):  # inf chart coordinates (see below)
                z = np.einsum("kij,mkj->mki", L_inv[:, :, :3], r_x, optimize=True)
                z += np.einsum("kij,mkj->mki", L_inv[:, :, 3:], r_t, optimize=True)
                d2 = np.sum(z * z, axis=-1)
            val = const[None] - 0.5 * d2
            val[~np.isfinite(val)] = -np.inf  # exactly 180° from a tangent point: density 0
            out[s : s + chunk] = val
        return out

    def log_pdf(self, q: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Log density w.r.t. ``dS dt`` at poses ``q (n,4)`` (wxyz), ``t (n,3)`` -> ``(n,)``.

        Raises :class:`ValidationError` for NaN / infinite / zero quaternions or translations.
        """
        q, t = _query_poses(q, t)
        n, K = q.shape[0], len(self)
        out = np.full(n, -np.inf)
        # Chunks over queries: the (chunk, K) table stays near 2^21 entries (16 MB per array),
        # so memory does not grow with n·K (200k points × 3718 components was 5.5 GiB).
        chunk = max(1, _LOG_PDF_ENTRIES // max(K, 1))
        for s in range(0, n, chunk) if K else ():
            terms = self.component_log_pdf(q[s : s + chunk], t[s : s + chunk])
            out[s : s + chunk] = logsumexp(terms + self.log_weight[None], axis=1)
        if self.uniform_log_weight > -np.inf:
            lu = self.uniform_log_weight - LOG_PI2 - np.log(self.box.volume)
            out = np.logaddexp(out, np.where(self.box.contains(t), lu, -np.inf))
        return out

    def pdf(self, q: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Density w.r.t. ``dS dt`` (SO(3) volume π²) -> ``(n,)``."""
        return np.exp(self.log_pdf(q, t))

    # ------------------------------------------------------------------ operations
    def sample(self, n: int, rng: np.random.Generator):
        """Exact samples ``(q (n,4), t (n,3), comp (n,))``, shuffled; ``comp = -1``: uniform."""
        from .sampling import sample_mpg

        return sample_mpg(self, n, rng)

    def inverse(self) -> MPG:
        """Distribution of ``T⁻¹``."""
        from .composition import inverse

        return inverse(self)

    def recenter(self) -> MPG:
        """Same mixture with every tangent point moved to its component's mean rotation."""
        from .recenter import recenter

        return recenter(self)

    def reduce(self, **kwargs) -> MPG:
        """Prune, merge and cap (see :func:`mpgpose.mpg.reduction.reduce`)."""
        from .reduction import reduce

        return reduce(self, **kwargs)

    def save(self, path, **kwargs) -> None:
        """Write as mixture JSON or CSV (by extension or ``format=``)."""
        from ..io.mixture_files import save_mixture

        save_mixture(self, path, **kwargs)

    @classmethod
    def load(cls, path, **kwargs) -> MPG:
        """Read a mixture JSON or CSV file; validation errors name the file and field."""
        from ..io.mixture_files import load_mixture

        return load_mixture(path, **kwargs)


class PG(MPG):
    """A single projected Gaussian: a one-component :class:`MPG` with no uniform part.

    Parameters
    ----------
    tangent : (4,)
        Tangent point (unit quaternion, wxyz).
    mean : (6,), optional
        Mean ``[x; t]`` in the chart at ``tangent`` (metres); default zeros.
    cov : (6,6)
        Covariance, rotation block first.
    meta : dict, optional
        Metadata.
    """

    def __init__(self, tangent, mean=None, cov=None, meta: dict | None = None):
        if cov is None:
            raise ValidationError("a PG needs a covariance", field="cov")
        mean = np.zeros(6) if mean is None else np.asarray(mean, dtype=float)
        m = MPG.from_weights(
            np.asarray(tangent, dtype=float)[None],
            mean[None],
            np.asarray(cov, dtype=float)[None],
            np.ones(1),
            meta=meta,
        )
        super().__init__(m.tangent, m.mean, m.cov, m.log_weight, m.uniform_log_weight, None, m.meta)
