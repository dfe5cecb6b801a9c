"""mpgpose: 6-DOF object pose estimation with full uncertainty.

Public API (a contract)::

    import mpgpose as mp
    m = mp.MPG.load("a.json"); m.save("b.json")
    m.pdf(q, t); m.log_pdf(q, t)            # q (n,4) wxyz, t (n,3) metres
    q, t, comp = m.sample(n, rng)           # rng: numpy.random.Generator; comp -1 = uniform
    f = mp.fuse(m1, m2)                     # f.meta["log_evidence"]
    c = mp.compose(m1, m2)                  # distribution of T1 ∘ T2
    m.inverse(); m.reduce(...)
    mp.normalizer(mean_r, cov_rr)           # (K,3), (K,3,3) -> (K,)
"""

from . import mpg
from .errors import InputError, MpgposeError, ValidationError
from .mpg import *  # noqa: F403  (the engine's public names, listed once in mpgpose.mpg.__all__)

__version__ = "0.1.0"

__all__ = [*mpg.__all__, "InputError", "MpgposeError", "ValidationError"]
