"""What is done with a finished evaluation report: its files, its text tables, its CI bounds.

The report is the dict of :func:`mpgpose.evaluation.report.evaluate_run` (computed there);
here it is written as strict JSON and as one CSV line per (method, GT instance), printed as
aligned tables, and checked against the CI bounds of a thresholds YAML file (format in
docs/evaluation.md), as ``mpgpose evaluate`` does.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.atomic import write_text_atomic
from .report import METHODS, ROW_COLUMNS


# ---------------------------------------------------------------------- thresholds
@dataclass(frozen=True)
class Threshold:
    """A CI bound: ``summary[method][metric]`` must be ``<= value`` (max) or ``>= value`` (min)."""

    method: str
    metric: str
    bound: str
    value: float
    measured: float
    comment: str


def load_thresholds(path: str | Path) -> list[Threshold]:
    """Read a thresholds YAML file (format in docs/evaluation.md).

    ``{method: {metric: {max|min: v, measured: v, comment: text}}}``; exactly one of
    ``max``/``min``, ``measured`` a number and ``comment`` a non-empty string are required.
    """
    import yaml

    path = Path(path)
    if not path.is_file():
        raise InputError("thresholds file not found", file=str(path))
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise InputError(f"invalid YAML: {' '.join(str(exc).split())}", file=str(path)) from None
    if not isinstance(doc, dict) or not doc:
        raise InputError("expected a mapping {method: {metric: {max|min: v, ...}}}", file=str(path))
    out = []
    for method, mets in doc.items():
        if method not in METHODS:
            raise InputError(
                f"unknown method (expected one of {', '.join(METHODS)})",
                file=str(path),
                field=str(method),
            )
        if not isinstance(mets, dict):
            raise InputError("expected a mapping of metrics", file=str(path), field=str(method))
        for metric, spec in mets.items():
            f = f"{method}.{metric}"
            if not isinstance(spec, dict):
                raise InputError(
                    "expected {max|min: v, measured: v, comment: text}", file=str(path), field=f
                )
            unknown = set(spec) - {"max", "min", "measured", "comment"}
            if unknown:
                raise InputError(f"unknown key(s) {sorted(unknown)}", file=str(path), field=f)
            bounds = [b for b in ("max", "min") if b in spec]
            if len(bounds) != 1:
                raise InputError("needs exactly one of max, min", file=str(path), field=f)
            b = bounds[0]
            for k in (b, "measured"):
                v = spec.get(k)
                if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                    raise InputError("expected a finite number", file=str(path), field=f"{f}.{k}")
            c = spec.get("comment")
            if not isinstance(c, str) or not c.strip():
                raise InputError(
                    "needs a comment saying when and how it was measured",
                    file=str(path),
                    field=f"{f}.comment",
                )
            out.append(
                Threshold(
                    str(method), str(metric), b, float(spec[b]), float(spec["measured"]), c.strip()
                )
            )
    return out


def check_thresholds(report: dict, thresholds: list[Threshold], file: str | None = None):
    """Compare the report's overall summary with CI bounds.

    Returns a list of dicts (method, metric, bound, threshold, value, measured, ok); a NaN value
    (nothing estimated, no mixture) fails. A method or metric missing from the report is an
    :class:`InputError` (a threshold on baselines needs ``--baselines``).
    """
    out = []
    for th in thresholds:
        summ = report["summary"].get(th.method)
        f = f"{th.method}.{th.metric}"
        if summ is None:
            raise InputError("method not in this evaluation (baselines off?)", file=file, field=f)
        if th.metric not in summ or not isinstance(summ[th.metric], int | float):
            avail = sorted(k for k, v in summ.items() if isinstance(v, int | float))
            raise InputError(f"unknown metric (available: {', '.join(avail)})", file=file, field=f)
        v = float(summ[th.metric])
        ok = math.isfinite(v) and (v <= th.value if th.bound == "max" else v >= th.value)
        out.append(
            {
                "method": th.method,
                "metric": th.metric,
                "bound": th.bound,
                "threshold": th.value,
                "value": v,
                "measured": th.measured,
                "ok": ok,
            }
        )
    return out


# ---------------------------------------------------------------------- output
def _clean(v):
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return _clean(v.tolist())
    if isinstance(v, np.bool_ | bool):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        return float(v) if math.isfinite(v) else None
    return v


def write_json(report: dict, path: str | Path) -> None:
    """Write the report as strict JSON (NaN/inf become ``null``), atomically."""
    write_text_atomic(path, json.dumps(_clean(report), indent=1, allow_nan=False) + "\n")


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool | np.bool_):
        return "1" if v else "0"
    if isinstance(v, float):
        return "" if not math.isfinite(v) else repr(v)
    return str(v)


def write_csv(report: dict, path: str | Path) -> None:
    """One line per (method, GT instance), columns :data:`ROW_COLUMNS`; empty cell = NaN."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(ROW_COLUMNS)
    for r in report["rows"]:
        w.writerow([_cell(r.get(c)) for c in ROW_COLUMNS])
    write_text_atomic(path, buf.getvalue())


def _fmt(v, nd=3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, int):
        return str(v)
    return f"{v:.{nd}g}" if abs(v) >= 1000 else f"{v:.{nd}f}"


def aligned(header: list[str], rows: list[list[str]]) -> str:
    """Plain text table: left-aligned first column, right-aligned others."""
    cols = [header] + rows
    wid = [max(len(r[i]) for r in cols) for i in range(len(header))]
    lines = []
    for j, r in enumerate(cols):
        cells = [r[0].ljust(wid[0])] + [c.rjust(wid[i]) for i, c in enumerate(r) if i]
        lines.append("  ".join(cells).rstrip())
        if j == 0:
            lines.append("  ".join("-" * x for x in wid))
    return "\n".join(lines)


def summary_table(report: dict) -> str:
    """The overall summary per method as aligned text (medians; recalls; time per frame)."""
    cols = [
        ("n_gt", "n_gt", 0),
        ("n_estimated", "n_est", 0),
        ("rot_err_deg_median", "rot°med", 2),
        ("trans_err_mm_median", "t_mm_med", 2),
        ("adds_mm_median", "ADDS_mm", 2),
        ("add_or_adds_mm_median", "ADD(S)mm", 2),
        ("mssd_mm_median", "MSSD_mm", 2),
        ("mspd_px_median", "MSPD_px", 2),
        ("recall_mssd", "AR_MSSD", 3),
        ("recall_mspd", "AR_MSPD", 3),
        ("recall_mssd_0.1d", "R@MSSD.1d", 3),
        ("time_s_per_frame", "s/frame", 3),
        ("features_s_per_frame", "feat_s", 3),
        ("reasoning_s_per_frame", "reas_s", 3),
        ("nll_median", "NLLmed", 2),
        ("coverage_50", "cov50", 2),
        ("coverage_90", "cov90", 2),
        ("coverage_95", "cov95", 2),
    ]
    rows = []
    for m in report["methods"]:
        s = report["summary"][m]
        rows.append([m] + [_fmt(s.get(k), nd) if nd else str(s.get(k, "-")) for k, _, nd in cols])
    return aligned(["method"] + [h for _, h, _ in cols], rows)


def thresholds_table(checks: list[dict]) -> str:
    """Aligned text of threshold checks."""
    rows = [
        [
            c["method"],
            c["metric"],
            ("<= " if c["bound"] == "max" else ">= ") + _fmt(c["threshold"], 4),
            _fmt(c["value"], 4),
            _fmt(c["measured"], 4),
            "ok" if c["ok"] else "FAIL",
        ]
        for c in checks
    ]
    return aligned(["method", "metric", "threshold", "value", "measured", "status"], rows)


__all__ = [
    "Threshold",
    "aligned",
    "check_thresholds",
    "load_thresholds",
    "summary_table",
    "thresholds_table",
    "write_csv",
    "write_json",
]
