"""Every bad input gets one clear line on stderr, exit code 2, no traceback, nothing written.

Each case (issue 11, section 3) breaks one thing in a copy of ``data_samples/saltbox_rgbd`` (or
in a single-frame camera file, or in the output location) and runs the real CLI entry point
in-process (``mpgpose.cli.main.main``), capturing the file descriptors, so a libjpeg warning or
a logged traceback would be seen too. The estimator is replaced by one that returns nothing:
every case must fail before estimation, so none needs it, and the few runs that go on stay fast.
"""

from __future__ import annotations

import errno
import json
import os
import pathlib
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from cli_run import cli

from mpgpose.mpg.mixture import MPG, Box
from mpgpose.pipeline import run as run_mod
from mpgpose.pipeline.frames import read_camera_file
from mpgpose.pipeline.run import Estimator
from mpgpose.pipeline.types import ObjectEstimate

ROOT = Path(__file__).resolve().parents[1]
SALT = ROOT / "data_samples" / "saltbox_rgbd"
CAN = ROOT / "data_samples" / "can_rgbd"
M1 = ROOT / "models" / "taught" / "obj_000001"
RGB0 = SALT / "rgb" / "000000.jpg"
DEPTH0 = SALT / "depth" / "000000.png"
CAM = {"cam_K": [600.0, 0, 319.5, 0, 600.0, 239.5, 0, 0, 1], "depth_scale": 1.0}


def _fixed_pose(frame, models, cfg, rng):
    """A stand-in estimator: one tight component at the same pose for every object."""
    t = np.array([0.0, 0.0, 0.5])
    cov = np.diag([1e-3] * 3 + [1e-6] * 3)
    m = MPG.from_weights(np.array([[1.0, 0, 0, 0]]), np.r_[0.0, 0, 0, t][None], cov[None],
                         [0.9], 0.1, Box(t - 0.2, t + 0.2))  # fmt: skip
    return [ObjectEstimate(oid, m.copy(), [m], {}, {}) for oid in frame.objects]


@pytest.fixture(autouse=True)
def fast_estimator(monkeypatch):
    monkeypatch.setattr(run_mod, "default_estimator",
                        lambda: Estimator(_fixed_pose, lambda path: {}))  # fmt: skip


def assert_one_clear_line(code: int, out: str, err: str, expected: list[str]) -> str:
    text = out + err
    assert "Traceback" not in text, text
    assert code == 2, text
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    for s in expected:
        assert s in lines[0], (s, lines[0])
    return lines[0]


def assert_nothing_written(out_dir: Path) -> None:
    assert not out_dir.exists() or not any(out_dir.iterdir()), sorted(out_dir.rglob("*"))


# ---------------------------------------------------------------------- building bad inputs
def scene_copy(tmp: Path) -> Path:
    d = tmp / "scene"
    shutil.copytree(SALT, d)
    return d


def edit_json(path: Path, fn) -> None:
    doc = json.loads(path.read_text())
    fn(doc)
    path.write_text(json.dumps(doc))


def camera_entry(**kw):
    def fn(doc):
        for k, v in kw.items():
            if v is _DELETE:
                del doc["0"][k]
            else:
                doc["0"][k] = v

    return fn


_DELETE = object()


def cam_k(index: int, value):
    def fn(doc):
        doc["0"]["cam_K"][index] = value

    return fn


def gt_instance(**kw):
    def fn(doc):
        for k, v in kw.items():
            if v is _DELETE:
                del doc["0"][0][k]
            else:
                doc["0"][0][k] = v

    return fn


def truncate(path: Path) -> None:
    b = path.read_bytes()
    path.write_bytes(b[: len(b) // 2])


def depth_as(path: Path, dtype, channels: int = 1) -> None:
    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    d = np.clip(d // 4, 0, 255).astype(dtype) if dtype == np.uint8 else d.astype(dtype)
    if channels == 3:
        d = np.dstack([d] * 3)
    assert cv2.imwrite(str(path), d)


# Dataset cases: (id, edit of the scene copy, substrings of the error line). Frame 0 is broken
# and runs use --max-frames 1, so a check that waited for the frame would be noticed.
DATASET_CASES = [
    ("depth-8bit", lambda s: depth_as(s / "depth/000000.png", np.uint8),
     ["depth/000000.png", "8-bit", "expected 16-bit grey"]),
    ("depth-16bit-rgb", lambda s: depth_as(s / "depth/000000.png", np.uint16, 3),
     ["depth/000000.png", "16-bit RGB", "expected 16-bit grey"]),
    ("depth-is-jpeg", lambda s: shutil.copy(s / "rgb/000000.jpg", s / "depth/000000.png"),
     ["depth/000000.png", "JPEG", "16-bit grey PNG"]),
    ("depth-truncated", lambda s: truncate(s / "depth/000000.png"),
     ["depth/000000.png", "truncated PNG"]),
    ("rgb-truncated-jpeg", lambda s: truncate(s / "rgb/000000.jpg"),
     ["rgb/000000.jpg", "truncated JPEG", "FF D9"]),
    ("rgb-not-a-jpeg", lambda s: (s / "rgb/000000.jpg").write_bytes(b"hello" * 100),
     ["rgb/000000.jpg", "not a JPEG"]),
    ("rgb-missing-jpg", lambda s: (s / "rgb/000000.jpg").unlink(),
     ["rgb/000000.jpg", "image not found"]),
    ("depth-missing", lambda s: (s / "depth/000000.png").unlink(),
     ["depth/000000.png", "not found"]),
    ("negative-fx", lambda s: edit_json(s / "scene_camera.json", cam_k(0, -600.0)),
     ["scene_camera.json", "0.cam_K", "fx must be > 0"]),
    ("fy-zero", lambda s: edit_json(s / "scene_camera.json", cam_k(4, 0.0)),
     ["scene_camera.json", "0.cam_K", "fy must be > 0"]),
    ("cam_K-not-pinhole", lambda s: edit_json(s / "scene_camera.json", cam_k(8, 0.0)),
     ["scene_camera.json", "0.cam_K", "pinhole", "0, 0, 1"]),
    ("cam_K-8-numbers", lambda s: edit_json(s / "scene_camera.json",
                                            camera_entry(cam_K=[600.0] * 8)),
     ["scene_camera.json", "0.cam_K", "expected 9 finite numbers"]),
    ("cam_K-nan", lambda s: edit_json(s / "scene_camera.json", cam_k(2, float("nan"))),
     ["scene_camera.json", "0.cam_K", "finite"]),
    ("cam_K-missing", lambda s: edit_json(s / "scene_camera.json", camera_entry(cam_K=_DELETE)),
     ["scene_camera.json", "0.cam_K", "missing cam_K"]),
    ("depth_scale-negative", lambda s: edit_json(s / "scene_camera.json",
                                                 camera_entry(depth_scale=-1)),
     ["scene_camera.json", "0.depth_scale", "> 0", "-1"]),
    ("depth_scale-zero", lambda s: edit_json(s / "scene_camera.json",
                                             camera_entry(depth_scale=0)),
     ["scene_camera.json", "0.depth_scale", "> 0"]),
    ("depth_scale-string", lambda s: edit_json(s / "scene_camera.json",
                                               camera_entry(depth_scale="one")),
     ["scene_camera.json", "0.depth_scale", "number", "'one'"]),
    ("baseline-negative", lambda s: edit_json(s / "scene_camera.json",
                                              camera_entry(baseline=-60)),
     ["scene_camera.json", "0.baseline", "> 0 (mm)"]),
    ("camera-entry-not-object", lambda s: edit_json(s / "scene_camera.json",
                                                    lambda d: d.update({"0": [1, 2]})),
     ["scene_camera.json", "0", "expected a JSON object"]),
    ("camera-key-not-id", lambda s: edit_json(s / "scene_camera.json",
                                              lambda d: d.update({"zero": d["0"]})),
     ["scene_camera.json", "'zero'", "image id"]),
    ("obj_id-string", lambda s: edit_json(s / "scene_gt.json", gt_instance(obj_id="one")),
     ["scene_gt.json", "0[0].obj_id", "integer", "'one'"]),
    ("obj_id-negative", lambda s: edit_json(s / "scene_gt.json", gt_instance(obj_id=-1)),
     ["scene_gt.json", "0[0].obj_id", "integer >= 0"]),
    ("obj_id-missing", lambda s: edit_json(s / "scene_gt.json", gt_instance(obj_id=_DELETE)),
     ["scene_gt.json", "0[0].obj_id", "missing obj_id"]),
    ("gt-t-2-numbers", lambda s: edit_json(s / "scene_gt.json", gt_instance(cam_t_m2c=[1, 2])),
     ["scene_gt.json", "0[0].cam_t_m2c", "expected 3 finite numbers"]),
    ("gt-not-a-list", lambda s: edit_json(s / "scene_gt.json", lambda d: d.update({"0": 5})),
     ["scene_gt.json", "expected a list of instances"]),
    ("gt-invalid-json", lambda s: (s / "scene_gt.json").write_text("{\"0\": [}"),
     ["scene_gt.json", "invalid JSON"]),
]  # fmt: skip


@pytest.mark.parametrize("edit,expected", [c[1:] for c in DATASET_CASES],
                         ids=[c[0] for c in DATASET_CASES])  # fmt: skip
def test_bad_dataset_input(tmp_path, capfd, edit, expected):
    scene = scene_copy(tmp_path)
    edit(scene)
    out = tmp_path / "out"
    r = cli(capfd, "estimate", scene, "--model", M1, "--out", out, "--max-frames", "1",
            "--no-progress")  # fmt: skip
    assert_one_clear_line(*r, expected)
    assert_nothing_written(out)


# Single-frame cases: (id, camera file content or None for CAM, extra arguments, expected).
def _single_args(tmp: Path, camera: dict | str | None, extra: list) -> list:
    cam = tmp / "cam.json"
    text = camera if isinstance(camera, str) else json.dumps(CAM if camera is None else camera)
    cam.write_text(text)
    base = ["--camera", cam] if "--camera" not in extra else []
    if not any(a in extra for a in ("--rgb", "--depth", "--left", "--right", "NOFILES")):
        base += ["--rgb", RGB0, "--depth", DEPTH0]
    return [*base, *[a for a in extra if a != "NOFILES"]]


def _small_jpeg(tmp: Path) -> Path:
    p = tmp / "small.jpg"
    cv2.imwrite(str(p), np.zeros((100, 120, 3), np.uint8))
    return p


def _truncated_copy(tmp: Path, src: Path) -> Path:
    p = tmp / f"cut{src.suffix}"
    shutil.copy(src, p)
    truncate(p)
    return p


def _eight_bit_depth(tmp: Path) -> Path:
    p = tmp / "depth8.png"
    shutil.copy(DEPTH0, p)
    depth_as(p, np.uint8)
    return p


def _npy_3d(tmp: Path) -> Path:
    p = tmp / "depth.npy"
    np.save(p, np.ones((4, 4, 2)))
    return p


SINGLE_CASES = [
    ("camera-negative-fx", {**CAM, "cam_K": [-600.0, 0, 319.5, 0, 600, 239.5, 0, 0, 1]}, [],
     ["cam.json", "cam_K", "fx must be > 0"]),
    ("camera-fy-zero-fxfycxcy", {"fx": 600.0, "fy": 0.0, "cx": 319.5, "cy": 239.5}, [],
     ["cam.json", "fx/fy/cx/cy", "fy must be > 0"]),
    ("camera-no-intrinsics", {"depth_scale": 1.0, "focal": 600}, [],
     ["cam.json", "cam_K", "fx, fy, cx, cy", "'focal'"]),
    ("camera-fx-fy-only", {"fx": 600.0, "fy": 600.0}, [],
     ["cam.json", "cx", "missing cx, cy"]),
    ("camera-depth_scale-zero", {**CAM, "depth_scale": 0}, [],
     ["cam.json", "depth_scale", "> 0"]),
    ("camera-multi-entry", json.dumps({"0": CAM, "1": CAM}), [],
     ["cam.json", "2 camera entries", "one camera"]),
    ("camera-not-json", "{cam_K: [", [], ["cam.json", "cannot parse"]),
    ("camera-missing", None, ["--camera", "NOPE/cam.json"], ["NOPE/cam.json", "not found"]),
    ("rgbd-and-stereo", None, ["--rgb", RGB0, "--depth", DEPTH0, "--left", RGB0, "--right", RGB0],
     ["--left", "not both"]),
    ("rgb-without-depth", None, ["--rgb", RGB0], ["--depth", "needs both --rgb and --depth"]),
    ("stereo-without-baseline", None, ["--left", RGB0, "--right", RGB0],
     ["cam.json", "baseline", "stereo needs baseline (mm)"]),
    ("truncated-jpeg", None, ["--rgb", "CUT_JPEG", "--depth", DEPTH0],
     ["cut.jpg", "truncated JPEG"]),
    ("depth-8bit", None, ["--rgb", RGB0, "--depth", "DEPTH8"], ["depth8.png", "8-bit"]),
    ("depth-npy-3d", None, ["--rgb", RGB0, "--depth", "NPY3D"],
     ["depth.npy", "expected an (H, W) array"]),
    ("sizes-differ", None, ["--rgb", "SMALL", "--depth", DEPTH0],
     ["000000.png", "depth is 640x480 but the colour image 120x100"]),
]  # fmt: skip


@pytest.mark.parametrize("camera,extra,expected", [c[1:] for c in SINGLE_CASES],
                         ids=[c[0] for c in SINGLE_CASES])  # fmt: skip
def test_bad_single_frame_input(tmp_path, capfd, camera, extra, expected):
    files = {"CUT_JPEG": lambda: _truncated_copy(tmp_path, RGB0),
             "DEPTH8": lambda: _eight_bit_depth(tmp_path), "NPY3D": lambda: _npy_3d(tmp_path),
             "SMALL": lambda: _small_jpeg(tmp_path),
             "NOPE/cam.json": lambda: tmp_path / "NOPE" / "cam.json"}  # fmt: skip
    extra = [files[a]() if isinstance(a, str) and a in files else a for a in extra]
    out = tmp_path / "out"
    args = _single_args(tmp_path, camera, extra)
    r = cli(capfd, "estimate", *args, "--model", M1, "--out", out, "--no-progress")
    assert_one_clear_line(*r, expected)
    assert_nothing_written(out)


# ---------------------------------------------------------------------- output locations
def _out_under_file(tmp: Path) -> Path:
    (tmp / "afile").write_text("x")
    return tmp / "afile" / "out"


def _out_is_file(tmp: Path) -> Path:
    (tmp / "out").write_text("x")
    return tmp / "out"


def _out_read_only(tmp: Path) -> Path:
    d = tmp / "ro"
    d.mkdir()
    d.chmod(0o555)
    probe = d / "probe"
    try:  # root writes into a 0555 folder: nothing to refuse then
        probe.write_text("x")
        probe.unlink()
        pytest.skip("this user can write into a read-only folder (root)")
    except PermissionError:
        pass
    return d / "out"


def _out_in_procfs(tmp: Path) -> Path:
    if not Path("/proc/self").is_dir():
        pytest.skip("no /proc")
    return Path("/proc/mpgpose-test-no-such-folder/out")  # unwritable even for root


OUT_CASES = [
    ("out-under-a-file", _out_under_file, ["afile/out", "--out", "under a file"]),
    ("out-is-a-file", _out_is_file, ["--out", "is a file"]),
    ("out-read-only", _out_read_only, ["ro/out", "--out", "cannot be written"]),
    ("out-unwritable-procfs", _out_in_procfs, ["--out", "cannot be written"]),
]


@pytest.mark.parametrize("make,expected", [c[1:] for c in OUT_CASES],
                         ids=[c[0] for c in OUT_CASES])  # fmt: skip
def test_bad_output_location_found_before_any_frame(tmp_path, capfd, monkeypatch, make, expected):
    out = make(tmp_path)
    called = []
    monkeypatch.setattr(
        run_mod,
        "default_estimator",
        lambda: Estimator(lambda *a: called.append(1) or [], lambda p: {}),
    )
    r = cli(capfd, "estimate", SALT, "--model", M1, "--out", out, "--max-frames", "1",
            "--no-progress")  # fmt: skip
    assert_one_clear_line(*r, expected)
    assert not called  # checked before any frame was computed
    if out.is_dir():
        assert_nothing_written(out)
    try:
        os.chmod(out.parent, 0o755)  # let tmp_path be cleaned up
    except OSError:
        pass


def test_full_disk_while_writing_results_csv(tmp_path, capfd, monkeypatch):
    """ENOSPC while writing results.csv: one line naming it, exit 2, no half-written file."""
    real = pathlib.Path.write_text

    def full_disk(self, *a, **kw):
        if self.name.startswith(".results.csv."):
            real(self, "scene_id,im_id", encoding="utf-8")  # part of it made it to disk
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(self, *a, **kw)

    monkeypatch.setattr(pathlib.Path, "write_text", full_disk)
    out = tmp_path / "out"
    r = cli(capfd, "estimate", SALT, "--model", M1, "--out", out, "--max-frames", "1",
            "--no-progress")  # fmt: skip
    assert_one_clear_line(*r, ["results.csv", "cannot write", os.strerror(errno.ENOSPC)])
    assert not (out / "results.csv").exists()
    assert not [p.name for p in out.iterdir() if p.name.startswith(".results.csv")]


def test_full_disk_while_writing_a_frame(tmp_path, capfd, monkeypatch):
    """ENOSPC while a frame folder is written: exit 2, one line naming the frame's folder, no
    frame folder (complete or not at all) and no .partial folder left."""
    real = pathlib.Path.write_bytes

    def full_disk(self, *a, **kw):
        if self.parent.name.endswith(".partial"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(self, *a, **kw)

    monkeypatch.setattr(pathlib.Path, "write_bytes", full_disk)
    out = tmp_path / "out"
    r = cli(capfd, "estimate", SALT, "--model", M1, "--out", out, "--max-frames", "1",
            "--no-progress")  # fmt: skip
    assert_one_clear_line(*r, ["000000_000000", "cannot write", os.strerror(errno.ENOSPC)])
    assert not any((out / "frames").iterdir())


# ---------------------------------------------------------------------- evaluate
@pytest.fixture
def run_dir(tmp_path, capfd) -> Path:
    out = tmp_path / "run"
    code, _, err = cli(capfd, "estimate", SALT, "--model", M1, "--out", out, "--max-frames", "1",
                       "--no-progress")  # fmt: skip
    assert code == 0, err
    return out


def _evaluation_files(out: Path) -> list[str]:
    return sorted(p.name for p in out.iterdir() if p.name.startswith("evaluation"))


def test_evaluate_wrong_dataset(run_dir, capfd):
    r = cli(capfd, "evaluate", run_dir, "--dataset", CAN, "--models", ROOT / "models", "-q")
    assert_one_clear_line(*r, ["can_rgbd", "--dataset", "no ground-truth instance matches",
                               "objects [2]", "estimated objects [1]"])  # fmt: skip
    assert _evaluation_files(run_dir) == []


def test_evaluate_obj_id_string_in_dataset(run_dir, tmp_path, capfd):
    scene = scene_copy(tmp_path)
    edit_json(scene / "scene_gt.json", gt_instance(obj_id="one"))
    r = cli(capfd, "evaluate", run_dir, "--dataset", scene, "--models", ROOT / "models", "-q")
    assert_one_clear_line(*r, ["scene_gt.json", "0[0].obj_id", "'one'"])
    assert _evaluation_files(run_dir) == []


def test_evaluate_out_json_under_a_file(run_dir, tmp_path, capfd):
    (tmp_path / "afile").write_text("x")
    r = cli(capfd, "evaluate", run_dir, "--dataset", SALT, "--models", ROOT / "models", "-q",
            "--out-json", tmp_path / "afile" / "e.json")  # fmt: skip
    assert_one_clear_line(*r, ["afile", "--out-json", "is a file"])
    assert _evaluation_files(run_dir) == []


# ---------------------------------------------------------------------- accepted, or one warning
def test_camera_file_with_fx_fy_cx_cy_is_accepted(tmp_path):
    p = tmp_path / "cam.yaml"
    p.write_text("fx: 610.5\nfy: 600.25\ncx: 320\ncy: 240.5\ndepth_scale: 0.1\n")
    cam, calib = read_camera_file(p)
    np.testing.assert_array_equal(cam.K, [[610.5, 0, 320], [0, 600.25, 240.5], [0, 0, 1]])
    assert cam.depth_scale == 0.1 and calib is None


def test_truncated_jpeg_with_keep_going_fails_that_frame(tmp_path, capfd):
    scene = scene_copy(tmp_path)
    truncate(scene / "rgb" / "000000.jpg")
    out = tmp_path / "out"
    code, _, err = cli(capfd, "estimate", scene, "--model", M1, "--out", out, "--max-frames",
                       "2", "--keep-going", "--no-progress")  # fmt: skip
    assert code != 0 and "Traceback" not in err and "Premature end" not in err
    frames = json.loads((out / "status.json").read_text())["frames"]
    status = {f["im_id"]: f for f in frames}
    assert status[0]["status"] == "failed" and "truncated JPEG" in status[0]["reason"]
    assert status[1]["status"] == "done"
    assert not (out / "frames" / "000000_000000").exists()


def test_missing_mesh_texture_one_warning_then_normal_run(tmp_path):
    """A real run in a subprocess: trimesh logs through the logging module, which pytest
    captures in-process."""
    models = tmp_path / "models"
    shutil.copytree(ROOT / "models", models)
    (models / "obj_000001.png").unlink()
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "mpgpose.cli.main", "estimate", str(SALT),
                        "--model", str(models / "taught" / "obj_000001"), "--out", str(out),
                        "--max-frames", "1", "--no-progress"],
                       capture_output=True, text=True, cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "warning" in lines[0] and "obj_000001.png" in lines[0] and "not found" in lines[0]
    assert (out / "results.csv").is_file()


def test_enough_cases():
    n = len(DATASET_CASES) + len(SINGLE_CASES) + len(OUT_CASES) + 5  # + 2 disk + 3 evaluate
    assert n >= 30, n


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
