"""The configuration in sections, and the old flat keys still read for one release (issue 13).

References, independent of the loader's own table (``config.FLAT_KEYS``): the flat
configs/estimate.yaml as committed before the sections (tests/data/estimate_flat.yaml), the
nested configs/estimate.yaml written by hand, and the migration table of docs/estimate.md.
"""

from __future__ import annotations

import os
import pickle
import re
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import yaml

from mpgpose.errors import InputError
from mpgpose.pipeline.config import (
    FLAT_KEYS,
    FRAME_KEYS,
    SECTIONS,
    DeprecatedKeyWarning,
    EdgeSettings,
    EstimateConfig,
)
from mpgpose.pipeline.frames import FrameConfig

ROOT = Path(__file__).resolve().parents[1]
FLAT = ROOT / "tests" / "data" / "estimate_flat.yaml"
NESTED = ROOT / "configs" / "estimate.yaml"
SALT = ROOT / "data_samples" / "saltbox_rgbd"
M1 = ROOT / "models" / "taught" / "obj_000001"


def _docs_table() -> dict[str, str]:
    """``old flat key -> section.key`` of the migration table in docs/estimate.md."""
    text = (ROOT / "docs" / "estimate.md").read_text()
    rows = re.findall(r"^\| `(\w+)` \| `(\w+)\.(\w+)` \|$", text, re.M)
    return {old: f"{sec}.{key}" for old, sec, key in rows}


def _flat_keys_of_before() -> list[str]:
    data = yaml.safe_load(FLAT.read_text())
    return [k for k in data if k not in FRAME_KEYS and k != "features"]


def _load(path: Path) -> tuple[EstimateConfig, list[warnings.WarningMessage]]:
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        cfg = EstimateConfig.from_yaml(path)
    return cfg, [w for w in seen if issubclass(w.category, DeprecatedKeyWarning)]


# ---------------------------------------------------------------------- the table
def test_migration_table_in_docs_is_the_code_s_and_covers_the_old_file():
    table = _docs_table()
    assert table == FLAT_KEYS  # the docs cannot drift from the loader
    assert sorted(table) == sorted(_flat_keys_of_before())  # every old key has a new home
    assert len(set(table.values())) == len(table)  # no two old keys share a new one
    for new in table.values():  # each new key is a real setting of its section
        sec, key = new.split(".")
        assert sec in SECTIONS and hasattr(SECTIONS[sec](), key), new


# ---------------------------------------------------------------------- flat == nested
def test_flat_file_of_before_loads_to_the_nested_file_s_config():
    flat, seen = _load(FLAT)
    nested, none = _load(NESTED)
    # the old file lists the sources of the old default ([sift]); the default is auto now
    assert flat.features == ["sift"] and nested.features == ["auto"]
    flat.features = list(nested.features)
    assert flat == nested == EstimateConfig() and not none
    assert FrameConfig.from_yaml(FLAT) == FrameConfig.from_yaml(NESTED)
    # one warning per old key, each one line naming the file, the old key and the new one
    old_keys = _flat_keys_of_before()
    assert len(seen) == len(old_keys)
    for w, old in zip(seen, old_keys, strict=True):
        text = str(w.message)
        assert w.filename == str(FLAT) and "\n" not in text
        assert f"'{old}'" in text and f"'{_docs_table()[old]}'" in text, text


def _changed(value):
    """A valid value different from the default ``value`` (ranges are such that halving a
    number or adding 1 to a count stays inside them)."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value / 2 if value else 0.5
    if isinstance(value, list):
        return [_changed(v) for v in value]
    return {"exact": "flann"}[value]


def test_every_old_key_lands_where_the_docs_say(tmp_path):
    """Every flat key set to a non-default value: the flat file and its nested translation
    (by the docs' table) load to one config holding each value at its documented place."""
    data = yaml.safe_load(FLAT.read_text())
    flat = {k: (_changed(v) if k in FLAT_KEYS else v) for k, v in data.items()}
    nested: dict = {k: v for k, v in flat.items() if k not in FLAT_KEYS}
    for old, new in _docs_table().items():
        sec, key = new.split(".")
        nested.setdefault(sec, {})[key] = flat[old]
    (tmp_path / "flat.yaml").write_text(yaml.safe_dump(flat))
    (tmp_path / "nested.yaml").write_text(yaml.safe_dump(nested))
    a, seen = _load(tmp_path / "flat.yaml")
    b, none = _load(tmp_path / "nested.yaml")
    assert a == b and len(seen) == len(FLAT_KEYS) and not none
    default = EstimateConfig()
    for old, new in _docs_table().items():
        sec, key = new.split(".")
        got = getattr(getattr(a, sec), key)
        assert got == pytest.approx(flat[old]) and got != getattr(getattr(default, sec), key)
        flat_attr = getattr(a, old)  # the flat attribute the sources still read ...
        assert (bool(flat_attr) if old == "depth_check" else flat_attr) == got  # (a section)


# ---------------------------------------------------------------------- mistakes
def test_both_spellings_in_one_file_is_an_error_without_warnings(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("edge_p_wrong: 0.3\nedges:\n  p_wrong: 0.4\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no deprecation warning before the error
        with pytest.raises(InputError) as exc:
            EstimateConfig.from_yaml(p)
    assert (exc.value.file, exc.value.field) == (str(p), "edges.p_wrong")
    assert "'edge_p_wrong'" in exc.value.message and "\n" not in str(exc.value)
    with pytest.raises(InputError, match="given twice"):
        EstimateConfig(edge_p_wrong=0.3, edges={"p_wrong": 0.4})
    with pytest.raises(InputError, match="given twice"):  # a section object holds them all
        EstimateConfig(edges=EdgeSettings(), edge_p_wrong=0.3)


@pytest.mark.parametrize(
    ("text", "field", "hint"),
    [
        ("edges: {p_wrongg: 0.3}\n", "edges.p_wrongg", "did you mean 'p_wrong'?"),
        ("edges: {pixel_sd_px: 2}\n", "edges.pixel_sd_px", "'keypoints.pixel_sd_px'"),
        ("edges: {edge_p_wrong: 0.3}\n", "edges.edge_p_wrong", "did you mean 'p_wrong'?"),
        ("sift: {rotations: 20}\n", "sift.rotations", "'points.rotations'"),
        ("reasoning: {zzz: 1}\n", "reasoning.zzz", "valid keys: see configs/estimate.yaml"),
        ("edges.p_wrong: 0.3\n", "edges.p_wrong", "inside its section"),
        ("edgess: {p_wrong: 0.3}\n", "edgess", "did you mean 'edges'?"),
        ("verify_attempt: 2\n", "verify_attempt", "did you mean 'verification.attempts'?"),
        ("edges: 0.5\n", "edges", "a mapping of settings"),
    ],
)
def test_unknown_key_in_a_section_names_the_nearest(tmp_path, text, field, hint):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    with pytest.raises(InputError) as exc:
        EstimateConfig.from_yaml(p)
    assert (exc.value.file, exc.value.field) == (str(p), field)
    assert hint in exc.value.message, exc.value.message


def test_flat_key_with_a_bad_value_is_named_as_written(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("depth_window_px: 2.7\n")
    with pytest.raises(InputError) as exc:
        EstimateConfig.from_yaml(p)
    assert exc.value.field == "depth_window_px"
    assert "now keypoints.depth_window_px" in exc.value.message


# ---------------------------------------------------------------------- Python API
def test_flat_keywords_warn_once_each_and_equal_the_sections():
    with pytest.warns(DeprecationWarning) as seen:
        old = EstimateConfig(edge_p_wrong=0.3, depth_check=False, max_features=5)
    texts = [str(w.message) for w in seen if w.category is DeprecationWarning]
    assert len(texts) == 3
    for kw, new in (("edge_p_wrong", "edges.p_wrong"), ("depth_check", "depth_check.enabled"),
                    ("max_features", "sift.max_features")):  # fmt: skip
        assert sum(f"EstimateConfig({kw}=" in t and new in t for t in texts) == 1, (kw, texts)
    assert all(w.filename == __file__ for w in seen)  # points at the caller
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the sections: no warning
        new_ = EstimateConfig(edges=EdgeSettings(p_wrong=0.3), depth_check={"enabled": False},
                              sift={"max_features": 5})  # fmt: skip
    assert old == new_


def test_flat_attributes_read_and_write_the_sections():
    cfg = EstimateConfig()
    assert cfg.edge_p_wrong == cfg.edges.p_wrong == 0.5
    assert cfg.oriented_shared_trans_m == cfg.oriented_points.shared_trans_m
    cfg.edge_p_wrong = 0.2
    assert cfg.edges.p_wrong == 0.2
    assert cfg.depth_check and cfg.shape_symmetries  # the old booleans' truth values
    off = EstimateConfig(depth_check={"enabled": False}, shape_symmetry={"enabled": False})
    assert not off.depth_check and not off.shape_symmetries
    assert pickle.loads(pickle.dumps(cfg)) == cfg  # sent to worker processes
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert EstimateConfig(**cfg.to_dict()) == cfg  # plain nested settings round-trip
    assert "edge_p_wrong" not in cfg.to_dict() and cfg.to_dict()["edges"]["p_wrong"] == 0.2


# ---------------------------------------------------------------------- the CLI
def test_estimate_with_the_old_flat_file_runs_with_one_warning_line_per_key(tmp_path):
    """In a subprocess: what a user sees (pytest would record the warnings in-process)."""
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-c",
        "from mpgpose.cli.main import main; main()",
        "estimate",
        SALT,
        "--model",
        M1,
        "--out",
        out,
        "--config",
        FLAT,
        "--max-frames",
        1,
        "--no-progress",
    ]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}  # Python's defaults
    run = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, env=env,
                         timeout=300)  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    lines = [ln for ln in run.stderr.splitlines() if ln.strip()]
    old_keys = _flat_keys_of_before()
    assert len(lines) == len(old_keys), run.stderr
    for line, old in zip(lines, old_keys, strict=True):
        assert line.startswith(f"{FLAT}:0: DeprecatedKeyWarning: old flat key '{old}'"), line
        assert f"'{FLAT_KEYS[old]}'" in line
    assert (out / "results.csv").is_file()
