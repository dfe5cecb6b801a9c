"""Shape features stored with the taught model (``shape_features.npz``, docs/models.md)."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from cli_run import cli

from mpgpose.errors import InputError
from mpgpose.objects import shape_features as sfm
from mpgpose.objects.mesh import save_ply_mm
from mpgpose.objects.model import load_model


@pytest.fixture(scope="module")
def taught_box(tmp_path_factory) -> Path:
    """A BOP models/ folder with a 60 x 40 x 100 mm box taught by ``mpgpose teach`` (no SIFT)."""
    from mpgpose.objects.shipped import make_salt_box

    folder = tmp_path_factory.mktemp("models")
    box = make_salt_box(np.random.default_rng(3), (60.0, 40.0, 100.0))
    save_ply_mm(box, folder / "obj_000001.ply")
    main_cli = pytest.importorskip("mpgpose.cli.main")
    with pytest.raises(SystemExit) as e:
        main_cli.main(["teach", str(folder), "--views", "0", "--no-edges", "--no-progress"])
    assert e.value.code == 0
    return folder


def _params(**kw) -> dict:
    return {**sfm.DEFAULT_PARAMS, **kw}


def test_default_params_are_the_estimators_defaults():
    from mpgpose.pipeline.config import EstimateConfig

    oc = EstimateConfig().oriented_points  # the section oriented_source reads
    assert sfm.DEFAULT_PARAMS == sfm.shape_params(
        oc.voxel_frac, oc.fpfh_radius_frac, oc.ppf_angle_deg, oc.ppf_max_per_bin
    )


def test_stored_features_equal_rebuilt_ones(taught_box, monkeypatch):
    path = taught_box / "taught" / "obj_000001" / sfm.FILE_NAME
    assert path.is_file()
    model = load_model(taught_box, obj_id=1)
    ref = sfm.build_shape_features(model.mesh, model.info.diameter, sfm.DEFAULT_PARAMS)

    def no_build(*a, **k):
        raise AssertionError("rebuilt although a matching file is stored")

    monkeypatch.setattr(sfm, "build_shape_features", no_build)
    got = sfm.shape_features(model, *sfm.DEFAULT_PARAMS.values())
    assert got.voxel == pytest.approx(ref.voxel, rel=1e-12)
    for a, b in ((got.coarse, ref.coarse), (got.dense, ref.dense)):
        np.testing.assert_allclose(a.points, b.points, atol=1e-9)
        np.testing.assert_allclose(a.normals, b.normals, atol=1e-9)
    np.testing.assert_allclose(got.coarse.fpfh, ref.coarse.fpfh, atol=1e-6)
    np.testing.assert_array_equal(got.ppf.keys, ref.ppf.keys)  # integers: exact
    np.testing.assert_array_equal(got.ppf.ref, ref.ppf.ref)
    np.testing.assert_allclose(got.ppf.alpha, ref.ppf.alpha, atol=1e-9)
    np.testing.assert_allclose(got.ppf.R_g, ref.ppf.R_g, atol=1e-9)
    assert got.ppf.max_dist == pytest.approx(ref.ppf.max_dist, rel=1e-12)
    assert got.ppf.dist_step == pytest.approx(ref.ppf.dist_step, rel=1e-12)
    assert got.ppf.angle_step == pytest.approx(ref.ppf.angle_step, rel=1e-12)


def _count_builds(monkeypatch) -> list:
    calls: list = []
    real = sfm.build_shape_features

    def counting(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(sfm, "build_shape_features", counting)
    return calls


def test_other_parameters_rebuild(taught_box, monkeypatch):
    calls = _count_builds(monkeypatch)
    model = load_model(taught_box, obj_id=1)
    sf = sfm.shape_features(model, **{**_params(voxel_frac=0.08)})
    assert calls == [1]
    # the rebuilt voxel is the requested one, not the stored file's
    assert sf.voxel == pytest.approx(0.08 * model.info.diameter, rel=1e-12)


def _rewrite_header(src: Path, dst: Path, **changes) -> None:
    with zipfile.ZipFile(src) as z:
        members = {n: z.read(n) for n in z.namelist()}
    import io

    h = json.loads(bytes(np.load(io.BytesIO(members["header.npy"]))).decode())
    h.update(changes)
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.frombuffer(json.dumps(h).encode(), np.uint8))
    members["header.npy"] = buf.getvalue()
    with zipfile.ZipFile(dst, "w") as z:
        for n, b in members.items():
            z.writestr(n, b)


@pytest.mark.parametrize("change", [{"builder_version": 0}, {"mesh_sha256": "0" * 64},
                                    {"diameter_m": 0.5}])  # fmt: skip
def test_stale_file_is_rebuilt(taught_box, tmp_path, monkeypatch, change):
    import shutil

    tdir = tmp_path / "taught"
    shutil.copytree(taught_box / "taught" / "obj_000001", tdir)
    # features.json names the mesh relative to the folder: point it back at the original
    hj = json.loads((tdir / "features.json").read_text())
    hj["mesh"] = str((taught_box / "obj_000001.ply").resolve())
    (tdir / "features.json").write_text(json.dumps(hj))
    _rewrite_header(taught_box / "taught" / "obj_000001" / sfm.FILE_NAME, tdir / sfm.FILE_NAME,
                    **change)  # fmt: skip
    calls = _count_builds(monkeypatch)
    model = load_model(tdir)
    sf = sfm.shape_features(model, *sfm.DEFAULT_PARAMS.values())
    assert calls == [1] and len(sf.coarse) > 100


@pytest.mark.parametrize("content", [b"not a zip at all", b"PK\x03\x04 truncated"])
def test_corrupt_file_is_an_input_error_naming_it(taught_box, tmp_path, content):
    p = tmp_path / sfm.FILE_NAME
    p.write_bytes(content)
    with pytest.raises(InputError) as e:
        sfm.load_shape_features(p, sfm.DEFAULT_PARAMS, 0.1, "0" * 64)
    assert str(p) in str(e.value)


def test_wrong_shape_is_an_input_error(taught_box, tmp_path):
    src = taught_box / "taught" / "obj_000001" / sfm.FILE_NAME
    with zipfile.ZipFile(src) as z:
        members = {n: z.read(n) for n in z.namelist()}
    import io

    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.zeros((5, 2)))
    members["coarse_points.npy"] = buf.getvalue()
    p = tmp_path / sfm.FILE_NAME
    with zipfile.ZipFile(p, "w") as z:
        for n, b in members.items():
            z.writestr(n, b)
    with pytest.raises(InputError) as e:
        sfm.load_shape_features(p, sfm.DEFAULT_PARAMS, 0.1, "0" * 64)
    assert "coarse_points" in str(e.value) and str(p) in str(e.value)


def test_corrupt_file_stops_loading_and_teach_replaces_it(taught_box, tmp_path, capfd):
    """A corrupt file in a models/ folder: InputError naming it; re-teaching writes a good one."""
    import shutil

    models = tmp_path / "models"
    shutil.copytree(taught_box, models)
    (models / "taught" / "obj_000001" / sfm.FILE_NAME).write_bytes(b"garbage")
    model = load_model(models, obj_id=1)
    with pytest.raises(InputError, match="shape_features.npz"):
        sfm.shape_features(model, *sfm.DEFAULT_PARAMS.values())
    code, out, err = cli(capfd, "teach", models, "--views", "0", "--no-edges", "--no-progress")
    assert code == 0  # re-teaching replaces the corrupt file
    assert sfm.load_shape_features(models / "taught" / "obj_000001" / sfm.FILE_NAME,
                                   sfm.DEFAULT_PARAMS, model.info.diameter,
                                   sfm.mesh_digest(model.mesh)) is not None  # fmt: skip
