"""Distributions over poses: projected Gaussians, mixtures, normalizer, sampling, fusion,
composition and reduction."""

from .composition import compose, inverse
from .fusion import fuse, fuse_many
from .mixture import MPG, PG, Box
from .normalization import (
    log_normalizer,
    normalizer,
    normalizer_quadrature,
    set_coefficients,
)
from .reduction import reduce

__all__ = [
    "MPG",
    "PG",
    "Box",
    "compose",
    "fuse",
    "fuse_many",
    "inverse",
    "log_normalizer",
    "normalizer",
    "normalizer_quadrature",
    "reduce",
    "set_coefficients",
]
