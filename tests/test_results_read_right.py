"""Issue 11 §5: results that read right (mode score, ADD-S on all vertices, BOP export, --help,
teach --obj-id)."""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mpgpose.mpg import MPG
from mpgpose.mpg.modes import MODE_RADIUS, main_mode, mixture_modes


# ---------------------------------------------------------------------- modes
def _wxyz(rot: Rotation) -> np.ndarray:
    return np.roll(rot.as_quat(), 1, axis=-1)


def _rot(q_wxyz) -> Rotation:
    return Rotation.from_quat(np.roll(np.asarray(q_wxyz, float), -1, axis=-1))


def _random_cov(rng, rot_sd, trans_sd) -> np.ndarray:
    A = rng.standard_normal((6, 6)) * 0.3 + np.eye(6)
    D = np.diag([rot_sd] * 3 + [trans_sd] * 3)
    return D @ (A @ A.T) @ D / 3.0


def _pose_at(p_s, mu_s, r):
    """Mean pose whose residual in the chart at ``p_s`` is ``r`` (independent of to_chart).

    The Gibbs vector ``x`` is ``tan(θ/2)·axis`` of the relative rotation ``p_s⁻¹ q``, so
    ``q = p_s · R(axis, 2·atan|x|)`` (scipy's rotation vectors).
    """
    x = mu_s[:3] + r[:3]
    ang = 2.0 * np.arctan(np.linalg.norm(x))
    rel = Rotation.from_rotvec(ang * x / np.linalg.norm(x))
    return _wxyz(_rot(p_s) * rel), mu_s[3:] + r[3:]


def test_modes_group_by_mahalanobis_radius_and_choose_by_mass():
    rng = np.random.default_rng(11)
    p_a = _wxyz(Rotation.random(random_state=3))
    mu_a = np.r_[0.01, -0.004, 0.006, 0.10, -0.05, 0.90]
    cov_a = _random_cov(rng, 0.008, 0.0007)
    L = np.linalg.cholesky(cov_a)

    def at_distance(d):
        u = rng.standard_normal(6)
        return _pose_at(p_a, mu_a, L @ (u / np.linalg.norm(u)) * d)

    q_in, t_in = at_distance(0.95 * MODE_RADIUS)  # joins the seed's mode
    q_out, t_out = at_distance(1.05 * MODE_RADIUS)  # its own mode
    flip = _wxyz(_rot(p_a) * Rotation.from_rotvec([np.pi, 0, 0]))  # 180°: a symmetry flip
    tangent = np.stack([p_a, q_in, q_out, flip, _wxyz(Rotation.random(random_state=5))])
    mean = np.zeros((5, 6))
    mean[0] = mu_a
    mean[1, 3:], mean[2, 3:] = t_in, t_out  # mean rotation = tangent point (chart offset 0)
    mean[3, 3:] = mu_a[3:]
    mean[4, 3:] = [0.3, 0.1, 1.2]
    cov = np.stack([cov_a] + [_random_cov(rng, 0.01, 0.001) for _ in range(4)])
    w = np.array([0.30, 0.25, 0.05, 0.33, 0.02])
    m = MPG.from_weights(tangent, mean, cov, w, uniform_weight=0.05, box=([-1] * 3, [1, 1, 2]))
    wn = w / (w.sum() + 0.05)  # weights normalized with the uniform

    modes = mixture_modes(m)
    assert [mo.seed for mo in modes] == [0, 3, 2, 4]
    np.testing.assert_array_equal(modes[0].members, [0, 1])
    np.testing.assert_allclose([mo.mass for mo in modes],
                               [wn[0] + wn[1], wn[3], wn[2], wn[4]], rtol=1e-12)  # fmt: skip
    assert sum(mo.mass for mo in modes) == pytest.approx(1 - m.uniform_weight, rel=1e-12)
    # chosen by mass (0.55) although component 3 (0.33) is the heaviest single one; pose = seed's
    best = main_mode(m)
    assert best.seed == 0 and best.mass == pytest.approx(0.55, rel=1e-12)
    q0 = _rot(p_a) * Rotation.from_rotvec(
        2 * np.arctan(np.linalg.norm(mu_a[:3])) * mu_a[:3] / np.linalg.norm(mu_a[:3])
    )
    assert (q0.inv() * _rot(best.q)).magnitude() < 1e-9
    np.testing.assert_allclose(best.t, mu_a[3:], atol=1e-15)


def test_top_modes_equal_the_head_of_the_full_list():
    rng = np.random.default_rng(5)
    K = 60
    centres = _wxyz(Rotation.random(6, random_state=6))  # 6 clusters of 10 nearby components
    tangent = np.stack([_wxyz(_rot(centres[k % 6]) * Rotation.from_rotvec(rng.normal(0, 0.01, 3)))
                        for k in range(K)])  # fmt: skip
    mean = np.c_[np.zeros((K, 3)), rng.normal(0, 0.002, (K, 3)) + np.arange(K)[:, None] % 6]
    cov = np.tile(np.diag([0.01] * 3 + [0.002] * 3) ** 2, (K, 1, 1))
    m = MPG.from_weights(tangent, mean, cov, rng.uniform(0.1, 1.0, K))
    full = mixture_modes(m)
    assert len(full) < K and sum(len(mo.members) for mo in full) == K
    for top in (1, 2, 3, 100):
        head = mixture_modes(m, top=top)
        assert [mo.seed for mo in head] == [mo.seed for mo in full[:top]]
        assert [mo.mass for mo in head] == pytest.approx([mo.mass for mo in full[:top]])
    assert main_mode(m).seed == full[0].seed


def test_mode_pose_and_empty_mixture():
    from mpgpose.pipeline import frame_task

    m = MPG.uniform(([-1] * 3, [1] * 3))
    assert main_mode(m) is None and mixture_modes(m) == [] and frame_task.mode_pose(m) is None
    # two components 0.5° and 0.5 mm apart with ~1° / 1 mm spreads: one mode, mass summed
    p = _wxyz(Rotation.random(random_state=7))
    p2 = _wxyz(_rot(p) * Rotation.from_rotvec(np.deg2rad(0.5) * np.array([0.6, 0.8, 0])))
    cov = np.diag([np.deg2rad(1.0) / 2] * 3 + [0.001] * 3) ** 2
    m = MPG.from_weights([p, p2], [[0, 0, 0, 0, 0, 1], [0, 0, 0, 0.0005, 0, 1]], [cov, cov],
                         [0.52, 0.48])  # fmt: skip
    score, R, t = frame_task.mode_pose(m)
    assert score == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(R, _rot(p).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(t, [0, 0, 1], atol=1e-15)


# ---------------------------------------------------------------------- ADD-S on all vertices
def _brute_adi(R_e, t_e, R_g, t_g, pts):
    """bop_toolkit's ``adi`` by all pairs: mean over GT points of the nearest estimated point."""
    e = pts @ R_e.T + t_e
    g = pts @ R_g.T + t_g
    d = np.sqrt(((g[:, None, :] - e[None, :, :]) ** 2).sum(-1))  # (n_gt, n_est)
    return d.min(axis=1).mean()


def test_adds_all_vertices_matches_brute_force():
    from mpgpose.evaluation import metrics as M

    rng = np.random.default_rng(21)
    verts = rng.normal(0, [0.04, 0.02, 0.06], (3000, 3))
    verts = np.concatenate([verts, verts[:500]])  # duplicated vertices (as PLY seams) count once
    mp = M.model_points(verts, max_points=2000, seed=0)
    assert len(mp.vertices) == 3000 and len(mp.pts) == 2000
    R, t = Rotation.random(random_state=4).as_matrix(), np.array([0.02, -0.01, 0.7])
    for scale in (0.002, 0.02, 0.3):  # near, moderate and far estimates
        Re = Rotation.from_rotvec(rng.normal(0, scale, 3)).as_matrix() @ R
        te = t + rng.normal(0, scale / 10, 3)
        ref = _brute_adi(Re, te, R, t, mp.vertices)
        assert M.adds(Re, te, R, t, mp.vertices, mp.tree) == pytest.approx(ref, rel=1e-12)
        assert M.adds(Re, te, R, t, mp.vertices) == pytest.approx(ref, rel=1e-12)
        add = np.linalg.norm((mp.vertices @ Re.T + te) - (mp.vertices @ R.T + t), axis=1).mean()
        assert M.add(Re, te, R, t, mp.vertices) == pytest.approx(add, rel=1e-12)
        assert M.add_or_adds(Re, te, R, t, mp.vertices, True, mp.tree) == pytest.approx(ref)
        assert M.add_or_adds(Re, te, R, t, mp.vertices, False) == pytest.approx(add)


# ---------------------------------------------------------------------- CLI helpers
ROOT = Path(__file__).resolve().parents[1]


def run_cli(args: list[str], cwd: Path | None = None) -> tuple[int, str, str]:
    """``mpgpose.cli.main.main`` in this process (the console script's code path)."""
    from mpgpose.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    old = os.getcwd()
    os.chdir(cwd or old)
    code = 0
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            main(args)
    except SystemExit as exc:
        code = 0 if exc.code is None else int(exc.code)
    finally:
        os.chdir(old)
    return code, out.getvalue(), err.getvalue()


def _one_error_line(code, out, err, *needles):
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mpgpose: error: "), err
    for s in needles:
        assert s in lines[0], (s, lines[0])


# ---------------------------------------------------------------------- teach --obj-id
def test_teach_single_mesh_obj_id(tmp_path):
    from mpgpose.objects.model import load_model

    shutil.copy(ROOT / "models" / "obj_000001.ply", tmp_path / "saltbox.ply")
    shutil.copy(ROOT / "models" / "obj_000001.png", tmp_path / "obj_000001.png")
    fast = ["--views", "6", "--distances", "0.5", "--no-progress", "--no-edges"]
    _one_error_line(*run_cli(["teach", "saltbox.ply", *fast], tmp_path), "--obj-id", "N >= 1")
    _one_error_line(*run_cli(["teach", "saltbox.ply", "--obj-id", "0"], tmp_path),
                    "--obj-id", "start at 1", "got 0")  # fmt: skip
    _one_error_line(*run_cli(["teach", "saltbox.ply", "--obj-id", "3", "--obj-id", "4"],
                             tmp_path), "one object id")  # fmt: skip
    _one_error_line(*run_cli(["teach", str(ROOT / "models" / "obj_000001.ply"), "--obj-id", "3",
                              "--out", str(tmp_path / "x")]), "says object 1")  # fmt: skip
    assert not (tmp_path / "taught").exists() and not (tmp_path / "x").exists()
    code, out, err = run_cli(["teach", "saltbox.ply", "--obj-id", "7", *fast], tmp_path)
    assert code == 0, err
    assert out.startswith("obj 7:")
    taught = tmp_path / "taught" / "saltbox"
    assert json.loads((taught / "features.json").read_text())["obj_id"] == 7
    assert load_model(taught).obj_id == 7
    assert load_model(tmp_path / "saltbox.ply").obj_id == 7


# ---------------------------------------------------------------------- --help at 80 columns
def _commands() -> list[str]:
    import typer

    from mpgpose.cli.main import app

    return sorted(typer.main.get_command(app).commands)


def _check_help_text(text: str, where: str) -> None:
    assert text.strip(), where
    for line in text.splitlines():
        assert len(line) <= 80, (where, line)
        assert "…" not in line, (where, line)  # rich's cut
        if not line.lstrip().startswith("Usage:"):
            assert not line.rstrip().endswith("..."), (where, line)  # click's cut


def test_every_help_fits_80_columns(monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    cmds = _commands()
    assert {"estimate", "evaluate", "teach", "export-bop"} <= set(cmds)
    for args in [[], *[[c] for c in cmds]]:
        code, out, err = run_cli([*args, "--help"])
        assert code == 0, (args, err)
        _check_help_text(out, " ".join(args) or "mpgpose")
    # the console script itself, where the terminal width comes from COLUMNS
    exe = Path(sys.executable).with_name("mpgpose")
    res = subprocess.run([str(exe), "estimate", "--help"], capture_output=True, text=True,
                         env={**os.environ, "COLUMNS": "80"}, timeout=120)  # fmt: skip
    assert res.returncode == 0, res.stderr
    _check_help_text(res.stdout, "estimate (console script)")
    assert "configs/estimate.yaml" in res.stdout  # rich cut it to "configs/estimate.y…"


# ---------------------------------------------------------------------- export-bop
def _run_folder(tmp_path: Path) -> tuple[Path, dict]:
    """A run folder: results.csv and two frames' mixtures with known modes."""
    from mpgpose.io.dataset import object_stem

    run = tmp_path / "run"
    p0 = _wxyz(Rotation.random(random_state=8))
    p1 = _wxyz(_rot(p0) * Rotation.from_rotvec([0, 0, np.pi]))  # a 180° flip: its own mode
    p0b = _wxyz(_rot(p0) * Rotation.from_rotvec([0.002, 0, 0]))  # 0.1°: same mode as p0
    cov = np.diag([0.01] * 3 + [0.001] * 3) ** 2
    t0, t1 = np.array([0.1, 0.0, 0.8]), np.array([0.1, 0.002, 0.8])
    a = MPG.from_weights([p0, p0b, p1], np.c_[np.zeros((3, 3)), [t0, t0 + 1e-4, t1]],
                         [cov] * 3, [0.5, 0.2, 0.25], 0.05, ([-1] * 3, [1] * 3))  # fmt: skip
    b = MPG.from_weights([p1], np.r_[0, 0, 0, t1][None], [cov], [1.0])
    for (sid, iid), m in {(0, 3): a, (0, 4): b}.items():
        stem = object_stem(run, sid, iid, 5)
        stem.parent.mkdir(parents=True)
        m.save(Path(str(stem) + ".mixture.json"))

    def row(sid, iid, score, q, t, tm):
        R = " ".join(repr(float(x)) for x in _rot(q).as_matrix().reshape(-1))
        return f"{sid},{iid},5,{score!r},{R},{' '.join(repr(float(x) * 1000) for x in t)},{tm!r}"

    text = "\n".join(["scene_id,im_id,obj_id,score,R,t,time", row(0, 3, 0.7, p0, t0, 0.25),
                      row(0, 4, 1.0, p1, t1, 0.5)]) + "\n"  # fmt: skip
    (run / "results.csv").write_text(text)
    expect = {(0, 3): [(0.7, p0, t0), (0.25, p1, t1)], (0, 4): [(1.0, p1, t1)]}
    return run, expect


def test_export_bop_names_rows_and_top_k(tmp_path):
    run, expect = _run_folder(tmp_path)
    base = ["export-bop", str(run), "--method", "mpgpose-v1", "--dataset", "lmo", "--split"]
    code, out, err = run_cli([*base, "test"])
    assert code == 0, err
    dest = run / "mpgpose-v1_lmo-test.csv"
    assert dest.read_text() == (run / "results.csv").read_text() and str(dest) in out
    # top-k: every mode of each object as a scored row, heaviest first
    code, _, err = run_cli([*base, "test-primesense", "--top-k", "3", "-o", str(tmp_path / "b")])
    assert code == 0, err
    lines = (tmp_path / "b" / "mpgpose-v1_lmo-test-primesense.csv").read_text().splitlines()
    assert lines[0] == "scene_id,im_id,obj_id,score,R,t,time"
    got: dict = {}
    for ln in lines[1:]:
        c = ln.split(",")
        got.setdefault((int(c[0]), int(c[1])), []).append(c)
    assert sorted(got) == sorted(expect)
    for key, modes in expect.items():
        assert len(got[key]) == len(modes)
        for c, (score, q, t) in zip(got[key], modes, strict=True):
            assert int(c[2]) == 5 and float(c[6]) == {(0, 3): 0.25, (0, 4): 0.5}[key]
            assert float(c[3]) == pytest.approx(score, rel=1e-12)
            R = np.array(c[4].split(), float).reshape(3, 3)
            assert (Rotation.from_matrix(R).inv() * _rot(q)).magnitude() < 1e-9
            np.testing.assert_allclose(np.array(c[5].split(), float), t * 1000, atol=1e-9)


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["--method", "my_method"], ["--method", "no '_'"]),
        (["--dataset", "lm-o"], ["--dataset"]),
        (["--split", "test_all"], ["--split"]),
        (["--top-k", "0"], ["--top-k", ">= 1"]),
        (["--top-k", "2", "--drop-mixture"], ["mixture.json", "--top-k"]),
        (["-o", "FILE"], ["--out", "file"]),
        (["--no-results"], ["results.csv"]),
    ],
)
def test_export_bop_mistakes(tmp_path, args, needles):
    run, _ = _run_folder(tmp_path)
    (tmp_path / "FILE").write_text("x")
    opts = {"--method": "m", "--dataset": "lmo", "--split": "test"}
    extra = []
    it = iter(args)
    for a in it:
        if a == "--drop-mixture":
            next(run.glob("frames/*/obj_*.mixture.json")).unlink()
        elif a == "--no-results":
            (run / "results.csv").unlink()
        elif a in opts:
            opts[a] = next(it)
        else:
            v = next(it)
            extra += [a, str(tmp_path / v) if v == "FILE" else v]
    before = sorted(p.name for p in run.iterdir())
    argv = ["export-bop", str(run), *[x for kv in opts.items() for x in kv], *extra]
    _one_error_line(*run_cli(argv), *needles)
    assert sorted(p.name for p in run.iterdir()) == before  # nothing written


# ---------------------------------------------------------------------- BOP results CSV
def test_bop_results_csv_text_in_bop_format_and_read_back(tmp_path):
    """The writer's rows follow BOP's format (checked by parsing the text here with plain str
    operations, not the reader); the reader turns mm into metres and keeps the best score."""
    from mpgpose.io.bop import RESULTS_HEADER, read_results_csv, results_csv_text

    R1 = Rotation.random(random_state=5).as_matrix()
    R2 = Rotation.random(random_state=6).as_matrix()
    frames = {
        (2, 7): {"time_s": 0.25, "results": [
            {"obj_id": 5, "score": 0.5, "R": R2.ravel().tolist(), "t_mm": [1.0, -2.5, 800.0]},
            {"obj_id": 1, "score": 0.9, "R": R1.ravel().tolist(), "t_mm": [10.0, 20.0, 30.0]},
        ]},
        (1, 3): {"results": [{"obj_id": 1, "score": 1.0, "R": np.eye(3).ravel().tolist(),
                              "t_mm": [-0.0, 0.0, 500.0]}]},
    }  # fmt: skip
    text = results_csv_text(frames)
    lines = text.splitlines()
    assert lines[0] == RESULTS_HEADER == "scene_id,im_id,obj_id,score,R,t,time"
    assert [ln.split(",")[:3] for ln in lines[1:]] == [["1", "3", "1"], ["2", "7", "1"],
                                                       ["2", "7", "5"]]  # fmt: skip
    cells = lines[2].split(",")
    assert np.allclose([float(x) for x in cells[4].split()], R1.ravel(), rtol=0, atol=1e-15)
    assert [float(x) for x in cells[5].split()] == [10.0, 20.0, 30.0]
    assert lines[1].split(",")[5] == "0 0 500" and lines[1].split(",")[6] == "-1"  # no -0
    # A second, lower-scored row of object 1 in image (2, 7) is ignored by the reader.
    p = tmp_path / "r.csv"
    p.write_text(text + f"2,7,1,0.1,{' '.join(['0'] * 9)},0 0 0,0.25\n", encoding="utf-8")
    res = read_results_csv(p)
    assert sorted(res) == [(1, 3, 1), (2, 7, 1), (2, 7, 5)]
    score, R, t, tm = res[(2, 7, 1)]
    assert score == 0.9 and tm == 0.25
    assert np.allclose(R, R1, rtol=0, atol=1e-15)
    assert np.allclose(t, [0.01, 0.02, 0.03], rtol=0, atol=1e-15)  # mm -> m
    assert np.allclose(res[(2, 7, 5)][2], [0.001, -0.0025, 0.8], rtol=0, atol=1e-15)
