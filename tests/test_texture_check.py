"""Texture check (pipeline/texture_check.py): a generated textured cylinder whose turn about its
axis (and which end is up) depth cannot tell.

References: the frame is rendered by objects/render.render (camera-frame scene, its own ray
casting and shading path), the correlation recomputed by brute force with plain NumPy over
the same pixels, and the true pose is known.
"""

from __future__ import annotations

import numpy as np
import pytest

from mpgpose.geometry.quaternion import matrix_to_quat, quat_to_matrix
from mpgpose.mpg.mixture import MPG, Box
from mpgpose.objects.info import compute_model_info
from mpgpose.objects.mesh import TexturedMesh
from mpgpose.objects.model import ObjectModel
from mpgpose.objects.render import RenderItem, render
from mpgpose.pipeline.config import EstimateConfig
from mpgpose.pipeline.texture_check import (
    _turn,
    discrete_twins,
    family_scores,
    ring_axis,
    texture_check,
)
from mpgpose.pipeline.types import Frame
from mpgpose.sensors.depth_check import component_poses

K = np.array([[600.0, 0.0, 159.5], [0.0, 600.0, 119.5], [0.0, 0.0, 1.0]])
W, H = 320, 240
RADIUS, HALF = 0.035, 0.06


def _cylinder_mesh(rng: np.random.Generator, n: int = 48) -> TexturedMesh:
    """A closed cylinder about z (radius 35 mm, 120 mm long), its side textured with a seeded
    print that repeats under no turn (blobs and bars), its ends plain grey."""
    ang = np.linspace(0, 2 * np.pi, n + 1)  # the seam vertex twice (u = 0 and 1)
    ring = np.stack([RADIUS * np.cos(ang), RADIUS * np.sin(ang)], 1)
    side = np.concatenate([np.c_[ring, np.full(n + 1, -HALF)], np.c_[ring, np.full(n + 1, HALF)]])
    uv_side = np.concatenate([np.c_[ang / (2 * np.pi), np.full(n + 1, 0.02)],
                              np.c_[ang / (2 * np.pi), np.full(n + 1, 0.98)]])  # fmt: skip
    faces = []
    for i in range(n):
        a, b, c, d = i, i + 1, n + 1 + i, n + 2 + i
        faces += [[a, b, d], [a, d, c]]
    centres = np.array([[0, 0, -HALF], [0, 0, HALF]])
    v = np.concatenate([side, ring_pts := side.copy(), centres])  # ends: own vertices
    uv = np.concatenate([uv_side, np.full((len(ring_pts), 2), 0.0) + [0.5, 0.0],
                         [[0.5, 0.0], [0.5, 0.0]]])  # fmt: skip
    o = 2 * (n + 1)
    cb, ct = o + 2 * (n + 1), o + 2 * (n + 1) + 1
    for i in range(n):
        faces += [[cb, o + i + 1, o + i], [ct, o + n + 1 + i, o + n + 2 + i]]
    tex = np.full((128, 512, 3), 170, np.uint8)
    tex[:8] = 200  # the row the ends sample (v = 0): plain
    for _ in range(40):  # blobs of random colour at random places
        cx, cy, r = rng.integers(0, 512), rng.integers(16, 128), rng.integers(4, 14)
        yy, xx = np.ogrid[:128, :512]
        tex[(xx - cx) ** 2 + (yy - cy) ** 2 < r * r] = rng.integers(0, 255, 3)
    tex[40:52, 60:200] = (20, 20, 160)  # one long bar: which turn and which end is up
    return TexturedMesh(v, np.array(faces), uv, tex, name="printed cylinder")


def _scene(seed: int = 7):
    rng = np.random.default_rng(seed)
    mesh = _cylinder_mesh(rng)
    info = compute_model_info(mesh)
    model = ObjectModel(9, mesh, info, features=None, edges=None)
    # a tilted view at 0.45 m; the background a seeded random texture
    R = quat_to_matrix(np.array([0.82, 0.45, -0.2, 0.3]) / np.linalg.norm([0.82, 0.45, -0.2, 0.3]))
    t = np.array([0.01, -0.005, 0.45])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    bg = rng.integers(0, 255, (H // 8, W // 8, 3)).astype(np.uint8).repeat(8, 0).repeat(8, 1)
    r = render([RenderItem(mesh, T)], K, W, H, background=bg, ambient=0.35, diffuse=0.7,
               light_dir_cam=np.array([0.3, -0.4, -1.0]))  # fmt: skip
    rgb = np.clip(r.rgb + rng.normal(0, 2.0, r.rgb.shape), 0, 255).astype(np.uint8)
    depth = np.where(r.depth > 0, r.depth, np.nan)
    region = np.zeros((H, W), bool)
    ys, xs = np.nonzero(r.depth > 0)
    region[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1] = True
    frame = Frame(0, 0, rgb, depth, np.full((H, W), 0.001), K, regions={9: region}, objects=[9])
    return model, frame, R, t


def _posterior(R: np.ndarray, t: np.ndarray, weights, sd_turn_deg: float = 20.0) -> MPG:
    """Components at ``(R_i, t_i)``, each wide about the object's z axis (depth leaves the
    turn open), narrow otherwise."""
    q = matrix_to_quat(np.asarray(R))
    m = np.concatenate([np.zeros((len(q), 3)), np.asarray(t)], 1)
    cov = np.tile(np.diag([1e-5, 1e-5, 1e-5, 1e-6, 1e-6, 1e-6]), (len(q), 1, 1))
    cov[:, 2, 2] = np.tan(np.deg2rad(sd_turn_deg) / 2) ** 2
    box = Box(np.array([-1.0, -1, 0]), np.array([1.0, 1, 2]))
    return MPG.from_weights(q, m, cov, np.asarray(weights, float), 0.01, box)


def _turn_error_deg(R_est: np.ndarray, R_true: np.ndarray) -> float:
    c = np.clip((np.trace(R_true.T @ R_est) - 1) / 2, -1, 1)
    return float(np.rad2deg(np.arccos(c)))


@pytest.fixture(scope="module")
def scene():
    return _scene()


def test_ring_and_twins_of_a_cylinder(scene):
    model, _, _, _ = scene
    cfg = EstimateConfig()
    ring = ring_axis(model, cfg.twins, cfg.shape_symmetry_tol_frac)
    assert ring is not None and abs(abs(ring["axis"][2]) - 1) < 1e-3  # about its long axis
    assert np.isclose(ring["period"], 2 * np.pi)  # no models_info symmetry: a full turn
    twins = discrete_twins(model, cfg.twins, cfg.shape_symmetry_tol_frac, ring)
    assert np.allclose(twins[0], np.eye(4))
    assert len(twins) == 2  # and one end over end (the other half-turns: turns of it)
    assert twins[1][2, 2] < -0.99


def test_picks_the_right_turn_and_end(scene):
    """A posterior from depth alone: the heaviest mode 50° off about the axis, its end-over-end
    twin 40 % of the mass. The check moves the dominant mode within 6° of the truth (scan step
    5°, moment-matched basin) on the right end."""
    model, frame, R, t = scene
    Rw = R @ _turn(np.array([0, 0, 1.0]), np.zeros(3), np.deg2rad([50.0]))[0, :3, :3]
    flip = R @ np.diag([1.0, -1, -1]) @ _turn(np.array([0, 0, 1.0]), np.zeros(3),
                                              np.deg2rad([-100.0]))[0, :3, :3]  # fmt: skip
    post = _posterior([Rw, flip], [t, t], [0.59, 0.4])
    out = texture_check(post, model, frame, None, [], np.zeros(0, int), EstimateConfig())
    k = int(np.argmax(out.log_weight))
    Rk, tk = component_poses(out.tangent[k : k + 1], out.mean[k : k + 1])
    assert _turn_error_deg(Rk[0], R) < 6.0
    assert np.linalg.norm(tk[0] - t) < 1e-3  # the position is depth's, unchanged
    # an honest spread: the turn's sd is at least the grid's step / sqrt(12)
    sd_z = 2 * np.rad2deg(np.arctan(np.sqrt(np.max(np.linalg.eigvalsh(out.cov[k, :3, :3])))))
    assert 5.0 / np.sqrt(12) * 0.9 < sd_z < 20.0
    assert out.meta["texture"]["families"][0]["rho_max"] > 0.3


def _brute_rho(frame, mesh, Rc, tc, region):
    """Residual gradient ZNCC of each candidate by brute force: each rendered by
    objects.render.render (full image), gradients by np.gradient's central differences, the
    family's mean gradient subtracted, correlated over the pixels where the candidate and its
    four neighbours are rendered and the image is inside the region."""
    g_img = frame.rgb.astype(float) @ [0.299, 0.587, 0.114]
    gy, gx = np.gradient(g_img)
    renders, oks = [], []
    for R, t in zip(Rc, tc, strict=True):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        r = render([RenderItem(mesh, T)], K, W, H, supersample=1)
        a = r.rgb.astype(float) @ [0.299, 0.587, 0.114]
        hit = r.depth > 0
        ay, ax = np.gradient(a)
        ok = np.zeros_like(hit)
        ok[1:-1, 1:-1] = (hit[1:-1, 1:-1] & hit[2:, 1:-1] & hit[:-2, 1:-1] & hit[1:-1, 2:]
                          & hit[1:-1, :-2])  # fmt: skip
        renders.append(np.stack([ax, ay], -1))
        oks.append(ok & region)
    G, OK = np.array(renders), np.array(oks)
    mean = (G * OK[..., None]).sum(0) / np.maximum(OK.sum(0), 1)[..., None]
    out = []
    for g, ok in zip(G - mean, OK, strict=True):
        a = g[ok].ravel()
        b = np.stack([gx, gy], -1)[ok].ravel()
        a, b = a - a.mean(), b - b.mean()
        out.append(a @ b / np.sqrt((a @ a) * (b @ b)))
    return np.array(out)


def test_scores_match_brute_force(scene):
    """family_scores' correlations (object-frame ray casting, no blur, no shift, full
    resolution) against the brute-force reference at 8 turns and their flips."""
    model, frame, R, t = scene
    cfg = EstimateConfig(texture={"blur_px": 0.0, "max_shift_px": 0, "max_pixels": 100000})
    ops = _turn(np.array([0, 0, 1.0]), np.zeros(3), np.deg2rad(np.arange(0, 360, 45.0)))
    ops = np.concatenate([ops, np.diag([1.0, -1, -1, 1]) @ ops])
    Rc, tc = R @ ops[:, :3, :3], ops[:, :3, 3] @ R.T + t
    sc = family_scores(frame, model, Rc, tc, cfg)
    ref = _brute_rho(frame, model.mesh, Rc, tc, frame.regions[9])
    assert np.abs(sc["rho"] - ref).max() < 0.03
    assert int(np.argmax(sc["rho"])) == 0  # the truth scores best


def test_weights_follow_the_score(scene):
    """Two modes, each alone on its family (the true pose, and one 0.12 m aside on the
    background), equal masses before: after the check their masses' ratio is the ratio of the
    families' mean likelihoods, exp(log E_1 - log E_2), and stronger tempering
    (pixels_per_sample larger) moves it towards 1."""
    model, frame, R, t = scene
    t2 = t + np.array([0.12, 0.0, 0.0])
    post = _posterior([R, R], [t, t2], [0.495, 0.495], sd_turn_deg=3.0)
    ratios = []
    for pps in (2000.0, 6000.0):  # weak evidence: the loser keeps enough mass to be kept
        cfg = EstimateConfig(texture={"pixels_per_sample": pps})
        out = texture_check(post, model, frame, None, [], np.zeros(0, int), cfg)
        fam = out.meta["texture"]["families"]
        assert len(fam) == 2
        _, tk = component_poses(out.tangent, out.mean)
        near1 = np.linalg.norm(tk - t, axis=1) < 0.05
        w = out.weights
        expected = fam[0]["log_evidence"] - fam[1]["log_evidence"]
        assert np.log(w[near1].sum() / w[~near1].sum()) == pytest.approx(expected, abs=0.05)
        ratios.append(expected)
    assert ratios[0] > ratios[1] > 0  # the true pose wins, less so when tempered more


def test_mesh_only_model_is_unchanged(scene):
    model, frame, R, t = scene
    bare = ObjectModel(9, TexturedMesh(model.mesh.vertices, model.mesh.faces), model.info,
                       features=None, edges=None)  # fmt: skip
    post = _posterior([R], [t], [0.99])
    out = texture_check(post, bare, frame, None, [], np.zeros(0, int), EstimateConfig())
    assert np.array_equal(out.mean, post.mean) and np.array_equal(out.cov, post.cov)
    assert np.array_equal(out.log_weight, post.log_weight)
    off = texture_check(post, model, frame, None, [], np.zeros(0, int),
                        EstimateConfig(texture={"enabled": False}))  # fmt: skip
    assert off is post


def test_vertex_colours_only_when_asked(scene):
    """A vertex-coloured mesh (as LM-O's) is left alone by default (docs/estimate.md: on LM-O
    the check turned the can end over end) and checked with ``texture.vertex_colors``."""
    model, frame, R, t = scene
    rng = np.random.default_rng(3)
    cols = rng.integers(0, 255, (len(model.mesh.vertices), 3)).astype(np.uint8)
    vc = ObjectModel(9, TexturedMesh(model.mesh.vertices, model.mesh.faces, vertex_colors=cols),
                     model.info, features=None, edges=None)  # fmt: skip
    post = _posterior([R], [t], [0.99])
    out = texture_check(post, vc, frame, None, [], np.zeros(0, int), EstimateConfig())
    assert np.array_equal(out.log_weight, post.log_weight) and "skipped" in out.meta["texture"]
    on = texture_check(post, vc, frame, None, [], np.zeros(0, int),
                       EstimateConfig(texture={"vertex_colors": True}))  # fmt: skip
    assert "families" in on.meta["texture"]


def test_a_half_turn_symmetry_alone_is_no_ring():
    """A box with models_info's half-turn about its long axis (the egg box's kind): no ring to
    scan (the shape is not round about it), so only its twins are compared."""
    x, y, z = 0.03, 0.05, 0.08
    v = np.array([[sx * x, sy * y, sz * z] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])  # fmt: skip
    half = np.diag([-1.0, -1.0, 1.0, 1.0])
    mesh = TexturedMesh(v, f)
    model = ObjectModel(3, mesh, compute_model_info(mesh, [half]), features=None, edges=None)
    cfg = EstimateConfig()
    assert ring_axis(model, cfg.twins, cfg.shape_symmetry_tol_frac) is None
