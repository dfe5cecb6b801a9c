"""Edge features: sensor model against independent candidate poses and Monte Carlo; LSD and
lifting on a rendered salt box against the projected model edges."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from mpgpose.geometry import matrix_to_quat, qmul, quat_distance, quat_from_axis_angle
from mpgpose.mpg.mixture import Box
from mpgpose.sensors.edge import edge_hypotheses, edge_pose_mixtures

ROOT = Path(__file__).resolve().parents[1]
BOX = Box(np.array([-1.5, -1.5, 0.1]), np.array([1.5, 1.5, 3.0]))


@functools.lru_cache(maxsize=1)
def _model():
    from mpgpose.objects import load_model

    return load_model(ROOT / "models" / "taught" / "obj_000001")


def _rot(axis, deg):
    from mpgpose.geometry import quat_to_matrix

    return quat_to_matrix(quat_from_axis_angle(np.asarray(axis, float), np.deg2rad(deg)))


R_TRUE = _rot([0.3, -0.5, 0.8], 130.0)
T_TRUE = np.array([0.05, -0.03, 0.6])


def _measure(e, R=R_TRUE, t=T_TRUE, lo=0.0, hi=1.0, faces=2):
    """Exact measurement of the part [lo, hi] of model edge ``e`` seen at pose (R, t)."""
    E = _model().edges
    a = R @ (E.p0[e] + lo * (E.p1[e] - E.p0[e])) + t
    b = R @ (E.p0[e] + hi * (E.p1[e] - E.p0[e])) + t
    na, nb = R @ E.normal_a[e], R @ E.normal_b[e]
    ref = {2: na + nb, 1: na}[faces]
    ref = ref / np.linalg.norm(ref)
    other = nb - (nb @ na) * na
    side = -other / np.linalg.norm(other) if faces == 1 else np.zeros(3)
    return 0.5 * (a + b), (b - a), np.linalg.norm(b - a), ref, side


def _mixture(e, faces=2, axis_sd_deg=8.0, split_tolerance=1e9, **kw):
    E = _model().edges
    mid, d, length, ref, side = _measure(e, faces=faces, **kw)
    hyp = edge_hypotheses(np.array([length]), np.array([faces]), E.p0, E.p1, E.normal_a,
                          E.normal_b)  # fmt: skip
    m = edge_pose_mixtures(
        mid[None], np.eye(3)[None] * 1e-6, d[None], np.deg2rad([1.5]), ref[None],
        np.deg2rad([axis_sd_deg]), np.array([length]), hyp, np.array([0.3]), BOX,
        side_cam=side[None], split_tolerance=split_tolerance,
    )[0]  # fmt: skip
    return m, hyp


def _candidates(e, hyp, R=R_TRUE, t=T_TRUE):
    """Independent reference: the object pose each hypothesis implies, by matrix algebra."""
    E = _model().edges
    mid, d, _, ref, _ = _measure(e, R, t, faces=2)
    out = []
    for h in range(len(hyp["edge"])):
        j, s = hyp["edge"][h], hyp["sign"][h]
        dj = s * (E.p1[j] - E.p0[j]) / np.linalg.norm(E.p1[j] - E.p0[j])
        bj = E.normal_a[j] + E.normal_b[j]
        bj /= np.linalg.norm(bj)
        A = np.stack([dj, np.cross(bj, dj), bj], axis=1)  # object frame: edge axes
        dc = d / np.linalg.norm(d)
        Bc = np.stack([dc, np.cross(ref, dc), ref], axis=1)  # camera frame
        Rh = Bc @ A.T
        out.append((Rh, mid - Rh @ (0.5 * (E.p0[j] + E.p1[j]))))
    return out


def _density(m, R, t):
    return float(m.log_pdf(matrix_to_quat(R)[None], np.asarray(t)[None])[0])


def test_crease_edge_mixture_peaks_at_true_and_flipped_candidates():
    m, hyp = _mixture(0)  # a long edge, both faces seen
    E = _model().edges
    long_edges = np.nonzero(E.lengths > 0.12)[0]
    assert sorted(set(hyp["edge"])) == sorted(long_edges)  # only the long class fits 13 cm
    assert len(m) == 2 * len(long_edges)
    cands = _candidates(0, hyp)
    # every component is one candidate pose (quaternions up to sign)
    q_c = np.array([matrix_to_quat(R) for R, _ in cands])
    t_c = np.array([t for _, t in cands])
    from mpgpose.geometry import from_chart

    q_m = from_chart(m.tangent, m.mean[:, :3])
    d = quat_distance(q_m[:, None], q_c[None])
    match = np.argmin(d, axis=1)
    assert np.all(np.degrees(d[np.arange(len(m)), match]) < 0.5)
    assert np.all(np.linalg.norm(m.mean[:, 3:] - t_c[match], axis=1) < 1e-3)
    assert sorted(match) == list(range(len(cands)))
    # high density at the truth and at every candidate (flipped direction, other long edges)
    lu = np.log(0.3) - np.log(np.pi**2 * BOX.volume)
    l_true = _density(m, R_TRUE, T_TRUE)
    l_cands = np.array([_density(m, R, t) for R, t in cands])
    assert l_true > lu + 10
    assert np.all(l_cands > lu + 10)
    assert np.any(np.abs(l_cands - l_true) < 1e-6)
    # ... and low density elsewhere: 90° about the edge, 30° about a cross axis, 3 cm aside
    axis = R_TRUE @ E.directions[0]
    cross = np.cross(axis, [0, 0, 1.0])
    for R, t in [
        (_rot(axis, 90) @ R_TRUE, T_TRUE),
        (_rot(cross, 30) @ R_TRUE, T_TRUE),
        (R_TRUE, T_TRUE + 0.03 * cross / np.linalg.norm(cross)),
    ]:
        assert _density(m, R, t) < l_true - 8


def test_occluded_segment_covers_the_true_pose_monte_carlo():
    """Visible parts of random length and place: the truth keeps a high density."""
    rng = np.random.default_rng(5)
    lu = np.log(0.3) - np.log(np.pi**2 * BOX.volume)
    gains = []
    for _ in range(40):
        e = int(rng.integers(12))
        frac = rng.uniform(0.3, 1.0)
        lo = rng.uniform(0, 1 - frac)
        m, hyp = _mixture(e, lo=lo, hi=lo + frac)
        gains.append(_density(m, R_TRUE, T_TRUE) - lu)
    gains = np.array(gains)
    assert np.mean(gains > 3.0) >= 0.95
    assert np.median(gains) > 8.0


def test_silhouette_keeps_one_sense_per_face_and_the_truth():
    E = _model().edges
    m, hyp = _mixture(5, faces=1)
    n_fit = np.sum(E.lengths[5] <= E.lengths * 1.15 + 0.005)
    assert len(m) == 2 * n_fit  # 4 (edge, sense, face) per edge, half on the wrong side
    lu = np.log(0.3) - np.log(np.pi**2 * BOX.volume)
    assert _density(m, R_TRUE, T_TRUE) > lu + 10
    # the face swapped to the other side of the image edge (180° about the edge): low
    axis = R_TRUE @ E.directions[5]
    mid = R_TRUE @ (0.5 * (E.p0[5] + E.p1[5])) + T_TRUE
    R2 = _rot(axis, 180) @ R_TRUE
    assert _density(m, R2, mid - R2 @ (0.5 * (E.p0[5] + E.p1[5]))) < lu + 0.5  # uniform only


def test_no_normals_wide_rotation_about_axis():
    # sd 45° about the axis with a 4 cm lever arm: the composition splits the components
    m, _ = _mixture(0, axis_sd_deg=45.0, split_tolerance=1.0)
    assert len(m) > 16
    E = _model().edges
    axis = R_TRUE @ E.directions[0]
    # 40° about the edge axis is still plausible with sd 45°, a 40° tilt of the axis is not
    mid = R_TRUE @ (0.5 * (E.p0[0] + E.p1[0])) + T_TRUE
    tilt_axis = np.cross(axis, [1.0, 0, 0])
    vals = []
    for Rd in (_rot(axis, 0), _rot(axis, 40), _rot(tilt_axis, 40)):
        R = Rd @ R_TRUE
        vals.append(_density(m, R, mid - R @ (0.5 * (E.p0[0] + E.p1[0]))))
    assert vals[1] > vals[0] - 1.0  # (measured: 0.3 nats below the peak; unsplit: 21)
    assert vals[1] > vals[2] + 20


# ---------------------------------------------------------------------- perception


@functools.lru_cache(maxsize=2)
def _rendered(skew: float = 0.0):
    from mpgpose.objects.render import RenderItem, render

    K = np.array([[600.0, skew, 320], [0, 600.0, 240], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = _rot([1.0, 0.6, 0.2], 50.0)
    T[:3, 3] = [0.0, 0.0, 0.45]
    r = render([RenderItem(_model().mesh, T)], K, 640, 480, background=np.full((480, 640, 3), 40.0))
    rgb = np.clip(r.rgb, 0, 255).astype(np.uint8)
    depth = np.where(r.depth > 0, r.depth, np.nan)
    return rgb, depth, K, T


def _visible_model_edges_px(K, T):
    from mpgpose.objects.render import project

    E = _model().edges
    a = project(K, E.p0 @ T[:3, :3].T + T[:3, 3])
    b = project(K, E.p1 @ T[:3, :3].T + T[:3, 3])
    # an edge is visible when at least one adjacent face faces the camera
    mid = 0.5 * (E.p0 + E.p1) @ T[:3, :3].T + T[:3, 3]
    fa = np.sum((E.normal_a @ T[:3, :3].T) * mid, axis=1) < 0
    fb = np.sum((E.normal_b @ T[:3, :3].T) * mid, axis=1) < 0
    return a, b, fa | fb, fa & fb


def _seg_dist(p, a, b):
    """Distance of points ``p`` to segments ``a``-``b`` (broadcasting over leading axes)."""
    d = b - a
    s = np.clip(np.sum((p - a) * d, axis=-1) / np.sum(d * d, axis=-1), 0, 1)
    return np.linalg.norm(p - (a + s[..., None] * d), axis=-1)


def test_lsd_finds_the_projected_model_edges_on_a_rendered_box():
    from mpgpose.perception.edges import detect_segments

    rgb, _, K, T = _rendered()
    seg = detect_segments(rgb, 20.0)
    a, b, vis, both = _visible_model_edges_px(K, T)

    def found(e, frac):
        d0 = _seg_dist(seg.uv0, a[e], b[e])
        d1 = _seg_dist(seg.uv1, a[e], b[e])
        long = seg.length_px >= frac * np.linalg.norm(b[e] - a[e])
        return bool(np.any((d0 < 4) & (d1 < 4) & long))

    outline = np.nonzero(vis & ~both)[0]
    creases = np.nonzero(both)[0]
    assert len(outline) >= 5 and len(creases) >= 2
    # every outline edge (object against background) gives a segment along it ...
    assert all(found(e, 0.2) for e in outline)
    # ... the creases between two similarly printed faces are weaker (measured: 1 of 3)
    assert any(found(e, 0.2) for e in creases)


@pytest.mark.parametrize("skew", [0.0, 40.0])
def test_lifted_segments_lie_on_model_edges_in_3d(skew):
    """Lifted segments lie on the model's edges; with a skewed camera too (rendering and
    lifting share geometry/camera.py, the model edges are placed by the true pose)."""
    from mpgpose.perception.edges import detect_segments, lift_segments

    rgb, depth, K, T = _rendered(skew)
    rng = np.random.default_rng(2)
    sd = 0.0005 + 0.0015 * depth**2
    noisy = depth + sd * rng.standard_normal(depth.shape)
    s3 = lift_segments(detect_segments(rgb, 20.0), noisy, sd, K)
    assert len(s3) >= 5
    E = _model().edges
    A = E.p0 @ T[:3, :3].T + T[:3, 3]
    B = E.p1 @ T[:3, :3].T + T[:3, 3]
    dist = _seg_dist(s3.mid[:, None], A[None], B[None])  # (n,E)
    j = np.argmin(dist, axis=1)
    dirs = (B - A) / np.linalg.norm(B - A, axis=1, keepdims=True)
    ang = np.degrees(np.arccos(np.abs(np.sum(s3.direction * dirs[j], axis=1))))
    on_edge = (dist.min(axis=1) < 0.004) & (ang < 4.0)
    assert on_edge.mean() >= 0.8  # the printed texture lines on the faces are rejected
    # measured median midpoint distance: 0.83 mm (skew 0), 1.21 mm (skew 40); 2.30 mm when
    # the lifting drops the skew (the test's power)
    assert np.median(dist.min(axis=1)) < 0.0016
    # creases carry the bisector of the two model face normals, silhouettes one face normal
    bis = (E.normal_a + E.normal_b) @ T[:3, :3].T
    bis /= np.linalg.norm(bis, axis=1, keepdims=True)
    cr = on_edge & (s3.n_faces == 2)
    if cr.any():
        cosang = np.sum(s3.ref[cr] * bis[j[cr]], axis=1)
        assert np.all(cosang > np.cos(np.deg2rad(15)))


def test_edge_source_on_a_sample_frame_feeds_forward_reasoning():
    from mpgpose.pipeline import edge_source
    from mpgpose.pipeline.config import EstimateConfig
    from mpgpose.pipeline.feature_set import KIND_EDGE
    from mpgpose.pipeline.frames import SceneFrames

    sf = SceneFrames(ROOT / "data_samples" / "saltbox_rgbd", 0)
    frame = sf.load(4, [1]).frame
    cfg = EstimateConfig(features=["edges"])
    fs = edge_source.features(frame, _model(), cfg, edge_source.prepare(frame, cfg), None)
    assert 0 < len(fs) <= cfg.edge_max_features
    assert np.all((fs.rank >= 0) & (fs.rank <= 1))
    assert np.all(fs.matches["kind"] == KIND_EDGE)
    assert np.all(np.isnan(fs.matches["p_obj"])) and np.all(np.isfinite(fs.matches["p_cam"]))
    # the ground truth has a high density under most features that lie on the box
    gt = sf.gt[4][0]
    q, t = matrix_to_quat(gt.R_cam_obj)[None], gt.t_cam_obj[None]
    ll = np.array([m.log_pdf(q, t)[0] for m in fs.mixtures])
    lu = np.log(cfg.edge_p_wrong) - np.log(np.pi**2 * BOX.volume)
    assert np.sum(ll > lu + 3) >= 3


def test_models_without_edges_give_no_features():
    from types import SimpleNamespace

    from mpgpose.objects.edges import EdgeFeatures
    from mpgpose.pipeline import edge_source
    from mpgpose.pipeline.config import EstimateConfig
    from mpgpose.pipeline.types import Frame

    rgb, depth, K, _ = _rendered()
    frame = Frame(0, 0, rgb, depth, np.full_like(depth, 0.001), K)
    cfg = EstimateConfig(features=["edges"])
    shared = edge_source.prepare(frame, cfg)
    assert len(shared.segments) > 0
    z3, zi = np.zeros((0, 3)), np.zeros(0, int)
    for edges in (None, EdgeFeatures(z3, z3, z3, z3, np.zeros(0), zi, zi)):  # e.g. the can
        fs = edge_source.features(frame, SimpleNamespace(edges=edges), cfg, shared, None)
        assert len(fs) == 0


@pytest.mark.parametrize("deg", [0.0, 179.0])
def test_edge_frames_are_rotations(deg):
    from mpgpose.sensors.edge import edge_frames

    d = np.array([[1.0, 0.2, 0.0]])
    r = np.array([[0.0, 0.0, 1.0]]) + 0.1 * d
    R = edge_frames(d, r)[0]
    assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(R[:, 0], d[0] / np.linalg.norm(d[0]))
    q = matrix_to_quat(_rot([0, 0, 1], deg) @ R)
    assert np.isclose(np.linalg.norm(qmul(q, q)), 1.0)
