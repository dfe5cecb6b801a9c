"""``features: auto`` (pipeline/source_choice.py): the rule, its config spelling, its wiring.

The rule's decisions are checked against hand-made cases (a model with / without descriptors,
a region with / without depth, no region); the estimator's wiring with stand-in sources that
record which ones ran, so no real detection runs here.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from mpgpose.errors import InputError
from mpgpose.pipeline import estimator as est
from mpgpose.pipeline import source_choice as sc
from mpgpose.pipeline.config import EstimateConfig
from mpgpose.pipeline.feature_set import FeatureSet
from mpgpose.pipeline.types import Frame


def _frame(rng: np.random.Generator, depth_frac: float = 1.0, regions=None) -> Frame:
    H, W = 48, 64
    depth = np.full((H, W), 0.8)
    depth[rng.random((H, W)) > depth_frac] = np.nan
    return Frame(0, 0, np.zeros((H, W, 3), np.uint8), depth, np.full((H, W), 1e-3),
                 np.array([[500.0, 0, 32], [0, 500.0, 24], [0, 0, 1]]),
                 regions=regions or {})  # fmt: skip


def _model(n_desc: int, obj_id: int = 7):
    feats = SimpleNamespace(descriptors=np.zeros((n_desc, 128), np.float32))
    return SimpleNamespace(obj_id=obj_id, features=feats)


def _box(H=48, W=64) -> np.ndarray:
    r = np.zeros((H, W), bool)
    r[10:30, 20:50] = True
    return r


def test_config_default_is_auto_and_auto_stands_alone(tmp_path):
    assert EstimateConfig().features == ["auto"]
    assert EstimateConfig(features="auto").features == ["auto"]
    p = tmp_path / "c.yaml"
    p.write_text("features: auto\n")
    assert EstimateConfig.from_yaml(p).features == ["auto"]
    p.write_text("features: [sift, auto]\n")
    with pytest.raises(InputError) as exc:
        EstimateConfig.from_yaml(p)
    assert exc.value.field == "features" and exc.value.file == str(p)
    assert EstimateConfig(features=["sift"]).features == ["sift"]  # a list still overrides


def test_depth_fraction_counts_finite_depth_inside_the_region():
    rng = np.random.default_rng(3)
    f = _frame(rng, depth_frac=0.5)
    r = _box()
    want = np.count_nonzero(np.isfinite(f.depth) & r) / np.count_nonzero(r)  # brute count
    assert sc.depth_fraction(f, r) == pytest.approx(want)
    assert sc.depth_fraction(f, None) == pytest.approx(np.mean(np.isfinite(f.depth)))


def test_rule_sift_only_when_taught_and_plenty():
    rng = np.random.default_rng(0)
    f = _frame(rng)
    c = sc.first_sources(_model(100))
    assert c.sources == ["sift"]
    assert not sc.add_depth_source(c, f, _box(), sc.MIN_SIFT_MATCHES)
    assert c.sources == ["sift"] and c.n_sift == sc.MIN_SIFT_MATCHES
    assert "suffices" in c.reasons["oriented_points"]


def test_rule_adds_oriented_points_when_sift_is_weak_or_absent():
    rng = np.random.default_rng(1)
    f = _frame(rng)
    c = sc.first_sources(_model(100))
    assert sc.add_depth_source(c, f, _box(), sc.MIN_SIFT_MATCHES - 1)
    assert c.sources == ["sift", "oriented_points"]
    c = sc.first_sources(_model(0))  # no descriptors: no SIFT, oriented points alone
    assert c.sources == [] and "no taught descriptors" in c.reasons["sift"]
    assert sc.add_depth_source(c, f, _box(), 0)
    assert c.sources == ["oriented_points"] and c.n_sift is None


def test_rule_never_runs_oriented_points_unbounded_or_without_depth():
    rng = np.random.default_rng(2)
    c = sc.first_sources(_model(0))
    assert not sc.add_depth_source(c, _frame(rng), None, 0)  # no region: whole-image search
    assert c.sources == [] and "no region" in c.reasons["oriented_points"]
    c = sc.first_sources(_model(0))
    assert not sc.add_depth_source(c, _frame(rng, depth_frac=0.0), _box(), 0)
    assert "has depth" in c.reasons["oriented_points"]


def _stand_in(name: str, n: int, calls: list):
    """A feature source giving ``n`` empty-mixture features and recording its calls."""

    def features(frame, model, cfg, shared, region):
        calls.append(name)
        m = {"uv": np.zeros((n, 2)), "p_obj": np.zeros((n, 3)), "p_cam": np.zeros((n, 3)),
             "kind": np.zeros(n, int)}  # fmt: skip
        return FeatureSet([None] * n, [f"{name}:{i}" for i in range(n)], np.zeros(n), m)

    return SimpleNamespace(prepare=lambda frame, cfg: None, features=features)


@pytest.mark.parametrize(("n_sift", "region", "want"), [
    (sc.MIN_SIFT_MATCHES, True, ["sift"]),
    (sc.MIN_SIFT_MATCHES - 1, True, ["sift", "oriented_points"]),
    (0, False, ["sift"]),
])  # fmt: skip
def test_object_features_runs_what_the_rule_chose(monkeypatch, n_sift, region, want):
    calls: list = []
    monkeypatch.setitem(est.FEATURE_SOURCES, "sift", _stand_in("sift", n_sift, calls))
    monkeypatch.setitem(est.FEATURE_SOURCES, "oriented_points",
                        _stand_in("oriented_points", 3, calls))  # fmt: skip
    rng = np.random.default_rng(4)
    f = _frame(rng, regions={7: _box()} if region else {})
    cfg = EstimateConfig(depth_check={"enabled": False})
    fs, names, _ = est.object_features(f, _model(50), cfg, est.prepare_frame(f, cfg))
    assert calls == want and fs.choice.sources == want
    assert fs.choice.as_meta()["rule"] == "auto" and set(fs.choice.as_meta()["reasons"]) == {
        "sift", "oriented_points"}  # fmt: skip
    assert names == [n for n in want if n != "sift" or n_sift > 0]


def test_listed_sources_run_as_given(monkeypatch):
    calls: list = []
    monkeypatch.setitem(est.FEATURE_SOURCES, "sift", _stand_in("sift", 20, calls))
    monkeypatch.setitem(est.FEATURE_SOURCES, "oriented_points",
                        _stand_in("oriented_points", 3, calls))  # fmt: skip
    f = _frame(np.random.default_rng(5))
    cfg = EstimateConfig(features=["oriented_points", "sift"], depth_check={"enabled": False})
    fs, _, _ = est.object_features(f, _model(50), cfg, est.prepare_frame(f, cfg))
    assert calls == ["oriented_points", "sift"] and fs.choice.rule == "listed"
