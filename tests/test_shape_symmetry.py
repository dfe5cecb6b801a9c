"""Shape symmetries of meshes (objects/shape_symmetry.py), against meshes whose symmetries are
known by construction, and the exact surface moments against Monte Carlo sampling."""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from mpgpose.geometry.surface import sample_surface
from mpgpose.objects.shape_symmetry import near_twins, shape_symmetries, surface_moments

R0 = Rotation.from_euler("xyz", [25, -40, 70], degrees=True).as_matrix()
T0 = np.array([0.01, -0.02, 0.005])


def _placed(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray, float]:
    v = np.asarray(mesh.vertices) @ R0.T + T0  # off the origin, axes not the frame's
    d = float(np.max(np.linalg.norm(v[:, None] - v[None], axis=2)))
    return v, np.asarray(mesh.faces), d


def _is_half_turn_about(T, axis, centre) -> bool:
    R = T[:3, :3]
    return (np.isclose(np.trace(R), -1, atol=1e-6) and np.allclose(R @ axis, axis, atol=1e-6)
            and np.allclose(R @ centre + T[:3, 3], centre, atol=1e-9))  # fmt: skip


def test_a_box_has_its_three_half_turns():
    v, f, d = _placed(trimesh.creation.box(extents=[0.07, 0.04, 0.13]))
    syms = shape_symmetries(v, f, d)
    assert len(syms) == 3
    for axis in R0.T:  # the box's own axes, in the placed frame
        assert sum(_is_half_turn_about(T, axis, T0) for T in syms) == 1


def test_a_cone_has_only_the_half_turn_about_its_axis():
    v, f, d = _placed(trimesh.creation.cone(radius=0.03, height=0.1, sections=64))
    syms = shape_symmetries(v, f, d)
    centre, _ = surface_moments(v, f)
    assert len(syms) == 1 and _is_half_turn_about(syms[0], R0[:, 2], centre)


def test_a_generic_tetrahedron_has_none_and_known_ones_are_tested_too():
    v = np.array([[0, 0, 0], [0.1, 0, 0], [0.02, 0.07, 0], [0.03, 0.02, 0.09]])
    f = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    d = 0.12
    assert shape_symmetries(v, f, d) == []
    # a "known" symmetry the shape does not have is not kept
    fake = np.eye(4)
    fake[:3, :3] = np.diag([-1.0, -1.0, 1.0])
    assert shape_symmetries(v, f, d, known=[fake]) == []


def test_surface_moments_match_monte_carlo():
    mesh = trimesh.creation.box(extents=[0.07, 0.04, 0.13])
    v = np.asarray(mesh.vertices).copy()
    v[0] += [0.01, 0.004, -0.02]  # no longer a box: no symmetry helps the moments
    v = v @ R0.T + T0
    f = np.asarray(mesh.faces)
    c, cov = surface_moments(v, f)
    p, _ = sample_surface(v, f, 400_000, np.random.default_rng(0))
    assert np.linalg.norm(c - p.mean(axis=0)) < 2e-4
    assert np.allclose(cov, np.cov(p.T), rtol=0.02, atol=2e-6)


def _nubbed_box() -> trimesh.Trimesh:
    """A 10 x 6 x 4 cm box with a 1.2 cm peg under its bottom, towards +x: no exact half-turn
    left, but each is off by the peg only."""
    box = trimesh.creation.box(extents=[0.10, 0.06, 0.04])
    peg = trimesh.creation.box(extents=[0.012, 0.012, 0.025])
    peg.apply_translation([0.03, 0.0, -0.0325])
    return trimesh.util.concatenate([box, peg])


def test_near_twins_of_a_box_with_a_peg_are_its_half_turns():
    v, f, d = _placed(_nubbed_box())
    exact = shape_symmetries(v, f, d)
    assert exact == []
    tw = near_twins(v, f, d, exact)
    assert len(tw["T"]) == 3 and not tw["ring"].any()
    assert np.all((tw["excess"] > 0) & (tw["excess"] < 0.012))
    for axis in R0.T:  # each half-turn about the box's own axes (placed frame) is one twin
        errs = [Rotation.from_matrix(T[:3, :3].T @ (2 * np.outer(axis, axis) - np.eye(3)))
                .magnitude() for T in tw["T"]]  # fmt: skip
        assert min(errs) < np.deg2rad(2.0)
    # the twins fix the box's centre (the peg is trimmed away), within 1 mm
    for T in tw["T"]:
        assert np.linalg.norm(T[:3, :3] @ T0 + T[:3, 3] - T0) < 1e-3


def test_near_twins_of_a_cylinder_with_a_knob_form_a_ring():
    body = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=96)
    knob = trimesh.creation.box(extents=[0.012, 0.012, 0.02])
    knob.apply_translation([0.045, 0.0, 0.0])
    v, f, d = _placed(trimesh.util.concatenate([body, knob]))
    exact = shape_symmetries(v, f, d)
    tw = near_twins(v, f, d, exact)
    ring = tw["ring"]
    assert ring.sum() >= 4
    axis = R0[:, 2]  # the cylinder's axis, placed
    assert np.all(np.abs(tw["axis"][ring] @ axis) > np.cos(np.deg2rad(2)))
    # the ring's axis runs through the body's centre (T0), not the knob-shifted centroid
    off = tw["centre"][ring] - T0
    assert np.max(np.linalg.norm(off - np.outer(off @ axis, axis), axis=1)) < 1e-3
    assert np.allclose(tw["step"][ring], np.deg2rad(30.0))
