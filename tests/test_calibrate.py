"""``mpgpose calibrate`` (mpgpose/pipeline/calibrate.py, mpgpose/cli/calibrate_cmd.py).

The references are independent of the code under test: the batched density against
mpgpose.mpg.scoring's per-mixture symmetrized density (a separate implementation), the fit
against the noise injected into the GT (its sd is known), the posteriors against
``estimate_object``.
"""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from cli_run import cli
from scipy.spatial.transform import Rotation

import mpgpose.cli.calibrate_cmd  # noqa: F401  (registers the command before main.py lists it)
from mpgpose.errors import InputError
from mpgpose.evaluation.metrics import symmetry_transformations
from mpgpose.io.bop import ModelInfo
from mpgpose.mpg.mixture import MPG, Box
from mpgpose.mpg.scoring import symmetrized_log_pdf
from mpgpose.pipeline import calibrate as C
from mpgpose.pipeline.estimator import EstimateConfig, add_shared_error, estimate_object
from mpgpose.pipeline.frame_task import load_models

ROOT = Path(__file__).resolve().parents[1]
SALT = ROOT / "data_samples" / "saltbox_rgbd"
M1 = ROOT / "models" / "taught" / "obj_000001"
BOX = Box(np.array([-1.5, -1.5, 0.1]), np.array([1.5, 1.5, 3.0]))


def _wxyz(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R).as_quat()[..., [3, 0, 1, 2]]


def _random_mixture(rng: np.random.Generator, K: int, centre_q, centre_t) -> MPG:
    """Components near a pose (rotations within ~20°, 2 cm), random SPD covariances."""
    R0 = Rotation.from_quat(np.asarray(centre_q)[[1, 2, 3, 0]])
    tang = _wxyz((Rotation.from_rotvec(rng.normal(0, 0.2, (K, 3))) * R0).as_matrix())
    mean = np.concatenate([rng.normal(0, 0.01, (K, 3)), centre_t + rng.normal(0, 0.02, (K, 3))], 1)
    A = rng.normal(0, 1, (K, 6, 6)) * np.array([0.02] * 3 + [0.004] * 3)[None, :, None]
    cov = A @ A.transpose(0, 2, 1) + np.diag([1e-4] * 3 + [1e-6] * 3)
    return MPG.from_weights(tang, mean, cov, rng.dirichlet(np.ones(K)), 0.1, BOX)


def _instance(rng, info: ModelInfo | None, K: int = 3) -> C.Instance:
    q = _wxyz(Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix())
    t = np.array([0.05, -0.02, 0.8])
    R_sym, t_sym = symmetry_transformations(info)
    R_gt = Rotation.from_rotvec(rng.normal(0, 0.05, 3)) * Rotation.from_quat(q[[1, 2, 3, 0]])
    inst = C.Instance("0/0", 0, 1, _wxyz(R_gt.as_matrix()), t + rng.normal(0, 0.01, 3),
                      R_sym, t_sym)  # fmt: skip
    inst.posteriors[()] = _random_mixture(rng, K, q, t)
    inst.sources[()] = []
    return inst


def _infos():
    flip = np.eye(4)
    flip[:3, :3] = np.diag([-1.0, 1.0, -1.0])  # half-turn about y
    flip[:3, 3] = [0.0, 0.0, 0.01]
    cont = [{"axis": np.array([0.0, 0.0, 1.0]), "offset": np.array([0.0, 0.003, 0.0])}]
    base = {"diameter": 0.1, "min_xyz": np.zeros(3), "size_xyz": np.ones(3) * 0.1}
    return [None, ModelInfo(**base, symmetries_discrete=[flip]),
            ModelInfo(**base, symmetries_continuous=cont)]  # fmt: skip


def test_twin_table_equals_the_evaluation_density():
    """Batched log p̄(GT) for any shared error = evaluation's symmetrized density of the
    mixture with the shared error added (asymmetric, discrete and continuous symmetries)."""
    rng = np.random.default_rng(3)
    insts = [_instance(rng, info) for info in _infos() for _ in range(2)]
    table = C.TwinTable(insts, ())
    for rot, trans in ((0.0, 0.0), (1.5, 0.004), (20.0, 0.05)):
        got = table.log_density(rot, trans)
        want = [symmetrized_log_pdf(add_shared_error(i.posteriors[()], rot, trans),
                                    i.q_gt, i.t_gt, i.R_sym, i.t_sym)[0]
                for i in insts]  # fmt: skip
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


@pytest.fixture(scope="module")
def salt_instances():
    """Posteriors of the six salt-box frames (SIFT, built-in defaults, GT boxes)."""
    models = load_models([M1])
    base = EstimateConfig()
    grid = C.Grid.make({}, base)
    _, frames = C.dataset_frames([(SALT, models)])
    insts = C.collect(frames, base, grid, lambda m: symmetry_transformations(m.info))
    return insts, base, grid


def _perturbed(insts, rot_deg, trans_m, draws, rng, scene=None):
    """Each instance ``draws`` times with its GT moved by a known error: a rotation vector
    ~ N(0, rot² I₃) (radians) and a translation ~ N(0, trans² I₃)."""
    out = []
    for i in insts:
        R = Rotation.from_quat(i.q_gt[[1, 2, 3, 0]])
        for d in range(draws):
            R2 = Rotation.from_rotvec(rng.normal(0, np.deg2rad(rot_deg), 3)) * R
            x = i.with_gt(R2.as_matrix(), i.t_gt + rng.normal(0, trans_m, 3))
            x.scene = scene if scene is not None else f"draw{d % 3}"
            out.append(x)
    return out


def test_fitted_shared_error_recovers_the_injected_noise(salt_instances):
    """GT moved by 4° / 10 mm (sd per axis): the fitted shared error is within 20 % of it.

    The estimator's own errors on these frames (~0.5° / 0.5 mm) add in quadrature: +0.8 %.
    """
    insts, base, grid = salt_instances
    p0 = grid.points()[0]
    for rot, trans in ((4.0, 0.010), (8.0, 0.004)):
        P = _perturbed(insts, rot, trans, 30, np.random.default_rng(11))
        r, t, _ = C.fit_shared_error(C.TwinTable(P, p0), np.ones(len(P), bool))
        assert abs(r / rot - 1) < 0.2 and abs(t / trans - 1) < 0.2, (r, t)


def test_coverage_after_calibration_on_held_out_frames(salt_instances):
    """Fit on frames 0-2 (perturbed GT), score frames 3-5 with new draws: the 90 % region holds
    0.80-0.98 of the GTs (before: the defaults' 0.2° / 0.4 mm hold almost none)."""
    insts, base, grid = salt_instances
    p0 = grid.points()[0]
    rng = np.random.default_rng(12)
    fit = _perturbed(insts[:3], 3.0, 0.008, 20, rng, "fit")
    held = _perturbed(insts[3:], 3.0, 0.008, 20, rng, "held")
    P = fit + held
    mask = np.array([i.scene == "fit" for i in P])
    cfg, _ = C.fit_point(P, C.TwinTable(P, p0), p0, base, mask)
    idx = np.nonzero(~mask)[0]
    after, _ = C._scores(P, {p0: C.TwinTable(P, p0)}, p0, cfg, C.LEVELS, 300, 0, idx)
    before, _ = C._scores(P, {p0: C.TwinTable(P, p0)}, p0, base, C.LEVELS, 300, 0, idx)
    cov = after.mean(axis=0)
    assert 0.80 <= cov[1] <= 0.98, cov
    assert 0.35 <= cov[0] <= 0.65, cov
    assert before.mean(axis=0)[1] < 0.3


def _sharp_instances(rng, n, rot_deg, trans_m, sources, scene="s"):
    """``n`` posteriors, one sharp component each (0.05°, 0.05 mm), whose GT is the component's
    pose moved by a known error (rotation vector ~ N(0, rot²), translation ~ N(0, trans²))."""
    out = []
    cov = np.diag([np.tan(np.deg2rad(0.025)) ** 2] * 3 + [5e-5**2] * 3)
    for k in range(n):
        R = Rotation.random(random_state=int(rng.integers(1 << 31)))
        t = np.array([0.0, 0.0, 0.8]) + rng.normal(0, 0.05, 3)
        R_gt = Rotation.from_rotvec(rng.normal(0, np.deg2rad(rot_deg), 3)) * R
        inst = C.Instance(scene, k, 1, _wxyz(R_gt.as_matrix()), t + rng.normal(0, trans_m, 3),
                          np.eye(3)[None], np.zeros((1, 3)))  # fmt: skip
        inst.posteriors[()] = MPG.from_weights(_wxyz(R.as_matrix())[None],
                                               np.r_[0, 0, 0, t][None], cov[None], [1.0],
                                               0.001, BOX)  # fmt: skip
        inst.sources[()] = list(sources)
        out.append(inst)
    return out


def test_shared_errors_of_sift_and_oriented_points_are_fitted_under_the_rule():
    """SIFT-only posteriors (the floor ``shared_error.*``) and oriented-point ones (their own
    keys; the estimator takes the larger of the two): each group's injected error is recovered
    within 20 %; when the floor's truth exceeds the oriented points' the joint fit under the
    rule has a larger objective than the groups fitted apart."""
    rng = np.random.default_rng(31)
    base = EstimateConfig()
    for (fr, ft), (orr, ot) in (((1.0, 0.002), (4.0, 0.005)), ((3.0, 0.006), (0.5, 0.001))):
        insts = (_sharp_instances(rng, 60, fr, ft, ["sift"])
                 + _sharp_instances(rng, 60, orr, ot, ["sift", "oriented_points"]))  # fmt: skip
        table, mask = C.TwinTable(insts, ()), np.ones(len(insts), bool)
        cfg, total = C.fit_point(insts, table, (), base, mask)
        groups = [i.group(()) for i in insts]
        apart = {g: C.fit_shared_error(table, mask & np.array([x == g for x in groups]))[:2]
                 for g in (None, "oriented_points")}  # fmt: skip
        apart_total = np.sum(table.log_density(*C.rule_shared(groups, apart)))
        assert total >= apart_total - 1e-6
        if orr > fr:
            got = (
                cfg.shared_error_rot_deg,
                cfg.shared_error_trans_m,
                cfg.oriented_points.shared_rot_deg,
                cfg.oriented_points.shared_trans_m,
            )
            np.testing.assert_allclose(got, (fr, ft, orr, ot), rtol=0.2)
        else:
            assert total > apart_total + 5.0  # the floor gives way to the posteriors it widens


def test_grid_prefers_the_tempering_that_keeps_both_twins():
    """Two grid points: one posterior keeps both twins at 0.5, the other puts 0.95 on one.
    GTs lie at either twin equally often: the honest point has the larger fitted objective."""
    rng = np.random.default_rng(5)
    base = EstimateConfig()
    grid = C.Grid.make({"depth_check_n_eff": [10.0, 1.0]}, base)
    (p_conf,), (p_keep,) = grid.points()
    t0 = np.array([0.0, 0.0, 0.8])
    twins = [np.array([1.0, 0, 0, 0]), np.array([0.0, 0, 1.0, 0])]  # 180° about y
    cov = np.diag([np.tan(np.deg2rad(1.0)) ** 2] * 3 + [0.002**2] * 3)
    insts = []
    for k in range(40):
        side = k % 2
        R = Rotation.from_rotvec(rng.normal(0, np.deg2rad(2), 3)) * Rotation.from_quat(
            twins[side][[1, 2, 3, 0]])  # fmt: skip
        inst = C.Instance(f"s{k % 4}", k, 1, _wxyz(R.as_matrix()), t0 + rng.normal(0, .002, 3),
                          np.eye(3)[None], np.zeros((1, 3)))  # fmt: skip
        for p, w in ((p_conf, [0.95, 0.05]), (p_keep, [0.5, 0.5])):
            inst.posteriors[(p,)] = MPG.from_weights(np.stack(twins), np.tile(
                np.r_[0, 0, 0, t0], (2, 1)), np.stack([cov, cov]), w, 0.01, BOX)  # fmt: skip
            inst.sources[(p,)] = ["sift"]
        insts.append(inst)
    tables = {p: C.TwinTable(insts, p) for p in grid.points()}
    point, cfg, totals = C.select(insts, tables, base, grid, np.ones(len(insts), bool))
    assert point == (p_keep,) and totals[(p_keep,)] > totals[(p_conf,)] + 10
    assert cfg.depth_check_n_eff == p_keep


def test_posteriors_are_the_ones_estimate_writes(salt_instances):
    """The cached posterior plus the config's shared error = estimate_object's mixture."""
    insts, base, grid = salt_instances
    models = load_models([M1])
    _, frames = C.dataset_frames([(SALT, models)])
    _, frame, _, _ = next(frames)
    ref = estimate_object(frame, models[1], base).mixture
    got = C.with_shared_error(insts[0], grid.points()[0], base)
    np.testing.assert_allclose(got.log_weight, ref.log_weight, atol=1e-9)
    np.testing.assert_allclose(got.mean, ref.mean, atol=1e-12)
    np.testing.assert_allclose(got.cov, ref.cov, rtol=1e-9, atol=1e-15)


def _stand_in_appearance(self, tangent, mean, cov):
    """A deterministic appearance term, in place of guided matching: -5 nats for every mode
    but the one farthest along x (so a posterior with two modes changes visibly)."""
    return np.where(mean[:, 3] < mean[:, 3].max(), -5.0, 0.0)


def test_every_grid_point_scores_what_estimate_writes_appearance_included(monkeypatch):
    """Each grid point's cached posterior plus its shared error = ``estimate_object``'s mixture
    with that point's config: the appearance check and the texture check (here stand-in terms
    with a visible effect: salt-box frame 1 with 70 % of its SIFT matches replaced by wrong
    ones has two modes), the stop rule and the twins step included, on the feature path and
    the reasoning-only path."""
    from mpgpose.pipeline.appearance_check import AppearanceCheck

    monkeypatch.setattr(AppearanceCheck, "log_factor", _stand_in_appearance)
    # the texture check (gated off on this sharp frame) as a stand-in that moves the weights,
    # in both places that call it: a re-run path without it then differs
    from mpgpose.pipeline import estimator

    def texture(post, *args):
        return estimator.reweighted(post, np.where(post.mean[:, 4] < post.mean[:, 4].max(),
                                                   -2.0, 0.0))  # fmt: skip

    monkeypatch.setattr(estimator, "texture_check", texture)
    monkeypatch.setattr(C, "texture_check", texture)
    models = load_models([M1])
    base = EstimateConfig(sift={"outlier_fraction": 0.7},
                          reasoning={"stop_mode_weight": 0.999})  # fmt: skip
    grid = C.Grid.make({"verify_n_eff": [1.0], "appearance.enabled": [False]}, base)
    _, frames = C.dataset_frames([(SALT, models)])
    frame_1 = [f for f in frames if f[1].im_id == 1]
    (inst,) = C.collect(frame_1, base, grid, lambda m: symmetry_transformations(m.info))
    frame = frame_1[0][1]
    ref = {}
    for p in grid.points():
        cfg = grid.config(base, p)
        ref[p] = estimate_object(frame, models[1], cfg).mixture
        got = C.with_shared_error(inst, p, cfg)
        assert len(got) == len(ref[p]) >= 2
        np.testing.assert_allclose(got.log_weight, ref[p].log_weight, atol=1e-9)
        np.testing.assert_allclose(got.mean, ref[p].mean, atol=1e-12)
        np.testing.assert_allclose(got.cov, ref[p].cov, rtol=1e-9, atol=1e-15)
    on, off = ref[(100.0, True)], ref[(100.0, False)]
    assert np.max(np.abs(on.log_weight - off.log_weight)) > 1.0  # the term is in the test
    assert "appearance.weight" in C.REASONING_KEYS and "texture.enabled" in C.REASONING_KEYS


# ---------------------------------------------------------------------- command line
def _split_with_noise(tmp_path: Path, rot_deg: float, trans_m: float) -> Path:
    """Two scenes, copies of the salt box's frames 0-2 and 3-5, GT moved by a known error."""
    rng = np.random.default_rng(21)
    split = tmp_path / "split"
    for sid, ims in ((0, ["0", "1", "2"]), (1, ["3", "4", "5"])):
        d = split / f"{sid:06d}"
        shutil.copytree(SALT, d)
        for name in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json"):
            doc = json.loads((d / name).read_text())
            doc = {k: v for k, v in doc.items() if k in ims}
            if name == "scene_gt.json":
                for v in doc.values():
                    for g in v:
                        R = np.asarray(g["cam_R_m2c"], float).reshape(3, 3)
                        dR = Rotation.from_rotvec(rng.normal(0, np.deg2rad(rot_deg), 3))
                        g["cam_R_m2c"] = (dR.as_matrix() @ R).ravel().tolist()
                        g["cam_t_m2c"] = (np.asarray(g["cam_t_m2c"], float)
                                          + 1000 * rng.normal(0, trans_m, 3)).tolist()  # fmt: skip
            (d / name).write_text(json.dumps(doc))
    return split


def test_calibrate_command_writes_an_overlay_estimate_reads(tmp_path, capfd):
    split = _split_with_noise(tmp_path, 3.0, 0.01)
    out = tmp_path / "cal" / "sensor.yaml"
    out.parent.mkdir()
    code, stdout, err = cli(capfd, "calibrate", split, "--model", M1, "-o", out, "--grid",
                            "none", "--samples", "200", "--no-progress", "--report",
                            tmp_path / "r.json")  # fmt: skip
    assert code == 0, err
    text = out.read_text()
    assert text.startswith("# Calibrated estimator settings")
    assert "held-out (all)" in text and "in-sample" in stdout
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the current spelling: no deprecation warning
        cfg = EstimateConfig.from_yaml(out)
    assert 1.0 < cfg.shared_error_rot_deg < 10.0 and 0.003 < cfg.shared_error_trans_m < 0.03
    doc = json.loads((tmp_path / "r.json").read_text())
    rows = {r["label"]: r for r in doc["rows"]}
    assert len(doc["held_out"]) == 6 and {h["scene"] for h in doc["held_out"]} == {"0/0", "0/1"}
    assert set(rows) == {"0/0", "0/1", "held-out (all)", "in-sample"}
    assert rows["held-out (all)"]["after"]["coverage"][1] > rows["held-out (all)"]["before"][
        "coverage"][1]  # fmt: skip


def test_calibrate_folds_and_the_posteriors_cache(tmp_path, capfd, monkeypatch):
    """Two datasets whose scenes have the same id: by default two folds (leave-one-scene-out
    rows ``0/0`` and ``1/0``); ``--fold v --fold v``: one fold ``v/0``, no held-out row. The
    second run reads the posteriors from ``--posteriors`` instead of estimating (collect is
    then never called), and gives the same fit."""
    split = _split_with_noise(tmp_path, 3.0, 0.01)
    a, b = split / "000000", tmp_path / "other" / "000000"
    shutil.copytree(split / "000001", b)
    cache, rep = tmp_path / "post.pkl", tmp_path / "r.json"
    args = [a, b, "--model", M1, "-o", tmp_path / "o.yaml", "--grid", "none", "--samples",
            "100", "--no-progress", "--report", rep, "--posteriors", cache]  # fmt: skip
    code, _, err = cli(capfd, "calibrate", *args)
    assert code == 0, err
    first = json.loads(rep.read_text())
    assert {r["label"] for r in first["rows"]} == {"0/0", "1/0", "held-out (all)", "in-sample"}
    assert cache.is_file()

    def no_collect(*a, **k):
        raise AssertionError("the posteriors should come from the cache")

    monkeypatch.setattr(C, "collect", no_collect)
    code, _, err = cli(capfd, "calibrate", *args)
    assert code == 0, err
    assert json.loads(rep.read_text())["settings"] == first["settings"]
    monkeypatch.undo()
    code, _, err = cli(capfd, "calibrate", *args, "--fold", "v", "--fold", "v")
    assert code == 0, err  # another key: estimated anew
    assert [r["label"] for r in json.loads(rep.read_text())["rows"]] == ["in-sample"]
    code, _, err = cli(capfd, "calibrate", *args, "--fold", "v")
    assert code == 2 and "--fold" in err
    cache.write_bytes(b"not a pickle")
    code, _, err = cli(capfd, "calibrate", *args)
    assert code == 2 and "post.pkl" in err and len(err.strip().splitlines()) == 1


def test_calibrate_help_explains_every_option(capfd):
    code, out, _ = cli(capfd, "calibrate", "--help")
    assert code == 0
    for opt in ("--out", "--model", "--config", "--grid", "--gt-boxes", "--min-visib",
                "--samples", "--seed", "--report", "--progress", "--fold",
                "--posteriors"):  # fmt: skip
        assert opt in out


@pytest.mark.parametrize(
    "args, needle",
    [
        (["nope_dir", "--model", M1, "-o", "x.yaml"], "dataset folder not found"),
        ([SALT, SALT, "--model", M1, "--model", M1, "--model", M1, "-o", "x.yaml"], "--model"),
        ([SALT, "--model", M1, "-o", "x.yaml", "--grid", "bogus_key=1,2"], "--grid bogus_key"),
        ([SALT, "--model", M1, "-o", "x.yaml", "--grid", "depth_check_n_eff"], "--grid"),
        ([SALT, "--model", M1, "-o", "x.yaml", "--grid", "depth_check_n_eff=-1"], "--grid"),
        ([SALT, "--model", M1, "-o", "x.yaml", "--grid", "shared_error_rot_deg=1"], "fitted"),
        ([SALT, "--model", M1, "-o", "x.yaml", "--samples", "3"], "--samples"),
    ],
)
def test_calibrate_bad_input_is_one_line_exit_2(tmp_path, capfd, monkeypatch, args, needle):
    monkeypatch.chdir(tmp_path)
    code, _, err = cli(capfd, "calibrate", *args)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], err


def test_shipped_calibrated_overlay_loads_without_warning():
    """configs/calibrated/*.yaml: `estimate --config` reads each (current spelling) and each
    says in its header how it was made and what coverage it gave."""
    files = sorted((ROOT / "configs" / "calibrated").glob("*.yaml"))
    if not files:
        pytest.skip("no shipped calibration yet")
    for f in files:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            EstimateConfig.from_yaml(f)
        text = f.read_text()
        assert "mpgpose calibrate" in text and "held-out (all)" in text


def test_grid_takes_flat_and_section_names():
    from mpgpose.pipeline import config

    base = EstimateConfig()
    g = C.Grid.make({"depth_check_n_eff": [1, 3.0]}, base)
    assert g.keys == ("depth_check_n_eff",) and g.values["depth_check_n_eff"] == [10.0, 1, 3.0]
    assert C.Grid.make({}, base).points() == [()]
    if not hasattr(config, "FLAT_KEYS"):
        pytest.skip("the configuration has no sections")
    g = C.Grid.make({"depth_check.n_eff": [1.0]}, base)
    assert g.keys == ("depth_check_n_eff",)
    assert g.config(base, (1.0,)).depth_check.n_eff == 1.0


def test_grid_takes_the_keys_of_sections_without_flat_names():
    # twins.* had no flat spelling: the grid and the overlay take its section.key
    base = EstimateConfig()
    g = C.Grid.make({"twins.n_eff": [1.0, 3.0]}, base)
    assert g.keys == ("twins.n_eff",) and g.values["twins.n_eff"] == [10.0, 1.0, 3.0]
    assert g.config(base, (3.0,)).twins.n_eff == 3.0
    assert "twins.n_eff" in C.REASONING_KEYS  # re-runs the reasoning only
    assert C.overlay_mapping({"features": ["oriented_points"]}, {"twins.n_eff": 3.0}) == {
        "features": ["oriented_points"], "twins": {"n_eff": 3.0}}  # fmt: skip
    with pytest.raises(InputError):
        C.Grid.make({"twins.n_eff": [-1.0]}, base)
