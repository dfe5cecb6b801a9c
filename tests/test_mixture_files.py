"""Mixture JSON/CSV, sample CSV and pose CSV: lossless round trips, validation, atomicity."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mpgpose.errors import InputError
from mpgpose.io.mixture_files import (
    MIXTURE_CSV_COLUMNS,
    load_mixture,
    load_poses,
    load_samples,
    mixture_to_dict,
    save_density,
    save_mixture,
    save_samples,
)
from mpgpose.mpg.mixture import MPG


def make_mixture(seed: int = 0, K: int = 5, uniform: float = 0.1, meta=None) -> MPG:
    """A random valid mixture (seeded)."""
    rng = np.random.default_rng(seed)
    q = rng.standard_normal((K, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    A = rng.standard_normal((K, 6, 6)) * 0.05
    cov = A @ np.swapaxes(A, 1, 2) + 1e-4 * np.eye(6)
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    mean = rng.standard_normal((K, 6)) * 0.05
    w = rng.random(K)
    w = w / w.sum() * (1.0 - uniform)
    box = (np.array([-1.0, -1.0, 0.0]), np.array([1.0, 1.0, 2.5])) if uniform > 0 else None
    return MPG.from_weights(q, mean, cov, w, uniform, box, meta=meta)


def assert_same_arrays(a: MPG, b: MPG, exact_weights: bool = True) -> None:
    assert np.array_equal(a.tangent, b.tangent)
    assert np.array_equal(a.mean, b.mean)
    assert np.array_equal(a.cov, b.cov)
    if exact_weights:
        assert np.array_equal(a.log_weight, b.log_weight)
        assert a.uniform_log_weight == b.uniform_log_weight
    else:  # one exp and one log rounding between the two
        np.testing.assert_allclose(a.log_weight, b.log_weight, rtol=1e-15, atol=1e-15)
        np.testing.assert_allclose(a.weights, b.weights, rtol=1e-14)
        np.testing.assert_allclose(a.uniform_weight, b.uniform_weight, rtol=1e-14)
    assert (a.box is None) == (b.box is None)
    if a.box is not None:
        assert np.array_equal(a.box.lo, b.box.lo) and np.array_equal(a.box.hi, b.box.hi)


# ---------------------------------------------------------------------- round trips
@pytest.mark.parametrize("ext", ["json", "csv"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_round_trip_lossless(tmp_path, ext, seed):
    m = make_mixture(seed, K=4 + seed, uniform=0.1 * seed)
    p1, p2, p3 = (tmp_path / f"{n}.{ext}" for n in ("a", "b", "c"))
    save_mixture(m, p1)
    m1 = load_mixture(p1)
    assert_same_arrays(m, m1, exact_weights=False)
    save_mixture(m1, p2)
    assert p1.read_bytes() == p2.read_bytes()  # save -> load -> save: identical bytes
    m2 = load_mixture(p2)
    assert_same_arrays(m1, m2)  # load -> save -> load: identical arrays
    save_mixture(m2, p3)
    assert p3.read_bytes() == p1.read_bytes()


def test_json_layout_and_meta(tmp_path):
    meta = {"z": np.float64(1.5), "a": np.arange(3), "n": np.int64(4), "lz": float("-inf")}
    m = make_mixture(3, K=2, meta=meta)
    p = tmp_path / "m.json"
    save_mixture(m, p)
    text = p.read_text()
    doc = json.loads(text)
    assert list(doc) == ["format", "uniform", "components", "meta"]
    assert doc["format"] == "mpgpose.mixture/1"
    assert list(doc["uniform"]) == ["weight", "box_min", "box_max"]
    assert list(doc["components"][0]) == ["weight", "tangent_wxyz", "mean", "cov"]
    assert doc["meta"] == {"a": [0, 1, 2], "lz": "-inf", "n": 4, "z": 1.5}
    assert list(doc["meta"]) == sorted(doc["meta"])
    assert "NaN" not in text and "Infinity" not in text
    assert load_mixture(p).meta == doc["meta"]


def test_zero_uniform_without_and_with_box(tmp_path):
    m = make_mixture(4, uniform=0.0)
    assert m.box is None
    save_mixture(m, tmp_path / "a.json")
    doc = json.loads((tmp_path / "a.json").read_text())
    assert doc["uniform"] == {"weight": 0.0, "box_min": None, "box_max": None}
    del doc["uniform"]  # absent uniform = weight 0
    (tmp_path / "b.json").write_text(json.dumps(doc))
    assert load_mixture(tmp_path / "b.json").uniform_weight == 0.0
    m.box = make_mixture(4).box  # weight 0 but a box: kept
    for ext in ("json", "csv"):
        save_mixture(m, tmp_path / f"c.{ext}")
        back = load_mixture(tmp_path / f"c.{ext}")
        assert back.box is not None and np.array_equal(back.box.hi, m.box.hi)


def test_uniform_only_mixture(tmp_path):
    # (MPG.uniform() itself trips the engine's validation on K = 0 arrays; build it directly.)
    z = np.zeros
    m = MPG.from_weights(
        z((0, 4)), z((0, 6)), z((0, 6, 6)), z(0), 1.0, (z(3), np.ones(3)), validate=False
    )
    for ext in ("json", "csv"):
        save_mixture(m, tmp_path / f"u.{ext}")
        back = load_mixture(tmp_path / f"u.{ext}")
        assert len(back) == 0 and back.uniform_weight == 1.0


def test_format_choice(tmp_path):
    m = make_mixture(5)
    save_mixture(m, tmp_path / "m.txt", format="csv")
    assert (tmp_path / "m.txt").read_text().startswith("kind,weight,")
    assert len(load_mixture(tmp_path / "m.txt", format="csv")) == len(m)
    with pytest.raises(InputError, match=r"m\.txt.*extension"):
        load_mixture(tmp_path / "m.txt")
    with pytest.raises(InputError, match="extension"):
        save_mixture(m, tmp_path / "m.yaml")
    with pytest.raises(InputError, match="format"):
        save_mixture(m, tmp_path / "m.json", format="xml")
    assert not (tmp_path / "m.yaml").exists()


def test_csv_layout(tmp_path):
    m = make_mixture(6, K=3)
    save_mixture(m, tmp_path / "m.csv")
    lines = (tmp_path / "m.csv").read_text().splitlines()
    assert lines[0].split(",") == MIXTURE_CSV_COLUMNS
    assert len(MIXTURE_CSV_COLUMNS) == 12 + 21 + 6
    assert lines[1].startswith("uniform,")
    assert all(ln.startswith("component,") for ln in lines[2:]) and len(lines) == 5


# ---------------------------------------------------------------------- JSON validation
def _doc(seed=7) -> dict:
    return mixture_to_dict(make_mixture(seed, K=3))


def _non_psd(d):
    d["components"][1]["cov"][2][2] = -1.0


def _asym(d):
    d["components"][2]["cov"][0][1] += 0.01


def _quat(d):
    d["components"][0]["tangent_wxyz"][0] += 0.01


def _set(path, value):
    def f(d):
        obj = d
        for k in path[:-1]:
            obj = obj[k]
        obj[path[-1]] = value

    return f


def _delete(path):
    def f(d):
        obj = d
        for k in path[:-1]:
            obj = obj[k]
        del obj[path[-1]]

    return f


def _weights_sum(d):
    d["components"][0]["weight"] += 0.01


def _negative(d):
    w = d["components"][1]["weight"]
    d["components"][1]["weight"] = -w
    d["components"][0]["weight"] += 2 * w


JSON_CASES = {
    "wrong format": (_set(["format"], "something/1"), "format", "expected"),
    "wrong version": (_set(["format"], "mpgpose.mixture/2"), "format", "version"),
    "missing format": (_delete(["format"]), "format", "missing"),
    "missing components": (_delete(["components"]), "components", "missing"),
    "missing cov": (_delete(["components", 1, "cov"]), "components[1].cov", "missing"),
    "missing uniform weight": (_delete(["uniform", "weight"]), "uniform.weight", "missing"),
    "unknown key": (
        _set(["components", 0, "covariance"], 1),
        "components[0].covariance",
        "unknown",
    ),
    "short mean": (
        _set(["components", 2, "mean"], [0.0] * 5),
        "components[2].mean",
        "expected 6 numbers, got 5",
    ),
    "short tangent": (
        _set(["components", 0, "tangent_wxyz"], [1.0]),
        "components[0].tangent_wxyz",
        "4",
    ),
    "cov 5 rows": (_set(["components", 1, "cov"], [[0.0] * 6] * 5), "components[1].cov", "6x6"),
    "cov short row": (
        _set(["components", 1, "cov", 3], [0.0] * 5),
        "components[1].cov[3]",
        "got 5",
    ),
    "string number": (_set(["components", 0, "mean", 1], "0.1"), "components[0].mean[1]", "number"),
    "bool number": (_set(["components", 0, "weight"], True), "components[0].weight", "number"),
    "NaN": (_set(["components", 1, "mean", 3], float("nan")), "components[1].mean[3]", "nan"),
    "Infinity": (
        _set(["components", 0, "cov", 2, 2], float("inf")),
        "components[0].cov[2][2]",
        "inf",
    ),
    "negative weight": (_negative, "components[1].weight", ">= 0"),
    "weights sum": (_weights_sum, "weights", "sum to 1"),
    "non-unit quaternion": (_quat, "components[0].tangent_wxyz", "unit norm"),
    "non-symmetric cov": (_asym, "components[2].cov", "symmetric"),
    "non-PD cov": (_non_psd, "components[1].cov", "positive definite"),
    "box missing": (_set(["uniform", "box_min"], None), "uniform.box_min", "together"),
    "box inverted": (_set(["uniform", "box_max"], [-2.0, 0.0, 0.0]), "uniform.box_max", "exceed"),
    "meta not object": (_set(["meta"], [1, 2]), "meta", "object"),
    "top level list": (lambda d: d.clear(), "format", "missing"),
}


@pytest.mark.parametrize("case", list(JSON_CASES))
def test_json_validation_names_file_and_field(tmp_path, case):
    mutate, field, msg = JSON_CASES[case]
    d = _doc()
    mutate(d)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))  # Python writes NaN / Infinity tokens: they must be rejected
    with pytest.raises(InputError) as info:
        load_mixture(p)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith(f"{p}: "), text
    assert info.value.file == str(p)
    assert field in (info.value.field or "") or field in text, text
    assert msg.lower() in text.lower(), text


def test_json_missing_file_and_syntax(tmp_path):
    with pytest.raises(InputError, match=r"nope\.json: file not found"):
        load_mixture(tmp_path / "nope.json")
    p = tmp_path / "broken.json"
    p.write_text('{\n  "format": "mpgpose.mixture/1",\n  "components": [,]\n}\n')
    with pytest.raises(InputError, match=r"broken\.json: not valid JSON: .* line 3 column"):
        load_mixture(p)
    p.write_text("[1, 2]")
    with pytest.raises(InputError, match="top level"):
        load_mixture(p)
    with pytest.raises(InputError, match="directory"):
        load_mixture(tmp_path, format="json")


# ---------------------------------------------------------------------- CSV validation
def _csv_lines(tmp_path) -> list[list[str]]:
    save_mixture(make_mixture(8, K=3), tmp_path / "ok.csv")
    return [ln.split(",") for ln in (tmp_path / "ok.csv").read_text().splitlines()]


def _col(name):
    return MIXTURE_CSV_COLUMNS.index(name)


CSV_CASES = {
    "header": (lambda r: r[0].__setitem__(3, "qX"), "line 1", "header"),
    "kind": (lambda r: r[2].__setitem__(0, "comp"), "line 3, column kind", "kind"),
    "not a number": (lambda r: r[3].__setitem__(_col("tx"), "abc"), "line 4, column tx", "number"),
    "nan": (lambda r: r[3].__setitem__(_col("c22"), "nan"), "line 4, column c22", "nan"),
    "empty cell": (lambda r: r[2].__setitem__(_col("qw"), ""), "line 3, column qw", "empty"),
    "columns": (lambda r: r[4].pop(), "line 5", "columns"),
    "negative weight": (lambda r: r[1].__setitem__(1, "-0.1"), "line 2, column weight", ">= 0"),
    "non-PD": (
        lambda r: r[4].__setitem__(_col("c33"), "-1.0"),
        "line 5, components[2].cov",
        "definite",
    ),
    "quaternion": (
        lambda r: r[2].__setitem__(_col("qw"), "5.0"),
        "line 3, components[0].tangent_wxyz",
        "unit",
    ),
    "box on component": (lambda r: r[2].__setitem__(_col("box_min_x"), "0"), "line 3", "empty"),
    "partial box": (lambda r: r[1].__setitem__(_col("box_max_z"), ""), "line 2", "six"),
    "two uniform rows": (lambda r: r.append(list(r[1])), "line 6, column kind", "second"),
}


@pytest.mark.parametrize("case", list(CSV_CASES))
def test_csv_validation_names_file_line_and_field(tmp_path, case):
    mutate, field, msg = CSV_CASES[case]
    rows = _csv_lines(tmp_path)
    mutate(rows)
    p = tmp_path / "bad.csv"
    p.write_text("\n".join(",".join(r) for r in rows) + "\n")
    with pytest.raises(InputError) as info:
        load_mixture(p)
    text = str(info.value)
    assert text.startswith(f"{p}: ") and "\n" not in text, text
    assert field in text, text
    assert msg.lower() in text.lower(), text


# ---------------------------------------------------------------------- atomicity
def test_failing_save_writes_nothing_and_keeps_existing(tmp_path):
    good = make_mixture(9)
    bad = good.copy()
    bad.mean[1, 2] = np.nan  # the raw dataclass does not validate
    for ext in ("json", "csv"):
        p = tmp_path / f"new.{ext}"
        with pytest.raises(InputError, match=r"components\[1\]\.mean"):
            save_mixture(bad, p)
        assert not p.exists()
        old = tmp_path / f"old.{ext}"
        save_mixture(good, old)
        before = old.read_bytes()
        with pytest.raises(InputError):
            save_mixture(bad, old)
        assert old.read_bytes() == before
    unserialisable = make_mixture(9, meta={"f": object()})
    with pytest.raises(InputError, match=r"meta\.f"):
        save_mixture(unserialisable, tmp_path / "meta.json")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.csv", "old.json"]  # no temp files


# ---------------------------------------------------------------------- samples and poses
def test_samples_round_trip_exact(tmp_path):
    m = make_mixture(10, uniform=0.2)
    q, t, c = m.sample(200, np.random.default_rng(1))
    p = tmp_path / "s.csv"
    save_samples(p, q, t, c)
    assert p.read_text().splitlines()[0] == "qw,qx,qy,qz,tx,ty,tz,component"
    q2, t2, c2 = load_samples(p)
    assert np.array_equal(q, q2) and np.array_equal(t, t2) and np.array_equal(c, c2)
    assert (c2 == -1).any()


@pytest.mark.parametrize(
    ("edit", "field", "msg"),
    [
        (lambda ls: ls.__setitem__(0, "qw,qx,qy,qz,x,y,z,component"), "line 1", "header"),
        (lambda ls: ls.__setitem__(2, "1,0,0,0,0,0,0"), "line 3", "8 columns"),
        (lambda ls: ls.__setitem__(3, "1,0,0,0,0,zz,0,0"), "line 4, column ty", "number"),
        (lambda ls: ls.__setitem__(3, "1,0,0,0,0,inf,0,0"), "line 4, column ty", "infinity"),
        (lambda ls: ls.__setitem__(4, "0.9,0,0,0,0,0,0,0"), "line 5", "unit norm"),
        (lambda ls: ls.__setitem__(2, "1,0,0,0,0,0,0,x"), "line 3, column component", "integer"),
        (lambda ls: ls.__setitem__(2, "1,0,0,0,0,0,0,-2"), "line 3, column component", "-1"),
    ],
)
def test_samples_validation(tmp_path, edit, field, msg):
    p = tmp_path / "s.csv"
    save_samples(p, np.tile([1.0, 0, 0, 0], (5, 1)), np.zeros((5, 3)), np.zeros(5, int))
    lines = p.read_text().splitlines()
    edit(lines)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as info:
        load_samples(p)
    text = str(info.value)
    assert text.startswith(f"{p}: ") and field in text and msg in text.lower(), text


def test_poses_pass_through_and_density_file(tmp_path):
    p = tmp_path / "poses.csv"
    p.write_text("id,tz,ty,tx,qw,qx,qy,qz,note\n7,0.5,0,0,1,0,0,0,a b\n8,0,0,0,0,1,0,0,\n")
    table = load_poses(p)
    assert table.header[0] == "id" and table.rows[1][0] == "8"
    np.testing.assert_array_equal(table.t[0], [0, 0, 0.5])
    np.testing.assert_array_equal(table.q[1], [0, 1, 0, 0])
    out = tmp_path / "d.csv"
    save_density(out, table, [0.25, 0.0], [np.log(0.25), -np.inf])
    lines = out.read_text().splitlines()
    assert lines[0] == "id,tz,ty,tx,qw,qx,qy,qz,note,density,log_density"
    assert lines[1].startswith("7,0.5,0,0,1,0,0,0,a b,0.25,")
    assert lines[2].endswith(",0.0,-inf")


@pytest.mark.parametrize(
    ("text", "field", "msg"),
    [
        ("qw,qx,qy,qz,tx,ty\n1,0,0,0,0,0\n", "line 1", "missing column(s) tz"),
        ("qw,qx,qy,qz,tx,ty,tz,qw\n", "line 1", "duplicate"),
        ("qw,qx,qy,qz,tx,ty,tz\n1,0,0,0,0,0,0\n1,0,0,0,0,0\n", "line 3", "7 columns"),
        ("qw,qx,qy,qz,tx,ty,tz\n1,0,0,0,0,0,nan\n", "line 2, column tz", "nan"),
        ("qw,qx,qy,qz,tx,ty,tz\n2,0,0,0,0,0,0\n", "line 2", "unit norm"),
        ("", "", "empty file"),
    ],
)
def test_poses_validation(tmp_path, text, field, msg):
    p = tmp_path / "poses.csv"
    p.write_text(text)
    with pytest.raises(InputError) as info:
        load_poses(p)
    s = str(info.value)
    assert s.startswith(f"{p}: ") and field in s and msg in s.lower(), s


@pytest.mark.parametrize("ext", ["json", "csv"])
def test_utf8_byte_order_mark_accepted(tmp_path, ext):
    """Files saved by editors that write a UTF-8 BOM load as the same mixture."""
    m = make_mixture(3, K=3, uniform=0.2)
    p = tmp_path / f"m.{ext}"
    save_mixture(m, p)
    bom = tmp_path / f"bom.{ext}"
    bom.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
    assert_same_arrays(load_mixture(p), load_mixture(bom))
