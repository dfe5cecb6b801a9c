"""configs/estimate.yaml documents the code defaults; unknown keys are named errors."""

from pathlib import Path

import pytest
import yaml

from mpgpose.errors import InputError
from mpgpose.pipeline.estimator import EstimateConfig
from mpgpose.pipeline.frames import FrameConfig

ROOT = Path(__file__).resolve().parents[1]


def test_yaml_equals_code_defaults():
    data = yaml.safe_load((ROOT / "configs" / "estimate.yaml").read_text())
    est = EstimateConfig().to_dict()
    for key, val in data.items():
        if key in FrameConfig.KEYS:
            continue
        assert key in est, key
        assert est[key] == val, key
    assert set(est) <= set(data)  # every estimator setting is documented
    assert data["depth_noise"] == {"sigma0_m": 0.0005, "k_per_m": 0.0015}
    assert EstimateConfig.from_yaml(ROOT / "configs" / "estimate.yaml") == EstimateConfig()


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

    cfg = EstimateConfig(shared_error_rot_deg=0.2, shared_error_trans_m=0.0004,
                         oriented_shared_rot_deg=0.1, oriented_shared_trans_m=0.0015)  # fmt: skip
    assert shared_error(cfg, ["sift"]) == (0.2, 0.0004)
    assert shared_error(cfg, []) == (0.2, 0.0004)
    assert shared_error(cfg, ["sift", "oriented_points"]) == (0.2, 0.0015)
