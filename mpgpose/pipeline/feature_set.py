"""What a feature source hands to forward reasoning: per-feature object-pose mixtures.

A *feature source* turns the evidence of one frame into object-pose mixtures for one object
(SIFT keypoints: :mod:`mpgpose.pipeline.sift_source`). Each source module offers

``prepare(frame, cfg) -> shared``
    work done once per frame and shared by every object (e.g. keypoint detection); its
    ``seconds`` attribute (if any) is the time it took;
``features(frame, model, cfg, shared, region) -> FeatureSet``
    the mixtures of one object, ``region`` the object's evidence mask ``(H,W) bool`` or None.

:data:`mpgpose.pipeline.estimator.FEATURE_SOURCES` maps the names in the config's
``features`` list to these modules.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# kind codes of the matches file (docs/outputs.md)
KIND_SIFT, KIND_EDGE, KIND_ORIENTED_POINT, KIND_POINT = 0, 1, 2, 3


@dataclass
class FeatureSet:
    """Per-feature object-pose mixtures of one object from one source.

    Attributes
    ----------
    mixtures : list of MPG
        ``T_cam_obj`` mixture of each feature (camera frame), each with its uniform component.
    labels : list of str
        A label per feature for the trace, e.g. ``"sift:123"`` (taught feature index).
    rank : (n,) float
        Fusion order key, lower first: how distinctive the match is (a ratio-test value in
        ``[0, 1]``, or a source's own equivalent on the same scale).
    matches : dict
        ``uv (n,2)`` px, ``p_obj (n,3)`` model points, ``p_cam (n,3)`` camera points (m),
        ``kind (n,)`` (:data:`KIND_SIFT` ...), for the baselines of ``mpgpose evaluate``.
    """

    mixtures: list
    labels: list
    rank: np.ndarray
    matches: dict = field(default_factory=dict)

    @classmethod
    def empty(cls) -> FeatureSet:
        return cls([], [], np.zeros(0), empty_matches())

    def __len__(self) -> int:
        return len(self.mixtures)


def empty_matches() -> dict:
    """A matches dict with no rows."""
    return {"uv": np.zeros((0, 2)), "p_obj": np.zeros((0, 3)), "p_cam": np.zeros((0, 3)),
            "kind": np.zeros(0, int)}  # fmt: skip


def combine(sets: list[FeatureSet]) -> FeatureSet:
    """All features of several sources in one set, ordered by ``rank`` (stable)."""
    sets = [s for s in sets if len(s)]
    if not sets:
        return FeatureSet.empty()
    rank = np.concatenate([s.rank for s in sets])
    order = np.argsort(rank, kind="stable")
    mixtures = [m for s in sets for m in s.mixtures]
    labels = [lab for s in sets for lab in s.labels]
    matches = {k: np.concatenate([s.matches[k] for s in sets]) for k in empty_matches()}
    return FeatureSet(
        [mixtures[i] for i in order], [labels[i] for i in order], rank[order],
        {k: v[order] for k, v in matches.items()},
    )  # fmt: skip
