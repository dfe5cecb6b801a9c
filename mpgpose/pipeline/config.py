"""Settings of the per-frame estimator (``configs/estimate.yaml`` documents each one)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import yaml

from ..errors import InputError
from ..mpg.mixture import Box

# Keys of configs/estimate.yaml that belong to the frame loader, not to the estimator.
_FRAME_KEYS = {"depth_noise", "stereo", "rectify_alpha", "min_detection_score"}


# SIFT descriptor search (perception/matching.py): exhaustive, or OpenCV FLANN KD-trees
MATCH_METHODS = ("exact", "flann")


@dataclass
class EstimateConfig:
    """Settings of the per-frame estimator (``configs/estimate.yaml`` documents each one).

    Lengths in metres, angles in degrees.
    """

    # feature sources fused for every object, in this order of preference (see FEATURE_SOURCES)
    features: list = field(default_factory=lambda: ["sift"])
    # SIFT and matching
    sift_contrast_threshold: float = 0.04
    match_ratio: float = 0.7
    match_method: str = "exact"
    flann_trees: int = 4
    flann_checks: int = 128
    # robustness experiments: replace this fraction of each frame's SIFT matches by wrong ones
    outlier_fraction: float = 0.0
    outlier_seed: int = 0
    # keypoint sensor model
    depth_window_px: int = 2
    max_depth_spread_m: float = 0.01
    pixel_sd_px: float = 1.0
    angle_sd_deg: float = 12.0
    normal_window_px: int = 6
    normal_sd_min_deg: float = 4.0
    normal_fit_iterations: int = 2
    normal_sd_margin: float = 2.0
    normal_max_tilt_deg: float = 80.0
    cone_prior_deg: float = 20.0
    p_wrong: float = 0.25
    covariance_inflation: float = 1.0
    split_tolerance: float = 1e9  # no splitting: see configs/estimate.yaml
    box_min: list = field(default_factory=lambda: [-1.5, -1.5, 0.1])
    box_max: list = field(default_factory=lambda: [1.5, 1.5, 3.0])
    # depth check of each feature's hypotheses before fusion (sensors/depth_check.py)
    depth_check: bool = True
    shape_symmetries: bool = True
    shape_symmetry_tol_frac: float = 0.01
    depth_check_samples: int = 400
    depth_check_tol_m: float = 0.015
    depth_check_n_eff: float = 10.0
    depth_check_support: float = 0.0
    depth_check_window_px: int = 3
    depth_check_max_incidence_deg: float = 75.0
    # verification of the fused mode against the depth; retries without its supporters
    verify_max_violation: float = 0.15
    verify_attempts: int = 2
    verify_n_eff: float = 100.0
    # errors that all features of a frame share (do not average out): added to the posterior
    shared_error_rot_deg: float = 0.2
    shared_error_trans_m: float = 0.0004
    oriented_shared_rot_deg: float = 0.2
    oriented_shared_trans_m: float = 0.0015
    # edge features (pipeline/edge_source.py; used when "edges" is in `features`)
    edge_min_length_px: float = 20.0
    edge_min_length_m: float = 0.015
    edge_offset_px: list = field(default_factory=lambda: [3, 8])
    edge_min_crease_deg: float = 20.0
    edge_depth_jump_m: float = 0.01
    edge_plane_rms_m: float = 0.003
    edge_use_normals: bool = True
    edge_axis_sd_deg: float = 45.0
    edge_axis_sd_min_deg: float = 8.0
    edge_dir_sd_min_deg: float = 1.5
    edge_along_sd_min_m: float = 0.003
    edge_length_tolerance: float = 0.15
    edge_p_wrong: float = 0.5
    edge_rank_base: float = 0.6
    edge_max_features: int = 20
    edge_split_tolerance: float = 1.0
    # point-only features (pipeline/point_source.py; used when "points" is in `features`)
    point_rotations: int = 60
    # oriented surface points from depth (pipeline/oriented_source.py; "oriented_points")
    oriented_voxel_frac: float = 0.05
    oriented_fpfh_radius_frac: float = 0.2
    oriented_normal_radius_vox: float = 1.5
    oriented_min_points: int = 10
    oriented_ppf_angle_deg: float = 12.0
    oriented_ppf_alpha_bins: int = 30
    oriented_ppf_max_per_bin: int = 256
    oriented_ref_step: int = 3
    oriented_peaks: int = 2
    oriented_fpfh_knn: int = 0
    oriented_support_tol_m: float = 0.01
    oriented_violation_weight: float = 2.0
    oriented_refine: int = 8
    oriented_icp_iterations: int = 30
    oriented_hypotheses: int = 2
    oriented_alt_score_frac: float = 0.8
    oriented_assoc_tol_m: float = 0.01
    oriented_assoc_normal_deg: float = 45.0
    oriented_point_sd_m: float = 0.003
    oriented_tangent_sd_frac: float = 0.5
    oriented_normal_sd_deg: float = 20.0
    oriented_ring: int = 12
    oriented_ring_sd_frac: float = 0.5
    oriented_pairs: int = 4
    oriented_p_wrong: float = 0.25
    oriented_max_features: int = 120
    # forward reasoning
    max_features: int = 60
    consensus_seed_features: int = 24
    consensus_max_candidates: int = 256
    min_features: int = 8
    stop_mode_weight: float = 0.9
    stop_rot_sd_deg: float = 0.5
    stop_trans_sd_m: float = 0.001
    prune_mass: float = 1e-3
    merge_distance: float = 0.5
    max_components: int = 32

    @classmethod
    def from_yaml(cls, path: str | Path) -> EstimateConfig:
        """Load from YAML; unknown keys are errors naming the file and key."""
        path = Path(path)
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except FileNotFoundError:
            raise InputError("config file not found", file=str(path)) from None
        except yaml.YAMLError as exc:
            raise InputError(f"not valid YAML: {exc}", file=str(path)) from None
        if not isinstance(data, dict):
            raise InputError("expected a mapping at the top level", file=str(path))
        known = {f.name: f for f in fields(cls)}
        kw = {}
        for key, val in data.items():
            if key in _FRAME_KEYS:
                continue
            if key not in known:
                raise InputError("unknown setting", file=str(path), field=key)
            default = getattr(cls(), key)
            try:
                if isinstance(default, list):
                    item = type(default[0]) if default else float
                    if not isinstance(val, list):
                        raise TypeError
                    kw[key] = [item(v) for v in val]
                else:
                    kw[key] = type(default)(val)
            except (TypeError, ValueError):
                raise InputError(
                    f"expected {type(default).__name__}, got {val!r}", file=str(path), field=key
                ) from None
        if "features" in kw:
            from .estimator import FEATURE_SOURCES  # here: the estimator imports this module

            unknown = [n for n in kw["features"] if n not in FEATURE_SOURCES]
            if unknown or not kw["features"]:
                what = f"unknown feature source {unknown[0]!r}" if unknown else "empty list"
                raise InputError(f"{what}; expected a list of {sorted(FEATURE_SOURCES)}",
                                 file=str(path), field="features")  # fmt: skip
        if kw.get("match_method", "exact") not in MATCH_METHODS:
            raise InputError(f"expected one of {list(MATCH_METHODS)}, got {kw['match_method']!r}",
                             file=str(path), field="match_method")  # fmt: skip
        return cls(**kw)

    def uniform_box(self) -> Box:
        """Translation box of every feature's uniform (wrong-match) component (camera frame)."""
        return Box(np.asarray(self.box_min, float), np.asarray(self.box_max, float))

    def shape_symmetries_of(self, model) -> list:
        """The shape symmetries ``T_obj_obj (4,4)`` of ``model`` that depth-based checks and
        features honour: none when ``shape_symmetries`` is off."""
        if not self.shape_symmetries:
            return []
        from ..objects.shape_symmetry import model_shape_symmetries

        return model_shape_symmetries(model, self.shape_symmetry_tol_frac)

    def to_dict(self) -> dict:
        return asdict(self)
