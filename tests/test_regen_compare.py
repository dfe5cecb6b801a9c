"""The tolerant file comparison of the regeneration tests accepts what it should and no more."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from regen_compare import compare_file


def _png(path, img):
    assert cv2.imwrite(str(path), img)
    return path


def test_depth_png_tolerance(tmp_path):
    rng = np.random.default_rng(0)
    a = rng.integers(400, 1200, size=(100, 100), dtype=np.uint16)
    b = a.copy()
    b.flat[rng.choice(a.size, 10, replace=False)] += 1  # 0.1 % of the pixels by 1 mm: same data
    compare_file(_png(tmp_path / "a.png", a), _png(tmp_path / "b.png", b))
    c = a.copy()
    c.flat[rng.choice(a.size, 11, replace=False)] += 1  # 0.11 %: different
    with pytest.raises(AssertionError, match="pixels differ"):
        compare_file(_png(tmp_path / "a.png", a), _png(tmp_path / "c.png", c))
    d = a.copy()
    d[5, 5] += 2  # one pixel by 2 mm: different
    with pytest.raises(AssertionError, match="differs by 2"):
        compare_file(_png(tmp_path / "a.png", a), _png(tmp_path / "d.png", d))


def test_colour_png_tolerance(tmp_path):
    rng = np.random.default_rng(1)
    a = rng.integers(0, 250, size=(50, 40, 3), dtype=np.uint8)
    b = a.copy()
    b[0, :20] += 3  # 20 of 2000 pixels (1 %) by 3 levels
    compare_file(_png(tmp_path / "a.png", a), _png(tmp_path / "b.png", b))
    b[1, 0] += 4
    with pytest.raises(AssertionError):
        compare_file(_png(tmp_path / "a.png", a), _png(tmp_path / "b.png", b))


def test_json_and_csv_tolerance(tmp_path):
    def put(name, doc):
        (tmp_path / name).write_text(json.dumps(doc), encoding="utf-8")
        return tmp_path / name

    a = put("a.json", {"x": [1.0, 2.0], "s": "k", "sha256": "00"})
    compare_file(a, put("b.json", {"x": [1.0, 2.0 * (1 + 1e-12)], "s": "k", "sha256": "ff"}))
    with pytest.raises(AssertionError):
        compare_file(a, put("c.json", {"x": [1.0, 2.0 * (1 + 1e-6)], "s": "k", "sha256": "00"}))
    with pytest.raises(AssertionError):
        compare_file(a, put("d.json", {"x": [1.0, 2.0], "s": "other", "sha256": "00"}))
    (tmp_path / "a.csv").write_text("id,v\n0,0.1\n", encoding="utf-8")
    (tmp_path / "b.csv").write_text("id,v\n0,0.10000000000000002\n", encoding="utf-8")
    (tmp_path / "c.csv").write_text("id,v\n0,0.1001\n", encoding="utf-8")
    compare_file(tmp_path / "a.csv", tmp_path / "b.csv")
    with pytest.raises(AssertionError):
        compare_file(tmp_path / "a.csv", tmp_path / "c.csv")
