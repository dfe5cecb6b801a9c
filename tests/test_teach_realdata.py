"""Teaching a real BOP models/ folder (LINEMOD, per-vertex colours) and real reference frames."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from mpgpose.cli.main import app
from mpgpose.objects.model import load_model

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "realdata" / "lmo_test_000002_im000003"
pytestmark = [
    pytest.mark.realdata,
    pytest.mark.skipif(not REAL.is_dir(), reason="../shared/realdata is absent"),
]


def test_teach_lmo_can_from_renders_and_real_frame(tmp_path):
    out = tmp_path / "taught"
    res = CliRunner().invoke(app, [
        "teach", str(REAL / "models"), "--obj-id", "5", "--views", "12", "--distances", "0.6",
        "--images", str(REAL / "test" / "000002"), "--min-obs", "1", "--out", str(out),
        "--no-progress",
    ])  # fmt: skip
    assert res.exit_code == 0, res.output
    m = load_model(out)
    assert m.obj_id == 5 and m.mesh.vertex_colors is not None
    f = m.features
    assert len(f) > 20
    assert (f.source == 1).sum() > 5  # keypoints from the real Kinect frame
    ext = m.info.size_xyz
    lo = m.info.min_xyz
    assert ((f.positions >= lo - 1e-3) & (f.positions <= lo + ext + 1e-3)).all()
