"""Helpers shared by the feature sources: region masks, sd inflation, symmetric hypotheses.

Each source (:mod:`mpgpose.pipeline.sift_source`, ``edge_source``, ``point_source``, ...) takes
these from here, never from another source.
"""

from __future__ import annotations

import numpy as np


def group_members(groups: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All members of the groups of ``idx``: ``(owner (H,), member (H,))``, members ascending.

    ``owner[h]`` is the position in ``idx`` whose group member ``member[h]`` is.
    """
    by_group = np.argsort(groups, kind="stable")
    starts = np.searchsorted(groups[by_group], groups[idx])
    counts = np.bincount(groups)[groups[idx]]
    owner = np.repeat(np.arange(len(idx)), counts)
    offset = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    return owner, by_group[np.repeat(starts, counts) + offset]


def in_region(xy: np.ndarray, region: np.ndarray | None) -> np.ndarray:
    """Indices of the pixels ``xy (n,2)`` inside ``region`` (all of them when None)."""
    sel = np.arange(len(xy))
    if region is None or not len(sel):
        return sel
    u = np.clip(np.rint(xy[:, 0]).astype(int), 0, region.shape[1] - 1)
    v = np.clip(np.rint(xy[:, 1]).astype(int), 0, region.shape[0] - 1)
    return sel[region[v, u]]


def widen(sd: np.ndarray, inflation: float) -> np.ndarray:
    """Angle sd whose Gibbs variance ``tan²(sd/2)`` is ``inflation`` times larger."""
    return 2.0 * np.arctan(np.sqrt(inflation) * np.tan(0.5 * sd))


def symmetric_hypotheses(model, taught: np.ndarray):
    """Taught hypotheses of matched features: every symmetric copy of each one.

    With discrete symmetries ``S`` in the model's ``models_info`` (``T_obj_obj``), the copies
    of taught feature ``(p, n, r)`` are ``(S p, R_S n, R_S r)`` for the identity and each ``S``:
    a view that cannot tell the symmetric poses apart keeps one mode per symmetric pose.
    Otherwise the taught symmetry groups (``sym_group``) give the copies.

    Returns
    -------
    hyp_feature (H,), p (H,3), n (H,3), r (H,3)
        Owner (position in ``taught``) and object-frame position, normal, reference direction.
    """
    feats = model.features
    syms = [np.asarray(S, float) for S in (model.info.symmetries_discrete or [])]
    if not syms:
        hyp_f, hyp_t = group_members(feats.sym_group, taught)
        return hyp_f, feats.positions[hyp_t], feats.normals[hyp_t], feats.ref_dirs[hyp_t]
    T = np.stack([np.eye(4)] + syms)  # (G,4,4)
    G, n = len(T), len(taught)
    R, t = T[:, :3, :3], T[:, :3, 3]
    p = np.einsum("gij,nj->ngi", R, feats.positions[taught]) + t[None]
    nn = np.einsum("gij,nj->ngi", R, feats.normals[taught])
    r = np.einsum("gij,nj->ngi", R, feats.ref_dirs[taught])
    return np.repeat(np.arange(n), G), p.reshape(-1, 3), nn.reshape(-1, 3), r.reshape(-1, 3)
