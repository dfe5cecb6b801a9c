"""CI regression run: estimate + evaluate on data_samples/, guarded by stored thresholds.

Exactly what a user's CI would do: `mpgpose evaluate --thresholds FILE` exits 1 with a table when a
metric falls short. Thresholds live in tests/regression/*.yaml with the values they were set from.
"""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "mpgpose.cli.main", *map(str, args)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)  # fmt: skip


@pytest.mark.parametrize(
    "dataset,extra,thresholds",
    [
        ("saltbox_rgbd", [], "saltbox_rgbd.yaml"),
        ("saltbox_stereo", ["--source", "stereo"], "saltbox_stereo.yaml"),
    ],
)
def test_samples_meet_thresholds(tmp_path, dataset, extra, thresholds):
    out = tmp_path / "out"
    data = ROOT / "data_samples" / dataset
    r = _cli("estimate", data, "--model", ROOT / "models/taught/obj_000001", "--out", out,
             "--no-progress", *extra)  # fmt: skip
    assert r.returncode == 0, r.stderr
    r = _cli("evaluate", out, "--dataset", data, "--models", ROOT / "models", "--seed", 0,
             "--thresholds", ROOT / "tests/regression" / thresholds, "-q")  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
