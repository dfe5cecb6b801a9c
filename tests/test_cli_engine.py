"""The engine commands through the real CLI (subprocesses, run in parallel to stay fast).

User mistakes must give exit code 2, one line on stderr naming the file and field, no traceback
and no output file. Happy paths are checked against the library called in-process.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from mpgpose.geometry import from_chart
from mpgpose.io.mixture_files import load_mixture, load_samples, mixture_to_dict, save_mixture
from mpgpose.mpg.composition import compose
from mpgpose.mpg.fusion import fuse
from mpgpose.mpg.mixture import MPG

CLI = [sys.executable, "-m", "mpgpose.cli.main"]
Q0 = np.array([0.9, 0.3, -0.2, 0.25]) / np.linalg.norm([0.9, 0.3, -0.2, 0.25])


def narrow_mixture(seed: int, K: int = 3, uniform: float = 0.05) -> MPG:
    """Components within a few degrees / centimetres of ``(Q0, [0.1, 0, 0.5])`` (seeded)."""
    rng = np.random.default_rng(seed)
    tangent = from_chart(np.tile(Q0, (K, 1)), 0.02 * rng.standard_normal((K, 3)))
    mean = np.concatenate(
        [0.01 * rng.standard_normal((K, 3)), [0.1, 0.0, 0.5] + 0.01 * rng.standard_normal((K, 3))],
        axis=1,
    )
    sd = np.r_[np.full(3, 0.04), np.full(3, 0.01)]
    A = 0.3 * rng.standard_normal((K, 6, 6)) + np.eye(6)
    cov = sd[:, None] * (A @ np.swapaxes(A, 1, 2)) * sd[None, :] / 2
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    w = rng.random(K) + 0.5
    w = w / w.sum() * (1 - uniform)
    box = (np.array([-1.0, -1.0, 0.0]), np.array([1.0, 1.0, 2.0]))
    return MPG.from_weights(tangent, mean, cov, w, uniform, box)


def _write_bad(d: Path, name: str, mutate) -> Path:
    doc = mixture_to_dict(narrow_mixture(20))
    mutate(doc)
    p = d / name
    p.write_text(json.dumps(doc))
    return p


def _negative(doc):
    w = doc["components"][1]["weight"]
    doc["components"][1]["weight"] = -w
    doc["components"][0]["weight"] += 2 * w


def _set_cov(doc):
    doc["components"][0]["cov"][4][4] = -1.0


def _build_files(d: Path) -> dict:
    a, b = narrow_mixture(1), narrow_mixture(2, K=2)
    save_mixture(a, d / "a.json")
    save_mixture(b, d / "b.json")
    save_mixture(a, d / "a.csv")
    q, t, _ = a.sample(40, np.random.default_rng(5))
    rows = [f"p{i}," + ",".join(repr(float(x)) for x in (*q[i], *t[i])) for i in range(len(q))]
    rows.append("far,1.0,0.0,0.0,0.0,5.0,5.0,5.0")  # outside every component and the box
    (d / "poses.csv").write_text("name,qw,qx,qy,qz,tx,ty,tz\n" + "\n".join(rows) + "\n")
    (d / "badposes.csv").write_text("qw,qx,qy,qz,tx,ty,tz\n1,0,0,0,0,0,0\n1,1,0,0,0,0,0\n")
    (d / "malformed.json").write_text('{"format": "mpgpose.mixture/1",\n "components": [}\n')
    _write_bad(d, "short_mean.json", lambda doc: doc["components"][1]["mean"].pop())
    _write_bad(d, "nonpsd.json", _set_cov)
    _write_bad(d, "nan.json", lambda doc: doc["components"][0]["mean"].__setitem__(2, np.nan))
    _write_bad(d, "negative.json", _negative)
    _write_bad(
        d, "nonunit.json", lambda doc: doc["components"][0]["tangent_wxyz"].__setitem__(0, 2.0)
    )
    _write_bad(d, "version.json", lambda doc: doc.__setitem__("format", "mpgpose.mixture/9"))
    return {"a": a, "b": b}


POSE_B = "0.8,0.0,0.6,0.0,0.05,-0.02,0.1"


def E(args, output, *needles):
    """A mistake: its arguments, the output file that must not appear, what the line names."""
    return args, output, list(needles)


ERRORS = {
    "missing file": E(
        ["fuse", "a.json", "missing.json", "-o", "o1.json"], "o1.json",
        "missing.json", "file not found",
    ),
    "malformed JSON": E(
        ["fuse", "a.json", "malformed.json", "-o", "o2.json"], "o2.json",
        "malformed.json", "not valid JSON", "line 2 column",
    ),
    "wrong shape": E(
        ["reduce", "short_mean.json", "-o", "o3.json"], "o3.json",
        "short_mean.json", "components[1].mean", "expected 6 numbers, got 5",
    ),
    "non-PSD cov": E(
        ["sample", "nonpsd.json", "-n", "10", "-o", "o4.csv"], "o4.csv",
        "nonpsd.json", "components[0].cov", "positive definite",
    ),
    "NaN": E(
        ["density", "nan.json", "--poses", "poses.csv", "-o", "o5.csv"], "o5.csv",
        "nan.json", "components[0].mean[2]",
    ),
    "negative weight": E(
        ["fuse", "negative.json", "b.json", "-o", "o6.json"], "o6.json",
        "negative.json", "components[1].weight", ">= 0",
    ),
    "non-unit quaternion": E(
        ["compose", "nonunit.json", "b.json", "-o", "o7.json"], "o7.json",
        "nonunit.json", "components[0].tangent_wxyz", "unit norm",
    ),
    "wrong version": E(["info", "version.json"], None, "version.json", "format", "version"),
    "bad poses file": E(
        ["density", "a.json", "--poses", "badposes.csv", "-o", "o8.csv"], "o8.csv",
        "badposes.csv", "line 3", "unit norm",
    ),
    "bad --pose-b": E(
        ["compose", "a.json", "--pose-b", "1,0,0", "-o", "o9.json"], "o9.json",
        "--pose-b", "7 comma-separated",
    ),
    "non-unit --pose-b": E(
        ["compose", "a.json", "--pose-b", "1,0,0,1,0,0,0", "-o", "o10.json"], "o10.json",
        "--pose-b", "unit norm",
    ),
    "both exact poses": E(
        ["compose", "a.json", "--pose-a", POSE_B, "--pose-b", POSE_B, "-o", "o11.json"],
        "o11.json", "--pose-a", "at most one",
    ),
    "-n 0": E(["sample", "a.json", "-n", "0", "-o", "o12.csv"], "o12.csv", "-n", ">= 1"),
    "--iterations 0": E(
        ["fuse", "a.json", "b.json", "--iterations", "0", "-o", "o13.json"], "o13.json",
        "--iterations", ">= 1",
    ),
    "--prune-mass 2": E(
        ["reduce", "a.json", "--prune-mass", "2", "-o", "o14.json"], "o14.json",
        "--prune-mass", "<= 1",
    ),
    "--format xml": E(
        ["reduce", "a.json", "--format", "xml", "-o", "o15.json"], "o15.json", "--format", "xml"
    ),
    "unknown extension": E(
        ["fuse", "a.json", "b.json", "-o", "o16.txt"], "o16.txt", "o16.txt", "extension"
    ),
    "one input to fuse": E(
        ["fuse", "a.json", "-o", "o17.json"], "o17.json", "MIXTURES", "at least two"
    ),
    "--max-components 0": E(
        ["fuse", "a.json", "b.json", "--max-components", "0", "-o", "o18.json"], "o18.json",
        "--max-components",
    ),
    "no output": E(["fuse", "a.json", "b.json"], None, "--out", "missing"),
    "--out and --output differ": E(
        ["reduce", "a.json", "-o", "o19.json", "--output", "o20.json"], "o19.json", "--out",
        "--output",
    ),
}  # fmt: skip

# Mistakes also run as real subprocesses (the rest go through the same main() in-process:
# the machine may have few cores, and each subprocess costs about a second of imports).
SUBPROCESS_ERRORS = ["missing file", "malformed JSON", "non-PSD cov", "negative weight", "-n 0"]

HAPPY = {
    "fuse": ["fuse", "a.json", "b.json", "a.csv", "-o", "fused.json"],
    "sample1": ["sample", "a.json", "-n", "300", "--seed", "7", "-o", "s1.csv"],
    "sample2": ["sample", "a.csv", "-n", "300", "--seed", "7", "-o", "s2.csv"],
    "density": ["density", "a.json", "--poses", "poses.csv", "-o", "dens.csv"],
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Input files, the library's mixtures, and the subprocess runs ``{name: CompletedProcess}``."""
    d = tmp_path_factory.mktemp("cli")
    objects = _build_files(d)

    def run(args):
        return subprocess.run(CLI + args, cwd=d, capture_output=True, text=True, timeout=120)

    cases = {f"err:{k}": ERRORS[k][0] for k in SUBPROCESS_ERRORS}
    cases.update(HAPPY)
    with ThreadPoolExecutor(max_workers=4) as pool:
        futures = {k: pool.submit(run, args) for k, args in cases.items()}
        out = {k: f.result() for k, f in futures.items()}
    return d, objects, out


@dataclass
class Result:
    returncode: int
    stdout: str
    stderr: str


def run_inproc(d: Path, args: list[str]) -> Result:
    """Run ``mpgpose.cli.main.main`` in this process (same code path as the console script)."""
    from mpgpose.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    old_argv, old_cwd = sys.argv, os.getcwd()
    sys.argv = ["mpgpose", *args]
    os.chdir(d)
    code = 0
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            main()
    except SystemExit as exc:
        code = 0 if exc.code is None else int(exc.code)
    finally:
        sys.argv = old_argv
        os.chdir(old_cwd)
    return Result(code, out.getvalue(), err.getvalue())


def _ok(res) -> None:
    assert res.returncode == 0, res.stderr


def _check_mistake(d: Path, res, name: str) -> None:
    _, output, needles = ERRORS[name]
    assert res.returncode == 2, (res.returncode, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("mpgpose: error: "), lines[0]
    assert "Traceback" not in res.stderr
    for s in needles:
        assert s in lines[0], (s, lines[0])
    if output is not None:
        assert not (d / output).exists()
    assert not list(d.glob(".*.tmp"))  # no temp files of atomic writes left behind


# ---------------------------------------------------------------------- mistakes
@pytest.mark.parametrize("name", SUBPROCESS_ERRORS)
def test_mistake_subprocess(runs, name):
    d, _, out = runs
    _check_mistake(d, out[f"err:{name}"], name)


@pytest.mark.parametrize("name", list(ERRORS))
def test_mistake_in_process(runs, name):
    d, _, _ = runs
    _check_mistake(d, run_inproc(d, ERRORS[name][0]), name)


# ---------------------------------------------------------------------- happy paths
def test_fuse(runs):
    d, obj, out = runs
    _ok(out["fuse"])
    assert out["fuse"].stdout.count("log evidence") == 3  # two steps and the total
    m = load_mixture(d / "fused.json")
    ab = fuse(obj["a"], obj["b"])
    ref = fuse(ab, load_mixture(d / "a.csv"))
    total = ab.meta["log_evidence"] + ref.meta["log_evidence"]
    assert m.meta["log_evidence"] == pytest.approx(total, rel=1e-12)
    assert f"{total:.6g}" in out["fuse"].stdout
    assert len(m) == len(ref)
    np.testing.assert_allclose(m.mean, ref.mean, atol=1e-12)
    args = ["fuse", "a.json", "b.json", "--no-reduce", "--iterations", "2", "-o", "f2.csv"]
    _ok(run_inproc(d, args))
    m2 = load_mixture(d / "f2.csv")
    assert (
        len(m2) == 3 * 2 + 3 + 2
    )  # all pairs, plus each side's components times the other's uniform
    ref2 = fuse(obj["a"], obj["b"], iterations=2, reduce=False)
    assert m2.meta == {}  # CSV stores no meta
    np.testing.assert_allclose(m2.weights, ref2.weights, rtol=1e-12)


def test_compose(runs):
    d, obj, _ = runs
    for args in (
        ["compose", "a.json", "--pose-b", POSE_B, "-o", "cp.json"],
        ["compose", "b.json", "--pose-a", POSE_B, "-o", "cpa.csv"],
        ["compose", "a.json", "b.json", "--format", "csv", "-o", "cab.dat"],
    ):
        _ok(run_inproc(d, args))
    q = np.array([0.8, 0.0, 0.6, 0.0])
    t = np.array([0.05, -0.02, 0.1])
    for name, ref in (
        ("cp.json", compose(obj["a"], (q, t))),
        ("cpa.csv", compose((q, t), obj["b"])),
        ("cab.dat", compose(obj["a"], obj["b"])),
    ):
        m = load_mixture(d / name, format="csv" if name.endswith(".dat") else None)
        assert len(m) == len(ref)
        np.testing.assert_allclose(m.tangent, ref.tangent, atol=1e-12)
        np.testing.assert_allclose(m.mean, ref.mean, atol=1e-12)
        np.testing.assert_allclose(m.cov, ref.cov, atol=1e-12)
        np.testing.assert_allclose(m.weights, ref.weights, rtol=1e-12)


def test_sample_deterministic_with_seed(runs):
    d, obj, out = runs
    _ok(out["sample1"])
    _ok(out["sample2"])
    _ok(run_inproc(d, ["sample", "a.json", "-n", "300", "--seed", "8", "-o", "s3.csv"]))
    s1, s2, s3 = ((d / f"s{i}.csv").read_bytes() for i in (1, 2, 3))
    assert s1 == s2  # same seed, two processes, JSON and CSV of the same mixture: same bytes
    assert s1 != s3
    q, t, c = load_samples(d / "s1.csv")
    rq, rt, rc = obj["a"].sample(300, np.random.default_rng(7))
    assert np.array_equal(q, rq) and np.array_equal(t, rt) and np.array_equal(c, rc)


def test_density_agrees_with_pdf(runs):
    d, obj, out = runs
    _ok(out["density"])
    lines = (d / "dens.csv").read_text().splitlines()
    assert lines[0] == "name,qw,qx,qy,qz,tx,ty,tz,density,log_density"
    rows = [ln.split(",") for ln in lines[1:]]
    assert rows[0][0] == "p0" and rows[-1][0] == "far" and len(rows) == 41
    vals = np.array([[float(x) for x in r[1:]] for r in rows])
    q, t = vals[:, :4], vals[:, 4:7]
    np.testing.assert_allclose(vals[:, 7], obj["a"].pdf(q, t), rtol=1e-12, atol=0)
    np.testing.assert_allclose(vals[:, 8], obj["a"].log_pdf(q, t), rtol=1e-12)
    assert vals[-1, 7] == 0.0  # far outside: underflows, while log_density stays finite


def test_reduce_prints_report(runs):
    d, obj, _ = runs
    save_mixture(fuse(obj["a"], obj["b"], reduce=False), d / "big.json")
    args = ["reduce", "big.json", "--merge-distance", "3", "--merge-angle-deg", "30"]
    res = run_inproc(d, [*args, "--max-components", "2", "--prune-mass", "0", "-o", "red.json"])
    _ok(res)
    assert "reduction: 11 -> " in res.stdout
    m = load_mixture(d / "red.json")
    assert len(m) <= 2
    assert m.meta["reduction"]["components_after"] == len(m)
    assert m.meta["reduction"]["components_before"] == 11


def test_info(runs):
    d, _, _ = runs
    res = run_inproc(d, ["info", "a.json", "--top", "2"])
    _ok(res)
    s = res.stdout
    assert "components: 3" in s and "uniform weight: 0.05" in s and "mode pose" in s
    assert "rot sd" in s and "trans sd" in s and "more (use --top)" in s


def test_every_command_and_option_has_help(runs):
    d, _, _ = runs
    res = run_inproc(d, ["--help"])
    _ok(res)
    import typer.main

    from mpgpose.cli.main import app

    group = typer.main.get_command(app)
    for name in ("fuse", "compose", "sample", "density", "reduce", "info"):
        assert name in res.stdout
        _ok(run_inproc(d, [name, "--help"]))
    for name, cmd in group.commands.items():  # every command, not only the engine's
        assert (cmd.help or "").strip(), name
        for p in cmd.params:
            assert (getattr(p, "help", None) or "").strip(), (name, p.name)


# ---------------------------------------------------------------------- one CLI convention
CLI_DIR = Path(__file__).resolve().parents[1] / "mpgpose" / "cli"


def test_cli_options_are_annotated():
    """Options are declared as ``Annotated[T, typer.Option(...)]`` (typer's recommended form),
    never as an old-style default ``x: T = typer.Option(default, ...)``."""
    import ast

    for path in sorted(CLI_DIR.glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for fn in ast.walk(tree):
            if not isinstance(fn, ast.FunctionDef):
                continue
            for d in [*fn.args.defaults, *fn.args.kw_defaults]:
                is_typer = (isinstance(d, ast.Call) and isinstance(d.func, ast.Attribute)
                            and d.func.attr in ("Option", "Argument"))  # fmt: skip
                assert not is_typer, f"{path.name}:{d.lineno} {fn.name}: old-style typer default"


def test_every_writing_command_names_its_output_dash_o_out():
    """Each command that writes takes its output as -o/--out; old spellings are hidden."""
    import typer.main

    from mpgpose.cli.main import app

    reads_only = {"info", "evaluate"}  # evaluate writes into its RUN folder (--out-json/-csv)
    for name, cmd in typer.main.get_command(app).commands.items():
        if name in reads_only:
            continue
        outs = [p for p in cmd.params if "--out" in getattr(p, "opts", [])]
        assert len(outs) == 1 and set(outs[0].opts) == {"-o", "--out"}, name
        for p in cmd.params:
            if p is not outs[0] and "--output" in getattr(p, "opts", []):
                assert p.hidden, (name, p.opts)


@pytest.mark.parametrize(
    "args",
    [
        ["fuse", "a.json", "b.json"],
        ["compose", "a.json", "--pose-b", POSE_B],
        ["reduce", "a.json", "--max-components", "2"],
        ["sample", "a.json", "-n", "50", "--seed", "3"],
        ["density", "a.json", "--poses", "poses.csv"],
    ],
    ids=lambda a: a[0],
)
def test_old_output_spelling_is_a_hidden_alias(runs, args):
    """``--output FILE`` (the old spelling) writes what ``-o/--out FILE`` writes; only the new
    spelling is listed by --help; the same path given both ways is accepted."""
    d, _, _ = runs
    ext = ".csv" if args[0] in ("sample", "density") else ".json"
    name = f"alias_{args[0]}"
    for spelling in ("-o", "--out", "--output"):
        _ok(run_inproc(d, [*args, spelling, f"{name}{spelling.strip('-')}{ext}"]))
    _ok(run_inproc(d, [*args, "--out", f"{name}both{ext}", "--output", f"{name}both{ext}"]))
    outs = [d / f"{name}{s}{ext}" for s in ("o", "out", "output", "both")]
    if ext == ".json":
        ms = [load_mixture(p) for p in outs]
        for m in ms[1:]:
            assert len(m) == len(ms[0])
            assert np.allclose(m.weights, ms[0].weights, rtol=0, atol=1e-15)
            assert np.allclose(m.mean, ms[0].mean, rtol=0, atol=1e-15)
            assert np.allclose(m.cov, ms[0].cov, rtol=0, atol=1e-15)
    else:
        tables = [np.genfromtxt(p, delimiter=",", skip_header=1) for p in outs]
        for t in tables[1:]:
            assert t.shape == tables[0].shape and np.allclose(t, tables[0], equal_nan=True)
    helptext = run_inproc(d, [args[0], "--help"]).stdout
    assert "-o, --out" in helptext and "--output" not in helptext
