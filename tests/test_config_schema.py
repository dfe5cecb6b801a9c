"""Configuration mistakes stop `mpgpose estimate` with one line naming file, key, value, expected.

Each case (issue 13: values that used to be coerced, out of range, or to end in a LinAlgError)
writes one bad ``--config`` file and runs the real CLI entry point in-process on one frame of
``data_samples/saltbox_rgbd``: exit code 2, one stderr line, no traceback, nothing in ``--out``.
The valid shipped configurations still load, through both loaders.
"""

from __future__ import annotations

import ast
import warnings
from pathlib import Path

import pytest
import yaml
from cli_run import cli

from mpgpose.errors import InputError
from mpgpose.pipeline.config import DeprecatedKeyWarning, EstimateConfig
from mpgpose.pipeline.frames import FrameConfig

ROOT = Path(__file__).resolve().parents[1]
SALT = ROOT / "data_samples" / "saltbox_rgbd"
M1 = ROOT / "models" / "taught" / "obj_000001"

# (config text, strings the one line must hold besides the file: key, value, what was expected)
CASES = {
    # the cases
    "int_from_float": ("depth_window_px: 2.7\n", ["depth_window_px", "2.7", "an integer >= 0"]),
    "bool_from_string": ('depth_check: "no"\n', ["depth_check", "'no'", "true or false"]),
    "int_from_bool": ("max_features: true\n", ["max_features", "got true", "an integer >= 1"]),
    "probability_negative": ("p_wrong: -0.5\n", ["p_wrong", "-0.5", "in [0, 1]"]),
    "probability_above_one": ("p_wrong: 1.5\n", ["p_wrong", "1.5", "in [0, 1]"]),
    "ratio_negative": ("match_ratio: -1\n", ["match_ratio", "-1", "in (0, 1]"]),
    "window_negative": ("depth_window_px: -3\n", ["depth_window_px", "-3", ">= 0"]),
    "bool_from_word": ("depth_check: maybe\n", ["depth_check", "'maybe'", "true or false"]),
    "inflation_zero": ("covariance_inflation: 0\n", ["covariance_inflation", "got 0", "> 0"]),
    "sd_nan": ("pixel_sd_px: .nan\n", ["pixel_sd_px", ".nan", "a finite number > 0"]),
    # more
    "sd_inf": ("angle_sd_deg: .inf\n", ["angle_sd_deg", ".inf", "a finite number > 0"]),
    "int_from_string": ('flann_trees: "4"\n', ["flann_trees", "'4'", "an integer >= 1"]),
    "unknown_key": ("match_ratioo: 0.8\n", ["match_ratioo", "did you mean 'sift.match_ratio'"]),
    "unknown_source": ("features: [sift, nope]\n", ["features", "'nope'", "| edges |"]),
    "no_sources": ("features: []\n", ["features", "got []", "non-empty list"]),
    "source_not_a_list": ("features: sift\n", ["features", "got 'sift'", "list of strings"]),
    "source_twice": ("features: [sift, sift]\n", ["features", "each once"]),
    "unknown_choice": ("match_method: kdtree\n", ["match_method", "'kdtree'", "'flann'"]),
    "list_length": ("box_min: [0, 0]\n", ["box_min", "[0, 0]", "a list of 3 numbers"]),
    "box_inverted": ("box_min: [0, 0, 5]\n", ["box_max", "[0.0, 0.0, 5.0]", "box_min < box_max"]),
    "offsets_reversed": ("edge_offset_px: [8, 3]\n", ["edge_offset_px", "[8, 3]", "first <= last"]),
    "count_zero": ("max_components: 0\n", ["max_components", "got 0", "an integer >= 1"]),
    "prune_all": ("prune_mass: 1.0\n", ["prune_mass", "1.0", "in [0, 1)"]),
    "angle_above_90": ("normal_max_tilt_deg: 120\n", ["normal_max_tilt_deg", "120", "(0, 90]"]),
    # the frame loader's keys in the same file
    "noise_negative": ("depth_noise: {sigma0_m: -1}\n", ["depth_noise.sigma0_m", "-1", "> 0"]),
    "noise_from_bool": ("depth_noise: {k_per_m: true}\n", ["depth_noise.k_per_m", "true", ">= 0"]),
    "noise_unknown": ("depth_noise: {sigma: 0.001}\n", ["depth_noise.sigma", "'sigma0_m'"]),
    "noise_not_mapping": ("depth_noise: 0.001\n", ["depth_noise", "0.001", "a mapping"]),
    "stereo_int_from_float": ("stereo: {block_size: 5.5}\n", ["stereo.block_size", "5.5", "int"]),
    "stereo_range": ("stereo: {num_disparities: 100}\n", ["stereo.num_disparities", "100", "16"]),
    "stereo_unknown": ("stereo: {block_sizee: 5}\n", ["stereo.block_sizee", "'block_size'"]),
    "alpha_range": ("rectify_alpha: 2\n", ["rectify_alpha", "got 2", "in [0, 1]"]),
    "score_nan": ("min_detection_score: .nan\n", ["min_detection_score", ".nan", "finite"]),
    # the file itself
    "not_a_mapping": ("- p_wrong: 0.5\n", ["a mapping of settings at the top level"]),
    "invalid_yaml": ("p_wrong: [0.5\n", ["invalid YAML at line"]),
}

# The same mistakes written in the sections (the spelling configs/estimate.yaml uses now); the
# flat spellings above are the old keys, still read (with a warning once the file is valid).
NESTED = {
    "int_from_float": "keypoints: {depth_window_px: 2.7}\n",
    "bool_from_string": 'depth_check: {enabled: "no"}\n',
    "int_from_bool": "sift: {max_features: true}\n",
    "probability_negative": "keypoints: {p_wrong: -0.5}\n",
    "probability_above_one": "keypoints: {p_wrong: 1.5}\n",
    "ratio_negative": "sift: {match_ratio: -1}\n",
    "window_negative": "keypoints: {depth_window_px: -3}\n",
    "bool_from_word": "depth_check: {enabled: maybe}\n",
    "inflation_zero": "shared_error: {covariance_inflation: 0}\n",
    "sd_nan": "keypoints: {pixel_sd_px: .nan}\n",
    "sd_inf": "keypoints: {angle_sd_deg: .inf}\n",
    "int_from_string": 'sift: {flann_trees: "4"}\n',
    "unknown_key": "sift: {match_ratioo: 0.8}\n",
    "unknown_choice": "sift: {match_method: kdtree}\n",
    "list_length": "uniform: {box_min: [0, 0]}\n",
    "box_inverted": "uniform: {box_min: [0, 0, 5]}\n",
    "offsets_reversed": "edges: {offset_px: [8, 3]}\n",
    "count_zero": "reasoning: {max_components: 0}\n",
    "prune_all": "reasoning: {prune_mass: 1.0}\n",
    "angle_above_90": "keypoints: {normal_max_tilt_deg: 120}\n",
}
# the nested field names the section; the unknown key's nearest name is the section's own
NESTED_FIELDS = {
    "unknown_key": ["sift.match_ratioo", "did you mean 'match_ratio'?"],
    "offsets_reversed": ["edges.offset_px", "[8, 3]", "first <= last"],
}
ALL_CASES = {
    **{f"flat-{k}": v for k, v in CASES.items()},
    **{f"nested-{k}": (t, NESTED_FIELDS.get(k, CASES[k][1])) for k, t in NESTED.items()},
}


@pytest.mark.parametrize("name", list(ALL_CASES))
def test_config_mistake_is_one_line_exit_2_nothing_written(tmp_path, capfd, name):
    text, expected = ALL_CASES[name]
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(text)
    out = tmp_path / "out"
    with warnings.catch_warnings():
        # a file with a mistake prints its error only: no deprecation line (pytest would
        # record it rather than print it; as an error it would end the CLI with a traceback)
        warnings.simplefilter("error", DeprecatedKeyWarning)
        code, stdout, err = cli(capfd, "estimate", SALT, "--model", M1, "--out", out,
                                "--config", cfg, "--max-frames", 1, "--no-progress")  # fmt: skip
    assert "Traceback" not in stdout + err, stdout + err
    assert code == 2, stdout + err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert f"{cfg}: " in lines[0], lines[0]
    for s in expected:
        assert s in lines[0], (s, lines[0])
    assert not out.exists()


def _shipped() -> dict[str, str]:
    """Estimate configs shipped with the repository or written by the benchmarks."""
    texts = {"configs/estimate.yaml": (ROOT / "configs/estimate.yaml").read_text(),
             "configs/stereo.yaml": (ROOT / "configs/stereo.yaml").read_text()}  # fmt: skip
    # benchmarks/realdata_lmo.py VARIANTS, read without running the script
    tree = ast.parse((ROOT / "benchmarks/realdata_lmo.py").read_text())
    (variants,) = [ast.literal_eval(n.value) for n in tree.body if isinstance(n, ast.Assign)
                   and getattr(n.targets[0], "id", "") == "VARIANTS"]  # fmt: skip
    texts.update({f"realdata_lmo {k}": v for k, v in variants.items()})
    texts["oriented_generated"] = "features: [oriented_points]\n"  # benchmarks/oriented_generated
    # benchmarks/pipeline.py --outlier-fraction 0.3 --outlier-seed 1: the default, re-dumped
    data = yaml.safe_load(texts["configs/estimate.yaml"])
    data["sift"].update(outlier_fraction=0.3, outlier_seed=1)
    texts["pipeline outliers"] = yaml.safe_dump(data, sort_keys=False)
    return texts


@pytest.mark.parametrize("name", list(_shipped()))
def test_shipped_configs_load(tmp_path, name):
    p = tmp_path / "c.yaml"
    p.write_text(_shipped()[name])
    est, frame = EstimateConfig.from_yaml(p), FrameConfig.from_yaml(p)
    assert isinstance(est, EstimateConfig) and isinstance(frame, FrameConfig)
    if name == "pipeline outliers":
        assert est.sift.outlier_fraction == 0.3 and est.sift.outlier_seed == 1
    if name == "configs/stereo.yaml":  # its stereo: section is the frame loader's default
        assert frame == FrameConfig()


def test_config_folder_is_one_line(tmp_path, capfd):
    cfg = tmp_path / "c.yaml"
    cfg.mkdir()
    out = tmp_path / "out"
    code, stdout, err = cli(capfd, "estimate", SALT, "--model", M1, "--out", out,
                            "--config", cfg, "--max-frames", 1, "--no-progress")  # fmt: skip
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and "Traceback" not in stdout + err, err
    assert f"{cfg}: expected a file, found a folder" in lines[0]
    assert not out.exists()


@pytest.mark.parametrize("text", ["pixel_sd_px: 1{}\n", "keypoints: {{pixel_sd_px: 1{}}}\n"])
def test_huge_value_is_one_short_line(tmp_path, text):
    p = tmp_path / "c.yaml"
    p.write_text(text.format("0" * 400))  # float() of it overflows
    with pytest.raises(InputError) as exc:
        EstimateConfig.from_yaml(p)
    assert exc.value.field in ("pixel_sd_px", "keypoints.pixel_sd_px")
    assert len(exc.value.message) < 140, exc.value.message  # the value cut at 60 characters
