"""configs/estimate.yaml documents the code defaults, types and ranges; unknown keys are named
errors; the configuration is checked in Python as from YAML."""

import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from mpgpose.errors import InputError, ValidationError
from mpgpose.pipeline.config import FEATURE_SOURCE_NAMES, SECTIONS
from mpgpose.pipeline.estimator import FEATURE_SOURCES, EstimateConfig
from mpgpose.pipeline.frames import DepthNoise, FrameConfig
from mpgpose.pipeline.schema import brief, specs

ROOT = Path(__file__).resolve().parents[1]


def test_yaml_equals_code_defaults():
    data = yaml.safe_load((ROOT / "configs" / "estimate.yaml").read_text())
    est = EstimateConfig().to_dict()
    for key, val in data.items():
        if key in FrameConfig.KEYS:
            continue
        assert key in est, key
        assert est[key] == val, key
    assert set(est) <= set(data)  # every section is in the file ...
    for name in SECTIONS:  # ... with every setting
        assert set(data[name]) == set(est[name]), name
    assert data["depth_noise"] == {"sigma0_m": 0.0005, "k_per_m": 0.0015}
    assert EstimateConfig.from_yaml(ROOT / "configs" / "estimate.yaml") == EstimateConfig()
    assert FrameConfig.from_yaml(ROOT / "configs" / "estimate.yaml") == FrameConfig()
    assert data["rectify_alpha"] == FrameConfig().rectify_alpha
    assert data["min_detection_score"] == FrameConfig().min_detection_score


def _documented(text: str) -> dict[str, str]:
    """``key -> comment`` of configs/estimate.yaml (its continuation lines joined); nested
    keys as ``section.key``."""
    out, section, key = {}, None, None
    for line in text.splitlines():
        m = re.match(r"^( *)(\w+):([^#]*)(#.*)?$", line)
        if m:
            indent, name, _, comment = m.groups()
            section = name if not indent else section
            key = name if not indent else f"{section}.{name}"
            out[key] = (comment or "#")[1:].strip()
        elif key and re.match(r"^ +#", line):
            out[key] += " " + line.strip()[1:].strip()
        else:
            key = None
    return out


def test_yaml_documents_each_type_and_range():
    doc = _documented((ROOT / "configs" / "estimate.yaml").read_text())
    want = {"features": brief(specs(EstimateConfig)["features"].typ,
                              specs(EstimateConfig)["features"].rule)}  # fmt: skip
    for name, cls in SECTIONS.items():
        want.update({f"{name}.{k}": brief(s.typ, s.rule) for k, s in specs(cls).items()})
    want.update({f"depth_noise.{k}": brief(s.typ, s.rule) for k, s in specs(DepthNoise).items()})
    want.update({k: brief(s.typ, s.rule) for k, s in specs(FrameConfig).items()
                 if k in ("rectify_alpha", "min_detection_score")})  # fmt: skip
    assert len(want) > 95
    for key, spec in want.items():
        assert doc.get(key, "").startswith(f"[{spec}]"), (key, spec, doc.get(key))


def test_python_config_is_checked_and_normalized():
    cfg = EstimateConfig(sift={"max_features": np.int64(5)}, keypoints={"pixel_sd_px": 1},
                         uniform={"box_min": (-1, -1, 0.1)})  # fmt: skip
    assert type(cfg.sift.max_features) is int and type(cfg.keypoints.pixel_sd_px) is float
    assert cfg.uniform.box_min == [-1.0, -1.0, 0.1]
    for bad, field in (({"keypoints": {"p_wrong": 1.5}}, "keypoints.p_wrong"),
                       ({"keypoints": {"depth_window_px": 2.7}}, "keypoints.depth_window_px"),
                       ({"depth_check": {"enabled": "no"}}, "depth_check.enabled"),
                       ({"features": ["sift", "nope"]}, "features"),
                       ({"shared_error": {"covariance_inflation": 0.0}},
                        "shared_error.covariance_inflation"),
                       ({"p_wrong": 1.5}, "p_wrong"),  # old flat keywords: the name given
                       ({"depth_check": "no"}, "depth_check")):  # fmt: skip
        with pytest.raises(InputError) as exc:
            EstimateConfig(**bad)
        assert exc.value.field == field
    with pytest.raises(InputError, match="depth_noise.sigma0_m"):
        DepthNoise(sigma0_m=float("nan"))


def test_feature_source_names_cover_the_estimator_table():
    assert set(FEATURE_SOURCES) == set(FEATURE_SOURCE_NAMES)


def test_with_file_keeps_the_error_class():
    exc = ValidationError("not unit norm", field="components[1].tangent").with_file("m.json")
    assert type(exc) is ValidationError
    assert (exc.file, exc.field) == ("m.json", "components[1].tangent")
    assert str(exc) == "m.json: components[1].tangent: not unit norm"


def test_unknown_key_is_named(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("match_ratioo: 0.8\n")
    with pytest.raises(InputError, match="match_ratioo"):
        EstimateConfig.from_yaml(p)


@pytest.mark.parametrize("text", ["features: [sift, nope]\n", "features: []\n", "features: sift\n"])
def test_bad_feature_sources_are_named_before_any_frame(tmp_path, text):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    with pytest.raises(InputError) as exc:
        EstimateConfig.from_yaml(p)
    assert exc.value.file == str(p) and exc.value.field == "features"


def test_unknown_match_method_is_named(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("match_method: kdtree\n")
    with pytest.raises(InputError, match="exact") as exc:
        EstimateConfig.from_yaml(p)
    assert exc.value.file == str(p) and exc.value.field == "match_method"


def test_shared_error_is_the_larger_of_the_floor_and_each_fused_source():
    from mpgpose.pipeline.estimator import shared_error

    cfg = EstimateConfig(
        shared_error={"rot_deg": 0.2, "trans_m": 0.0004},
        oriented_points={"shared_rot_deg": 0.1, "shared_trans_m": 0.0015},
    )
    assert shared_error(cfg, ["sift"]) == (0.2, 0.0004)
    assert shared_error(cfg, []) == (0.2, 0.0004)
    assert shared_error(cfg, ["sift", "oriented_points"]) == (0.2, 0.0015)
