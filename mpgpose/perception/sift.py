"""SIFT keypoint detection (OpenCV) as struct-of-arrays, shared by teaching and estimation.

Keypoint orientation convention (measured, see tests): OpenCV's ``KeyPoint.angle`` (degrees)
points along the pixel-frame vector ``(cos a, sin a)`` with x right and y **down**, i.e. it grows
clockwise on screen. ``size`` is the diameter (pixels) of the keypoint's neighbourhood.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class Keypoints:
    """Detected keypoints.

    Attributes
    ----------
    xy
        (N, 2) float64 sub-pixel positions (x right, y down; pixel centres at integers).
    size
        (N,) diameter in pixels.
    angle_deg
        (N,) orientation in degrees, direction ``(cos, sin)`` in pixel axes.
    response
        (N,) detector response (contrast).
    octave
        (N,) OpenCV's packed octave/layer code.
    """

    xy: np.ndarray
    size: np.ndarray
    angle_deg: np.ndarray
    response: np.ndarray
    octave: np.ndarray

    def __len__(self) -> int:
        return len(self.size)

    def directions(self) -> np.ndarray:
        """(N, 2) unit orientation vectors in pixel axes (x right, y down)."""
        a = np.deg2rad(self.angle_deg)
        return np.stack([np.cos(a), np.sin(a)], axis=1)

    def subset(self, idx: np.ndarray) -> Keypoints:
        return Keypoints(self.xy[idx], self.size[idx], self.angle_deg[idx],
                         self.response[idx], self.octave[idx])  # fmt: skip


def to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 grey image from an RGB uint8/float image or a grey one."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    return img


def detect_sift(
    image: np.ndarray,
    mask: np.ndarray | None = None,
    *,
    n_features: int = 0,
    contrast_threshold: float = 0.04,
    edge_threshold: float = 10.0,
    sigma: float = 1.6,
) -> tuple[Keypoints, np.ndarray]:
    """Detect SIFT keypoints and descriptors.

    Parameters
    ----------
    image
        (H, W, 3) RGB or (H, W) grey image.
    mask
        Optional (H, W) bool/uint8: detect only where non-zero.
    n_features, contrast_threshold, edge_threshold, sigma
        OpenCV ``SIFT_create`` parameters (0 features = keep all).

    Returns
    -------
    keypoints
        :class:`Keypoints`, sorted by position (y, then x) so the order is reproducible.
    descriptors
        (N, 128) float32 OpenCV SIFT descriptors (L2 norm about 512).
    """
    gray = to_gray(image)
    sift = cv2.SIFT_create(
        nfeatures=n_features, contrastThreshold=contrast_threshold,
        edgeThreshold=edge_threshold, sigma=sigma,
    )  # fmt: skip
    m = None if mask is None else (np.asarray(mask) > 0).astype(np.uint8) * 255
    kps, desc = sift.detectAndCompute(gray, m)
    if not kps:
        empty = np.zeros((0,))
        return Keypoints(np.zeros((0, 2)), empty, empty, empty, empty.astype(int)), np.zeros(
            (0, 128), np.float32
        )
    xy = np.array([k.pt for k in kps], np.float64)
    kp = Keypoints(
        xy=xy,
        size=np.array([k.size for k in kps], np.float64),
        angle_deg=np.array([k.angle for k in kps], np.float64),
        response=np.array([k.response for k in kps], np.float64),
        octave=np.array([k.octave for k in kps], np.int64),
    )
    order = np.lexsort((kp.angle_deg, kp.size, xy[:, 0], xy[:, 1]))
    return kp.subset(order), np.ascontiguousarray(desc[order], dtype=np.float32)


def root_sift(desc: np.ndarray) -> np.ndarray:
    """RootSIFT (Arandjelovic & Zisserman 2012): sqrt of the L1-normalized descriptor, (N, D).

    Euclidean distance between RootSIFT vectors is the Hellinger distance between the SIFT
    histograms; it matches better than raw SIFT (unit L2 norm afterwards).
    """
    d = np.asarray(desc, np.float32)
    d = d / np.maximum(np.abs(d).sum(1, keepdims=True), 1e-12)
    return np.sqrt(np.maximum(d, 0.0))
