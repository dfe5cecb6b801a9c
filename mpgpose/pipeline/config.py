"""Settings of the per-frame estimator, in sections (``configs/estimate.yaml`` documents each).

The configuration is data: each setting's type and range is declared here
(:func:`~mpgpose.pipeline.schema.setting`) and checked when a section is made, from YAML or in
Python (:mod:`mpgpose.pipeline.schema`); nothing here calls into the sources or the models.

Layout: :class:`EstimateConfig` holds ``features`` (which sources are fused) and one typed
section per idea (:data:`SECTIONS`): ``reasoning``, ``uniform``, ``shared_error``,
``depth_check``, ``shape_symmetry``, ``verification``, ``appearance`` and one per feature
source (``sift`` and its ``keypoints`` sensor model, ``points``, ``edges``,
``oriented_points``), so a source can take its own section (``cfg.edges.p_wrong``). The frame
loader's keys (:data:`FRAME_KEYS`) stay at the top level of the same file and are
:class:`~mpgpose.pipeline.frames.FrameConfig`'s.

Old flat keys (until the next release). The flat names of before (``edge_p_wrong``, ...;
:data:`FLAT_KEYS` maps each to its ``section.key``) are still accepted:

* in a YAML file, each with one :class:`DeprecatedKeyWarning` line naming the file, the old
  key and the new one (a :class:`FutureWarning`, which Python and so the CLI show by default);
* in ``EstimateConfig(edge_p_wrong=0.3)``, each with a :class:`DeprecationWarning` naming the
  old keyword and the new ``section.key``.

Both spellings of one setting at once are an :class:`~mpgpose.errors.InputError`. The warnings
come only once the whole configuration is valid (a mistake stays one line).

Flat attribute access for the code is kept by **properties**: for each old flat name, the class
gets a property that reads and writes the section's attribute (``cfg.edge_p_wrong`` is
``cfg.edges.p_wrong``), without a warning, so the sources and the estimator can move to the
sections one at a time. The one name a section took over, ``depth_check`` (a boolean before, a
section now), keeps working in ``if cfg.depth_check:`` because the section's truth value is its
``enabled`` setting.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from ..errors import InputError
from ..mpg.mixture import Box
from .schema import (
    check_fields,
    check_mapping,
    nearest_key,
    read_mapping,
    setting,
    show,
    specs,
)

# Keys of configs/estimate.yaml that belong to the frame loader (pipeline/frames.py FrameConfig),
# not to the estimator; they stay at the top level of the file.
FRAME_KEYS = ("depth_noise", "stereo", "rectify_alpha", "min_detection_score")

# Feature sources a config's ``features`` may name; pipeline/estimator.py FEATURE_SOURCES maps
# each to its module (and checks at import that it covers exactly these).
FEATURE_SOURCE_NAMES = ("sift", "oriented_points", "edges", "points")
# ``features: auto`` (the default; also ``[auto]``, alone): the sources chosen per object and
# frame by the rule of pipeline/source_choice.py
AUTO_FEATURES = "auto"

# SIFT descriptor search (perception/matching.py): exhaustive, or OpenCV FLANN KD-trees
MATCH_METHODS = ("exact", "flann")


class DeprecatedKeyWarning(FutureWarning):
    """An old flat key in a configuration file (shown by default: a :class:`FutureWarning` is
    meant for the users of a program, a :class:`DeprecationWarning` for its developers)."""


class Section:
    """Base of a section: its settings are checked when it is made; errors name
    ``NAME.key``. ``OLD_PREFIX`` + key is the flat name a setting had before, unless
    ``OLD_NAMES`` gives it.

    A new section: a ``@dataclass`` subclass with ``NAME`` and its :func:`setting` fields, one
    entry in :data:`SECTIONS`, one field of :class:`EstimateConfig`, and its keys documented
    under ``NAME:`` in ``configs/estimate.yaml`` (tests check the file against the code). A new
    section had no flat keys: set ``FLAT = False`` (the migration table stays the old file's).
    """

    NAME: ClassVar[str] = ""
    FLAT: ClassVar[bool] = True  # its settings were flat keys before the sections
    OLD_PREFIX: ClassVar[str] = ""
    OLD_NAMES: ClassVar[dict[str, str]] = {}

    def __post_init__(self) -> None:
        check_fields(self, prefix=f"{self.NAME}.")  # mpgpose/pipeline/schema.py


@dataclass
class ReasoningSettings(Section):
    """Forward reasoning (pipeline/estimator.py): fusion order, stopping, reduction."""

    NAME = "reasoning"
    consensus_seed_features: int = setting(24, ge=0)
    consensus_max_candidates: int = setting(256, ge=1)
    min_features: int = setting(8, ge=0)
    stop_mode_weight: float = setting(0.9, ge=0, le=1)
    stop_rot_sd_deg: float = setting(0.5, ge=0)
    stop_trans_sd_m: float = setting(0.001, ge=0)
    prune_mass: float = setting(1e-3, ge=0, lt=1)
    merge_distance: float = setting(0.5, ge=0)
    max_components: int = setting(32, ge=1)


@dataclass
class UniformSettings(Section):
    """Every feature's uniform (wrong-match) component: its translation box (camera frame, m)."""

    NAME = "uniform"
    box_min: list[float] = setting([-1.5, -1.5, 0.1], length=3)
    box_max: list[float] = setting([1.5, 1.5, 3.0], length=3)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not all(lo < hi for lo, hi in zip(self.box_min, self.box_max, strict=True)):
            raise InputError(f"expected box_min < box_max on every axis, got {self.box_min} "
                             f"and {self.box_max}", field="uniform.box_max")  # fmt: skip


@dataclass
class SharedErrorSettings(Section):
    """Errors all features of a frame share: the covariance tempering of each feature and the
    pose error added to the posterior (``diag(tan²(rot/2) I3, trans² I3)``)."""

    NAME = "shared_error"
    OLD_PREFIX = "shared_error_"
    OLD_NAMES = {"covariance_inflation": "covariance_inflation"}
    covariance_inflation: float = setting(1.0, gt=0)
    rot_deg: float = setting(0.2, ge=0)
    trans_m: float = setting(0.0004, ge=0)


@dataclass
class DepthCheckSettings(Section):
    """Depth check of each feature's hypotheses before fusion (sensors/depth_check.py).

    Its truth value is ``enabled`` (``if cfg.depth_check:`` as when it was a flat boolean).
    """

    NAME = "depth_check"
    OLD_PREFIX = "depth_check_"
    OLD_NAMES = {"enabled": "depth_check"}
    enabled: bool = setting(True)
    samples: int = setting(400, ge=1)
    tol_m: float = setting(0.015, gt=0)
    n_eff: float = setting(10.0, ge=0)
    support: float = setting(0.0, ge=0)
    window_px: int = setting(3, ge=0)
    max_incidence_deg: float = setting(75.0, gt=0, le=90)

    def __bool__(self) -> bool:
        return self.enabled


@dataclass
class ShapeSymmetrySettings(Section):
    """Rotational symmetries of a mesh's shape (objects/shape_symmetry.py), used by the depth
    check and by oriented points."""

    NAME = "shape_symmetry"
    OLD_NAMES = {"enabled": "shape_symmetries", "tol_frac": "shape_symmetry_tol_frac"}
    enabled: bool = setting(True)
    tol_frac: float = setting(0.01, gt=0)


@dataclass
class TwinSettings(Section):
    """Twins stay twins (pipeline/twins.py): the posterior's heaviest components get their
    shape twins (exact symmetries beyond models_info's, near-symmetries), weighted by the
    tempered depth likelihood and the SIFT features' density."""

    NAME = "twins"
    FLAT = False
    enabled: bool = setting(True)
    near_tol_frac: float = setting(0.012, gt=0)
    ring_step_deg: float = setting(30.0, gt=0, le=180)
    n_eff: float = setting(10.0, ge=0)
    max_modes: int = setting(4, ge=1)
    min_weight: float = setting(0.01, ge=0, le=1)
    sift: bool = setting(True)


@dataclass
class VerificationSettings(Section):
    """Verification of the fused mode against the depth; retries without its supporters."""

    NAME = "verification"
    OLD_PREFIX = "verify_"
    max_violation: float = setting(0.15, ge=0, le=1)
    attempts: int = setting(2, ge=0)
    n_eff: float = setting(100.0, ge=0)


@dataclass
class AppearanceSettings(Section):
    """Appearance evidence of each mode in verification: guided matching of the taught SIFT
    features at the mode's pose, scored as a likelihood ratio (pipeline/appearance_check.py)."""

    NAME = "appearance"
    FLAT = False
    enabled: bool = setting(True)
    weight: float = setting(0.5, ge=0, le=1)
    size_bins_px: list[float] = setting([2.0, 3.0, 5.0, 8.0], length=4, gt=0)
    # measured: benchmarks/pipeline.py --appearance-rates (30 frames, seed 202, RGB-D depth)
    p_detect: list[float] = setting([0.245, 0.204, 0.133, 0.080], length=4, gt=0, lt=1)
    p_false: list[float] = setting([9.7e-5, 7.5e-5, 1.5e-4, 1.1e-3], length=4, gt=0, lt=1)
    max_desc_dist: float = setting(0.5, gt=0)
    radius_sd: float = setting(2.0, ge=0)
    min_radius_px: float = setting(3.0, ge=0)
    max_radius_px: float = setting(10.0, ge=0)

    def __post_init__(self) -> None:
        super().__post_init__()
        if any(b <= a for a, b in zip(self.size_bins_px[:-1], self.size_bins_px[1:], strict=True)):
            raise InputError(f"expected increasing bin edges, got {self.size_bins_px}",
                             field="appearance.size_bins_px")  # fmt: skip


@dataclass
class TextureSettings(Section):
    """Texture check (pipeline/texture_check.py): the model's texture rendered at candidate
    poses (each heavy mode's turns about the ring axis and its shape twins) and compared with
    the image by gradient ZNCC; a likelihood term that reweights and refines the modes."""

    NAME = "texture"
    FLAT = False
    enabled: bool = setting(True)
    scan_step_deg: float = setting(5.0, gt=0, le=90)
    # measured on generated frames (not data_samples): docs/estimate.md, "Texture check"
    pixels_per_sample: float = setting(200.0, gt=0)
    blur_px: float = setting(1.0, ge=0)
    max_shift_px: int = setting(6, ge=0)
    max_pixels: int = setting(3000, ge=100)
    max_modes: int = setting(3, ge=1)
    min_weight: float = setting(0.01, ge=0, le=1)
    gate_sift_support: int = setting(6, ge=1)
    # LM-O's scanned vertex colours flipped its can end over end (docs/estimate.md)
    vertex_colors: bool = setting(False)


@dataclass
class SiftSettings(Section):
    """SIFT detection and descriptor matching ("sift"; its matches also feed "points")."""

    NAME = "sift"
    OLD_NAMES = {"contrast_threshold": "sift_contrast_threshold"}
    contrast_threshold: float = setting(0.04, ge=0)
    match_ratio: float = setting(0.7, gt=0, le=1)
    match_method: str = setting("exact", choices=MATCH_METHODS)
    flann_trees: int = setting(4, ge=1)
    flann_checks: int = setting(128, ge=1)
    max_features: int = setting(60, ge=1)
    # robustness experiments: replace this fraction of each frame's SIFT matches by wrong ones
    outlier_fraction: float = setting(0.0, ge=0, le=1)
    outlier_seed: int = setting(0, ge=0)


@dataclass
class KeypointSettings(Section):
    """Keypoint sensor model: a matched SIFT keypoint -> a pose mixture (sensors/keypoint.py);
    ``pixel_sd_px`` is also the edges' localization sd."""

    NAME = "keypoints"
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
    split_tolerance: float = setting(1e9, gt=0)  # no splitting: see configs/estimate.yaml


@dataclass
class PointSettings(Section):
    """Point-only features (pipeline/point_source.py; "points")."""

    NAME = "points"
    OLD_PREFIX = "point_"
    rotations: int = setting(60, ge=1)


@dataclass
class EdgeSettings(Section):
    """Edge features (pipeline/edge_source.py; "edges")."""

    NAME = "edges"
    OLD_PREFIX = "edge_"
    min_length_px: float = setting(20.0, ge=0)
    min_length_m: float = setting(0.015, ge=0)
    offset_px: list[int] = setting([3, 8], length=2, ge=1)
    min_crease_deg: float = setting(20.0, ge=0, le=180)
    depth_jump_m: float = setting(0.01, gt=0)
    plane_rms_m: float = setting(0.003, gt=0)
    use_normals: bool = setting(True)
    axis_sd_deg: float = setting(45.0, gt=0)
    axis_sd_min_deg: float = setting(8.0, gt=0)
    dir_sd_min_deg: float = setting(1.5, gt=0)
    along_sd_min_m: float = setting(0.003, gt=0)
    length_tolerance: float = setting(0.15, ge=0)
    p_wrong: float = setting(0.5, ge=0, le=1)
    rank_base: float = setting(0.6, ge=0, le=1)
    max_features: int = setting(20, ge=1)
    split_tolerance: float = setting(1.0, gt=0)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.offset_px[0] > self.offset_px[1]:
            raise InputError(f"expected [first, last] with first <= last, got "
                             f"{self.offset_px}", field="edges.offset_px")  # fmt: skip


@dataclass
class OrientedPointSettings(Section):
    """Oriented surface points from depth (pipeline/oriented_source.py; "oriented_points")."""

    NAME = "oriented_points"
    OLD_PREFIX = "oriented_"
    voxel_frac: float = setting(0.05, gt=0)
    fpfh_radius_frac: float = setting(0.2, gt=0)
    normal_radius_vox: float = setting(1.5, gt=0)
    min_points: int = setting(10, ge=1)
    ppf_angle_deg: float = setting(12.0, gt=0, le=180)
    ppf_alpha_bins: int = setting(30, ge=1)
    ppf_max_per_bin: int = setting(256, ge=1)
    ref_step: int = setting(3, ge=1)
    peaks: int = setting(2, ge=1)
    fpfh_knn: int = setting(0, ge=0)
    support_tol_m: float = setting(0.01, gt=0)
    violation_weight: float = setting(2.0, ge=0)
    refine: int = setting(8, ge=1)
    icp_iterations: int = setting(30, ge=0)
    hypotheses: int = setting(2, ge=1)
    alt_score_frac: float = setting(0.8, ge=0, le=1)
    assoc_tol_m: float = setting(0.01, gt=0)
    assoc_normal_deg: float = setting(45.0, gt=0, le=180)
    point_sd_m: float = setting(0.003, gt=0)
    tangent_sd_frac: float = setting(0.5, gt=0)
    normal_sd_deg: float = setting(20.0, gt=0)
    ring: int = setting(12, ge=1)
    ring_sd_frac: float = setting(0.5, gt=0)
    pairs: int = setting(4, ge=0)
    p_wrong: float = setting(0.25, ge=0, le=1)
    max_features: int = setting(120, ge=1)
    # errors all of an object's oriented points share (one association): docs/realdata.md
    shared_rot_deg: float = setting(0.2, ge=0)
    shared_trans_m: float = setting(0.0015, ge=0)


# section name -> its class, in the order configs/estimate.yaml lists them
SECTIONS: dict[str, type] = {c.NAME: c for c in (
    ReasoningSettings, UniformSettings, SharedErrorSettings, DepthCheckSettings,
    ShapeSymmetrySettings, TwinSettings, VerificationSettings, AppearanceSettings,
    TextureSettings, SiftSettings,
    KeypointSettings,
    PointSettings, EdgeSettings, OrientedPointSettings)}  # fmt: skip

# old flat key -> "section.key" (the migration table of docs/estimate.md, checked by a test)
FLAT_KEYS: dict[str, str] = {
    c.OLD_NAMES.get(k, c.OLD_PREFIX + k): f"{name}.{k}"
    for name, c in SECTIONS.items()
    if c.FLAT
    for k in specs(c)
}


@dataclass(init=False)
class EstimateConfig:
    """Settings of the per-frame estimator (``configs/estimate.yaml`` documents each one).

    Lengths in metres, angles in degrees. Make it with sections, each a section object or a
    mapping of its settings (omitted settings keep their defaults)::

        EstimateConfig(features=["sift", "edges"], edges={"p_wrong": 0.4})

    Old flat keywords (``edge_p_wrong=0.4``) still work for one release, with a
    :class:`DeprecationWarning` each; flat attributes (``cfg.edge_p_wrong``) read and write the
    sections (module docstring).

    Raises
    ------
    InputError
        A wrong type, a value out of range, an unknown key (naming the nearest valid one, in
        its section or another) or one setting given in both spellings.
    """

    # feature sources fused for every object, in this order of preference (see FEATURE_SOURCES),
    # or [auto]: chosen per object and frame (pipeline/source_choice.py)
    features: list[str] = setting(
        [AUTO_FEATURES], choices=(*FEATURE_SOURCE_NAMES, AUTO_FEATURES), nonempty=True,
        unique=True,
    )  # fmt: skip
    reasoning: ReasoningSettings = field(default_factory=ReasoningSettings)
    uniform: UniformSettings = field(default_factory=UniformSettings)
    shared_error: SharedErrorSettings = field(default_factory=SharedErrorSettings)
    depth_check: DepthCheckSettings = field(default_factory=DepthCheckSettings)
    shape_symmetry: ShapeSymmetrySettings = field(default_factory=ShapeSymmetrySettings)
    twins: TwinSettings = field(default_factory=TwinSettings)
    verification: VerificationSettings = field(default_factory=VerificationSettings)
    appearance: AppearanceSettings = field(default_factory=AppearanceSettings)
    texture: TextureSettings = field(default_factory=TextureSettings)
    sift: SiftSettings = field(default_factory=SiftSettings)
    keypoints: KeypointSettings = field(default_factory=KeypointSettings)
    points: PointSettings = field(default_factory=PointSettings)
    edges: EdgeSettings = field(default_factory=EdgeSettings)
    oriented_points: OrientedPointSettings = field(default_factory=OrientedPointSettings)

    def __init__(self, **settings) -> None:
        nested, renamed = nest_flat_keys(settings)
        self._fill(nested, renamed)
        for old, new in renamed.items():
            sec, key = new.split(".")
            warnings.warn(f"EstimateConfig({old}=...) is deprecated: use {sec}={{{key!r}: ...}} "
                          f"({new}); flat keywords go in the next release",
                          DeprecationWarning, stacklevel=2)  # fmt: skip

    def _fill(self, nested: dict, renamed: dict[str, str]) -> None:
        """Set and check every field from ``nested`` (:func:`nest_flat_keys`); an error about a
        setting given by its old flat name names that (and the new one in its message)."""
        try:
            features = nested.get("features", [AUTO_FEATURES])
            # ``features: auto`` written bare is the one-item list (a bare source name is not)
            self.features = [features] if features == AUTO_FEATURES else features
            check_fields(self)  # features; the sections check themselves
            if AUTO_FEATURES in self.features and len(self.features) > 1:
                raise InputError(f"expected auto alone (it chooses the sources) or a list "
                                 f"of sources, got {show(self.features)}",
                                 field="features")  # fmt: skip
            for name, cls in SECTIONS.items():
                value = nested.get(name)
                if not isinstance(value, cls):
                    value = make_section(cls, check_mapping(value, name))
                setattr(self, name, value)
        except InputError as exc:
            old = {v: k for k, v in renamed.items()}.get(exc.field or "")
            if old is None:
                raise
            raise InputError(f"{exc.message} (old flat key, now {exc.field})", field=old) from None

    @classmethod
    def from_yaml(cls, path: str | Path) -> EstimateConfig:
        """Load the estimator's keys of a YAML file (the frame loader's :data:`FRAME_KEYS` are
        skipped); omitted keys keep their defaults. Old flat keys are read with one
        :class:`DeprecatedKeyWarning` each, once the whole file is valid.

        Raises
        ------
        InputError
            One line naming the file, the key, its value and what was expected: an unknown key
            (with the nearest valid one), a wrong type, a value out of range, or one setting
            written both flat and in its section.
        """
        data = read_mapping(path)
        try:
            nested, renamed = nest_flat_keys(
                {k: v for k, v in data.items() if k not in FRAME_KEYS}, also=FRAME_KEYS
            )
            cfg = cls.__new__(cls)
            cfg._fill(nested, renamed)
        except InputError as exc:
            raise exc.with_file(str(path)) from None
        if renamed:
            _warn_flat_keys_in_file(Path(path), renamed)
        return cfg

    def uniform_box(self) -> Box:
        """Translation box of every feature's uniform (wrong-match) component (camera frame)."""
        u = self.uniform
        return Box(np.asarray(u.box_min, float), np.asarray(u.box_max, float))

    def to_dict(self) -> dict:
        """Plain nested settings (``{"features": [...], "edges": {...}, ...}``)."""
        return asdict(self)


def make_section(cls, values: dict):
    """The section ``cls`` from a mapping of its settings (unknown keys named, with the nearest
    valid one in this section or in another)."""
    allowed = specs(cls)
    for key in values:
        if key not in allowed:
            raise _unknown_in_section(key, cls.NAME)
    return cls(**values)


def _unknown_in_section(key, section: str) -> InputError:
    if not isinstance(key, str):
        return InputError(f"a setting name must be a string, got {show(key)}",
                          field=f"{section}.{key}")  # fmt: skip
    own, others = {}, {}  # candidate name -> suggestion: this section's plain keys first
    for sec, cls in SECTIONS.items():
        for name in specs(cls):
            if sec == section:
                own[name] = name
            else:
                others.setdefault(name, f"{sec}.{name}")
    for old, new in FLAT_KEYS.items():
        sec, name = new.split(".")
        (own if sec == section else others)[old] = name if sec == section else new
    # a key that is exactly another (or an old) name is surely meant there
    hint = own.get(key) or others.get(key) or nearest_key(key, own) or nearest_key(key, others)
    text = f"; did you mean {hint!r}?" if hint else "; valid keys: see configs/estimate.yaml"
    return InputError(f"unknown setting{text}", field=f"{section}.{key}")


def nest_flat_keys(data: dict, also: tuple[str, ...] = ()) -> tuple[dict, dict[str, str]]:
    """``data`` (top-level settings) with every old flat key moved into its section.

    Parameters
    ----------
    data
        ``features``, section names (a mapping or a section object each) and old flat keys.
    also
        Other top-level keys the file may hold (the frame loader's), named as suggestions.

    Returns
    -------
    nested, renamed
        ``{"features": ..., section: {key: value} or a section object}`` and ``{old flat key:
        "section.key"}`` for the flat keys found, in the order given.

    Raises
    ------
    InputError
        An unknown top-level key (with the nearest valid name), a section that is not a
        mapping, or a setting given both flat and in its section.
    """
    nested: dict = {}
    flat = []
    for key, value in data.items():
        is_flag = key == "depth_check" and not isinstance(value, dict | DepthCheckSettings | None)
        if key in SECTIONS and not is_flag:  # (depth_check: true is the old flat boolean)
            nested[key] = value if isinstance(value, SECTIONS[key]) else dict(
                check_mapping(value, key))  # fmt: skip
        elif key == "features":
            nested[key] = value
        elif key in FLAT_KEYS:
            flat.append(key)
        else:
            raise _unknown_top_level(key, also)
    renamed = {}
    for old in flat:
        new = FLAT_KEYS[old]
        sec, key = new.split(".")
        section = nested.setdefault(sec, {})
        if not isinstance(section, dict) or key in section:
            raise InputError(f"given twice, as {old!r} (old flat key) and in {sec}: keep "
                             f"{new!r} only", field=new)  # fmt: skip
        section[key] = data[old]
        renamed[old] = new
    return nested, renamed


def _unknown_top_level(key, also: tuple[str, ...]) -> InputError:
    if not isinstance(key, str):
        return InputError(f"a setting name must be a string, got {show(key)}", field=str(key))
    dotted = [f"{sec}.{name}" for sec, cls in SECTIONS.items() for name in specs(cls)]
    short = {d.split(".")[1]: d for d in reversed(dotted)}  # a shared name: its first section
    if key in dotted:  # "edges.p_wrong: 0.4" written as one key
        sec, name = key.split(".")
        return InputError(f"write it inside its section: {sec}: {{{name}: ...}}", field=key)
    top = {k: k for k in ("features", *SECTIONS, *also)}
    hint = nearest_key(key, {**top, **FLAT_KEYS}) or nearest_key(key, short)
    text = f"; did you mean {hint!r}?" if hint else "; valid keys: see configs/estimate.yaml"
    return InputError(f"unknown setting{text}", field=key)


def _warn_flat_keys_in_file(path: Path, renamed: dict[str, str]) -> None:
    """One :class:`DeprecatedKeyWarning` line per old flat key of the file ``path``.

    The warning is placed in the file itself (line 0: Python's warning display then prints no
    source line, so each stays one line; the key's own line is in the message).
    """
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError):
        text = ""
    lines = {}
    for i, line in enumerate(text.splitlines(), 1):
        m = re.match(r"^(['\"]?)(\w+)\1\s*:", line)
        if m and m.group(2) in renamed:
            lines.setdefault(m.group(2), i)
    for old, new in renamed.items():
        where = f" (line {lines[old]})" if old in lines else ""
        warnings.warn_explicit(
            f"old flat key {old!r}{where} is now {new!r} (flat keys are read until the next "
            "release; docs/estimate.md)",
            DeprecatedKeyWarning, filename=str(path), lineno=0)  # fmt: skip


def _flat_property(old: str, new: str) -> property:
    sec, key = new.split(".")

    def get(self):
        return getattr(getattr(self, sec), key)

    def put(self, value) -> None:
        setattr(getattr(self, sec), key, value)

    return property(get, put, doc=f"Old flat name of ``{new}`` (module docstring).")


for _old, _new in FLAT_KEYS.items():
    if not hasattr(EstimateConfig, _old) and _old not in EstimateConfig.__dataclass_fields__:
        setattr(EstimateConfig, _old, _flat_property(_old, _new))  # depth_check: the section
