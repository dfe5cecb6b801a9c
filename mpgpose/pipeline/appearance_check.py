"""Appearance evidence at each mode of a posterior: guided matching as a likelihood ratio.

The depth check (:mod:`mpgpose.sensors.depth_check`) tells whether a pose fits the measured
surface; it cannot tell apart a box lying flat on a background plane (consistent, but wrong)
from the half-occluded real one. What can is appearance: at the right pose the taught texture
is where the pose puts it. For each component (mode) of a fused posterior:

1. every taught SIFT feature is predicted at the mode's mean pose and flagged *expected* when
   it should be seen (in the image, facing the camera inside its view cone, at least
   ``size_bins_px[0]`` px across, not hidden behind the measured depth:
   :func:`~mpgpose.perception.guided_matching.predict_features`);
2. each expected feature is looked for near its predicted pixel (radius ``radius_sd`` times the
   mode's projected pixel sd, clipped to ``[min_radius_px, max_radius_px]``; RootSIFT distance
   ≤ ``max_desc_dist``; among the frame's SIFT keypoints, those the SIFT source detected:
   :func:`~mpgpose.perception.guided_matching.guided_match`);
3. the mode's log likelihood ratio "object here" against "what is there is clutter" is, with
   ``p_d`` the chance an expected feature is matched at the true pose and ``p_fa`` the chance
   it is matched at a wrong one (both per predicted-diameter bin ``size_bins_px``, measured on
   generated frames: ``benchmarks/pipeline.py --appearance-rates``)::

       L = weight · Σ_expected [ matched · log(p_d / p_fa)
                                 + (1 − matched) · log((1 − p_d) / (1 − p_fa)) ]

   A missing feature is evidence too (negative): a pose that predicts many large, visible
   features of which none is seen loses against one whose features are hidden or matched.
   ``weight`` (≤ 1) tempers the sum: neighbouring features are not independent (one blurred
   patch loses several).

Modes that put the features within ``min_radius_px`` of each other (median over the
features) cannot be told apart by looking there: each gets the best ratio of its group
(:func:`indistinguishable`), so guided matching chooses between views, not between near
copies of one. Only the *differences* between modes are used: the factor added to each
component's log weight is ``L_k − max_j L_j``. The uniform (all matches wrong) component has
no pose to predict features at, so its appearance likelihood is unknown; taking the best mode
as the reference leaves the mass of the best mode against the uniform as the depth check and
the fusion made it, and a posterior with one mode unchanged (the check then costs nothing).
"""

from __future__ import annotations

import time

import numpy as np

from ..geometry.camera import project
from ..geometry.quaternion import matrix_to_quat, quat_to_matrix
from ..objects.model import model_cached
from ..perception.guided_matching import guided_match, predict_features
from ..perception.sift import detect_sift, root_sift
from ..sensors.depth_check import component_poses
from .config import EstimateConfig
from .types import Frame


def projected_sd_px(
    tangent: np.ndarray, mean: np.ndarray, cov: np.ndarray, positions: np.ndarray,
    K: np.ndarray, step: float = 1e-5,
) -> np.ndarray:  # fmt: skip
    """Pixel sd ``(M, N)`` of each feature's projection under each component's pose spread.

    First order: ``J = ∂uv/∂y (M, N, 2, 6)`` by forward differences in the component's chart
    (6-D ``y = [x; t]``, :mod:`mpgpose.geometry.chart`), ``Σ_uv = J Σ Jᵀ``; the sd is the square
    root of its largest eigenvalue (the long axis of the 1-sd ellipse).
    """
    M = len(mean)
    ys = np.repeat(mean[None], 7, axis=0)  # (7, M, 6): the mean, then one step per coordinate
    ys[np.arange(1, 7), :, np.arange(6)] += step
    R, t = component_poses(np.tile(tangent, (7, 1)), ys.reshape(-1, 6))
    p = np.einsum("kij,nj->kni", R, positions) + t[:, None, :]
    p[..., 2] = np.maximum(p[..., 2], 1e-6)
    uv = project(K, p).reshape(7, M, -1, 2)  # the one camera model (skew included)
    J = np.moveaxis((uv[1:] - uv[0]) / step, 0, -1)  # (M, N, 2, 6)
    S = J @ cov[:, None] @ np.swapaxes(J, -1, -2)  # (M, N, 2, 2) (a 3-operand einsum was slow)
    a, b, c = S[..., 0, 0], S[..., 1, 1], S[..., 0, 1]
    lam = 0.5 * (a + b) + np.sqrt(0.25 * (a - b) ** 2 + c**2)
    return np.sqrt(np.maximum(lam, 0.0))


def indistinguishable(uv: np.ndarray, resolution_px: float) -> np.ndarray:
    """``(M, M)`` bool: modes linked by a chain of modes whose predicted pixels ``uv (M, N, 2)``
    lie, in the median over the features, within ``resolution_px`` of each other (every mode
    with itself). At most ~256 evenly spaced features are compared: (M, M, N) pairs of pixels
    for thousands of features would cost more than the matching, for the same median."""
    if uv.shape[1] == 0:  # no features: nothing links two modes
        return np.eye(len(uv), dtype=bool)
    sub = uv[:, :: max(1, uv.shape[1] // 256)]
    d = np.linalg.norm(sub[:, None] - sub[None, :], axis=-1)  # (M, M, n); NaN behind the camera
    near = np.median(np.where(np.isfinite(d), d, np.inf), axis=-1) <= resolution_px
    near |= np.eye(len(uv), dtype=bool)
    for _ in range(max(1, int(np.ceil(np.log2(max(len(uv), 2)))))):  # transitive closure
        near = near | ((near.astype(np.int64) @ near.astype(np.int64)) > 0)
    return near


def bin_log_ratios(p_detect, p_false) -> tuple[np.ndarray, np.ndarray]:
    """Per size bin: log LR of a matched ``log(p_d/p_fa)`` and of a missed expected feature
    ``log((1-p_d)/(1-p_fa))``."""
    pd, pf = np.asarray(p_detect, float), np.asarray(p_false, float)
    return np.log(pd / pf), np.log((1 - pd) / (1 - pf))


class AppearanceCheck:
    """Guided-matching evidence of the modes of one object's posterior in one frame.

    ``keypoints``: the frame's SIFT keypoints (``.xy (Q,2)``, ``.desc (Q,128)``) as the SIFT
    source detected them (:func:`~mpgpose.pipeline.sift_matches.detect_keypoints`); without
    them (no SIFT source configured) they are detected here, once, when a posterior with more
    than one mode asks (:meth:`log_factor`). Their diameters are not kept by the shared
    detection, so guided matching has no size test (``p_d`` / ``p_fa`` are measured so too).
    """

    def __init__(self, frame: Frame, model, cfg: EstimateConfig, keypoints=None):
        self.frame, self.feats, self.cfg, self.model = frame, model.features, cfg, model
        self._given = keypoints
        self._kp = None
        self._taught = None
        self.seconds = 0.0
        self.last: dict = {}

    def _keypoints(self):
        if self._kp is None:
            if self._given is None:
                ct = self.cfg.sift.contrast_threshold  # the SIFT source's detector settings
                kp, desc = detect_sift(self.frame.rgb, contrast_threshold=ct)
                xy = kp.xy
            else:
                xy, desc = self._given.xy, self._given.desc
            self._kp = (xy, root_sift(desc))
            # the taught side once per model (every frame reuses it)
            self._taught = model_cached(self.model, "_appearance_root_sift", None,
                                        lambda: root_sift(self.feats.descriptors))  # fmt: skip
        return self._kp

    def counts(
        self, tangent: np.ndarray, mean: np.ndarray, cov: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Expected and matched features per mode and size bin, ``(M, B)`` each, and the
        predicted pixels ``(M, N, 2)`` of all taught features."""
        a, f = self.cfg.appearance, self.feats
        xy, desc = self._keypoints()
        R, t = component_poses(tangent, mean)
        pred = predict_features(R, t, f.positions, f.normals, f.scales, f.view_cone_deg,
                                self.frame.K, self.frame.depth, self.cfg.depth_check.tol_m,
                                a.size_bins_px[0])  # fmt: skip
        m_idx, n_idx = np.nonzero(pred.expected)
        used = np.unique(n_idx)  # only the features some mode expects: the sd is the hot spot
        sd = projected_sd_px(tangent, mean, cov, f.positions[used], self.frame.K)
        sd = sd[m_idx, np.searchsorted(used, n_idx)]
        radius = np.clip(a.radius_sd * sd, a.min_radius_px, a.max_radius_px)
        matched, _ = guided_match(pred.uv[m_idx, n_idx], radius, None, self._taught[n_idx],
                                  xy, None, desc, a.max_desc_dist)  # fmt: skip
        b = np.searchsorted(np.asarray(a.size_bins_px, float), pred.size_px[m_idx, n_idx],
                            side="right") - 1  # fmt: skip
        B = len(a.size_bins_px)
        expected = np.zeros((len(mean), B))
        hits = np.zeros((len(mean), B))
        np.add.at(expected, (m_idx, b), 1.0)
        np.add.at(hits, (m_idx, b), matched.astype(float))
        return expected, hits, pred.uv

    def log_factor(self, tangent: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
        """``(M,)`` term added to each component's log weight (module docstring): tempered log
        likelihood ratio minus the largest one; zeros for fewer than two components or a model
        without taught features (``model.features`` empty or ``None``, as for a mesh-only model)."""
        M = len(mean)
        a = self.cfg.appearance
        if M < 2 or not a.enabled or a.weight == 0 or self.feats is None or not len(self.feats):
            return np.zeros(M)  # nothing to compare, or nothing taught to look for
        t0 = time.perf_counter()
        expected, hits, uv = self.counts(tangent, mean, cov)
        lr_hit, lr_miss = bin_log_ratios(a.p_detect, a.p_false)
        llr = a.weight * (hits @ lr_hit + (expected - hits) @ lr_miss)
        # modes that put the features within the least search radius of each other cannot be
        # told apart by looking there (a feature at the edge of the radius would decide): each
        # gets the best ratio of its group, so guided matching chooses only between views
        same = indistinguishable(uv, a.min_radius_px)
        llr = np.where(same, llr[None, :], -np.inf).max(axis=1)
        self.seconds += time.perf_counter() - t0
        self.last = {"expected": expected.sum(1).tolist(), "matched": hits.sum(1).tolist(),
                     "log_lr": llr.tolist()}  # fmt: skip
        return llr - llr.max()


def _random_rotations(n: int, rng: np.random.Generator, min_deg: float) -> np.ndarray:
    """``(n, 3, 3)`` rotations about uniform axes by angles uniform in ``[min_deg, 180]``."""
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    ang = np.deg2rad(rng.uniform(min_deg, 180.0, n))
    q = np.concatenate([np.cos(ang / 2)[:, None], np.sin(ang / 2)[:, None] * axis], axis=1)
    return quat_to_matrix(q)


def wrong_poses(
    R_cam_obj: np.ndarray, t_cam_obj: np.ndarray, n: int, rng: np.random.Generator,
    shift_m: tuple[float, float] = (0.05, 0.25), min_turn_deg: float = 20.0,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """``n`` poses away from the true one: turned by ≥ ``min_turn_deg`` about a random axis
    and moved sideways by ``shift_m`` (m, range) in a random direction, the depth scaled by
    0.8-1.3 (camera frame). Where the wrong modes of real posteriors sit: on clutter beside
    the object, nearer or farther."""
    Rw = _random_rotations(n, rng, min_turn_deg) @ R_cam_obj
    phi = rng.uniform(0, 2 * np.pi, n)
    r = rng.uniform(*shift_m, n)
    t = np.tile(t_cam_obj, (n, 1))
    t[:, 0] += r * np.cos(phi)
    t[:, 1] += r * np.sin(phi)
    t *= rng.uniform(0.8, 1.3, n)[:, None]
    return Rw, t


def measure_rates(
    frames: list, model, cfg: EstimateConfig, rng: np.random.Generator, n_wrong: int = 8
) -> dict:
    """Detection and false-alarm rates of guided matching per size bin, from frames with GT.

    ``frames``: ``(Frame, R_cam_obj (3,3), t_cam_obj (3,))`` triples. At the true pose (a
    sharp one: the search radius is ``min_radius_px``) the matched fraction of the expected
    features is ``p_d``; at ``n_wrong`` :func:`wrong_poses` per frame it is ``p_fa`` (both as
    ``(matched + 1) / (expected + 2)``).
    Returns per bin ``expected_true, matched_true, p_detect, expected_wrong, matched_wrong,
    p_false`` (lists).
    """
    B = len(cfg.appearance.size_bins_px)
    acc = np.zeros((4, B))
    for frame, R, t in frames:
        chk = AppearanceCheck(frame, model, cfg)
        Rw, tw = wrong_poses(R, t, n_wrong, rng)
        Rs, ts = np.concatenate([R[None], Rw]), np.concatenate([t[None], tw])
        q = matrix_to_quat(Rs)
        mean = np.concatenate([np.zeros((len(ts), 3)), ts], axis=1)
        expected, hits, _ = chk.counts(q, mean, np.zeros((len(ts), 6, 6)))
        acc += np.stack([expected[0], hits[0], expected[1:].sum(0), hits[1:].sum(0)])
    # (m + 1) / (n + 2): the posterior mean under a uniform prior, never 0 or 1 (a bin where no
    # wrong pose matched must not make a match infinitely decisive)
    pd, pf = (acc[1] + 1) / (acc[0] + 2), (acc[3] + 1) / (acc[2] + 2)
    return {"size_bins_px": list(cfg.appearance.size_bins_px),
            "expected_true": acc[0].tolist(), "matched_true": acc[1].tolist(),
            "p_detect": pd.tolist(), "expected_wrong": acc[2].tolist(),
            "matched_wrong": acc[3].tolist(), "p_false": pf.tolist()}  # fmt: skip
