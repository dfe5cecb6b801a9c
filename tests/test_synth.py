"""``mpgpose synth``: data_samples regenerate (by value), layout, stereo geometry, options."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from regen_compare import compare_trees
from typer.testing import CliRunner

from mpgpose.cli.main import app
from mpgpose.io.bop import read_scene_camera, read_scene_gt, read_scene_gt_info

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "data_samples"


def test_data_sample_regenerates(tmp_path, monkeypatch):
    """The committed can_rgbd set is what `synth` makes, by decoded value (regen_compare).

    Not by bytes: ray casting and numpy pick SIMD kernels by CPU, which flips a few depth
    values by 1 mm and a few JPEG pixels by a level or two on another machine.
    """
    monkeypatch.chdir(ROOT)
    out = tmp_path / "can_rgbd"
    res = CliRunner().invoke(app, ["synth", "-o", str(out), "--config",
                                   "configs/synth_samples.yaml", "--obj-id", "2", "--frames", "4",
                                   "--seed", "13", "--no-progress"])  # fmt: skip
    assert res.exit_code == 0, res.output
    compare_trees(out, SAMPLES / "can_rgbd")


def test_synth_old_positional_out_is_a_hidden_alias(tmp_path, monkeypatch, capfd):
    """``synth OUT`` (the old spelling) writes what ``synth -o OUT`` writes (by decoded value);
    both spellings with different folders, or neither, are one-line mistakes (exit 2)."""
    from cli_run import cli

    monkeypatch.chdir(ROOT)
    small = [
        "--obj-id",
        "1",
        "--frames",
        "1",
        "--width",
        "96",
        "--height",
        "72",
        "--fx",
        "90",
        "--fy",
        "90",
        "--cx",
        "47.5",
        "--cy",
        "35.5",
        "--supersample",
        "1",
        "--no-progress",
    ]
    res = CliRunner().invoke(app, ["synth", str(tmp_path / "new"), "--seed", "3", *small])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(app, ["synth", "--out", str(tmp_path / "old"), "--seed", "3", *small])
    assert res.exit_code == 0, res.output
    compare_trees(tmp_path / "new", tmp_path / "old")
    for args, needle in (([str(tmp_path / "a"), "-o", str(tmp_path / "b")], "given twice"),
                         ([], "missing")):  # fmt: skip
        code, _, err = cli(capfd, "synth", *args, *small)
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and needle in lines[0] and "--out" in lines[0], err
        assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_data_samples_layout_and_size():
    total = sum(p.stat().st_size for p in SAMPLES.rglob("*") if p.is_file())
    assert total < 10 * 2**20
    counts = {"saltbox_rgbd": (6, "rgb"), "saltbox_stereo": (4, "right"), "can_rgbd": (4, "rgb")}
    for name, (n, kind) in counts.items():
        d = SAMPLES / name
        assert len(list((d / kind).iterdir())) == n
        assert len(list((d / "depth").iterdir())) == n
        gts = read_scene_gt(d / "scene_gt.json")
        z = [g.t_cam_obj[2] for v in gts.values() for g in v]
        assert min(z) >= 0.4 and max(z) <= 1.2
        info = read_scene_gt_info(d / "scene_gt_info.json")
        assert all(0 < i["visib_fract"] <= 1 for v in info.values() for i in v)
    # occlusion happens in the samples
    vis = [i["visib_fract"] for n in counts for v in read_scene_gt_info(
        SAMPLES / n / "scene_gt_info.json").values() for i in v]  # fmt: skip
    assert min(vis) < 0.8
    cams = read_scene_camera(SAMPLES / "saltbox_stereo" / "scene_camera.json")
    assert all(c.baseline == pytest.approx(0.06) for c in cams.values())
    raw = json.loads((SAMPLES / "saltbox_stereo" / "scene_camera.json").read_text())
    assert raw["0"]["baseline"] == 60.0


def test_stereo_disparity_matches_baseline(tmp_path):
    """Object pixels in left/right differ by the disparity fx * b / z (rectified pair)."""
    from mpgpose.synth.scene import SynthConfig, generate_scene

    cfg = SynthConfig(models=str(ROOT / "models"), obj_ids=[1], frames=1, seed=5, stereo=True,
                      rgb=False, distractors=0, occlusion_prob=0.0, noise_min=0, noise_max=0,
                      blur_max=0, width=320, height=240, fx=300, fy=300, cx=159.5, cy=119.5,
                      baseline=0.08)  # fmt: skip
    generate_scene(cfg, tmp_path)
    import cv2

    L = cv2.imread(str(tmp_path / "left" / "000000.png"), cv2.IMREAD_GRAYSCALE).astype(float)
    R = cv2.imread(str(tmp_path / "right" / "000000.png"), cv2.IMREAD_GRAYSCALE).astype(float)
    g = read_scene_gt(tmp_path / "scene_gt.json")[0][0]
    disp = cfg.fx * cfg.baseline / g.t_cam_obj[2]
    m = cv2.imread(str(tmp_path / "mask_visib" / "000000_000000.png"), -1) > 0
    ys, xs = np.nonzero(m)
    best = None
    for dd in np.arange(0, 60):
        ok = xs - dd >= 0
        err = np.mean(np.abs(L[ys[ok], xs[ok]] - R[ys[ok], xs[ok] - dd]))
        if best is None or err < best[0]:
            best = (err, dd)
    assert abs(best[1] - disp) <= 2.5


def test_synth_rejects_bad_config(tmp_path):
    bad = tmp_path / "c.yaml"
    bad.write_text("synth:\n  framez: 3\n")
    res = CliRunner().invoke(app, ["synth", str(tmp_path / "o"), "--config", str(bad)])
    assert res.exit_code != 0
    assert "framez" in str(res.exception)


def test_synth_yaml_documents_every_default():
    from dataclasses import fields

    import yaml

    from mpgpose.synth.scene import SynthConfig

    doc = yaml.safe_load((ROOT / "configs" / "synth.yaml").read_text())["synth"]
    d = SynthConfig()
    assert set(doc) == {f.name for f in fields(SynthConfig)}
    for k, v in doc.items():
        assert v == getattr(d, k), k


def test_teach_yaml_documents_every_default():
    from dataclasses import asdict

    import yaml

    from mpgpose.objects.teach import TeachConfig

    doc = yaml.safe_load((ROOT / "configs" / "teach.yaml").read_text())["teach"]
    assert doc == asdict(TeachConfig())
