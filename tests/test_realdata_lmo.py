"""Real data: depth-only oriented points on the LM-O frame (scene 2, image 3, Kinect v1).

Skips when ../shared/realdata is absent. The fast test estimates three objects directly from
their meshes (no teaching: the oriented-point source needs only the mesh and models_info);
the slow one runs teach -> estimate -> evaluate on all eight through the CLI.
"""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "realdata" / "lmo_test_000002_im000003"
SCENE = REAL / "test" / "000002"
pytestmark = [
    pytest.mark.realdata,
    pytest.mark.skipif(not REAL.is_dir(), reason="../shared/realdata is absent"),
]


def _mode(m):
    from mpgpose.geometry import from_chart, quat_to_matrix

    k = int(np.argmax(m.log_weight))
    return quat_to_matrix(from_chart(m.tangent[k], m.mean[k, :3])), m.mean[k, 3:]


@pytest.mark.parametrize("obj_id", [8, 11, 12])  # driller, glue (symmetric), holepuncher
def test_oriented_points_find_lmo_objects_from_depth(obj_id):
    from mpgpose.evaluation.metrics import mssd, symmetry_transformations
    from mpgpose.io.bop import read_models_info
    from mpgpose.objects.mesh import load_mesh
    from mpgpose.objects.model import ObjectModel
    from mpgpose.pipeline.config import EstimateConfig
    from mpgpose.pipeline.estimator import estimate_object
    from mpgpose.pipeline.frames import SceneFrames

    sf = SceneFrames(SCENE, 2, gt_boxes=True)
    frame = sf.load(3, [obj_id]).frame
    info = read_models_info(REAL / "models" / "models_info.json")[obj_id]
    mesh = load_mesh(REAL / "models" / f"obj_{obj_id:06d}.ply", unit="mm")
    model = ObjectModel(obj_id, mesh, info, features=None, edges=None)
    est = estimate_object(frame, model, EstimateConfig(features=["oriented_points"]))
    gt = next(p for p in sf.gt[3] if p.obj_id == obj_id)
    U, _, Vt = np.linalg.svd(gt.R_cam_obj)  # LINEMOD GT rotations are not quite orthonormal
    R, t = _mode(est.mixture)
    R_sym, t_sym = symmetry_transformations(info)
    err = mssd(R, t, U @ Vt, gt.t_cam_obj, mesh.vertices, R_sym, t_sym)
    assert err < 0.1 * info.diameter, f"MSSD {err * 1000:.1f} mm"


def test_default_configuration_chooses_depth_for_an_untextured_lmo_object():
    """``features: auto`` (the default) on the real frame: a model without taught descriptors
    gets oriented points (its GT box has depth), the choice is recorded in the meta, and the
    driller is found (MSSD < 0.1 d, the same reference as above)."""
    from mpgpose.evaluation.metrics import mssd, symmetry_transformations
    from mpgpose.io.bop import read_models_info
    from mpgpose.objects.mesh import load_mesh
    from mpgpose.objects.model import ObjectModel
    from mpgpose.pipeline.config import EstimateConfig
    from mpgpose.pipeline.estimator import estimate_object
    from mpgpose.pipeline.frames import SceneFrames

    obj_id = 8
    sf = SceneFrames(SCENE, 2, gt_boxes=True)
    frame = sf.load(3, [obj_id]).frame
    info = read_models_info(REAL / "models" / "models_info.json")[obj_id]
    mesh = load_mesh(REAL / "models" / f"obj_{obj_id:06d}.ply", unit="mm")
    model = ObjectModel(obj_id, mesh, info, features=None, edges=None)
    est = estimate_object(frame, model, EstimateConfig())
    src = est.mixture.meta["sources"]
    assert src["rule"] == "auto" and src["chosen"] == ["oriented_points"], src
    gt = next(p for p in sf.gt[3] if p.obj_id == obj_id)
    U, _, Vt = np.linalg.svd(gt.R_cam_obj)
    R, t = _mode(est.mixture)
    err = mssd(R, t, U @ Vt, gt.t_cam_obj, mesh.vertices, *symmetry_transformations(info))
    assert err < 0.1 * info.diameter, f"MSSD {err * 1000:.1f} mm"


@pytest.mark.slow
def test_lmo_cli_eight_objects_at_least_half_within_mssd_tenth(tmp_path):
    from mpgpose.cli.main import app

    models = tmp_path / "models"
    models.mkdir()
    ids = [1, 5, 6, 8, 9, 10, 11, 12]
    for o in ids:
        shutil.copy(REAL / "models" / f"obj_{o:06d}.ply", models)
    shutil.copy(REAL / "models" / "models_info.json", models)
    run = CliRunner()
    obj_args = [a for o in ids for a in ("--obj-id", str(o))]
    res = run.invoke(app, ["teach", str(models), *obj_args, "--views", "12", "--distances",
                           "0.6", "--no-progress"])  # fmt: skip
    assert res.exit_code == 0, res.output
    cfg = tmp_path / "op.yaml"
    cfg.write_text("features: [oriented_points]\n")
    out = tmp_path / "out"
    res = run.invoke(app, ["estimate", str(SCENE), "--model", str(models), "--gt-boxes", "--out",
                           str(out), "--config", str(cfg), "--no-progress"])  # fmt: skip
    assert res.exit_code == 0, res.output
    res = run.invoke(app, ["evaluate", str(out), "--dataset", str(SCENE), "--models", str(models),
                           "--seed", "0"])  # fmt: skip
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader(open(out / "evaluation.csv")))
    ok = {r["method"]: 0 for r in rows}
    for r in rows:
        ok[r["method"]] += int(r["correct_mssd_0.1d"])
    assert ok["mpgpose"] >= 4, ok
    assert ok["mpgpose"] >= ok["pnp"], ok
