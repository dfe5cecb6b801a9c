"""Symmetric object (3-fold can): a view that cannot tell the symmetric poses apart keeps them all.

Acceptance (issue 4): the posterior keeps >= 2 modes with >= 0.2 weight each, at the symmetric
poses. The reference poses come from the ground truth and the symmetries of models_info.json
(``T_gt S`` for each discrete symmetry ``S``), not from the estimator.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mpgpose.geometry.chart import from_chart
from mpgpose.io.bop import read_models_info
from mpgpose.pipeline.config import EstimateConfig
from mpgpose.pipeline.estimator import estimate_frame
from mpgpose.pipeline.frames import SceneFrames
from mpgpose.pipeline.run import load_models

ROOT = Path(__file__).resolve().parents[1]
CAN = ROOT / "data_samples" / "can_rgbd"


@pytest.fixture(scope="module")
def can_frame0():
    models = load_models([ROOT / "models" / "taught" / "obj_000002"])
    sf = SceneFrames(CAN, 0, gt_boxes=True)
    frame = sf.load(0, sorted(models)).frame
    (est,) = estimate_frame(frame, models, EstimateConfig(), np.random.default_rng(0))
    return est.mixture, sf.gt[0][0]


def _mode_errors(m, gt, syms):
    """For each component: weight, and rotation (deg) / translation (m) error to each T_gt S."""
    q = from_chart(m.tangent, m.mean[:, :3])
    R = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    rot = np.array([[np.degrees(Rotation.from_matrix(Rk.T @ gt.R_cam_obj @ S[:3, :3]).magnitude())
                     for S in syms] for Rk in R])  # fmt: skip
    ref_t = np.array([gt.t_cam_obj + gt.R_cam_obj @ S[:3, 3] for S in syms])
    trans = np.linalg.norm(m.mean[:, None, 3:] - ref_t[None], axis=2)
    return np.exp(m.log_weight), rot, trans


def test_symmetric_poses_keep_their_own_modes(can_frame0):
    m, gt = can_frame0
    info = read_models_info(ROOT / "models" / "models_info.json")[2]
    syms = [np.eye(4)] + [np.asarray(S) for S in info.symmetries_discrete]
    assert len(syms) == 3
    w, rot, trans = _mode_errors(m, gt, syms)
    heavy = np.nonzero(w >= 0.2)[0]
    assert len(heavy) >= 2, f"weights {np.sort(w)[::-1][:4]}"
    # each heavy mode sits at one symmetric GT pose, and they are at different ones
    which = [int(np.argmin(rot[k])) for k in heavy]
    for k, j in zip(heavy, which, strict=True):
        assert rot[k, j] < 3.0 and trans[k, j] < 0.005, (k, rot[k], trans[k])
    assert len(set(which)) == len(heavy)
    # and the symmetric poses are 120 degrees apart: a single mode could not satisfy this
    assert np.all(np.sort(rot[heavy], axis=1)[:, 1] > 100.0)
