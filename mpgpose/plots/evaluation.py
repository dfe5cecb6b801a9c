"""Evaluation figures: error histograms per method and a calibration plot.

Inputs are plain arrays (lists work too, so a JSON report with the same structure can be passed
as read):

- ``errors``: ``{method: {metric: (n,) array}}``, e.g.
  ``{"mpg": {"rotation_deg": ..., "translation_mm": ...}, "pnp": {...}}``. Non-finite values
  (failed frames) are not binned; the legend counts them.
- ``calibration``: ``{"nominal": (m,), "observed": (m,)}`` (one curve) or
  ``{method: {"nominal": ..., "observed": ...}}``; an optional ``"n"`` (number of test cases)
  in a curve adds the 95% binomial band of a perfectly calibrated method,
  ``α ± 1.96 sqrt(α(1−α)/n)``.

*Nominal* coverage ``α`` is the probability mass of a highest-density region (HDR) of the
posterior; *observed* coverage is the fraction of test cases whose true pose lies inside the
``α``-HDR. :func:`coverage_curve` computes it from, per case, the mass of the smallest HDR that
contains the truth (the fraction of posterior samples denser than the truth).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..errors import InputError
from .figure import figure_format, new_figure, rc_context, save_figure

METHOD_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#17becf")


def _method_color(i: int) -> str:
    return METHOD_COLORS[i % len(METHOD_COLORS)]


def coverage_curve(
    hdr_mass_at_truth: np.ndarray, nominal: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """Observed coverage of HDRs at the given nominal levels.

    Parameters
    ----------
    hdr_mass_at_truth
        (n,) per test case, the posterior mass of the smallest HDR containing the true pose,
        in [0, 1] (e.g. the fraction of posterior samples whose density exceeds the density at
        the truth).
    nominal
        (m,) levels ``α``; default 0.05, 0.10, …, 0.95 and 0.99.

    Returns
    -------
    dict
        ``nominal (m,)``, ``observed (m,)`` = fraction of cases with mass ≤ α, ``n``.
    """
    u = np.asarray(hdr_mass_at_truth, float).reshape(-1)
    if len(u) == 0 or not np.all(np.isfinite(u)) or u.min() < 0 or u.max() > 1:
        raise InputError("must be a non-empty array of numbers in [0, 1]", field="hdr_mass")
    a = np.r_[np.arange(1, 20) * 0.05, 0.99] if nominal is None else np.asarray(nominal, float)
    observed = (u[None, :] <= a[:, None]).mean(axis=1)
    return {"nominal": a, "observed": observed, "n": len(u)}


def _check_errors(errors) -> dict[str, dict[str, np.ndarray]]:
    if not isinstance(errors, Mapping) or not errors:
        raise InputError(
            "expected {method: {metric: values}} with at least one method", field="errors"
        )
    out = {}
    for meth, metrics in errors.items():
        if not isinstance(metrics, Mapping):
            raise InputError("expected {metric: values}", field=f"errors.{meth}")
        out[str(meth)] = {}
        for name, v in metrics.items():
            try:
                a = np.asarray(v, float).reshape(-1)
            except (TypeError, ValueError):
                raise InputError(
                    "expected an array of numbers", field=f"errors.{meth}.{name}"
                ) from None
            out[str(meth)][str(name)] = a
    return out


def _curves(calibration) -> dict[str, dict]:
    if not isinstance(calibration, Mapping) or not calibration:
        raise InputError("expected {nominal, observed} or {method: {...}}", field="calibration")
    curves = {"": calibration} if "nominal" in calibration else dict(calibration)
    out = {}
    for meth, c in curves.items():
        where = "calibration" + (f".{meth}" if meth else "")
        if not isinstance(c, Mapping) or "nominal" not in c or "observed" not in c:
            raise InputError("expected keys nominal and observed", field=where)
        a = np.asarray(c["nominal"], float).reshape(-1)
        o = np.asarray(c["observed"], float).reshape(-1)
        if len(a) != len(o) or len(a) == 0:
            raise InputError(
                f"nominal and observed must have the same non-zero length ({len(a)} vs {len(o)})",
                field=where,
            )
        for key, arr in (("nominal", a), ("observed", o)):
            if not np.all(np.isfinite(arr)) or arr.min() < 0 or arr.max() > 1:
                raise InputError("values must lie in [0, 1]", field=f"{where}.{key}")
        order = np.argsort(a, kind="stable")
        out[str(meth)] = {"nominal": a[order], "observed": o[order], "n": c.get("n")}
    return out


def error_histograms_figure(
    errors: Mapping, *, bins: int = 30, width_px: int = 900, height_px: int = 360
) -> Figure:
    """One panel per metric; per method a step histogram over shared bins (0 to the largest
    finite value, or the 99th percentile if that is 3x smaller), legend with median and failures.
    """
    errs = _check_errors(errors)
    metrics = list(dict.fromkeys(m for d in errs.values() for m in d))
    if not metrics:
        raise InputError("no metrics to plot", field="errors")
    fig = new_figure(width_px, height_px)
    with rc_context():
        axes = fig.subplots(1, len(metrics), squeeze=False)[0]
        for ax, metric in zip(axes, metrics, strict=True):
            vals = [errs[m][metric] for m in errs if metric in errs[m]]
            fin = np.concatenate([v[np.isfinite(v)] for v in vals]) if vals else np.zeros(0)
            hi = float(fin.max()) if len(fin) else 1.0
            if len(fin) and np.percentile(fin, 99) * 3 < hi:
                hi = float(np.percentile(fin, 99))
            lo = min(0.0, float(fin.min())) if len(fin) else 0.0
            edges = np.linspace(lo, hi if hi > lo else lo + 1.0, int(bins) + 1)
            for i, meth in enumerate(errs):
                if metric not in errs[meth]:
                    continue
                v = errs[meth][metric]
                f = v[np.isfinite(v)]
                label = f"{meth} (median {np.median(f):.3g}" if len(f) else f"{meth} (no values"
                if len(f) < len(v):
                    label += f", {len(v) - len(f)} failed"
                label += f", {int(np.sum(f > edges[-1]))} beyond)" if np.any(f > edges[-1]) else ")"
                ax.hist(np.clip(f, edges[0], edges[-1]), bins=edges, histtype="step", lw=1.4,
                        color=_method_color(i), label=label)  # fmt: skip
            ax.set_xlabel(metric)
            ax.set_ylabel("cases")
            ax.legend(loc="upper right")
        fig.tight_layout()
    return fig


def calibration_figure(
    calibration: Mapping, *, width_px: int = 420, height_px: int = 420
) -> Figure:
    """Observed vs nominal HDR coverage per method, with the diagonal (perfect calibration) and,
    where a curve gives ``n``, the 95% binomial band around it."""
    curves = _curves(calibration)
    fig = new_figure(width_px, height_px)
    with rc_context():
        ax = fig.add_subplot(111)
        a = np.linspace(0, 1, 201)
        ns = [c["n"] for c in curves.values() if c["n"]]
        if ns:
            n = float(min(ns))
            band = 1.96 * np.sqrt(a * (1 - a) / n)
            ax.fill_between(a, np.clip(a - band, 0, 1), np.clip(a + band, 0, 1), color="0.88",
                            lw=0, label=f"95% band, n = {int(n)}")  # fmt: skip
        ax.plot([0, 1], [0, 1], color="0.4", lw=1.0, ls="--", label="calibrated")
        for i, (meth, c) in enumerate(curves.items()):
            ax.plot(c["nominal"], c["observed"], marker="o", ms=3, lw=1.4,
                    color=_method_color(i), label=meth or "observed")  # fmt: skip
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_aspect("equal")
        ax.set_xlabel("nominal coverage of the HDR")
        ax.set_ylabel("observed coverage (truth inside)")
        ax.set_title("calibration: above the diagonal = conservative")
        ax.legend(loc="upper left")
        fig.tight_layout()
    return fig


def plot_evaluation(
    report: Mapping, out_dir: str | Path, *, format: str = "png"
) -> dict[str, Path]:
    """Write the evaluation figures of ``report`` into ``out_dir``.

    Parameters
    ----------
    report
        Mapping with ``errors`` and/or ``calibration`` (structures in the module text).
    out_dir
        Folder, created if needed.
    format
        ``png`` or ``svg``.

    Returns
    -------
    dict
        ``{"errors": out_dir/errors.<fmt>, "calibration": out_dir/calibration.<fmt>}`` for the
        figures written.
    """
    fmt = figure_format(f"x.{format}")
    if not isinstance(report, Mapping) or not ({"errors", "calibration"} & set(report)):
        raise InputError("expected a mapping with 'errors' and/or 'calibration'", field="report")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError("exists and is not a folder", file=str(out_dir))
    written = {}
    if report.get("errors") is not None:
        written["errors"] = save_figure(
            error_histograms_figure(report["errors"]), out_dir / f"errors.{fmt}"
        )
    if report.get("calibration") is not None:
        written["calibration"] = save_figure(
            calibration_figure(report["calibration"]), out_dir / f"calibration.{fmt}"
        )
    return written
