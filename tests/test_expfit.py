"""Tests of the exponential-sum approximations of (1+r²)⁻² (mpgpose.mpg.expfit, fit-approx).

Sup errors are checked with an evaluation that is independent of the module's own
:func:`sup_error`: a dense grid directly in ``r`` up to 1e3 plus the analytic tail bound.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mpgpose.cli import fit_approx_cmd  # noqa: F401  (registers the command)
from mpgpose.cli._app import app
from mpgpose.errors import InputError
from mpgpose.mpg import expfit
from mpgpose.mpg.expfit import (
    ExpFit,
    error_extrema,
    fit_minimax,
    load_coefficients,
    sinc_rule,
    sup_error,
    to_yaml,
)

BOUNDS = {2: 7e-3, 4: 4e-4, 6: 4e-5}
# Dense grid in r: step 5e-5 up to 10 (all extrema of every set lie below ~10), then log-spaced
# to 1e3. Beyond 1e3, f < 1e-12 and g is smaller still, so |g − f| < 1e-12.
R_DENSE = np.concatenate([np.linspace(0.0, 10.0, 200_001), np.geomspace(10.0, 1e3, 20_001)[1:]])


def dense_error(a, b, r=R_DENSE):
    """Signed error g − f evaluated independently of the module (chunked to bound memory)."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    out = np.empty_like(r)
    for i in range(0, r.size, 20_000):
        u = r[i : i + 20_000] ** 2
        out[i : i + 20_000] = np.exp(-np.outer(u, b)) @ a - 1.0 / (1.0 + u) ** 2
    return out


def dense_sup(a, b):
    e = np.abs(dense_error(a, b))
    u_end = 1e6  # r = 1e3
    tail = max(
        1.0 / (1.0 + u_end) ** 2, float(np.sum(np.asarray(a) * np.exp(-np.asarray(b) * u_end)))
    )
    return max(float(e.max()), tail)


def dense_alternation(a, b, frac=0.5):
    """Sign pattern of the large local extrema of the error on the dense grid."""
    e = dense_error(a, b)
    ae = np.abs(e)
    idx = [0] if ae[0] >= ae[1] else []
    idx += list(np.flatnonzero((ae[1:-1] >= ae[:-2]) & (ae[1:-1] >= ae[2:])) + 1)
    idx = [k for k in idx if ae[k] >= frac * ae.max()]
    signs, mags = [], []
    for k in idx:
        s = np.sign(e[k])
        if signs and signs[-1] == s:
            mags[-1] = max(mags[-1], ae[k])
        else:
            signs.append(s)
            mags.append(ae[k])
    return np.array(signs), np.array(mags)


# ------------------------------------------------------------------------------------------
# Fresh fits
# ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fresh():
    return {n: fit_minimax(n) for n in (2, 4, 6)}


@pytest.mark.parametrize("n", [2, 4, 6])
def test_fresh_minimax_meets_bound(fresh, n):
    fit = fresh[n]
    assert fit.converged and fit.method == "minimax" and fit.n_terms == n
    assert np.all(fit.a > 0) and np.all(fit.b > 0)
    measured = dense_sup(fit.a, fit.b)
    assert measured <= BOUNDS[n]
    # The module's measurement is an upper envelope of the grid and agrees closely with it.
    assert fit.sup_error >= measured * (1 - 1e-9)
    assert fit.sup_error <= measured * (1 + 1e-4)
    assert fit.sup_error == pytest.approx(fit.objective, rel=1e-6)


@pytest.mark.parametrize("n", [2, 4, 6])
def test_fresh_minimax_equioscillates(fresh, n):
    fit = fresh[n]
    # Recorded extrema: 2n+1, alternating, equal magnitude.
    assert fit.extrema_r.size == 2 * n + 1
    s = np.sign(fit.extrema_error)
    assert np.all(s[1:] == -s[:-1])
    mags = np.abs(fit.extrema_error)
    assert (mags.max() - mags.min()) / mags.max() < 1e-6
    assert fit.extrema_r[0] == 0.0  # the end point r = 0 is one of them
    # Independent: the dense grid shows the same 2n+1 alternating near-equal extrema.
    signs, dmags = dense_alternation(fit.a, fit.b)
    assert signs.size == 2 * n + 1
    assert np.all(dmags >= (1 - 1e-3) * dmags.max())
    np.testing.assert_allclose(fit.error(fit.extrema_r), fit.extrema_error, rtol=0, atol=1e-15)


def test_minimax_is_reproducible_and_seed_independent():
    f1 = fit_minimax(3)
    f2 = fit_minimax(3, rng=np.random.default_rng(123))
    np.testing.assert_array_equal(f1.a, f2.a)
    np.testing.assert_array_equal(f1.b, f2.b)
    assert f1.sup_error <= 1.4e-3


@pytest.mark.slow
@pytest.mark.parametrize("n", range(1, 11))
def test_minimax_converges_1_to_10(n):
    known = {1: 4.80e-2, 2: 6.46e-3, 3: 1.25e-3, 4: 2.95e-4, 5: 8.07e-5, 6: 2.46e-5,
             7: 8.15e-6, 8: 2.89e-6, 9: 1.09e-6, 10: 4.26e-7}  # fmt: skip
    fit = fit_minimax(n)
    assert fit.converged
    assert dense_sup(fit.a, fit.b) <= known[n]
    assert fit.extrema_r.size == 2 * n + 1


# ------------------------------------------------------------------------------------------
# Sinc rule
# ------------------------------------------------------------------------------------------


def test_sinc_default_meets_1e9():
    fit = sinc_rule()
    assert fit.method == "sinc" and fit.n_terms == 41
    measured = dense_sup(fit.a, fit.b)
    assert measured <= 1e-9
    assert fit.sup_error <= 1e-9
    assert fit.sup_error >= measured * (1 - 1e-6)


def test_sinc_rule_formula_and_convergence():
    fit = sinc_rule(0.5, -8.0, 3.0)
    v = -8.0 + 0.5 * np.arange(23)
    np.testing.assert_allclose(fit.b, np.exp(v), rtol=1e-15)
    np.testing.assert_allclose(fit.a, 0.5 * np.exp(2 * v - np.exp(v)), rtol=1e-14)
    # Smaller steps (and a wider range) must help: the rule converges geometrically.
    coarse = sinc_rule(0.6, -9.0, 3.2).sup_error
    fine = sinc_rule(0.4, -9.0, 3.2).sup_error
    assert fine < coarse / 10


@pytest.mark.parametrize(
    "args",
    [(0.0, -5.0, 2.0), (-0.1, -5.0, 2.0), (0.3, 2.0, 2.0), (float("nan"), -5.0, 2.0)],
)
def test_sinc_rule_bad_args(args):
    with pytest.raises(InputError):
        sinc_rule(*args)


# ------------------------------------------------------------------------------------------
# Shipped files, loader
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name,n", [("minimax2", 2), ("minimax4", 4), ("minimax6", 6)])
def test_shipped_minimax_sets(name, n):
    fit = load_coefficients(name)
    assert fit.n_terms == n and fit.method == "minimax" and fit.converged
    measured = dense_sup(fit.a, fit.b)
    assert measured <= BOUNDS[n]
    assert fit.sup_error == pytest.approx(measured, rel=1e-4)
    signs, _ = dense_alternation(fit.a, fit.b)
    assert signs.size == 2 * n + 1


def test_shipped_default_set():
    fit = load_coefficients()  # "default"
    assert fit is load_coefficients("default")  # cached
    assert fit.method == "sinc" and fit.n_terms == 41
    assert dense_sup(fit.a, fit.b) <= 1e-9
    assert fit.sup_error <= 1e-9
    # The file is what the default sinc rule produces. Not bit for bit: numpy's exp picks SIMD
    # kernels by CPU (AVX-512 or not), which differ from the correctly rounded libm exp in the
    # last bit of a few coefficients.
    ref = sinc_rule()
    np.testing.assert_allclose(fit.a, ref.a, rtol=1e-12, atol=0)
    np.testing.assert_allclose(fit.b, ref.b, rtol=1e-12, atol=0)


def test_sup_error_function_and_asymptote():
    fit = load_coefficients("minimax2")
    s, r_at = sup_error(fit.a, fit.b)
    assert s == pytest.approx(fit.sup_error, rel=1e-9)
    assert abs(fit.error(r_at)) == pytest.approx(s, rel=1e-12)
    # Far out both g and f vanish: the error tends to 0 from below (g decays faster).
    far = fit.error(np.array([1e2, 1e3, 1e5]))
    assert np.all(far < 0) and np.all(
        np.abs(far) <= 1.0 / (1 + np.array([1e2, 1e3, 1e5]) ** 2) ** 2
    )
    with pytest.raises(InputError):
        sup_error([1.0, -1.0], [1.0, 2.0])
    with pytest.raises(InputError):
        sup_error([1.0], [1.0, 2.0])
    r, e = error_extrema(fit.a, fit.b)
    assert r.size == 5


def test_yaml_round_trip_exact(tmp_path):
    fit = fit_minimax(2)
    p = tmp_path / "x.yaml"
    p.write_text(to_yaml(fit, generated_by="test"), encoding="utf-8")
    back = load_coefficients(str(p))
    np.testing.assert_array_equal(back.a, fit.a)
    np.testing.assert_array_equal(back.b, fit.b)
    assert back.sup_error == fit.sup_error and back.r_at_sup == fit.r_at_sup
    np.testing.assert_array_equal(back.extrema_error, fit.extrema_error)
    d = ExpFit.from_dict(fit.to_dict())
    assert d.to_dict() == fit.to_dict()
    # Tiny values (repr "1e-05") must still be read as floats by PyYAML.
    tiny = ExpFit(a=[1e-5], b=[1e-20], sup_error=1.0, r_at_sup=0.0, method="t", n_terms=1)
    p2 = tmp_path / "tiny.yaml"
    p2.write_text(to_yaml(tiny), encoding="utf-8")
    assert load_coefficients(str(p2)).b[0] == 1e-20


def _write(tmp_path, text, name="bad.yaml"):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return str(p)


GOOD = "format: mpgpose.expfit/1\nmethod: t\na: [0.5, 0.5]\nb: [1.0, 2.0]\n"


@pytest.mark.parametrize(
    "text,field",
    [
        ("format: mpgpose.expfit/1\na: [0.5, 0.5]\nb: [1.0, -2.0]\n", "b[1]"),
        ("format: mpgpose.expfit/1\na: [0.5, .nan]\nb: [1.0, 2.0]\n", "a[1]"),
        ("format: mpgpose.expfit/1\na: [0.5, 0.5]\nb: [1.0]\n", "b"),
        ("format: mpgpose.expfit/1\nb: [1.0]\n", "a"),
        ("format: mpgpose.expfit/1\na: [0.5, x]\nb: [1.0, 2.0]\n", "a[1]"),
        ("format: other/2\na: [1.0]\nb: [1.0]\n", "format"),
        ("format: mpgpose.expfit/1\nn_terms: 3\na: [1.0]\nb: [1.0]\n", "n_terms"),
        ("format: mpgpose.expfit/1\na: 1.0\nb: [1.0]\n", "a"),
    ],
)
def test_loader_names_file_and_field(tmp_path, text, field):
    path = _write(tmp_path, text)
    with pytest.raises(InputError) as ei:
        load_coefficients(path)
    assert ei.value.file == path
    assert ei.value.field == field
    assert path in str(ei.value) and field in str(ei.value)


def test_loader_bad_yaml_and_unknown_name(tmp_path):
    path = _write(tmp_path, "a: [1.0, 2.0\nb: ]\n")
    with pytest.raises(InputError) as ei:
        load_coefficients(path)
    assert ei.value.file == path and "YAML" in str(ei.value)
    with pytest.raises(InputError) as ei:
        load_coefficients("no_such_set")
    assert "minimax2" in str(ei.value)  # lists what is available
    with pytest.raises(InputError):
        load_coefficients(str(tmp_path / "missing.yaml"))
    assert load_coefficients(_write(tmp_path, GOOD, "good.yaml")).n_terms == 2


def test_coefficient_dir_env_override_and_cache_refresh(tmp_path, monkeypatch):
    folder = tmp_path / "cfg"
    folder.mkdir(parents=True)
    (folder / "mine.yaml").write_text(GOOD, encoding="utf-8")
    monkeypatch.setenv("MPGPOSE_COEFFICIENT_DIR", str(folder))
    assert expfit.coefficient_dir() == folder
    fit = load_coefficients("mine")
    assert list(fit.b) == [1.0, 2.0]
    assert not fit.a.flags.writeable
    # An edited file is re-read (cache keyed on mtime and size).
    (folder / "mine.yaml").write_text(GOOD.replace("2.0]", "3.0]"), encoding="utf-8")
    assert list(load_coefficients("mine").b) == [1.0, 3.0]
    monkeypatch.delenv("MPGPOSE_COEFFICIENT_DIR")
    # Package data: beside the code, wherever the package is installed.
    assert (expfit.coefficient_dir() / "default.yaml").is_file()
    assert expfit.coefficient_dir().parent == Path(expfit.__file__).parent


def test_fit_minimax_bad_args():
    for bad in (0, -1, 2.5, True):
        with pytest.raises(InputError):
            fit_minimax(bad)
    with pytest.raises(InputError):
        fit_minimax(2, max_iter=0)


# ------------------------------------------------------------------------------------------
# CLI
# ------------------------------------------------------------------------------------------


def _invoke(args):
    # The app is always a command group (it has a root callback).
    return CliRunner().invoke(app, ["fit-approx", *args])


def test_cli_writes_minimax_file(tmp_path):
    out = tmp_path / "sub" / "m2.yaml"
    res = _invoke(["--terms", "2", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "sup error 6.4568" in res.output and "at r =" in res.output
    fit = load_coefficients(str(out))
    assert fit.n_terms == 2 and dense_sup(fit.a, fit.b) <= 7e-3
    text = out.read_text()
    assert text.startswith("#") and "generated by: mpgpose fit-approx --terms 2" in text
    assert not list(out.parent.glob(".*.tmp"))  # atomic write left no temporary file


def test_cli_writes_sinc_file(tmp_path):
    out = tmp_path / "s.yaml"
    res = _invoke(["--sinc", "--step", "0.5", "--v-min", "-8", "--v-max", "3", "--out", str(out)])
    assert res.exit_code == 0, res.output
    fit = load_coefficients(str(out))
    ref = sinc_rule(0.5, -8.0, 3.0)
    np.testing.assert_array_equal(fit.a, ref.a)
    assert fit.params == {"h": 0.5, "v_min": -8.0, "v_max": 3.0}


@pytest.mark.parametrize(
    "args",
    [
        ["--terms", "0"],
        [],
        ["--sinc", "--terms", "3"],
        ["--sinc", "--step", "-1"],
        ["--sinc", "--v-min", "3", "--v-max", "1"],
        ["--terms", "2", "--max-iter", "0"],
    ],
)
def test_cli_bad_args_raise_input_error(args):
    res = _invoke(args)
    assert isinstance(res.exception, InputError), res.output


def test_cli_unwritable_out(tmp_path):
    res = _invoke(["--terms", "1", "--out", str(tmp_path)])  # a directory
    assert isinstance(res.exception, InputError)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    res = _invoke(["--terms", "1", "--out", str(blocker / "x.yaml")])  # parent is a file
    assert isinstance(res.exception, InputError)


def test_cli_help_explains_every_option():
    res = _invoke(["--help"])
    assert res.exit_code == 0
    for opt in (
        "--terms",
        "--out",
        "--sinc",
        "--step",
        "--v-min",
        "--v-max",
        "--seed",
        "--max-iter",
    ):
        assert opt in res.output


def test_cli_main_one_line_error_exit_2(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "mpgpose.cli.main", "fit-approx", "--terms", "0"],
        capture_output=True,
        text=True,
        cwd=Path(__file__).resolve().parents[1],
        timeout=120,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--terms" in lines[0]
