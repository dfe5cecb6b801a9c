"""Renderer and ground-truth sanity: rendered model depth vs the committed depth images."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from mpgpose.io.bop import image_path, read_depth, read_scene_camera, read_scene_gt
from mpgpose.objects.mesh import load_mesh
from mpgpose.objects.render import RenderItem, look_at, project, render
from mpgpose.synth.noise import depth_sigma, noisy_depth

ROOT = Path(__file__).resolve().parents[1]
SETS = ["saltbox_rgbd", "saltbox_stereo", "can_rgbd"]


@pytest.mark.parametrize("name", SETS)
def test_gt_depth_agrees_with_depth_image(name):
    scene = ROOT / "data_samples" / name
    cams = read_scene_camera(scene / "scene_camera.json")
    gts = read_scene_gt(scene / "scene_gt.json")
    for im, lst in gts.items():
        for j, g in enumerate(lst):
            mesh = load_mesh(ROOT / "models" / f"obj_{g.obj_id:06d}.ply")
            meas = read_depth(image_path(scene, "depth", im), cams[im].depth_scale)
            h, w = meas.shape
            r = render([RenderItem(mesh, g.T_cam_obj)], cams[im].K, w, h, shade=False)
            vis = cv2.imread(str(scene / "mask_visib" / f"{im:06d}_{j:06d}.png"), -1) > 0
            sel = vis & (meas > 0) & (r.depth > 0)
            assert sel.sum() > 200
            diff = meas[sel] - r.depth[sel]
            sig = depth_sigma(r.depth[sel], 0.0005, 0.0015)
            q = cams[im].depth_scale / 1000 / np.sqrt(12)  # quantization
            assert abs(np.median(diff)) < np.median(sig), (name, im)
            assert np.median(np.abs(diff)) < np.median(np.sqrt(sig**2 + q**2))


def test_projected_vertices_fall_on_rendered_silhouette():
    mesh = load_mesh(ROOT / "models" / "obj_000001.ply")
    K = np.array([[580.0, 0, 300.0], [0, 590.0, 250.0], [0, 0, 1]])
    T = look_at([0.3, -0.4, 0.25], [0.01, 0.0, 0.0], [0, 0, 1])
    r = render([RenderItem(mesh, T)], K, 640, 480, shade=False)
    # the box face centres (independent of the ray caster) project inside the mask
    c = np.array([[0.035, 0, 0], [0, -0.02, 0], [0, 0, 0.065], [-0.035, 0, 0], [0, 0.02, 0]])
    p_cam = c @ T[:3, :3].T + T[:3, 3]
    uv = project(K, p_cam)
    n_obj = c / np.linalg.norm(c, axis=1, keepdims=True)
    n_cam = n_obj @ T[:3, :3].T
    front = (n_cam * p_cam).sum(1) < 0
    for (x, y), f in zip(uv, front, strict=True):
        if f:
            assert r.item[int(round(y)), int(round(x))] == 0
            z = r.depth[int(round(y)), int(round(x))]
            assert z > 0
    # the rendered depth at a face centre equals its camera z
    k = int(np.nonzero(front)[0][0])
    x, y = uv[k]
    assert r.depth[int(round(y)), int(round(x))] == pytest.approx(p_cam[k, 2], abs=2e-3)


def test_depth_noise_model_statistics():
    rng = np.random.default_rng(3)
    z = np.full((400, 400), 1.0)
    cos_i = np.ones_like(z)
    d = noisy_depth(z, cos_i, rng, a=0.0005, b=0.0015, grazing_deg=78, edge_jump=0.02,
                    edge_drop=0.7, dropout=0.01, max_range=3)  # fmt: skip
    valid = d > 0
    assert abs(valid.mean() - 0.99) < 0.005
    assert np.std(d[valid] - 1.0) == pytest.approx(0.002, rel=0.03)
    # grazing surfaces and edges lose depth
    cos_i[:, :200] = 0.1
    z[:, 300:] = 1.5
    d = noisy_depth(z, cos_i, rng, a=0.0005, b=0.0015, grazing_deg=78, edge_jump=0.02,
                    edge_drop=1.0, dropout=0.0, max_range=3)  # fmt: skip
    assert (d[:, :200] == 0).all()
    assert (d[:, 299:301] == 0).all()
    assert (d[:, 210:290] > 0).all()
