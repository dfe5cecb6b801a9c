"""Oriented surface points: ring and pair sensor models, point-pair voting, the depth-only source.

References are independent of the code under test: brute-force rotations about the normal for
the ring's coverage, the generating pose for pairs and fusion, renders of a shipped mesh at a
known pose for matching. Quaternions are compared up to sign.
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mpgpose.geometry import from_chart, quat_to_matrix
from mpgpose.mpg.fusion import fuse
from mpgpose.mpg.mixture import Box
from mpgpose.sensors.oriented_point import (
    pair_mixtures,
    point_covariance,
    ring_mixtures,
    tangent_basis,
)

ROOT = Path(__file__).resolve().parents[1]
BOX = Box(np.array([-1.5, -1.5, 0.1]), np.array([1.5, 1.5, 3.0]))


def _wxyz(R: np.ndarray) -> np.ndarray:
    x, y, z, w = Rotation.from_matrix(R).as_quat().T
    return np.stack([w, x, y, z], axis=-1)


def _qdist(a: np.ndarray, b: np.ndarray) -> float:
    return float(min(np.linalg.norm(a - b), np.linalg.norm(a + b)))


def _scene(rng: np.random.Generator, n: int = 3):
    """A random true pose ``T_cam_obj`` and ``n`` model oriented points with their images."""
    R = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
    t = np.array([0.05, -0.03, 0.8])
    p_obj = rng.normal(scale=0.05, size=(n, 3))
    m_obj = rng.normal(size=(n, 3))
    m_obj /= np.linalg.norm(m_obj, axis=1, keepdims=True)
    return R, t, p_obj, m_obj, p_obj @ R.T + t, m_obj @ R.T


def _rings(P, n_cam, p_obj, m_obj, sd_n=0.002, sd_t=0.002, tilt_deg=3.0, p_wrong=0.2):
    N = len(P)
    cov = point_covariance(n_cam, np.full(N, sd_n), np.full(N, sd_t))
    return ring_mixtures(P, cov, n_cam, np.full(N, np.deg2rad(tilt_deg)), np.arange(N), p_obj,
                         m_obj, np.full(N, p_wrong), BOX)  # fmt: skip


def _mode(m):
    k = int(np.argmax(m.log_weight))
    return from_chart(m.tangent[k], m.mean[k, :3]), m.mean[k, 3:]


def test_tangent_basis_is_right_handed_and_orthonormal():
    n = np.random.default_rng(0).normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    e1, e2 = tangent_basis(n)
    B = np.stack([e1, e2, n], axis=-1)
    assert np.allclose(B.transpose(0, 2, 1) @ B, np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(B), 1.0)


def test_ring_covers_every_rotation_about_the_normal():
    """Density at the true pose rotated about the normal (through the point) by any φ is nearly
    the same (brute force over 72 angles), and far lower once the normal is tilted."""
    rng = np.random.default_rng(1)
    R, t, p_obj, m_obj, P, n_cam = _scene(rng, 1)
    ring = _rings(P, n_cam, p_obj, m_obj, p_wrong=0.0)[0]
    assert len(ring) == 12 and ring.uniform_weight == 0.0
    phi = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    Ra = Rotation.from_rotvec(phi[:, None] * n_cam[0]).as_matrix()  # about the camera normal
    Rp = Ra @ R
    tp = np.einsum("kij,j->ki", Ra, t - P[0]) + P[0]
    logp = ring.log_pdf(_wxyz(Rp), tp)
    assert np.ptp(logp) < np.log(1.6)  # ripple of overlapping components: within 60 %
    # the normal tilted by 30 deg: much less likely (tilt sd 3 deg)
    tilt = Rotation.from_rotvec(np.deg2rad(30) * tangent_basis(n_cam)[0][0]).as_matrix()
    Rt = tilt @ R
    tt = tilt @ (t - P[0]) + P[0]
    assert ring.log_pdf(_wxyz(Rt)[None], tt[None])[0] < logp.min() - 20


def test_pair_pins_the_rotation_about_the_normal():
    rng = np.random.default_rng(2)
    R, t, p_obj, m_obj, P, n_cam = _scene(rng, 2)
    cov = point_covariance(n_cam, np.full(2, 0.001), np.full(2, 0.001))
    m = pair_mixtures(P[:1], cov[:1], n_cam[:1], P[1:], cov[1:], np.full(1, np.deg2rad(2.0)),
                      p_obj[:1], m_obj[:1], p_obj[1:], np.full(1, 0.25), BOX)[0]  # fmt: skip
    assert len(m) == 1 and abs(m.uniform_weight - 0.25) < 1e-12
    q, tm = _mode(m)
    assert _qdist(q, _wxyz(R)) < np.deg2rad(0.5)
    # the mean, not the mode: E[R(a)] shortens the lever arm by ~σ² (unscented composition)
    assert np.linalg.norm(tm - t) < 5e-4
    # rotated about the first normal by 30 deg: far less likely than the truth
    Ra = Rotation.from_rotvec(np.deg2rad(30) * n_cam[0]).as_matrix()
    lp = m.log_pdf(np.stack([_wxyz(R), _wxyz(Ra @ R)]), np.stack([t, Ra @ (t - P[0]) + P[0]]))
    assert lp[0] - lp[1] > 10


def test_pair_with_two_model_hypotheses_gives_both_poses():
    """The same measured pair explained by two model pairs (e.g. two refined poses): one
    component per hypothesis, sharing 1 - p_wrong equally, each at its own generating pose."""
    rng = np.random.default_rng(5)
    R, t, p_obj, m_obj, P, n_cam = _scene(rng, 2)
    # a second object pose explaining the same scene points: the model turned by 90 deg
    S = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    R2, t2 = R @ S.T, t  # T2 = T ∘ S⁻¹ maps S p_obj onto the same camera points
    cov = point_covariance(n_cam, np.full(2, 0.001), np.full(2, 0.001))
    m = pair_mixtures(P[:1], cov[:1], n_cam[:1], P[1:], cov[1:], np.full(1, np.deg2rad(2.0)),
                      np.stack([p_obj[0], S @ p_obj[0]]), np.stack([m_obj[0], S @ m_obj[0]]),
                      np.stack([p_obj[1], S @ p_obj[1]]), np.full(1, 0.2), BOX,
                      hyp_pair=np.array([0, 0]))[0]  # fmt: skip
    assert len(m) == 2
    assert np.allclose(m.weights, 0.4) and abs(m.uniform_weight - 0.2) < 1e-12
    q = from_chart(m.tangent, m.mean[:, :3])
    got = sorted(min(_qdist(qk, _wxyz(R)), _qdist(qk, _wxyz(R2))) for qk in q)
    assert got[-1] < np.deg2rad(0.5)
    assert _qdist(q[0], q[1]) > 0.7  # chordal 2 sin(θ/4): 0.765 for the 90 deg apart
    assert np.allclose(m.mean[:, 3:], t2, atol=5e-4)


def test_fused_rings_of_three_points_find_the_pose():
    """Three rings (rotation about each normal unknown) fused: the mode is the true pose."""
    rng = np.random.default_rng(3)
    R, t, p_obj, m_obj, P, n_cam = _scene(rng, 3)
    P = P + rng.normal(scale=0.0005, size=P.shape)
    rings = _rings(P, n_cam, p_obj, m_obj)
    post = rings[0]
    for r in rings[1:]:
        post = fuse(post, r)
    q, tm = _mode(post)
    assert _qdist(q, _wxyz(R)) < np.deg2rad(3.0)
    assert np.linalg.norm(tm - t) < 0.004
    # neighbouring ring components overlap: the posterior may keep several pieces, but nearly all
    # of its mass lies near the truth
    qk = from_chart(post.tangent, post.mean[:, :3])
    near = np.array([_qdist(a, _wxyz(R)) < np.deg2rad(6.0) for a in qk])
    near &= np.linalg.norm(post.mean[:, 3:] - t, axis=1) < 0.01
    assert post.weights[near].sum() > 0.9


def test_engine_sensor_model_imports_no_perception_library():
    src = (ROOT / "mpgpose" / "sensors" / "oriented_point.py").read_text()
    names = {a.name.split(".")[0] for node in ast.walk(ast.parse(src))
             if isinstance(node, ast.Import) for a in node.names}  # fmt: skip
    names |= {(node.module or "").split(".")[0] for node in ast.walk(ast.parse(src))
              if isinstance(node, ast.ImportFrom)}  # fmt: skip
    assert not names & {"open3d", "cv2", "scipy"}


# ---------------------------------------------------------------------- rendered scene
@pytest.fixture(scope="module")
def rendered():
    """The salt box rendered at a known pose in front of a table plane, 1 mm depth noise."""
    from mpgpose.objects.mesh import TexturedMesh
    from mpgpose.objects.model import load_model
    from mpgpose.objects.render import RenderItem, render
    from mpgpose.pipeline.types import Frame

    model = load_model(ROOT / "models" / "taught" / "obj_000001")
    R = Rotation.from_euler("xyz", [40, -25, 160], degrees=True).as_matrix()
    t = np.array([0.02, -0.01, 0.75])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    plane = TexturedMesh(np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0.0]]),
                         np.array([[0, 1, 2], [0, 2, 3]]), name="plane")  # fmt: skip
    Tp = np.eye(4)
    Tp[:3, :3] = Rotation.from_euler("x", 180, degrees=True).as_matrix()  # faces the camera
    Tp[:3, 3] = [0, 0, 0.85]
    K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    r = render([RenderItem(model.mesh, T), RenderItem(plane, Tp)], K, 640, 480, shade=False)
    rng = np.random.default_rng(4)
    depth = np.where(r.depth > 0, r.depth + rng.normal(scale=0.001, size=r.depth.shape), np.nan)
    v, u = np.nonzero(r.item == 0)
    region = np.zeros(depth.shape, bool)
    region[v.min() - 5 : v.max() + 6, u.min() - 5 : u.max() + 6] = True
    frame = Frame(0, 0, np.zeros((480, 640, 3), np.uint8), depth, np.full(depth.shape, 0.001), K,
                  regions={model.obj_id: region}, objects=[model.obj_id])  # fmt: skip
    return model, frame, R, t


def test_fpfh_matches_correct_points_above_chance(rendered):
    from mpgpose.objects.shape_features import shape_features
    from mpgpose.perception.geometric import scene_oriented_points

    model, frame, R, t = rendered
    sf = shape_features(model, 0.05, 0.2, 12.0)
    d = model.info.diameter
    sc = scene_oriented_points(frame.depth, frame.K, frame.regions[model.obj_id], sf.voxel,
                               1.5 * sf.voxel, 0.2 * d)  # fmt: skip
    on_obj = np.abs((sc.points - t) @ R).max(axis=1) < 0.5 * d  # scene points of the box
    s_obj = (sc.points[on_obj] - t) @ R
    from scipy.spatial import cKDTree

    _, j = cKDTree(sf.coarse.fpfh).query(sc.fpfh[on_obj], k=1)
    radius = 2.0 * sf.voxel
    correct = np.linalg.norm(sf.coarse.points[j] - s_obj, axis=1) < radius
    # chance: a uniformly drawn model point lies within the radius
    D = np.linalg.norm(sf.coarse.points[None] - s_obj[:, None], axis=2)
    chance = float((D < radius).mean())
    assert on_obj.sum() > 50
    # measured 2.6x chance: a box is mostly flat faces, where FPFH carries little (hence the
    # point-pair voting, and oriented_fpfh_knn = 0 by default); broken descriptors give ~1x
    assert correct.mean() > 2 * chance


def test_shape_features_are_deterministic(rendered):
    from mpgpose.objects.shape_features import shape_features

    model = rendered[0]
    a = shape_features(model, 0.05, 0.2, 12.0)
    model.__dict__.pop("_shape_features")
    b = shape_features(model, 0.05, 0.2, 12.0)
    assert np.array_equal(a.coarse.points, b.coarse.points)
    assert np.array_equal(a.coarse.fpfh, b.coarse.fpfh)
    assert np.array_equal(a.ppf.keys, b.ppf.keys)


def test_depth_only_source_recovers_the_rendered_pose(rendered):
    """End to end (features: [oriented_points]): the posterior mode lies on the true surface
    (ADD-S, the box's own symmetries allowed) and every feature has its uniform component."""
    from mpgpose.evaluation.metrics import adds
    from mpgpose.pipeline import oriented_source
    from mpgpose.pipeline.config import EstimateConfig
    from mpgpose.pipeline.estimator import estimate_object
    from mpgpose.pipeline.feature_set import KIND_ORIENTED_POINT

    model, frame, R, t = rendered
    cfg = EstimateConfig(features=["oriented_points"])
    fs = oriented_source.features(frame, model, cfg, oriented_source.prepare(frame, cfg),
                                  frame.regions[model.obj_id])  # fmt: skip
    # pairs take their second points from all matches; rings are the rest of the FPS choice
    assert cfg.oriented_max_features - cfg.oriented_pairs <= len(fs) <= cfg.oriented_max_features
    assert all(abs(m.uniform_weight - cfg.oriented_p_wrong) < 1e-9 for m in fs.mixtures)
    # the box's shape has three half-turn symmetries: every hypothesis comes in 4 copies
    n_copy = 4
    n_pair = [len(m) for m in fs.mixtures[: cfg.oriented_pairs]]
    n_ring = [len(m) for m in fs.mixtures[cfg.oriented_pairs :]]
    assert all(n % n_copy == 0 and 1 <= n // n_copy <= cfg.oriented_hypotheses for n in n_pair)
    assert all(n % (n_copy * cfg.oriented_ring) == 0
               and n // (n_copy * cfg.oriented_ring) <= cfg.oriented_hypotheses
               for n in n_ring)  # fmt: skip
    # the runner-up refined pose is a twin, which the copies carry already: not matched again
    assert max(n_pair) == n_copy
    assert (fs.matches["kind"] == KIND_ORIENTED_POINT).all()
    assert fs.matches["p_obj"].shape == fs.matches["p_cam"].shape == (len(fs), 3)
    # the matched model points lie where the true pose puts the scene points, up to the box's
    # own shape symmetries (half turns about its axes: the shape cannot tell them apart)
    p_true = (fs.matches["p_cam"] - t) @ R
    sym = [np.diag(d) for d in ([1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1])]
    dist = [np.median(np.linalg.norm(p_true @ S.T - fs.matches["p_obj"], axis=1)) for S in sym]
    assert min(dist) < 0.006
    est = estimate_object(frame, model, cfg)
    q, tm = _mode(est.mixture)
    err = adds(quat_to_matrix(q), tm, R, t, model.mesh.vertices)
    assert err < 0.02 * model.info.diameter


def test_depth_only_posterior_keeps_every_pose_the_shape_cannot_tell_apart(rendered):
    """Depth sees the box's shape, not its print: the four poses related by its half turns
    explain the depth equally well, and the posterior keeps one mode at each (weights near
    1/4), each within 2 degrees and 3 mm of the true pose's twin. Without the shape's
    symmetries (and without the twins step) one of them takes most of the weight (the test's
    power)."""
    from mpgpose.pipeline.config import EstimateConfig
    from mpgpose.pipeline.estimator import estimate_object

    model, frame, R, t = rendered
    twins = [(R @ np.diag(d), t) for d in ([1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1])]

    def modes(cfg):
        m = estimate_object(frame, model, cfg).mixture
        w = np.exp(m.log_weight)
        out = []
        for k in np.argsort(-w)[:4]:
            Rk = quat_to_matrix(from_chart(m.tangent[k], m.mean[k, :3]))
            err = [(np.rad2deg(np.arccos(np.clip((np.trace(Rk.T @ Rt) - 1) / 2, -1, 1))),
                    np.linalg.norm(m.mean[k, 3:] - tt)) for Rt, tt in twins]  # fmt: skip
            j = int(np.argmin([e[0] for e in err]))
            out.append((float(w[k]), j, *err[j]))
        return out

    sym = modes(EstimateConfig(features=["oriented_points"]))
    assert sorted(j for _, j, _, _ in sym) == [0, 1, 2, 3]
    assert all(0.2 <= w <= 0.3 and rot < 2.0 and dt < 0.003 for w, _, rot, dt in sym)
    # the twins step (pipeline/twins.py) would add the half-turn twins back after reasoning:
    # off too, so this checks what the shape symmetries in the reasoning contribute
    plain = modes(EstimateConfig(features=["oriented_points"], shape_symmetry={"enabled": False},
                                 twins={"enabled": False}))  # fmt: skip
    assert plain[0][0] > 0.5


def test_support_scores_region_coverage():
    """The coverage factor: the fraction of the region's box spanned by the agreeing points."""
    from mpgpose.perception.geometric import depth_support_scores

    K = np.array([[500.0, 0, 100], [0, 500.0, 100], [0, 0, 1]])
    depth = np.full((200, 200), 1.0)  # a wall 1 m away
    g = np.linspace(-0.05, 0.05, 41)
    pts = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    model = np.c_[pts, np.zeros(len(pts))]  # a 10 cm square patch facing the camera
    normals = np.tile([0.0, 0.0, -1.0], (len(model), 1))
    region = np.zeros((200, 200), bool)
    region[75:126, 75:126] = True  # where the patch at 1 m projects (u, v in 75..125)
    R = np.stack([np.eye(3)] * 3)
    t = np.array([[0, 0, 1.0], [0.05, 0, 1.0], [0, 0, 2.0]])  # centred, half off, far away
    sup, vio, cover = depth_support_scores(R, t, model, normals, depth, K, 0.01, region)
    assert cover[0] > 0.95
    assert 0.45 < cover[1] < 0.55 and vio[1] > 0  # the half outside the region is seen there
    assert sup[2] == 0 and cover[2] == 0  # 1 m behind the wall: hidden, nothing agrees
    _, _, none = depth_support_scores(R, t, model, normals, depth, K, 0.01, None)
    assert np.all(none == 1)
