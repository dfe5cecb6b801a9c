"""``features: auto``: which feature sources one object's evidence comes from, per frame.

The rule (docs/estimate.md, "`features: auto`"), for one object in one frame:

1. **SIFT** when the model has taught descriptors (``model.features`` non-empty): texture, where
   the object has it, tells apart the poses its shape cannot (a box turned 180°, a can about
   its axis), and SIFT is cheap (the frame's keypoints are detected once for all objects).
2. **Oriented points** (depth only) when the SIFT evidence is weak, that is fewer than
   :data:`MIN_SIFT_MATCHES` SIFT matches of the object in its region (no descriptors: zero
   matches), and

   * the frame has depth there: at least :data:`MIN_DEPTH_FRACTION` of the region's pixels
     with a finite depth (RGB-D, or stereo depth), and
   * the object has a region (``--gt-boxes``, ``--detections``, masks): without one, the
     oriented-point search runs over the whole image (reported at about 120 s a frame on
     data_samples/can_rgbd instead of a few seconds) and its hypotheses are those of every
     surface in view, so auto skips it and says so (list ``oriented_points`` explicitly to
     run it anyway).

   With SIFT matches below the threshold, both sources' features are fused in one posterior
   (the few matches keep their say where they are right; the depth check and the verification
   weigh them against the depth where they are not).
3. **Edges** and bare **points** are never chosen by auto: measured on data_samples/
   saltbox_rgbd, edges added to SIFT change the median errors by at most 0.1 mm at about twice
   the time, and alone they reach MSSD recall 0.50 on its GT boxes; points repeat SIFT's
   matches (docs/estimate.md). List them explicitly to use them.

The choice and its reason are returned as a :class:`SourceChoice` and recorded in each
object's ``mixture.json`` meta (``sources``).

Why :data:`MIN_SIFT_MATCHES` = 3: measured with GT boxes over 118 (object, frame) instances
of five sets (the 100 generated frames of ``benchmarks/pipeline.py``, data_samples saltbox_rgbd,
saltbox_stereo and can_rgbd, LM-O scene 2 image 3; docs/estimate.md gives the table), SIFT
alone was right (MSSD <= 0.1 d) on all 94 instances with 3 or more matches in the region, on 7
of 11 with 1-2 and on none of 13 with 0. Adding oriented points where SIFT had 3-7 matches
changed no result (15 of 15 right either way; one GT fewer inside the 90 % region) at
10-20 times the time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .types import Frame

AUTO = "auto"
# the sources the rule may choose (each prepared once per frame under ``features: auto``)
AUTO_CANDIDATES = ("sift", "oriented_points")
# fewer SIFT matches of an object in its region than this: the SIFT evidence is weak (measured,
# module docstring)
MIN_SIFT_MATCHES = 3
# the region has depth when at least this fraction of its pixels has a finite depth
MIN_DEPTH_FRACTION = 0.05


@dataclass
class SourceChoice:
    """The sources chosen for one object in one frame and why.

    Attributes
    ----------
    sources : list of str
        Names (:data:`~mpgpose.pipeline.config.FEATURE_SOURCE_NAMES`) in the order they ran.
    reasons : dict
        ``name -> reason`` for each source considered (chosen or not), in words.
    n_sift : int or None
        SIFT matches of the object in its region (None: SIFT not run).
    rule : str
        ``"auto"`` or ``"listed"`` (the config's explicit ``features`` list).
    """

    sources: list = field(default_factory=list)
    reasons: dict = field(default_factory=dict)
    n_sift: int | None = None
    rule: str = AUTO

    def as_meta(self) -> dict:
        """Plain JSON for the object's meta."""
        return {"rule": self.rule, "chosen": list(self.sources), "reasons": dict(self.reasons),
                "n_sift": self.n_sift}  # fmt: skip


def is_auto(features: list) -> bool:
    """Whether a config's ``features`` asks for the automatic choice."""
    return list(features) == [AUTO]


def has_descriptors(model) -> bool:
    """Whether ``model`` has taught SIFT descriptors."""
    feats = getattr(model, "features", None)
    desc = getattr(feats, "descriptors", None)
    return desc is not None and len(desc) > 0


def depth_fraction(frame: Frame, region: np.ndarray | None) -> float:
    """Fraction of the region's pixels (the whole image when None) with a finite depth."""
    d = frame.depth
    if d is None:
        return 0.0
    valid = np.isfinite(d) & (d > 0)
    if region is not None:
        n = int(np.count_nonzero(region))
        return float(np.count_nonzero(valid & region)) / n if n else 0.0
    return float(np.mean(valid)) if valid.size else 0.0


def first_sources(model) -> SourceChoice:
    """Step 1 of the rule: SIFT when the model has taught descriptors."""
    choice = SourceChoice()
    if has_descriptors(model):
        choice.sources.append("sift")
        choice.reasons["sift"] = f"taught descriptors ({len(model.features.descriptors)})"
    else:
        choice.reasons["sift"] = "skipped: the model has no taught descriptors"
    return choice


def add_depth_source(choice: SourceChoice, frame: Frame, region: np.ndarray | None,
                     n_sift: int) -> bool:  # fmt: skip
    """Step 2 of the rule: whether to add oriented points after ``n_sift`` SIFT matches (0 when
    SIFT did not run); ``choice`` is updated (sources, reasons, n_sift)."""
    if "sift" in choice.sources:
        choice.n_sift = int(n_sift)
        choice.reasons["sift"] += f", {n_sift} matches in the region"
    if "sift" in choice.sources and n_sift >= MIN_SIFT_MATCHES:
        choice.reasons["oriented_points"] = (f"skipped: SIFT evidence suffices ({n_sift} >= "
                                             f"{MIN_SIFT_MATCHES} matches)")  # fmt: skip
        return False
    weak = (f"SIFT evidence weak ({n_sift} < {MIN_SIFT_MATCHES} matches)"
            if "sift" in choice.sources else "no SIFT")  # fmt: skip
    if region is None:
        choice.reasons["oriented_points"] = (
            f"skipped although {weak}: no region (--gt-boxes / --detections); over the whole "
            "image the search is unbounded in cost (list oriented_points to run it anyway)"
        )
        return False
    frac = depth_fraction(frame, region)
    if frac < MIN_DEPTH_FRACTION:
        choice.reasons["oriented_points"] = (f"skipped although {weak}: {frac:.0%} of the "
                                             "region has depth")  # fmt: skip
        return False
    choice.sources.append("oriented_points")
    choice.reasons["oriented_points"] = f"{weak}; {frac:.0%} of the region has depth"
    return True


def listed(features: list) -> SourceChoice:
    """The choice of an explicit ``features`` list: every listed source, as given."""
    return SourceChoice(list(features), {n: "listed in the config" for n in features},
                        None, "listed")  # fmt: skip
