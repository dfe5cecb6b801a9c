"""Shipped object models, mesh/BOP I/O, taught-feature format and edges."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from regen_compare import compare_file

from mpgpose.errors import InputError
from mpgpose.io.bop import GtPose, read_models_info, read_scene_gt, write_scene_gt
from mpgpose.objects.edges import extract_edges, load_edges
from mpgpose.objects.features import load_features
from mpgpose.objects.mesh import TexturedMesh, load_mesh, save_ply_mm
from mpgpose.objects.model import find_models, load_model

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"


def test_salt_box_geometry_and_texture():
    m = load_mesh(MODELS / "obj_000001.ply")
    ext = (m.vertices.max(0) - m.vertices.min(0)) * 1000
    np.testing.assert_allclose(ext, [70, 40, 130], atol=1e-3)
    assert m.texture is not None and m.texture.shape[0] > 500
    # every face shows texture with contrast (not a flat colour)
    assert m.texture.std() > 30
    info = read_models_info(MODELS / "models_info.json")
    assert info[1].diameter == pytest.approx(np.sqrt(0.07**2 + 0.04**2 + 0.13**2), rel=1e-6)


def test_can_symmetry_is_a_rotation_about_z():
    info = read_models_info(MODELS / "models_info.json")[2]
    assert len(info.symmetries_discrete) == 2
    for T in info.symmetries_discrete:
        R = T[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-5)
        np.testing.assert_allclose(R[:, 2], [0, 0, 1], atol=1e-6)
        ang = np.degrees(np.arctan2(R[1, 0], R[0, 0])) % 360
        assert min(abs(ang - 120), abs(ang - 240)) < 1e-3


def test_make_models_regenerates(tmp_path):
    """The committed meshes, textures and models_info are what make_models.py writes (in value)."""
    subprocess.run([sys.executable, str(ROOT / "scripts" / "make_models.py"), "--out",
                    str(tmp_path)], check=True, capture_output=True)  # fmt: skip
    for name in ("obj_000001.ply", "obj_000001.png", "obj_000002.ply", "obj_000002.png",
                 "models_info.json"):  # fmt: skip
        compare_file(tmp_path / name, MODELS / name)


def test_ply_roundtrip_vertex_colours(tmp_path):
    rng = np.random.default_rng(1)
    v = rng.normal(size=(10, 3)) * 0.05
    f = np.array([[0, 1, 2], [2, 3, 4], [5, 6, 7], [7, 8, 9]])
    c = rng.integers(0, 255, (10, 3)).astype(np.uint8)
    save_ply_mm(TexturedMesh(v, f, vertex_colors=c), tmp_path / "obj_000007.ply")
    m = load_mesh(tmp_path / "obj_000007.ply")
    np.testing.assert_allclose(m.vertices, v, atol=1e-6)  # float32 mm
    np.testing.assert_array_equal(m.vertex_colors, c)
    assert m.texture is None


def test_scene_gt_roundtrip_mm(tmp_path):
    R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    write_scene_gt(tmp_path / "g.json", {3: [GtPose(5, R, np.array([0.1, -0.02, 0.9]))]})
    raw = json.loads((tmp_path / "g.json").read_text())
    assert raw["3"][0]["cam_t_m2c"] == [100.0, -20.0, 900.0]
    g = read_scene_gt(tmp_path / "g.json")[3][0]
    np.testing.assert_allclose(g.t_cam_obj, [0.1, -0.02, 0.9])
    q = g.quaternion_wxyz()
    np.testing.assert_allclose(q, [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)


def test_bop_loader_names_field(tmp_path):
    (tmp_path / "g.json").write_text(
        '{"0": [{"cam_R_m2c": [1,0,0], "cam_t_m2c": [0,0,1], "obj_id": 1}]}'
    )
    with pytest.raises(InputError, match=r"0\[0\]\.cam_R_m2c"):
        read_scene_gt(tmp_path / "g.json")


def test_taught_model_loads_and_is_consistent():
    m = load_model(MODELS, obj_id=1)
    f = m.features
    assert len(f) > 1000
    assert f.descriptors.dtype == np.float32 and f.descriptors.shape == (len(f), 128)
    np.testing.assert_allclose(np.abs((f.normals * f.ref_dirs).sum(1)).max(), 0, atol=1e-6)
    # taught points lie on the box surface: one coordinate at +-half extent
    half = np.array([0.035, 0.02, 0.065])
    on_face = np.min(np.abs(np.abs(f.positions) - half), axis=1)
    assert np.percentile(on_face, 99) < 2e-4
    # normals are the box face normals there
    k = np.argmin(np.abs(np.abs(f.positions) - half), axis=1)
    assert np.median(np.abs(f.normals[np.arange(len(f)), k])) > 0.999
    assert m.edges is not None and len(m.edges) == 12
    # where stored shape features would be looked for: the taught folder, however it was named
    assert m.taught_dir == MODELS / "taught" / "obj_000001"
    assert (
        load_model(MODELS / "taught" / "obj_000001").taught_dir == MODELS / "taught" / "obj_000001"
    )


def test_feature_loader_errors(tmp_path):
    src = MODELS / "taught" / "obj_000002"
    d = tmp_path / "t"
    shutil.copytree(src, d)
    hdr = json.loads((d / "features.json").read_text())
    hdr["format"] = "other/9"
    (d / "features.json").write_text(json.dumps(hdr))
    with pytest.raises(InputError, match="format"):
        load_features(d)
    hdr["format"] = "mpgpose.features/1"
    (d / "features.json").write_text(json.dumps(hdr))
    load_features(d)
    csv = (d / "features.csv").read_text().splitlines()
    (d / "features.csv").write_text("\n".join(csv[:-1]) + "\n")
    with pytest.raises(InputError, match="checksum"):
        load_features(d)
    del hdr["table"]["sha256"]
    (d / "features.json").write_text(json.dumps(hdr))
    with pytest.raises(InputError, match="rows but count"):
        load_features(d)
    (d / "descriptors.npy").unlink()
    with pytest.raises(InputError, match="descriptor.file"):
        load_features(d)
    with pytest.raises(InputError, match="run `mpgpose teach`"):
        load_features(tmp_path / "nothing")


def test_box_edges_length_classes():
    e = extract_edges(load_mesh(MODELS / "obj_000001.ply"))
    assert len(e) == 12
    assert e.class_names == ["short", "medium", "long"]
    for k, L in enumerate([0.04, 0.07, 0.13]):
        np.testing.assert_allclose(e.lengths[e.length_class == k], L, atol=1e-6)
    np.testing.assert_allclose(e.dihedral_deg, 90, atol=1e-4)
    # the two face normals of each edge are perpendicular to it
    assert np.abs((e.normal_a * e.directions).sum(1)).max() < 1e-9
    assert np.abs((e.normal_b * e.directions).sum(1)).max() < 1e-9


def test_edge_symmetry_classes_of_a_symmetric_box(tmp_path):
    # a cube with the 180-degree rotation about z as symmetry: vertical edges pair up
    from mpgpose.objects.shipped import make_salt_box

    box = make_salt_box(np.random.default_rng(0), (50.0, 50.0, 50.0))
    T = np.diag([-1.0, -1.0, 1.0, 1.0])
    e = extract_edges(box, [T])
    assert len(e) == 12 and len(set(e.length_class)) == 1
    assert len(set(e.sym_class)) == 6
    save = tmp_path / "edges.json"
    from mpgpose.objects.edges import save_edges

    save_edges(save, e)
    e2 = load_edges(save)
    np.testing.assert_allclose(e2.p0, e.p0)
    np.testing.assert_array_equal(e2.sym_class, e.sym_class)


def test_find_models_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        find_models(tmp_path / "missing")
    with pytest.raises(InputError, match="no obj_"):
        find_models(tmp_path)
    with pytest.raises(InputError, match="object 9 not found"):
        find_models(MODELS, [9])
