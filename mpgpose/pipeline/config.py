"""Settings of the per-frame estimator (``configs/estimate.yaml`` documents each one).

The configuration is data: each setting's type and range is declared here
(:func:`~mpgpose.pipeline.schema.setting`) and checked when an :class:`EstimateConfig` is made,
from YAML or in Python (:mod:`mpgpose.pipeline.schema`); nothing here calls into the sources
or the models.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..mpg.mixture import Box
from .schema import check_fields, check_keys, read_mapping, setting, specs

# Keys of configs/estimate.yaml that belong to the frame loader (pipeline/frames.py FrameConfig),
# not to the estimator.
FRAME_KEYS = ("depth_noise", "stereo", "rectify_alpha", "min_detection_score")

# Feature sources a config's ``features`` may name; pipeline/estimator.py FEATURE_SOURCES maps
# each to its module (and checks at import that it covers exactly these).
FEATURE_SOURCE_NAMES = ("sift", "oriented_points", "edges", "points")

# SIFT descriptor search (perception/matching.py): exhaustive, or OpenCV FLANN KD-trees
MATCH_METHODS = ("exact", "flann")


@dataclass
class EstimateConfig:
    """Settings of the per-frame estimator (``configs/estimate.yaml`` documents each one).

    Lengths in metres, angles in degrees.
    """

    # feature sources fused for every object, in this order of preference (see FEATURE_SOURCES)
    features: list[str] = setting(
        ["sift"], choices=FEATURE_SOURCE_NAMES, nonempty=True, unique=True
    )
    # SIFT and matching
    sift_contrast_threshold: float = setting(0.04, ge=0)
    match_ratio: float = setting(0.7, gt=0, le=1)
    match_method: str = setting("exact", choices=MATCH_METHODS)
    flann_trees: int = setting(4, ge=1)
    flann_checks: int = setting(128, ge=1)
    # robustness experiments: replace this fraction of each frame's SIFT matches by wrong ones
    outlier_fraction: float = setting(0.0, ge=0, le=1)
    outlier_seed: int = setting(0, ge=0)
    # keypoint sensor model
    depth_window_px: int = setting(2, ge=0)
    max_depth_spread_m: float = setting(0.01, gt=0)
    pixel_sd_px: float = setting(1.0, gt=0)
    angle_sd_deg: float = setting(12.0, gt=0)
    normal_window_px: int = setting(6, ge=1)
    normal_sd_min_deg: float = setting(4.0, gt=0)
    normal_fit_iterations: int = setting(2, ge=0)
    normal_sd_margin: float = setting(2.0, gt=0)
    normal_max_tilt_deg: float = setting(80.0, gt=0, le=90)
    cone_prior_deg: float = setting(20.0, gt=0)
    p_wrong: float = setting(0.25, ge=0, le=1)
    covariance_inflation: float = setting(1.0, gt=0)
    split_tolerance: float = setting(1e9, gt=0)  # no splitting: see configs/estimate.yaml
    box_min: list[float] = setting([-1.5, -1.5, 0.1], length=3)
    box_max: list[float] = setting([1.5, 1.5, 3.0], length=3)
    # depth check of each feature's hypotheses before fusion (sensors/depth_check.py)
    depth_check: bool = setting(True)
    shape_symmetries: bool = setting(True)
    shape_symmetry_tol_frac: float = setting(0.01, gt=0)
    depth_check_samples: int = setting(400, ge=1)
    depth_check_tol_m: float = setting(0.015, gt=0)
    depth_check_n_eff: float = setting(10.0, ge=0)
    depth_check_support: float = setting(0.0, ge=0)
    depth_check_window_px: int = setting(3, ge=0)
    depth_check_max_incidence_deg: float = setting(75.0, gt=0, le=90)
    # verification of the fused mode against the depth; retries without its supporters
    verify_max_violation: float = setting(0.15, ge=0, le=1)
    verify_attempts: int = setting(2, ge=0)
    verify_n_eff: float = setting(100.0, ge=0)
    # errors that all features of a frame share (do not average out): added to the posterior
    shared_error_rot_deg: float = setting(0.2, ge=0)
    shared_error_trans_m: float = setting(0.0004, ge=0)
    oriented_shared_rot_deg: float = setting(0.2, ge=0)
    oriented_shared_trans_m: float = setting(0.0015, ge=0)
    # edge features (pipeline/edge_source.py; used when "edges" is in `features`)
    edge_min_length_px: float = setting(20.0, ge=0)
    edge_min_length_m: float = setting(0.015, ge=0)
    edge_offset_px: list[int] = setting([3, 8], length=2, ge=1)
    edge_min_crease_deg: float = setting(20.0, ge=0, le=180)
    edge_depth_jump_m: float = setting(0.01, gt=0)
    edge_plane_rms_m: float = setting(0.003, gt=0)
    edge_use_normals: bool = setting(True)
    edge_axis_sd_deg: float = setting(45.0, gt=0)
    edge_axis_sd_min_deg: float = setting(8.0, gt=0)
    edge_dir_sd_min_deg: float = setting(1.5, gt=0)
    edge_along_sd_min_m: float = setting(0.003, gt=0)
    edge_length_tolerance: float = setting(0.15, ge=0)
    edge_p_wrong: float = setting(0.5, ge=0, le=1)
    edge_rank_base: float = setting(0.6, ge=0, le=1)
    edge_max_features: int = setting(20, ge=1)
    edge_split_tolerance: float = setting(1.0, gt=0)
    # point-only features (pipeline/point_source.py; used when "points" is in `features`)
    point_rotations: int = setting(60, ge=1)
    # oriented surface points from depth (pipeline/oriented_source.py; "oriented_points")
    oriented_voxel_frac: float = setting(0.05, gt=0)
    oriented_fpfh_radius_frac: float = setting(0.2, gt=0)
    oriented_normal_radius_vox: float = setting(1.5, gt=0)
    oriented_min_points: int = setting(10, ge=1)
    oriented_ppf_angle_deg: float = setting(12.0, gt=0, le=180)
    oriented_ppf_alpha_bins: int = setting(30, ge=1)
    oriented_ppf_max_per_bin: int = setting(256, ge=1)
    oriented_ref_step: int = setting(3, ge=1)
    oriented_peaks: int = setting(2, ge=1)
    oriented_fpfh_knn: int = setting(0, ge=0)
    oriented_support_tol_m: float = setting(0.01, gt=0)
    oriented_violation_weight: float = setting(2.0, ge=0)
    oriented_refine: int = setting(8, ge=1)
    oriented_icp_iterations: int = setting(30, ge=0)
    oriented_hypotheses: int = setting(2, ge=1)
    oriented_alt_score_frac: float = setting(0.8, ge=0, le=1)
    oriented_assoc_tol_m: float = setting(0.01, gt=0)
    oriented_assoc_normal_deg: float = setting(45.0, gt=0, le=180)
    oriented_point_sd_m: float = setting(0.003, gt=0)
    oriented_tangent_sd_frac: float = setting(0.5, gt=0)
    oriented_normal_sd_deg: float = setting(20.0, gt=0)
    oriented_ring: int = setting(12, ge=1)
    oriented_ring_sd_frac: float = setting(0.5, gt=0)
    oriented_pairs: int = setting(4, ge=0)
    oriented_p_wrong: float = setting(0.25, ge=0, le=1)
    oriented_max_features: int = setting(120, ge=1)
    # forward reasoning
    max_features: int = setting(60, ge=1)
    consensus_seed_features: int = setting(24, ge=0)
    consensus_max_candidates: int = setting(256, ge=1)
    min_features: int = setting(8, ge=0)
    stop_mode_weight: float = setting(0.9, ge=0, le=1)
    stop_rot_sd_deg: float = setting(0.5, ge=0)
    stop_trans_sd_m: float = setting(0.001, ge=0)
    prune_mass: float = setting(1e-3, ge=0, lt=1)
    merge_distance: float = setting(0.5, ge=0)
    max_components: int = setting(32, ge=1)

    def __post_init__(self) -> None:
        check_fields(self)  # types and ranges of every setting (mpgpose/pipeline/schema.py)
        for k in range(3):
            if not self.box_min[k] < self.box_max[k]:
                raise InputError(f"expected box_min < box_max on every axis, got {self.box_min} "
                                 f"and {self.box_max}", field="box_max")  # fmt: skip
        if self.edge_offset_px[0] > self.edge_offset_px[1]:
            raise InputError(f"expected [first, last] with first <= last, got "
                             f"{self.edge_offset_px}", field="edge_offset_px")  # fmt: skip

    @classmethod
    def from_yaml(cls, path: str | Path) -> EstimateConfig:
        """Load the estimator's keys of a YAML file (the frame loader's :data:`FRAME_KEYS` are
        skipped); omitted keys keep their defaults.

        Raises
        ------
        InputError
            One line naming the file, the key, its value and what was expected: an unknown key
            (with the nearest valid one), a wrong type or a value out of range.
        """
        data = read_mapping(path)
        try:
            check_keys(data, set(specs(cls)) | set(FRAME_KEYS))
            return cls(**{k: v for k, v in data.items() if k not in FRAME_KEYS})
        except InputError as exc:
            raise exc.with_file(str(path)) from None

    def uniform_box(self) -> Box:
        """Translation box of every feature's uniform (wrong-match) component (camera frame)."""
        return Box(np.asarray(self.box_min, float), np.asarray(self.box_max, float))

    def to_dict(self) -> dict:
        return asdict(self)
