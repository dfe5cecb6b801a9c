"""Edge feature source: 3-D line segments of the frame -> mixtures over the model's edges.

For each object of a frame:

1. line segments of the frame (LSD, once per frame, :func:`prepare`), lifted to 3-D with the
   depth beside them and kept only on real 3-D edges (:mod:`mpgpose.perception.edges`);
2. those whose image midpoint lies inside the object's region and whose 3-D length is at least
   ``edges.min_length_m``, longest first, at most ``edges.max_features``;
3. each matched to every model edge (``model.edges``, taught) it may be: every edge at least as
   long as the visible segment (up to ``edges.length_tolerance``), both senses of its direction,
   and for a silhouette either adjacent face as the visible one
   (:func:`mpgpose.sensors.edge.edge_hypotheses`) -> one object-pose mixture per segment
   (:func:`mpgpose.sensors.edge.edge_pose_mixtures`) with a uniform component of weight
   ``edges.p_wrong``.

``rank`` (fusion order, on the ratio-test scale ``[0, 1]``, lower first):
``edge_rank_base + (1 − edge_rank_base)(1 − ℓ / L_max)`` with ``ℓ`` the visible length and
``L_max`` the longest model edge: long segments (few candidates, little slack along the edge)
first. Matches: ``uv`` the image midpoint, ``p_cam`` the 3-D midpoint, ``p_obj`` NaN (the
model point is ambiguous, so the point-correspondence baselines ignore edges), kind
:data:`~mpgpose.pipeline.feature_set.KIND_EDGE`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..perception.edges import Segments3D, detect_segments, lift_segments
from ..sensors.edge import edge_hypotheses, edge_pose_mixtures
from .config import EstimateConfig
from .feature_set import KIND_EDGE, FeatureSet
from .source_common import in_region, widen
from .types import Frame


@dataclass
class FrameEdges:
    """The frame's 3-D segments and the ``seconds`` their detection and lifting took."""

    segments: Segments3D
    n_detected: int
    seconds: float


def detect_edges(frame: Frame, cfg: EstimateConfig) -> FrameEdges:
    """LSD segments of the frame lifted to 3-D (:mod:`mpgpose.perception.edges`)."""
    ec = cfg.edges
    t0 = time.perf_counter()
    seg = detect_segments(frame.rgb, ec.min_length_px)
    s3 = lift_segments(
        seg, frame.depth, frame.depth_sd, frame.K,
        offset_px=(int(ec.offset_px[0]), int(ec.offset_px[1])),
        max_plane_rms_m=ec.plane_rms_m, min_crease_deg=ec.min_crease_deg,
        depth_jump_m=ec.depth_jump_m, pixel_sd_px=cfg.keypoints.pixel_sd_px,
        axis_sd_min_deg=ec.axis_sd_min_deg, dir_sd_min_deg=ec.dir_sd_min_deg,
    )  # fmt: skip
    return FrameEdges(s3, len(seg), time.perf_counter() - t0)


def prepare(frame: Frame, cfg: EstimateConfig) -> FrameEdges:
    """The frame's 3-D segments, shared by every object (:func:`detect_edges`)."""
    return detect_edges(frame, cfg)


def features(
    frame: Frame, model, cfg: EstimateConfig, shared: FrameEdges, region: np.ndarray | None
) -> FeatureSet:
    """Object-pose mixtures of the 3-D segments of ``frame`` for ``model`` (module docstring)."""
    ec = cfg.edges
    edges = model.edges
    s3 = shared.segments
    if edges is None or not len(edges) or not len(s3):
        return FeatureSet.empty()
    uv_mid = 0.5 * (s3.uv0 + s3.uv1)
    sel = in_region(uv_mid, region)
    sel = sel[s3.length[sel] >= ec.min_length_m]
    sel = sel[np.argsort(-s3.length[sel], kind="stable")][: ec.max_features]
    if not len(sel):
        return FeatureSet.empty()
    s = s3.subset(sel)
    n = len(s)
    length = s.length
    if ec.use_normals:
        ref, axis_sd, n_faces, side = s.ref, s.axis_sd, s.n_faces, s.side
    else:  # rotation about the axis: the edge faces the camera, sd edge_axis_sd_deg
        view = -s.mid / np.linalg.norm(s.mid, axis=1, keepdims=True)
        ref, axis_sd = view, np.full(n, np.deg2rad(ec.axis_sd_deg))
        n_faces, side = np.zeros(n, int), np.zeros((n, 3))
    hyp = edge_hypotheses(
        length, n_faces, edges.p0, edges.p1, edges.normal_a, edges.normal_b,
        length_tolerance=ec.length_tolerance,
    )  # fmt: skip
    box = cfg.uniform_box()
    infl = cfg.shared_error.covariance_inflation
    mixtures = edge_pose_mixtures(
        s.mid, infl * s.cov_mid, s.direction, widen(s.dir_sd, infl), ref, widen(axis_sd, infl),
        length, hyp,
        np.full(n, ec.p_wrong), box, side_cam=side,
        along_sd_min_m=ec.along_sd_min_m, split_tolerance=ec.split_tolerance,
    )  # fmt: skip
    keep = np.array([len(m) > 0 for m in mixtures], bool)  # no compatible model edge: no feature
    idx = np.nonzero(keep)[0]
    base = ec.rank_base
    rank = base + (1.0 - base) * (1.0 - np.minimum(1.0, length / float(edges.lengths.max())))
    matches = {"uv": uv_mid[sel][idx], "p_obj": np.full((len(idx), 3), np.nan),
               "p_cam": s.mid[idx], "kind": np.full(len(idx), KIND_EDGE)}  # fmt: skip
    labels = [f"edge:{int(s.index[i])}" for i in idx]
    return FeatureSet([mixtures[i] for i in idx], labels, np.clip(rank[idx], 0.0, 1.0), matches)
