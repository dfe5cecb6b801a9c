"""``mpgpose evaluate`` end to end: a small fake ``estimate`` output over saltbox_rgbd.

The fake OUT/ is built here in the documented layout (docs/outputs.md): mixtures written with
``MPG.save``, ``matches.npz`` made from GT-projected model vertices (with outliers), a BOP
``results.csv``, ``status.json`` with one failed frame. Exit codes: 0 ok, 1 thresholds not met,
2 user mistakes.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from mpgpose.cli.main import main
from mpgpose.evaluation import metrics as M
from mpgpose.evaluation.baselines import sample_surface
from mpgpose.evaluation.report import evaluate_run
from mpgpose.evaluation.report_output import load_thresholds
from mpgpose.geometry import from_chart, matrix_to_quat, quat_to_matrix
from mpgpose.io.bop import read_scene_camera, read_scene_gt
from mpgpose.io.dataset import object_stem
from mpgpose.mpg.mixture import MPG
from mpgpose.objects.mesh import load_mesh

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data_samples" / "saltbox_rgbd"
MODELS = ROOT / "models"
SIG_R, SIG_T = 0.01, 0.003  # Gibbs (≈ 1.1°) and metres


def build_out(out: Path, seed: int = 0, shift_m: float = 0.0) -> dict:
    """Write a fake estimate output; ``shift_m`` displaces every estimate along camera x."""
    rng = np.random.default_rng(seed)
    gt = read_scene_gt(DATA / "scene_gt.json")
    cams = read_scene_camera(DATA / "scene_camera.json")
    mesh = load_mesh(MODELS / "obj_000001.ply")
    ims = sorted(gt)
    done, failed = ims[:-1], ims[-1]
    frames, res_rows = [], []
    for iid in done:
        g = gt[iid][0]
        q_gt = matrix_to_quat(g.R_cam_obj)
        cov = np.diag([SIG_R**2] * 3 + [SIG_T**2] * 3)
        # The GT is a draw from the mixture's main component: mean = GT + noise in its chart.
        y = rng.multivariate_normal(np.zeros(6), cov)
        mean = np.r_[y[:3], g.t_cam_obj + y[3:] + [shift_m, 0, 0]]
        tangent = q_gt
        lo, hi = g.t_cam_obj - 0.5, g.t_cam_obj + 0.5
        mix = MPG.from_weights(
            np.stack([tangent, from_chart(q_gt, np.array([0.5, 0.0, 0.0]))]),
            np.stack([mean, np.r_[0, 0, 0, mean[3:]]]),
            np.stack([cov, cov]),
            [0.9, 0.08],
            0.02,
            (lo, hi),
            meta={"scene_id": 0, "im_id": iid, "obj_id": 1,
                  "timings": {"features_s": 0.25, "reasoning_s": 0.05}},
        )  # fmt: skip
        stem = object_stem(out, 0, iid, 1)
        stem.parent.mkdir(parents=True, exist_ok=True)
        mix.save(str(stem) + ".mixture.json")
        # matches: model vertices seen under the GT pose (+ 25% outliers)
        K = cams[iid].K
        p_obj = sample_surface(mesh.vertices, mesh.faces, 80, rng)[0]
        p_cam = p_obj @ g.R_cam_obj.T + g.t_cam_obj
        uv = (p_cam @ K.T)[:, :2] / (p_cam @ K.T)[:, 2:]
        bad = rng.random(80) < 0.25
        uv[bad] += rng.uniform(-80, 80, (bad.sum(), 2))
        p_cam[bad] += rng.uniform(-0.08, 0.08, (bad.sum(), 3))
        p_cam[rng.random(80) < 0.1] = np.nan
        np.savez(str(stem) + ".matches.npz", uv=uv, p_obj=p_obj, p_cam=p_cam, K=K,
                 kind=np.zeros(80, np.int64))  # fmt: skip
        (stem.parent / "done.json").write_text("{}")
        R = quat_to_matrix(from_chart(tangent, mean[:3]))
        res_rows.append([0, iid, 1, 0.9, " ".join(repr(float(x)) for x in R.reshape(-1)),
                         " ".join(repr(float(x) * 1000) for x in mean[3:]), 0.3])  # fmt: skip
        frames.append({"scene_id": 0, "im_id": iid, "status": "done", "reason": "",
                       "objects": [1]})  # fmt: skip
    frames.append({"scene_id": 0, "im_id": failed, "status": "failed", "reason": "no features",
                   "objects": [1]})  # fmt: skip
    (out / "status.json").write_text(json.dumps({"format": "mpgpose.status/1", "frames": frames}))
    with open(out / "results.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["scene_id", "im_id", "obj_id", "score", "R", "t", "time"])
        w.writerows(res_rows)
    return {"n_gt": len(ims), "n_done": len(done)}


@pytest.fixture(scope="module")
def fake_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("out")
    info = build_out(out)
    return out, info


@pytest.fixture(scope="module")
def report(fake_out):
    out, _ = fake_out
    return evaluate_run(out, DATA, MODELS, n_samples=500, seed=0)


def run_cli(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    cap = capsys.readouterr()
    return exc.value.code, cap.out, cap.err


def test_report_rows_and_summary(report, fake_out):
    _, info = fake_out
    s = report["summary"]
    assert report["methods"] == ["mpgpose", "pnp", "kabsch_icp"]
    for m in report["methods"]:
        assert s[m]["n_gt"] == info["n_gt"]
        assert s[m]["n_estimated"] == info["n_done"]  # the failed frame has no estimate
        # the failed frame counts as wrong: recall at most done/total
        assert s[m]["recall_mssd_0.1d"] <= info["n_done"] / info["n_gt"] + 1e-12
    mp = s["mpgpose"]
    # estimates within a few mm / ~2 degrees of the GT
    assert mp["trans_err_mm_median"] < 15 and mp["rot_err_deg_median"] < 5
    assert mp["recall_mssd_0.1d"] == pytest.approx(info["n_done"] / info["n_gt"])
    assert mp["features_s_per_frame"] == pytest.approx(0.25)
    assert mp["reasoning_s_per_frame"] == pytest.approx(0.05)
    assert np.isfinite(mp["nll_median"]) and mp["n_mixtures"] == info["n_done"]
    # baselines recover the GT from the (outlier-laden) matches
    for m in ("pnp", "kabsch_icp"):
        assert s[m]["rot_err_deg_median"] < 1.0, m
        assert s[m]["trans_err_mm_median"] < 5.0, m
        assert np.isfinite(s[m]["time_s_per_frame"])
    icp_rows = [r for r in report["rows"] if r["method"] == "kabsch_icp" and r["estimated"]]
    assert len(icp_rows) == info["n_done"]
    # rows are consistent with the metrics called directly
    row = next(r for r in report["rows"] if r["method"] == "mpgpose" and r["estimated"])
    assert row["adds_mm"] <= row["add_mm"] + 1e-9
    assert row["mssd_mm"] >= row["add_mm"] - 1e-9  # a max is at least the mean
    assert report["calibration"]["n"] == info["n_done"]
    assert len(report["errors"]["pnp"]["rotation_deg"]) == info["n_gt"]


def test_evaluate_cli_outputs_and_thresholds(fake_out, tmp_path, capsys, report):
    out, info = fake_out
    js, cs = tmp_path / "e.json", tmp_path / "e.csv"
    good = tmp_path / "ok.yaml"
    good.write_text(
        "mpgpose:\n"
        "  recall_mssd_0.1d: {min: 0.5, measured: 0.833, comment: 'fake OUT, test'}\n"
        "  trans_err_mm_median: {max: 20, measured: 3.0, comment: 'fake OUT, test'}\n"
        "pnp:\n"
        "  rot_err_deg_median: {max: 1.0, measured: 0.0, comment: 'fake OUT, test'}\n"
    )
    argv = ["evaluate", str(out), "--dataset", str(DATA), "--models", str(MODELS), "-q",
            "--samples", "500", "--out-json", str(js), "--out-csv", str(cs)]  # fmt: skip
    code, stdout, err = run_cli(argv + ["--thresholds", str(good)], capsys)
    assert code == 0, err
    assert "kabsch_icp" in stdout and "all 3 thresholds met" in stdout
    doc = json.loads(js.read_text())
    assert doc["format"] == "mpgpose.evaluation/1"
    assert doc["summary"]["mpgpose"]["n_gt"] == info["n_gt"]
    # the CLI run reproduces the in-process report (same seed)
    assert doc["summary"]["mpgpose"]["nll_mean"] == pytest.approx(
        report["summary"]["mpgpose"]["nll_mean"]
    )
    with open(cs) as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 3 * info["n_gt"]
    assert {r["method"] for r in rows} == {"mpgpose", "pnp", "kabsch_icp"}
    missing = [r for r in rows if r["estimated"] == "0"]
    assert len(missing) == 3 and all(r["rot_err_deg"] == "" for r in missing)

    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "mpgpose:\n"
        "  recall_mssd_0.1d: {min: 0.99, measured: 1.0, comment: 'impossible: a frame failed'}\n"
        "  coverage_90: {min: 0.0, measured: 0.9, comment: 'always met'}\n"
    )
    plots = tmp_path / "plots"
    code, stdout, err = run_cli(
        argv + ["--thresholds", str(bad), "--no-baselines", "--plots", str(plots)], capsys
    )
    assert code == 1, err
    assert (plots / "errors.png").is_file() and (plots / "calibration.png").is_file()
    assert json.loads(js.read_text())["thresholds"]["checks"][0]["ok"] is False
    assert "1 of 2 thresholds not met" in stdout and "FAIL" in stdout
    assert "recall_mssd_0.1d" in stdout.split("not met")[1]


def test_evaluate_cli_user_mistakes(fake_out, tmp_path, capsys):
    out, _ = fake_out
    base = ["evaluate", str(out), "--dataset", str(DATA), "--models", str(MODELS), "-q",
            "--no-baselines", "--samples", "200", "--out-json", str(tmp_path / "x.json"),
            "--out-csv", str(tmp_path / "x.csv")]  # fmt: skip
    cases = {
        "unknown metric": ("mpgpose:\n  nope: {max: 1, measured: 0, comment: c}\n", "nope"),
        "no comment": ("mpgpose:\n  nll_mean: {max: 1, measured: 0}\n", "comment"),
        "both bounds": ("pnp:\n  nll_mean: {max: 1, min: 0, measured: 0, comment: c}\n", "one of"),
        "baselines off": ("pnp:\n  rot_err_deg_median: {max: 1, measured: 0, comment: c}\n",
                          "pnp.rot_err_deg_median"),
    }  # fmt: skip
    for name, (text, needle) in cases.items():
        f = tmp_path / "t.yaml"
        f.write_text(text)
        code, _, err = run_cli(base + ["--thresholds", str(f)], capsys)
        assert code == 2, name
        assert err.count("\n") == 1 and needle in err and "t.yaml" in err, (name, err)
    code, _, err = run_cli(["evaluate", str(tmp_path / "none"), "--dataset", str(DATA)], capsys)
    assert code == 2 and "not found" in err
    # without --models: found two levels above data_samples/saltbox_rgbd (the repo's models/) ...
    code, stdout, err = run_cli(base[:4] + base[6:], capsys)
    assert code == 0 and "mpgpose" in stdout, err
    # ... but not for a copy of the scene elsewhere
    ds = tmp_path / "a" / "b" / "scene"
    ds.mkdir(parents=True)
    for name in ("scene_camera.json", "scene_gt.json"):
        (ds / name).write_bytes((DATA / name).read_bytes())
    code, _, err = run_cli(["evaluate", str(out), "--dataset", str(ds)] + base[6:], capsys)
    assert code == 2 and "--models" in err and err.count("\n") == 1


def test_threshold_file_documented_example(tmp_path):
    f = tmp_path / "th.yaml"
    f.write_text(
        "# CI bounds\n"
        "mpgpose:\n"
        "  recall_mssd_0.1d:\n"
        "    min: 0.8\n"
        "    measured: 0.93\n"
        "    comment: 2026-12-12, synth saltbox 6 frames, seed 0\n"
    )
    (th,) = load_thresholds(f)
    assert (th.method, th.metric, th.bound, th.value, th.measured) == (
        "mpgpose", "recall_mssd_0.1d", "min", 0.8, 0.93)  # fmt: skip


def test_shifted_estimates_are_worse(tmp_path):
    """A 6 cm shift (> 0.1 diameter of the 153 mm box) must drop the MSSD recall at 0.1 d to 0."""
    build_out(tmp_path, shift_m=0.06)
    rep = evaluate_run(tmp_path, DATA, MODELS, baselines=False, n_samples=200)
    s = rep["summary"]["mpgpose"]
    assert s["recall_mssd_0.1d"] == 0.0
    assert s["trans_err_mm_median"] == pytest.approx(60, abs=10)
    assert s["coverage_95"] == 0.0  # the GT is far outside the narrow components
    d = M.mssd_thresholds(0.152970585)[1]
    assert d == pytest.approx(0.0152970585)


def test_min_visib_drops_barely_visible_targets(fake_out):
    """BOP's rule: GT instances with visib_fract below the threshold are not targets."""
    out, info = fake_out
    gt_info = json.loads((DATA / "scene_gt_info.json").read_text())
    visib = {int(k): v[0]["visib_fract"] for k, v in gt_info.items()}
    ims = sorted(json.loads((DATA / "scene_gt.json").read_text()))[: info["n_gt"]]
    cut = 0.9  # between the samples' values (0.53, 0.82 and 1.0)
    expected = sum(visib[int(i)] >= cut for i in ims)
    assert 0 < expected < info["n_gt"]
    rep = evaluate_run(out, DATA, MODELS, n_samples=100, seed=0, baselines=False, min_visib=cut)
    assert rep["summary"]["mpgpose"]["n_gt"] == expected
    assert rep["settings"]["min_visib"] == cut
