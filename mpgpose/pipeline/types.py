"""Data passed between the frame loader, the per-frame estimator and the run loop."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..mpg.mixture import MPG


@dataclass
class Frame:
    """One RGB-D (or stereo-derived) frame, everything in metres and pixels.

    Attributes
    ----------
    scene_id, im_id : int
        BOP ids.
    rgb : (H,W,3) uint8
        Colour image (RGB order); for stereo, the rectified left image.
    depth : (H,W) float
        Depth along the optical axis in metres, NaN where missing.
    depth_sd : (H,W) float
        Standard deviation of ``depth`` in metres (sensor noise model or stereo error model).
    K : (3,3)
        Intrinsics of the camera the depth and colour live in (rectified left for stereo).
    source : str
        ``"rgbd"`` or ``"stereo"``.
    regions : dict
        Optional per-object evidence regions: ``obj_id -> (H,W) bool mask`` (from detections,
        GT boxes or masks); objects absent from the dict use the whole frame.
    objects : list of int
        Object ids to estimate in this frame (from scene_gt / detections / --obj-id).
    """

    scene_id: int
    im_id: int
    rgb: np.ndarray
    depth: np.ndarray
    depth_sd: np.ndarray
    K: np.ndarray
    source: str = "rgbd"
    regions: dict = field(default_factory=dict)
    objects: list = field(default_factory=list)


@dataclass
class ObjectEstimate:
    """The posterior of one object in one frame and what it was made from.

    Attributes
    ----------
    obj_id : int
    mixture : MPG
        ``T_cam_obj`` posterior (camera frame, metres); ``meta`` has ``trace`` and ``timings``.
    feature_mixtures : list of MPG
        Per-feature object-pose mixtures before fusion (for ``--plots``), most informative first.
    matches : dict
        ``uv (n,2)``, ``p_obj (n,3)``, ``p_cam (n,3)``, ``kind (n,)`` — see docs/outputs.md.
    timings : dict
        ``features_s`` (feature extraction + matching) and ``reasoning_s`` (fusion).
    """

    obj_id: int
    mixture: MPG
    feature_mixtures: list
    matches: dict
    timings: dict
