"""The pinhole camera model: projection, viewing rays and back-projection (NumPy only).

One model for the whole package (rendering, keypoint measurement, edges, depth point clouds).
Conventions: OpenCV camera axes (x right, y down, z forward), pixel coordinates ``uv = (u, v)``
(x right, y down) with pixel centres at integers, intrinsics

::

    K = [[fx,  s, cx],
         [ 0, fy, cy],
         [ 0,  0,  1]]

with skew ``s = K[0, 1]`` (0 for almost every camera; kept so that no caller silently drops
it). A camera-frame point ``p_cam = (x, y, z)``, ``z > 0``, is seen at

::

    u = (fx x + s y) / z + cx,    v = fy y / z + cy.

Every function broadcasts over leading axes (``(..., 3)`` points, ``(..., 2)`` pixels).
"""

from __future__ import annotations

import numpy as np

__all__ = ["back_project", "back_project_jacobian", "pixel_rays", "project"]


def project(K: np.ndarray, p_cam: np.ndarray) -> np.ndarray:
    """Pixel coordinates of camera-frame points.

    Parameters
    ----------
    K : (3,3)
        Intrinsics (module docstring; skew ``K[0,1]`` included).
    p_cam : (..., 3)
        Points in the camera frame (m), ``z > 0`` in front of the camera.

    Returns
    -------
    uv : (..., 2)
        Pixel coordinates ``(u, v)`` (px); non-finite where ``z = 0``.
    """
    p = np.asarray(p_cam, float) @ np.asarray(K, float).T
    return p[..., :2] / p[..., 2:3]


def pixel_rays(K: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Viewing rays of pixels, scaled to **z = 1** (not unit length).

    The ray of pixel ``uv`` is ``K⁻¹ (u, v, 1)``: ``y = (v − cy) / fy``,
    ``x = (u − cx − s y) / fx``, ``z = 1``; so ``ray · z`` is the point at depth ``z``
    (:func:`back_project`). Divide by its norm for a unit direction.

    Parameters
    ----------
    K : (3,3)
        Intrinsics (skew ``K[0,1]`` included).
    uv : (..., 2)
        Pixel coordinates (px).

    Returns
    -------
    ray : (..., 3)
        Camera-frame directions with third component 1.
    """
    K = np.asarray(K, float)
    uv = np.asarray(uv, float)
    y = (uv[..., 1] - K[1, 2]) / K[1, 1]
    x = (uv[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def back_project(K: np.ndarray, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Camera-frame points of pixels at given depths: ``p_cam = z K⁻¹ (u, v, 1)``.

    The same point as ``z * pixel_rays(K, uv)``, computed as ``x = (u − cx − s y_n) z / fx``,
    ``y = (v − cy) z / fy`` (``y_n`` the ray's y): the rounding of the depth-image point
    clouds of before, on which the oriented-point search (voxel cells, PPF bins) is sensitive
    to the last bit.

    Parameters
    ----------
    K : (3,3)
        Intrinsics (skew ``K[0,1]`` included).
    uv : (..., 2)
        Pixel coordinates (px).
    z : (...)
        Depths (m): the z coordinate in the camera frame, as in a depth image (not the range).

    Returns
    -------
    p_cam : (..., 3)
        Points (m); ``project(K, back_project(K, uv, z)) == uv`` for ``z > 0``.
    """
    K = np.asarray(K, float)
    uv = np.asarray(uv, float)
    z = np.asarray(z, float)
    dv = uv[..., 1] - K[1, 2]
    x = (uv[..., 0] - K[0, 2] - K[0, 1] * (dv / K[1, 1])) * z / K[0, 0]
    y = dv * z / K[1, 1]
    return np.stack([x, y, np.broadcast_to(z, x.shape)], axis=-1)


def back_project_jacobian(K: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Derivative of :func:`back_project` with respect to the pixel, at a fixed depth.

    ``∂p_cam/∂(u, v) = z K⁻¹[:, :2]``: columns ``z (1/fx, 0, 0)`` and
    ``z (−s/(fx fy), 1/fy, 0)``. Used to carry a pixel localization sd into a 3-D point
    covariance (``σ_px² J Jᵀ``), the part across the viewing ray.

    Parameters
    ----------
    K : (3,3)
        Intrinsics (skew ``K[0,1]`` included).
    z : (...)
        Depths (m).

    Returns
    -------
    J : (..., 3, 2)
        Columns ``∂p/∂u``, ``∂p/∂v`` (m per px).
    """
    K = np.asarray(K, float)
    z = np.asarray(z, float)
    fx, s, fy = K[0, 0], K[0, 1], K[1, 1]
    J = np.zeros(z.shape + (3, 2))
    J[..., 0, 0] = z / fx
    J[..., 0, 1] = -s * z / (fx * fy)
    J[..., 1, 1] = z / fy
    return J
