"""Sensor realism for synthetic frames: depth noise and holes, image blur and noise.

Depth model (structured-light / stereo-like, parameters in configs/synth.yaml):

* noise: ``z_meas = z + N(0, sigma(z)^2)``, ``sigma(z) = a + b z^2`` (a in m, b in 1/m);
* missing where the surface is seen at a grazing angle (angle between the viewing ray and the
  normal above ``grazing_deg``), at depth discontinuities (a 3x3 neighbour differs by more than
  ``edge_jump`` m; dropped with probability ``edge_drop``), beyond ``max_range``, and at random
  (probability ``dropout``).

Image model: Gaussian blur of standard deviation ``blur_sigma`` px, then additive Gaussian noise
of ``noise_sigma`` grey levels, rounded to uint8.
"""

from __future__ import annotations

import cv2
import numpy as np


def depth_sigma(z: np.ndarray, a: float, b: float) -> np.ndarray:
    """Standard deviation (m) of the depth noise at depth ``z`` (m): ``a + b z^2``."""
    return a + b * np.asarray(z) ** 2


def noisy_depth(
    depth: np.ndarray,
    cos_incidence: np.ndarray,
    rng: np.random.Generator,
    *,
    a: float,
    b: float,
    grazing_deg: float,
    edge_jump: float,
    edge_drop: float,
    dropout: float,
    max_range: float,
) -> np.ndarray:
    """(H, W) measured depth (m, 0 = missing) from the rendered ``depth`` (m, 0 = nothing hit)."""
    z = np.asarray(depth, np.float64)
    valid = z > 0
    noise = rng.standard_normal(z.shape) * depth_sigma(z, a, b)
    out = np.where(valid, z + noise, 0.0)
    missing = ~valid | (z > max_range)
    missing |= cos_incidence < np.cos(np.radians(grazing_deg))
    zf = np.where(valid, z, 1e3).astype(np.float32)
    k = np.ones((3, 3), np.uint8)
    jump = (cv2.dilate(zf, k) - cv2.erode(zf, k)) > edge_jump
    missing |= jump & (rng.random(z.shape) < edge_drop)
    missing |= rng.random(z.shape) < dropout
    return np.where(missing, 0.0, np.maximum(out, 0.0))


def camera_image(
    rgb: np.ndarray, rng: np.random.Generator, *, blur_sigma: float, noise_sigma: float
) -> np.ndarray:
    """(H, W, 3) uint8 camera image from a float render: blur, additive noise, rounding."""
    img = np.asarray(rgb, np.float32)
    if blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    if noise_sigma > 0:
        img = img + rng.standard_normal(img.shape).astype(np.float32) * noise_sigma
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
