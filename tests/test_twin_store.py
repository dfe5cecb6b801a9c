"""Shape symmetries and near twins stored with the taught model (``shape_twins.json``).

The reference is the search itself run on the mesh (objects/shape_symmetry.py), compared by
value within a tolerance, never by bytes.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mpgpose.errors import InputError
from mpgpose.objects import shape_symmetry as ss
from mpgpose.objects import twin_store as ts
from mpgpose.objects.model import load_model
from mpgpose.objects.shape_features import mesh_digest

ROOT = Path(__file__).resolve().parents[1]
CAN = ROOT / "models" / "taught" / "obj_000002"  # 5 shape symmetries, 8 near (ring) twins
P = ts.DEFAULT_PARAMS


def _model(tdir):
    """The shipped can with its taught folder pointed at ``tdir`` (its caches empty)."""
    m = load_model(CAN)
    m.taught_dir = tdir
    return m


def _search(m) -> tuple[list, dict]:
    """The search on the mesh, no file involved."""
    syms = ss.shape_symmetries(m.mesh.vertices, m.mesh.faces, float(m.info.diameter),
                               m.info.symmetries_discrete, P["tol_frac"])  # fmt: skip
    near = ss.near_twins(m.mesh.vertices, m.mesh.faces, float(m.info.diameter), syms,
                         P["near_tol_frac"], P["ring_step_deg"])  # fmt: skip
    return syms, near


@pytest.fixture(scope="module")
def reference():
    return _search(_model(None))


def _no_search(monkeypatch):
    def fail(*a, **k):
        raise AssertionError("searched although a matching file is stored")

    monkeypatch.setattr(ss, "near_twins", fail)
    monkeypatch.setattr(ss, "shape_symmetries", fail)


def _assert_same(got_syms, got_near, ref_syms, ref_near):
    assert len(got_syms) == len(ref_syms) and len(got_near["T"]) == len(ref_near["T"])
    np.testing.assert_allclose(np.reshape(got_syms, (-1, 4, 4)), np.reshape(ref_syms, (-1, 4, 4)),
                               rtol=0, atol=1e-12)  # fmt: skip
    for k in ("T", "excess", "axis", "centre", "step"):
        np.testing.assert_allclose(got_near[k], ref_near[k], rtol=0, atol=1e-12, err_msg=k)
    assert np.array_equal(got_near["ring"], ref_near["ring"])


def test_default_params_are_the_estimators_defaults():
    from mpgpose.pipeline.config import EstimateConfig

    c = EstimateConfig()
    assert P == ts.twin_params(c.shape_symmetry.tol_frac, c.twins.near_tol_frac,
                               c.twins.ring_step_deg)  # fmt: skip


def test_shipped_file_equals_the_search(reference, monkeypatch):
    m = _model(CAN)
    _no_search(monkeypatch)
    syms = ss.model_shape_symmetries(m, P["tol_frac"])
    near = ss.model_near_twins(m, P["tol_frac"], P["near_tol_frac"], P["ring_step_deg"])
    _assert_same(syms, near, *reference)
    assert len(near["T"]) == 8 and near["ring"].all()  # the can's ring about its axis


def test_stored_file_round_trips_and_is_used(tmp_path, reference, monkeypatch):
    m = _model(tmp_path)
    ss.store_model_twins(tmp_path, m.mesh, m.info.diameter, m.info.symmetries_discrete)
    _no_search(monkeypatch)
    near = ss.model_near_twins(m, P["tol_frac"], P["near_tol_frac"], P["ring_step_deg"])
    _assert_same(ss.model_shape_symmetries(m, P["tol_frac"]), near, *reference)


def test_stale_parameters_or_another_mesh_fall_back_to_the_search(tmp_path, reference):
    m = _model(tmp_path)
    syms, near = reference
    d, dig = float(m.info.diameter), mesh_digest(m.mesh)
    known = m.info.symmetries_discrete
    other = {**P, "near_tol_frac": 0.02}
    ts.save_twins(tmp_path, syms, near, other, d, dig, known)
    path = tmp_path / ts.FILE_NAME
    assert ts.load_twins(path, P, d, dig, known) is None  # other near_tol_frac: stale
    assert ts.load_twins(path, {"tol_frac": P["tol_frac"]}, d, dig, known) is not None
    ts.save_twins(tmp_path, syms, near, P, d, "0" * 64, known)  # another mesh's digest
    assert ts.load_twins(path, P, d, dig, known) is None
    ts.save_twins(tmp_path, syms, near, P, d + 1e-3, dig, known)  # another diameter
    assert ts.load_twins(path, P, d, dig, known) is None
    ts.save_twins(tmp_path, syms, near, P, d, dig, [])  # other models_info symmetries
    assert ts.load_twins(path, P, d, dig, known) is None
    # the model falls back to the search: poison the stale file's twins, get the true ones
    poisoned = {**near, "T": np.repeat(np.eye(4)[None], len(near["T"]), 0)}
    ts.save_twins(tmp_path, syms, poisoned, other, d, dig, known)
    got = ss.model_near_twins(m, P["tol_frac"], P["near_tol_frac"], P["ring_step_deg"])
    _assert_same(ss.model_shape_symmetries(m, P["tol_frac"]), got, syms, near)


@pytest.mark.parametrize(
    "text, field",
    [
        ("not json {", None),
        ('{"format": "mpgpose.features/1"}', "format"),
        ('{"format": "mpgpose.shape_twins/1", "near_twins": []}', "near_twins"),
    ],
)
def test_corrupt_file_is_a_clear_error(tmp_path, text, field):
    (tmp_path / ts.FILE_NAME).write_text(text)
    m = _model(tmp_path)
    with pytest.raises(InputError) as e:
        ss.model_near_twins(m, P["tol_frac"], P["near_tol_frac"], P["ring_step_deg"])
    assert ts.FILE_NAME in str(e.value) and e.value.field == field
    assert "\n" not in str(e.value)


def test_malformed_arrays_name_the_field(tmp_path, reference):
    m = _model(tmp_path)
    ss.store_model_twins(tmp_path, m.mesh, m.info.diameter, m.info.symmetries_discrete)
    path = tmp_path / ts.FILE_NAME
    doc = json.loads(path.read_text())
    doc["near_twins"]["axis"] = [[1.0, 0.0]] * len(doc["near_twins"]["axis"])
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="expected shape") as e:
        ts.load_twins(path, P, m.info.diameter, mesh_digest(m.mesh), m.info.symmetries_discrete)
    assert e.value.field == "near_twins.axis"
    doc = json.loads((CAN / ts.FILE_NAME).read_text())
    doc["symmetries"][0][0][0] = float("nan")
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="non-finite") as e:
        ts.load_twins(path, P, m.info.diameter, mesh_digest(m.mesh), m.info.symmetries_discrete)
    assert e.value.field == "symmetries"


def test_teach_writes_the_file(tmp_path, monkeypatch):
    from mpgpose.objects.mesh import save_ply_mm
    from mpgpose.objects.shipped import make_salt_box

    box = make_salt_box(np.random.default_rng(3), (60.0, 40.0, 100.0))
    save_ply_mm(box, tmp_path / "obj_000001.ply")
    main_cli = pytest.importorskip("mpgpose.cli.main")
    with pytest.raises(SystemExit) as e:
        main_cli.main(["teach", str(tmp_path), "--views", "0", "--no-edges", "--no-progress"])
    assert e.value.code == 0
    tdir = tmp_path / "taught" / "obj_000001"
    assert (tdir / ts.FILE_NAME).is_file()
    m = load_model(tmp_path, obj_id=1)
    _no_search(monkeypatch)  # read from the file teach wrote
    syms = ss.model_shape_symmetries(m, P["tol_frac"])
    assert len(syms) == 3  # a box's three half-turns
    near = ss.model_near_twins(m, P["tol_frac"], P["near_tol_frac"], P["ring_step_deg"])
    assert len(near["T"]) == 0  # its quarter turns change the outline by far more than 1.2 %
