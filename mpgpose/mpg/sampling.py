"""Exact sampling of projected Gaussians and their mixtures.

Sampling ``N(μ, Σ)`` and projecting is wrong: it samples ``N · (1+|x|²)²`` with respect to the
invariant measure. Exact route used here: draw ``y ~ N(μ, Σ)`` and accept with probability
``(1+|x|²)⁻²`` (the acceptance rate is ``Z``). Candidates for all components are drawn in one
batch per round; rounds repeat only for the shortfall. Mixture samples are shuffled.
"""

from __future__ import annotations

import numpy as np

from ..errors import ValidationError
from ..geometry import from_chart

_MAX_CANDIDATES = 1 << 18  # candidates per round (about 100 MB of temporaries)
_MAX_ROUNDS = 100_000


def _uniform_quaternions(n: int, rng: np.random.Generator) -> np.ndarray:
    q = rng.standard_normal((n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def sample_components(
    tangent: np.ndarray,
    mean: np.ndarray,
    chol: np.ndarray,
    z: np.ndarray,
    counts: np.ndarray,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Draw ``counts[k]`` exact samples from each PG ``k``.

    Returns ``q (n,4)``, ``t (n,3)`` and ``component (n,)`` grouped by component (not shuffled).
    """
    K = len(counts)
    q_out, t_out, c_out = [], [], []
    need = counts.astype(np.int64).copy()
    z = np.maximum(z, 1e-6)
    for _ in range(_MAX_ROUNDS):
        active = np.nonzero(need > 0)[0]
        if active.size == 0:
            break
        # Expected draws for the shortfall at acceptance rate Z, plus a margin; at most
        # _MAX_CANDIDATES per round (each holds a gathered 6×6 factor: memory stays bounded
        # for any n and width, e.g. 20,000 draws of a very wide PG asked for 11 GiB at once).
        draws = np.ceil(need[active] / z[active] * 1.1 + 8)
        total = draws.sum()
        if total > _MAX_CANDIDATES:
            draws = np.maximum(1.0, np.floor(draws * (_MAX_CANDIDATES / total)))
        draws = draws.astype(np.int64)
        comp = np.repeat(active, draws)
        eps = rng.standard_normal((comp.size, 6))
        y = mean[comp] + np.einsum("nij,nj->ni", chol[comp], eps)
        x = y[:, :3]
        accept = rng.random(comp.size) < (1.0 + np.sum(x * x, axis=1)) ** -2
        comp, y = comp[accept], y[accept]
        # Keep at most need[k] accepted samples per component (first ones, in draw order).
        order = np.argsort(comp, kind="stable")
        comp, y = comp[order], y[order]
        starts = np.searchsorted(comp, np.arange(K))
        rank = np.arange(comp.size) - starts[comp]
        keep = rank < need[comp]
        comp, y = comp[keep], y[keep]
        need -= np.bincount(comp, minlength=K)
        q_out.append(from_chart(tangent[comp], y[:, :3]))
        t_out.append(y[:, 3:])
        c_out.append(comp)
    if np.any(need > 0):  # pragma: no cover - Z below 1e-6 is rejected long before this
        raise RuntimeError("rejection sampling did not finish; component too wide")
    if not q_out:
        return np.zeros((0, 4)), np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    return np.concatenate(q_out), np.concatenate(t_out), np.concatenate(c_out)


def sample_mpg(m, n: int, rng: np.random.Generator):
    """Exact samples of the mixture ``m``.

    Returns
    -------
    q : (n,4)
        Unit quaternions, wxyz, sign with ``w >= 0``.
    t : (n,3)
        Translations in metres.
    component : (n,)
        Index of the component drawn from; ``-1`` for the uniform component.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator")
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise ValidationError(f"number of samples must be an integer >= 0, got {n!r}", field="n")
    n = int(n)
    probs = np.append(m.weights, m.uniform_weight)
    probs = probs / probs.sum()
    counts = rng.multinomial(n, probs)
    q, t, comp = sample_components(m.tangent, m.mean, m.chol, np.exp(m.log_z), counts[:-1], rng)
    n_u = int(counts[-1])
    if n_u:
        qu = _uniform_quaternions(n_u, rng)
        tu = m.box.lo + rng.random((n_u, 3)) * (m.box.hi - m.box.lo)
        q = np.concatenate([q, qu])
        t = np.concatenate([t, tu])
        comp = np.concatenate([comp, np.full(n_u, -1)])
    perm = rng.permutation(n)
    q, t, comp = q[perm], t[perm], comp[perm]
    q = np.where(q[:, :1] < 0, -q, q)
    return q, t, comp
