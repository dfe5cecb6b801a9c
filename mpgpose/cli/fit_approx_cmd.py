"""``mpgpose fit-approx``: fit the exponential sum behind the closed-form normalizer.

Writes a coefficient file (format ``mpgpose.expfit/1``) that
:func:`mpgpose.mpg.expfit.load_coefficients` reads; see ``docs/normalizer.md``.
"""

# No "from __future__ import annotations": typer would eval every option's string annotation
# twice per command at each start (0.1 s CPU for all commands); evaluated once at import here.
import os
import shlex
import time
from pathlib import Path
from typing import Annotated

import typer

from ..errors import InputError
from ..io.atomic import write_text_atomic
from ..mpg.expfit import SINC_DEFAULT, fit_minimax, sinc_rule, to_yaml
from ._app import app
from .options import out_option


def _check_writable(out: Path) -> None:
    """Fail before a possibly long fit if ``out`` cannot be written."""
    if out.exists() and out.is_dir():
        raise InputError("is a directory, expected a .yaml file path", file=str(out))
    parent = out.parent
    # The first existing ancestor must be a writable folder (atomic writing creates the rest).
    anc = parent
    while not anc.exists():
        if anc.parent == anc:
            break
        anc = anc.parent
    if not anc.is_dir():
        raise InputError(f"cannot create the folder: {anc} is not a directory", file=str(out))
    if not os.access(anc, os.W_OK | os.X_OK):
        raise InputError(f"folder {anc} is not writable", file=str(out))


@app.command("fit-approx")
def fit_approx(
    terms: Annotated[
        int | None,
        typer.Option(
            "--terms",
            "-n",
            help="Number of terms of the minimax fit (>= 1; 1-10 tested). Required unless --sinc.",
        ),
    ] = None,
    out: Annotated[
        Path | None,
        out_option(
            "Coefficient file to write (YAML, format mpgpose.expfit/1), written atomically. "
            "Without it only the summary and the coefficients are printed."
        ),
    ] = None,
    sinc: Annotated[
        bool,
        typer.Option(
            "--sinc",
            help="Build the sinc (trapezoid) quadrature set instead of a minimax fit: nodes "
            "v = v-min, v-min + step, ... <= v-max of (1+u)^-2 = int s e^-s e^-su ds, s = e^v. "
            "The defaults give the engine's default set (41 terms, sup error ~2.3e-10).",
        ),
    ] = False,
    step: Annotated[
        float,
        typer.Option(
            "--step",
            help="Sinc rule: step h in v = log s (> 0); error ~2e-10 at 0.35, 5e-9 at 0.4.",
        ),
    ] = SINC_DEFAULT["h"],
    v_min: Annotated[
        float,
        typer.Option(
            "--v-min", help="Sinc rule: first node in v = log b; truncation error ~exp(2 v_min)/2."
        ),
    ] = SINC_DEFAULT["v_min"],
    v_max: Annotated[
        float, typer.Option("--v-max", help="Sinc rule: last node in v = log b (> v-min).")
    ] = SINC_DEFAULT["v_max"],
    seed: Annotated[
        int,
        typer.Option(
            "--seed",
            help="Minimax fit: seed of the random fall-back starts (used only if the deterministic "
            "starts fail to converge).",
        ),
    ] = 0,
    max_iter: Annotated[
        int,
        typer.Option(
            "--max-iter", help="Minimax fit: iteration cap of the Remez exchange (per start, >= 1)."
        ),
    ] = 50,
) -> None:
    """Fit (1+r^2)^-2 ~= sum_i a_i exp(-b_i r^2) on r in [0, inf) for the normalizer.

    Prints the measured sup error and where it occurs; --out stores them with the coefficients.
    """
    _check_fit_options(terms, sinc, step, v_min, v_max, max_iter, out)
    fit, elapsed = run_fit(terms, sinc, step, v_min, v_max, seed, max_iter)
    status = "" if fit.converged else " (NOT converged: raise --max-iter or try another --seed)"
    typer.echo(
        f"{fit.method}, {fit.n_terms} terms: sup error {fit.sup_error:.6e} at r = "
        f"{fit.r_at_sup:.6g} (measured), {fit.iterations} iterations, {elapsed:.2f} s{status}"
    )
    if out is None:
        for ai, bi in zip(fit.a, fit.b, strict=True):
            typer.echo(f"  a = {ai!r:<24} b = {bi!r}")
        return
    # Record the effective options (defaults included), so the file says exactly how to
    # regenerate it.
    opts = (
        f"--sinc --step {step!r} --v-min {v_min!r} --v-max {v_max!r}"
        if sinc
        else f"--terms {terms} --seed {seed} --max-iter {max_iter}"
    )
    cmd = f"mpgpose fit-approx {opts} --out {shlex.quote(str(out))}"
    try:
        write_text_atomic(out, to_yaml(fit, generated_by=cmd))
    except OSError as exc:
        raise InputError(f"cannot write: {exc.strerror or exc}", file=str(out)) from None
    typer.echo(f"wrote {out}")


def _check_fit_options(terms, sinc, step, v_min, v_max, max_iter, out) -> None:
    """Reject contradictory or out-of-range options before a possibly long fit."""
    if sinc:
        if terms is not None:
            raise InputError("--terms and --sinc exclude each other (the sinc rule's size "
                             "follows from --step, --v-min, --v-max)", field="--terms")  # fmt: skip
        if not step > 0:
            raise InputError(f"must be > 0, got {step}", field="--step")
        if not v_max > v_min:
            raise InputError(f"must exceed --v-min ({v_min}), got {v_max}", field="--v-max")
    else:
        if terms is None:
            raise InputError("required unless --sinc is given", field="--terms")
        if terms < 1:
            raise InputError(f"must be >= 1, got {terms}", field="--terms")
        if max_iter < 1:
            raise InputError(f"must be >= 1, got {max_iter}", field="--max-iter")
    if out is not None:
        _check_writable(out)


def run_fit(terms, sinc, step, v_min, v_max, seed, max_iter):
    """The sinc rule or the minimax fit the options ask for, and its wall time in seconds."""
    import numpy as np

    t0 = time.perf_counter()
    if sinc:
        fit = sinc_rule(step, v_min, v_max)
    else:
        fit = fit_minimax(terms, rng=np.random.default_rng(seed), max_iter=max_iter)
    return fit, time.perf_counter() - t0
