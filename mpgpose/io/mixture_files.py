"""Mixture files (JSON, CSV), sample CSV and pose CSV: writing, reading, validation.

Formats (full description with examples in ``docs/file-formats.md``):

- **Mixture JSON** ``mpgpose.mixture/1``: ``format`` first, then ``uniform`` (``weight``,
  ``box_min``, ``box_max``), ``components`` (each ``weight``, ``tangent_wxyz``, ``mean`` (6),
  ``cov`` (6×6)), optional ``meta``. Keys in this fixed order; meta keys sorted.
- **Mixture CSV**: one row per component (``kind=component``) plus one ``kind=uniform`` row;
  columns :data:`MIXTURE_CSV_COLUMNS`. The covariance is stored as its upper triangle
  ``c11 … c66`` (indices 1..6 = ``x1 x2 x3 tx ty tz``). No ``meta``.
- **Sample CSV**: header :data:`SAMPLE_COLUMNS`, metres, component ``-1`` = uniform.
- **Pose CSV** (input of ``mpgpose density``): at least :data:`POSE_COLUMNS`, other columns are
  passed through.

Every float is written as Python's ``repr``, the shortest string that reads back to the same
double, so files are lossless. Weights are stored linear (the engine keeps log weights); since
``exp(log(w)) != w`` in general, a mixture *loaded from a file* remembers the file's linear
weights and writes exactly those again while its log weights are unchanged. Hence:

- ``load → save`` reproduces the file byte for byte (for files this module wrote), and
- ``save → load`` gives identical tangents, means, covariances and box, and log weights equal to
  within ~1e-15 (absolute, in log space: one rounding of ``exp`` and one of ``log``).

Loaders validate everything and raise :class:`mpgpose.errors.InputError` naming the file and the
field (``a.json: components[2].mean: expected 6 numbers, got 5``). Writes are atomic.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..mpg.mixture import MPG, Box
from .atomic import write_text_atomic

FORMAT = "mpgpose.mixture/1"
FORMAT_PREFIX = "mpgpose.mixture/"
WEIGHT_SUM_TOL = 1e-6
UNIT_TOL = 1e-6

_COV_INDEX = [(i, j) for i in range(6) for j in range(i, 6)]
COV_COLUMNS = [f"c{i + 1}{j + 1}" for i, j in _COV_INDEX]
BOX_COLUMNS = [f"box_{s}_{a}" for s in ("min", "max") for a in "xyz"]
MIXTURE_CSV_COLUMNS = [
    "kind",
    "weight",
    "qw",
    "qx",
    "qy",
    "qz",
    "x1",
    "x2",
    "x3",
    "tx",
    "ty",
    "tz",
    *COV_COLUMNS,
    *BOX_COLUMNS,
]
SAMPLE_COLUMNS = ["qw", "qx", "qy", "qz", "tx", "ty", "tz", "component"]
POSE_COLUMNS = ["qw", "qx", "qy", "qz", "tx", "ty", "tz"]

_FORMATS = {".json": "json", ".csv": "csv"}
_FILE_WEIGHTS = "file_weights"  # key in MPG._cache: linear weights as read from the file


# ====================================================================== shared helpers
def _num(x: float) -> str:
    """Shortest round-trip text of a float (``repr``)."""
    return repr(float(x))


def mixture_format(path: str | os.PathLike, format: str | None = None) -> str:
    """``"json"`` or ``"csv"``: ``format`` if given, else from the extension of ``path``.

    Raises
    ------
    InputError
        For an unknown ``format`` or an extension other than ``.json`` / ``.csv``.
    """
    if format is not None:
        f = str(format).lower()
        if f not in ("json", "csv"):
            raise InputError(f"unknown format {format!r} (expected json or csv)", field="format")
        return f
    ext = Path(path).suffix.lower()
    if ext not in _FORMATS:
        raise InputError(
            f"cannot tell the format from the extension {ext or '(none)'!r}: use .json or .csv, "
            "or give the format explicitly",
            file=str(path),
        )
    return _FORMATS[ext]


def _read_text(path: str | os.PathLike) -> str:
    """File contents as text, with one-line errors for missing/unreadable files."""
    p = Path(path)
    if not p.exists():
        raise InputError("file not found", file=str(path))
    if p.is_dir():
        raise InputError("is a directory, expected a file", file=str(path))
    try:
        # utf-8-sig: a byte-order mark (written by some Windows editors) is dropped, not an error.
        return p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"not UTF-8 text (byte {exc.start})", file=str(path)) from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror or exc}", file=str(path)) from None


def _linear_weights(m: MPG) -> tuple[np.ndarray, float]:
    """Linear component and uniform weights to write: the file's own if ``m`` is unchanged."""
    snap = m._cache.get(_FILE_WEIGHTS)
    if snap is not None:
        lw, lu, w, wu = snap
        if (
            lw.shape == m.log_weight.shape
            and np.array_equal(lw, m.log_weight)
            and lu == m.uniform_log_weight
        ):
            return w, wu
    return np.exp(m.log_weight), float(np.exp(m.uniform_log_weight))


def _remember_file_weights(m: MPG, w: np.ndarray, wu: float) -> MPG:
    m._cache[_FILE_WEIGHTS] = (m.log_weight.copy(), float(m.uniform_log_weight), w.copy(), wu)
    return m


def _check_mixture_arrays(m: MPG) -> None:
    """Refuse to write a mixture that could not be read back (NaN, bad box, ...)."""
    for name, arr in (("tangent_wxyz", m.tangent), ("mean", m.mean), ("cov", m.cov)):
        bad = ~np.isfinite(arr.reshape(len(m), arr[0].size if len(m) else 1)).all(axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            raise InputError("contains NaN or infinity", field=f"components[{k}].{name}")
    if not np.all(np.isfinite(m.log_weight) | (m.log_weight == -np.inf)):
        raise InputError("weight is NaN", field="weight")
    if m.box is not None:
        for name, v in (("box_min", m.box.lo), ("box_max", m.box.hi)):
            if np.shape(v) != (3,) or not np.all(np.isfinite(v)):
                raise InputError("expected 3 finite numbers", field=f"uniform.{name}")


def _wrap(exc: InputError, path) -> InputError:
    return exc.with_file(str(path))


# ====================================================================== public mixture API
def save_mixture(m: MPG, path: str | os.PathLike, format: str | None = None) -> None:
    """Write ``m`` as mixture JSON or CSV, atomically.

    Parameters
    ----------
    m
        The mixture.
    path
        Target file; its extension (``.json`` / ``.csv``) picks the format unless ``format``.
    format
        ``"json"`` or ``"csv"`` (overrides the extension).

    Raises
    ------
    InputError
        Unknown format, a mixture that cannot be written faithfully (NaN, unserialisable meta).
        Nothing is written then, and an existing file is left untouched.
    """
    fmt = mixture_format(path, format)
    try:
        text = mixture_to_json(m) if fmt == "json" else mixture_to_csv(m)
    except InputError as exc:
        raise _wrap(exc, path) from None
    write_text_atomic(path, text)


def load_mixture(path: str | os.PathLike, format: str | None = None) -> MPG:
    """Read and validate a mixture JSON or CSV file.

    Parameters
    ----------
    path
        The file; its extension picks the format unless ``format`` is given.
    format
        ``"json"`` or ``"csv"``.

    Returns
    -------
    MPG
        The mixture (weights normalized; validated by :meth:`MPG.from_weights`).

    Raises
    ------
    InputError
        Naming the file and the field: missing file, malformed JSON/CSV (with line and column),
        wrong ``format`` string or version, missing or unknown keys, wrong shapes, NaN/inf,
        negative weights, weights not summing to 1 (within 1e-6), non-unit quaternion (1e-6),
        non-symmetric or non-positive-definite covariance, bad box.
    """
    fmt = mixture_format(path, format)
    text = _read_text(path)
    try:
        return mixture_from_json(text) if fmt == "json" else mixture_from_csv(text)
    except InputError as exc:
        raise _wrap(exc, path) from None


# ====================================================================== JSON
def _jsonable(obj, where: str):
    """Plain-JSON copy of ``obj`` (numpy scalars/arrays converted; non-finite floats as text)."""
    if obj is None or isinstance(obj, bool | str):
        return obj
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        f = float(obj)
        return f if math.isfinite(f) else repr(f)  # "inf", "-inf", "nan": strict JSON has none
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist(), where)
    if isinstance(obj, list | tuple):
        return [_jsonable(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            if not isinstance(k, str):
                raise InputError(f"meta keys must be strings, got {k!r}", field=where)
            out[k] = _jsonable(v, f"{where}.{k}")
        return out
    raise InputError(f"not JSON-serialisable: {type(obj).__name__}", field=where)


def _is_scalar(v) -> bool:
    return not isinstance(v, dict | list)


def _dump(v, indent: int) -> str:
    """Compact-but-readable JSON: lists of numbers on one line, nested lists one row a line."""
    pad, pad_in = " " * indent, " " * (indent + 2)
    if isinstance(v, dict):
        if not v:
            return "{}"
        items = [f"{pad_in}{json.dumps(k)}: {_dump(x, indent + 2)}" for k, x in v.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(v, list):
        if all(_is_scalar(x) for x in v):
            return "[" + ", ".join(_dump(x, indent) for x in v) + "]"
        items = [pad_in + _dump(x, indent + 2) for x in v]
        return "[\n" + ",\n".join(items) + "\n" + pad + "]"
    if isinstance(v, float):
        if not math.isfinite(v):
            raise InputError(f"non-finite number {v!r} cannot be written to JSON")
        return _num(v)
    return json.dumps(v)


def mixture_to_dict(m: MPG) -> dict:
    """The mixture JSON document as a plain dict (key order = file order)."""
    _check_mixture_arrays(m)
    w, wu = _linear_weights(m)
    box = m.box
    uniform = {
        "weight": float(wu),
        "box_min": None if box is None else [float(x) for x in box.lo],
        "box_max": None if box is None else [float(x) for x in box.hi],
    }
    components = [
        {
            "weight": float(w[k]),
            "tangent_wxyz": [float(x) for x in m.tangent[k]],
            "mean": [float(x) for x in m.mean[k]],
            "cov": [[float(x) for x in row] for row in m.cov[k]],
        }
        for k in range(len(m))
    ]
    doc = {"format": FORMAT, "uniform": uniform, "components": components}
    if m.meta:
        meta = _jsonable(m.meta, "meta")
        doc["meta"] = json.loads(json.dumps(meta, sort_keys=True))  # sorted, stable order
    return doc


def mixture_to_json(m: MPG) -> str:
    """Mixture JSON text (ends with a newline)."""
    return _dump(mixture_to_dict(m), 0) + "\n"


def _reject_non_finite(v, where: str) -> None:
    """Python's json accepts NaN/Infinity tokens; the format does not."""
    if isinstance(v, float) and not math.isfinite(v):
        raise InputError(f"{v!r} is not allowed (strict JSON numbers only)", field=where)
    if isinstance(v, dict):
        for k, x in v.items():
            _reject_non_finite(x, f"{where}.{k}" if where else k)
    elif isinstance(v, list):
        for i, x in enumerate(v):
            _reject_non_finite(x, f"{where}[{i}]")


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _number(v, where: str) -> float:
    if not _is_number(v):
        raise InputError(f"expected a number, got {_describe(v)}", field=where)
    f = float(v)
    if not math.isfinite(f):
        raise InputError("NaN or infinity is not allowed", field=where)
    return f


def _describe(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, str):
        return f"the string {v!r}"
    if isinstance(v, list):
        return f"a list of {len(v)}"
    if isinstance(v, dict):
        return "an object"
    return repr(v)


def _vector(v, n: int, where: str) -> np.ndarray:
    if not isinstance(v, list):
        raise InputError(f"expected a list of {n} numbers, got {_describe(v)}", field=where)
    if len(v) != n:
        raise InputError(f"expected {n} numbers, got {len(v)}", field=where)
    return np.array([_number(x, f"{where}[{i}]") for i, x in enumerate(v)])


def _matrix6(v, where: str) -> np.ndarray:
    if not isinstance(v, list) or len(v) != 6 or not all(isinstance(r, list) for r in v):
        got = f"{len(v)} rows" if isinstance(v, list) else _describe(v)
        raise InputError(f"expected 6 rows of 6 numbers (6x6), got {got}", field=where)
    return np.stack([_vector(r, 6, f"{where}[{i}]") for i, r in enumerate(v)])


def _keys(d: dict, where: str, required: tuple, optional: tuple = ()) -> None:
    for k in required:
        if k not in d:
            raise InputError("missing key", field=f"{where}.{k}" if where else k)
    allowed = set(required) | set(optional)
    for k in d:
        if k not in allowed:
            names = ", ".join((*required, *optional))
            raise InputError(
                f"unknown key (expected {names})", field=f"{where}.{k}" if where else k
            )


def _check_format(value) -> None:
    if not isinstance(value, str):
        raise InputError(f"expected the string {FORMAT!r}, got {_describe(value)}", field="format")
    if value == FORMAT:
        return
    if value.startswith(FORMAT_PREFIX):
        raise InputError(
            f"unsupported version {value[len(FORMAT_PREFIX) :]!r} (this mpgpose reads {FORMAT!r})",
            field="format",
        )
    raise InputError(f"expected {FORMAT!r}, got {value!r}", field="format")


def _build(
    tangent, mean, cov, w, wu, box_min, box_max, meta, where_w=None, where_box="uniform"
) -> MPG:
    """Shared final checks of both mixture formats, then :meth:`MPG.from_weights`."""
    where_w = where_w or (lambda k: f"components[{k}].weight")
    for k, x in enumerate(w):
        if x < 0:
            raise InputError(f"weight must be >= 0, got {x!r}", field=where_w(k))
    if wu < 0:
        raise InputError(f"weight must be >= 0, got {wu!r}", field=where_w(-1))
    total = float(np.sum(w)) + wu
    if abs(total - 1.0) > WEIGHT_SUM_TOL:
        raise InputError(
            f"weights (components and uniform) must sum to 1 within {WEIGHT_SUM_TOL:g}, "
            f"got {total!r}",
            field="weights",
        )
    if (box_min is None) != (box_max is None):
        missing = "box_max" if box_max is None else "box_min"
        raise InputError(
            "box_min and box_max must be given together", field=f"{where_box}.{missing}"
        )
    box = None
    if box_min is None:
        if wu > 0:
            raise InputError(
                "the uniform component has weight but no translation box",
                field=f"{where_box}.box_min",
            )
    else:
        if not np.all(box_max > box_min):
            raise InputError(
                "box_max must exceed box_min in all three axes", field=f"{where_box}.box_max"
            )
        box = Box(box_min, box_max)
    K = len(w)
    m = MPG.from_weights(
        np.asarray(tangent, dtype=float).reshape(K, 4),
        np.asarray(mean, dtype=float).reshape(K, 6),
        np.asarray(cov, dtype=float).reshape(K, 6, 6),
        np.asarray(w, dtype=float),
        uniform_weight=wu,
        box=box,
        meta=meta,
        validate=K > 0,  # weights and box are checked above; nothing else to check when K == 0
    )
    return _remember_file_weights(m, np.asarray(w, dtype=float), wu)


def mixture_from_dict(doc) -> MPG:
    """Validate a parsed mixture JSON document and build the :class:`MPG`.

    Raises
    ------
    InputError
        Naming the field (no file: :func:`load_mixture` adds it).
    """
    if not isinstance(doc, dict):
        raise InputError(f"expected a JSON object at the top level, got {_describe(doc)}")
    if "format" not in doc:
        raise InputError(f"missing key (expected {FORMAT!r})", field="format")
    _check_format(doc["format"])
    _keys(doc, "", ("format", "components"), ("uniform", "meta"))
    _reject_non_finite(doc, "")
    uni = doc.get("uniform", {"weight": 0.0})
    if not isinstance(uni, dict):
        raise InputError(f"expected an object, got {_describe(uni)}", field="uniform")
    _keys(uni, "uniform", ("weight",), ("box_min", "box_max"))
    wu = _number(uni["weight"], "uniform.weight")
    box_min = None if uni.get("box_min") is None else _vector(uni["box_min"], 3, "uniform.box_min")
    box_max = None if uni.get("box_max") is None else _vector(uni["box_max"], 3, "uniform.box_max")
    comps = doc["components"]
    if not isinstance(comps, list):
        raise InputError(f"expected a list, got {_describe(comps)}", field="components")
    K = len(comps)
    tangent, mean, cov, w = np.zeros((K, 4)), np.zeros((K, 6)), np.zeros((K, 6, 6)), np.zeros(K)
    for k, c in enumerate(comps):
        where = f"components[{k}]"
        if not isinstance(c, dict):
            raise InputError(f"expected an object, got {_describe(c)}", field=where)
        _keys(c, where, ("weight", "tangent_wxyz", "mean", "cov"))
        w[k] = _number(c["weight"], f"{where}.weight")
        tangent[k] = _vector(c["tangent_wxyz"], 4, f"{where}.tangent_wxyz")
        mean[k] = _vector(c["mean"], 6, f"{where}.mean")
        cov[k] = _matrix6(c["cov"], f"{where}.cov")
    meta = doc.get("meta")
    if meta is not None and not isinstance(meta, dict):
        raise InputError(f"expected an object, got {_describe(meta)}", field="meta")
    return _build(
        tangent,
        mean,
        cov,
        w,
        wu,
        box_min,
        box_max,
        meta,
        where_w=lambda k: "uniform.weight" if k < 0 else f"components[{k}].weight",
    )


def mixture_from_json(text: str) -> MPG:
    """Parse and validate mixture JSON text."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(
            f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}"
        ) from None
    return mixture_from_dict(doc)


# ====================================================================== CSV helpers
def _csv_text(header: list[str], rows: list[list[str]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def _csv_rows(text: str) -> list[tuple[int, list[str]]]:
    """``(line number, cells)`` of each non-empty record; the header is the first one."""
    out = []
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        start = 1
        for cells in reader:
            if cells and any(c.strip() for c in cells):
                out.append((start, cells))
            start = reader.line_num + 1
    except csv.Error as exc:
        raise InputError(f"malformed CSV: {exc}", field=f"line {reader.line_num}") from None
    if not out:
        raise InputError("empty file: expected a CSV header line")
    return out


def _cell_number(text: str, where: str) -> float:
    s = text.strip()
    if not s:
        raise InputError("empty cell, expected a number", field=where)
    try:
        f = float(s)
    except ValueError:
        raise InputError(f"not a number: {s!r}", field=where) from None
    if not math.isfinite(f):
        raise InputError(f"NaN or infinity is not allowed: {s!r}", field=where)
    return f


def _check_header(cells: list[str], expected: list[str], line: int) -> None:
    got = [c.strip() for c in cells]
    if got != expected:
        missing = [c for c in expected if c not in got]
        extra = [c for c in got if c not in expected]
        detail = []
        if missing:
            detail.append("missing " + ", ".join(missing))
        if extra:
            detail.append("unexpected " + ", ".join(extra))
        if not detail:
            detail.append("columns out of order")
        raise InputError(
            f"header must be exactly {','.join(expected)} ({'; '.join(detail)})",
            field=f"line {line}",
        )


def _check_row_length(cells: list[str], n: int, line: int) -> None:
    if len(cells) != n:
        raise InputError(f"expected {n} columns, got {len(cells)}", field=f"line {line}")


def _check_unit(q: np.ndarray, lines: list[int]) -> None:
    norms = np.linalg.norm(q, axis=1)
    bad = np.abs(norms - 1.0) > UNIT_TOL
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(
            f"quaternion (qw,qx,qy,qz) must have unit norm within {UNIT_TOL:g}, got norm "
            f"{norms[i]:.9g}",
            field=f"line {lines[i]}",
        )


# ====================================================================== mixture CSV
def mixture_to_csv(m: MPG) -> str:
    """Mixture CSV text: the ``uniform`` row first, then one ``component`` row each.

    Only the upper triangle of each covariance is written; covariances the engine produces are
    exactly symmetric, so the round trip is lossless for them (a covariance asymmetric within the
    engine's tolerance is read back as its upper triangle mirrored). Meta is not stored.
    """
    _check_mixture_arrays(m)
    w, wu = _linear_weights(m)
    n = len(MIXTURE_CSV_COLUMNS)
    uni = ["uniform", _num(wu)] + [""] * (n - 2 - 6)
    if m.box is None:
        uni += [""] * 6
    else:
        uni += [_num(x) for x in m.box.lo] + [_num(x) for x in m.box.hi]
    rows = [uni]
    iu = tuple(np.array(_COV_INDEX).T)
    for k in range(len(m)):
        rows.append(
            ["component", _num(w[k])]
            + [_num(x) for x in m.tangent[k]]
            + [_num(x) for x in m.mean[k]]
            + [_num(x) for x in m.cov[k][iu]]
            + [""] * 6
        )
    return _csv_text(MIXTURE_CSV_COLUMNS, rows)


def mixture_from_csv(text: str) -> MPG:
    """Parse and validate mixture CSV text (errors name the line and column)."""
    records = _csv_rows(text)
    (hline, header), body = records[0], records[1:]
    _check_header(header, MIXTURE_CSV_COLUMNS, hline)
    n = len(MIXTURE_CSV_COLUMNS)
    col = {c: i for i, c in enumerate(MIXTURE_CSV_COLUMNS)}
    comp_cols = MIXTURE_CSV_COLUMNS[2 : 12 + len(COV_COLUMNS)]
    wu, box_min, box_max, uni_line = 0.0, None, None, None
    tangent, mean, cov, w, lines = [], [], [], [], []
    iu = tuple(np.array(_COV_INDEX).T)
    for line, cells in body:
        _check_row_length(cells, n, line)
        kind = cells[0].strip()

        def num(name, _cells=cells, _line=line):
            return _cell_number(_cells[col[name]], f"line {_line}, column {name}")

        def must_be_empty(names, what, _cells=cells, _line=line):
            for c in names:
                if _cells[col[c]].strip():
                    raise InputError(
                        f"must be empty on {what} rows", field=f"line {_line}, column {c}"
                    )

        if kind == "uniform":
            if uni_line is not None:
                raise InputError(
                    f"a second uniform row (the first is on line {uni_line})",
                    field=f"line {line}, column kind",
                )
            uni_line = line
            wu = num("weight")
            must_be_empty(comp_cols, "uniform")
            given = [cells[col[c]].strip() != "" for c in BOX_COLUMNS]
            if any(given):
                if not all(given):
                    c = BOX_COLUMNS[given.index(False)]
                    raise InputError("box needs all six columns", field=f"line {line}, column {c}")
                box_min = np.array([num(c) for c in BOX_COLUMNS[:3]])
                box_max = np.array([num(c) for c in BOX_COLUMNS[3:]])
        elif kind == "component":
            must_be_empty(BOX_COLUMNS, "component")
            w.append(num("weight"))
            tangent.append([num(c) for c in ("qw", "qx", "qy", "qz")])
            mean.append([num(c) for c in ("x1", "x2", "x3", "tx", "ty", "tz")])
            c = np.zeros((6, 6))
            c[iu] = [num(name) for name in COV_COLUMNS]
            c.T[iu] = c[iu]
            cov.append(c)
            lines.append(line)
        else:
            raise InputError(
                f"kind must be 'uniform' or 'component', got {kind!r}",
                field=f"line {line}, column kind",
            )
    K = len(w)
    uline = uni_line if uni_line is not None else hline
    try:
        return _build(
            np.reshape(tangent, (K, 4)),
            np.reshape(mean, (K, 6)),
            np.reshape(cov, (K, 6, 6)),
            np.asarray(w, dtype=float),
            wu,
            box_min,
            box_max,
            None,
            where_w=lambda k: f"line {uline if k < 0 else lines[k]}, column weight",
            where_box=f"line {uline}, uniform",
        )
    except InputError as exc:
        # The engine names components[k].field; add the CSV line of component k.
        f = exc.field or ""
        if f.startswith("components[") and "]" in f:
            k = int(f[len("components[") : f.index("]")])
            if 0 <= k < K:
                raise InputError(exc.message, field=f"line {lines[k]}, {f}") from None
        raise


# ====================================================================== sample CSV
def save_samples(path: str | os.PathLike, q, t, comp) -> None:
    """Write samples ``q (n,4)`` (wxyz), ``t (n,3)`` (metres), ``comp (n,)`` as sample CSV.

    The header is exactly ``qw,qx,qy,qz,tx,ty,tz,component``; component ``-1`` is the uniform
    part. Floats are written round-trip exact. Atomic.
    """
    q = np.asarray(q, dtype=float)
    t = np.asarray(t, dtype=float)
    comp = np.asarray(comp)
    n = q.shape[0] if q.ndim == 2 else -1
    if q.shape != (n, 4) or t.shape != (n, 3) or comp.shape != (n,):
        raise InputError(
            f"inconsistent sample shapes q {q.shape}, t {t.shape}, component {comp.shape}",
            file=str(path),
        )
    rows = [
        [_num(x) for x in q[i]] + [_num(x) for x in t[i]] + [str(int(comp[i]))] for i in range(n)
    ]
    write_text_atomic(path, _csv_text(SAMPLE_COLUMNS, rows))


def load_samples(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a sample CSV: ``(q (n,4), t (n,3), component (n,) int)``.

    Raises
    ------
    InputError
        Naming the file and line: wrong header, wrong column count, not a number, NaN/inf,
        component not an integer >= -1, non-unit quaternion (tolerance 1e-6).
    """
    text = _read_text(path)
    try:
        records = _csv_rows(text)
        (hline, header), body = records[0], records[1:]
        _check_header(header, SAMPLE_COLUMNS, hline)
        vals = np.zeros((len(body), 7))
        comp = np.zeros(len(body), dtype=np.int64)
        lines = []
        for i, (line, cells) in enumerate(body):
            _check_row_length(cells, 8, line)
            for j, name in enumerate(SAMPLE_COLUMNS[:7]):
                vals[i, j] = _cell_number(cells[j], f"line {line}, column {name}")
            s = cells[7].strip()
            try:
                comp[i] = int(s)
            except ValueError:
                raise InputError(
                    f"expected an integer, got {s!r}", field=f"line {line}, column component"
                ) from None
            if comp[i] < -1:
                raise InputError(
                    f"must be -1 (uniform) or a component index >= 0, got {comp[i]}",
                    field=f"line {line}, column component",
                )
            lines.append(line)
        _check_unit(vals[:, :4], lines)
    except InputError as exc:
        raise _wrap(exc, path) from None
    return vals[:, :4], vals[:, 4:], comp


# ====================================================================== pose CSV (density)
@dataclass
class PoseTable:
    """Poses read from a CSV, with every original column kept as text.

    Attributes
    ----------
    header : list of str
        Column names as in the file.
    rows : list of list of str
        Cells of each data row, unchanged (passed through to outputs).
    q : (n,4)
        Unit quaternions (wxyz) from columns ``qw,qx,qy,qz``.
    t : (n,3)
        Translations (metres) from columns ``tx,ty,tz``.
    """

    header: list[str]
    rows: list[list[str]]
    q: np.ndarray
    t: np.ndarray


def load_poses(path: str | os.PathLike) -> PoseTable:
    """Read a CSV with at least the columns ``qw,qx,qy,qz,tx,ty,tz`` (any order, extra kept).

    Raises
    ------
    InputError
        Naming the file, line and column: missing or duplicate columns, wrong column count,
        not a number, NaN/inf, non-unit quaternion (tolerance 1e-6).
    """
    text = _read_text(path)
    try:
        records = _csv_rows(text)
        (hline, header), body = records[0], records[1:]
        header = [c.strip() for c in header]
        seen = set()
        for c in header:
            if c in seen:
                raise InputError(f"duplicate column {c!r}", field=f"line {hline}")
            seen.add(c)
        missing = [c for c in POSE_COLUMNS if c not in seen]
        if missing:
            raise InputError(
                f"missing column(s) {', '.join(missing)} (need {','.join(POSE_COLUMNS)})",
                field=f"line {hline}",
            )
        idx = [header.index(c) for c in POSE_COLUMNS]
        vals = np.zeros((len(body), 7))
        lines = []
        for i, (line, cells) in enumerate(body):
            _check_row_length(cells, len(header), line)
            for j, (k, name) in enumerate(zip(idx, POSE_COLUMNS, strict=True)):
                vals[i, j] = _cell_number(cells[k], f"line {line}, column {name}")
            lines.append(line)
        _check_unit(vals[:, :4], lines)
    except InputError as exc:
        raise _wrap(exc, path) from None
    return PoseTable(header, [cells for _, cells in body], vals[:, :4], vals[:, 4:])


def save_density(path: str | os.PathLike, poses: PoseTable, density, log_density) -> None:
    """Write ``poses``'s columns plus ``density`` and ``log_density`` (w.r.t. ``dS dt``).

    Input columns named ``density`` or ``log_density`` are replaced. Atomic.
    """
    density = np.asarray(density, dtype=float).reshape(-1)
    log_density = np.asarray(log_density, dtype=float).reshape(-1)
    keep = [i for i, c in enumerate(poses.header) if c not in ("density", "log_density")]
    header = [poses.header[i] for i in keep] + ["density", "log_density"]
    rows = [
        [cells[i] for i in keep] + [_num(d), _num(ld)]
        for cells, d, ld in zip(poses.rows, density, log_density, strict=True)
    ]
    write_text_atomic(path, _csv_text(header, rows))


__all__ = [
    "FORMAT",
    "MIXTURE_CSV_COLUMNS",
    "POSE_COLUMNS",
    "SAMPLE_COLUMNS",
    "PoseTable",
    "load_mixture",
    "load_poses",
    "load_samples",
    "mixture_format",
    "mixture_from_csv",
    "mixture_from_dict",
    "mixture_from_json",
    "mixture_to_csv",
    "mixture_to_dict",
    "mixture_to_json",
    "save_density",
    "save_mixture",
    "save_samples",
]
