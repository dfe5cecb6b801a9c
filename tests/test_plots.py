"""Pictures: tests check what the pictures show (outline on the silhouette, flags where the
poses are, curves where the numbers say), their size, and byte determinism."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import cv2
import numpy as np
import pytest

from mpgpose.cli.main import main
from mpgpose.geometry import matrix_to_quat
from mpgpose.io.bop import read_scene_camera, read_scene_gt
from mpgpose.mpg.mixture import MPG, PG
from mpgpose.objects.mesh import read_image
from mpgpose.objects.model import load_model
from mpgpose.plots import evaluation, flags, overlay, posesets
from mpgpose.plots.figure import figure_to_rgb, save_figure
from mpgpose.plots.frame import plot_frame_posteriors

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "data_samples" / "saltbox_rgbd"
MODEL = ROOT / "models" / "taught" / "obj_000001"
IM_ID = 4  # salt box fully visible (visib_fract 1.0)


def hex_rgb(h: str) -> np.ndarray:
    return np.array([int(h[i : i + 2], 16) for i in (1, 3, 5)], float)


@pytest.fixture(scope="module")
def frame():
    gt = read_scene_gt(SCENE / "scene_gt.json")[IM_ID][0]
    K = read_scene_camera(SCENE / "scene_camera.json")[IM_ID].K
    image = read_image(SCENE / "rgb" / f"{IM_ID:06d}.jpg")
    mask = cv2.imread(str(SCENE / "mask_visib" / f"{IM_ID:06d}_000000.png"), -1) > 0
    return {
        "q": matrix_to_quat(gt.R_cam_obj),
        "t": gt.t_cam_obj,
        "K": K,
        "image": image,
        "mask": mask,
        "mesh": load_model(MODEL).mesh,
    }


def peaked(q, t, s_rot=1e-3, s_t=1e-4) -> PG:
    return PG(q, np.r_[0.0, 0.0, 0.0, t], np.diag([s_rot**2] * 3 + [s_t**2] * 3))


def boundary_distance(mask: np.ndarray) -> np.ndarray:
    """Distance (px) of every pixel to the silhouette boundary (mask pixels with an outside
    4-neighbour)."""
    m = mask.astype(np.uint8)
    inner = m & ~cv2.erode(m, np.ones((3, 3), np.uint8)).astype(bool)
    return cv2.distanceTransform((~inner.astype(bool)).astype(np.uint8), cv2.DIST_L2, 5)


def outline_pixels(fig, image) -> np.ndarray:
    """Pixels drawn in the outline colour that were not already that colour in the frame."""
    rgb = figure_to_rgb(fig).astype(float)
    col = hex_rgb(overlay.OUTLINE_COLOR)
    near = np.linalg.norm(rgb - col, axis=2) < 60
    changed = np.linalg.norm(rgb - image.astype(float), axis=2) > 40
    return near & changed


# ---------------------------------------------------------------------- overlay
def test_overlay_outline_lies_on_gt_silhouette(frame):
    rng = np.random.default_rng(0)
    s = posesets.from_mixture(peaked(frame["q"], frame["t"]), 30, rng, label="at GT")
    fig = overlay.overlay_figure(frame["image"], frame["K"], [s], mesh=frame["mesh"], n_faint=3)
    H, W = frame["image"].shape[:2]
    assert figure_to_rgb(fig).shape == (H, W, 3)
    drawn = outline_pixels(fig, frame["image"])
    assert drawn.sum() > 150
    dist = boundary_distance(frame["mask"])
    on = dist[drawn] <= 2.0
    assert on.mean() >= 0.9, on.mean()
    # the outline is complete: most of the GT boundary has a drawn pixel within 2 px
    reach = cv2.distanceTransform((~drawn).astype(np.uint8), cv2.DIST_L2, 5)
    boundary = dist == 0
    assert (reach[boundary] <= 2.0).mean() >= 0.9


def test_overlay_outline_test_detects_a_wrong_pose(frame):
    """Negative control: 1.5 cm to the side, the same check fails."""
    t = frame["t"] + np.array([0.015, 0.0, 0.0])
    s = posesets.from_mixture(peaked(frame["q"], t), 1, np.random.default_rng(0))
    fig = overlay.overlay_figure(
        frame["image"], frame["K"], [s], mesh=frame["mesh"], n_faint=0, draw_flags=False
    )
    drawn = outline_pixels(fig, frame["image"])
    assert drawn.sum() > 150
    assert (boundary_distance(frame["mask"])[drawn] <= 2.0).mean() < 0.6


def test_overlay_flags_at_projected_positions(frame):
    rng = np.random.default_rng(1)
    s = posesets.from_mixture(peaked(frame["q"], frame["t"]), 5, rng)
    uv_p, uv_f = overlay.project_flags(frame["K"], s.q_cam, s.t_cam, 0.05)
    from mpgpose.objects.render import project

    np.testing.assert_allclose(uv_p[:, 0], project(frame["K"], s.t_cam), atol=1e-9)
    assert uv_f.shape == (5, 3, 2)
    # flags behind the camera are dropped
    uv_p, _ = overlay.project_flags(frame["K"], s.q_cam, -s.t_cam, 0.05)
    assert len(uv_p) == 0


# ---------------------------------------------------------------------- flags
def test_flags_of_peaked_mixtures_are_drawn_at_their_positions():
    q = np.array([1.0, 0.0, 0.0, 0.0])
    tA, tB = np.array([0.10, -0.05, 0.60]), np.array([0.22, 0.06, 0.70])
    rng = np.random.default_rng(2)
    sets = [
        posesets.from_mixture(peaked(q, tA, 0.01, 0.002), 30, rng, label="A"),
        posesets.from_mixture(peaked(q, tB, 0.01, 0.002), 30, rng, label="B"),
    ]
    fig = flags.flags_figure(sets, width_px=640, height_px=480, flag_length=0.03)
    rgb = figure_to_rgb(fig).astype(float)
    assert rgb.shape == (480, 640, 3)
    ax = fig.mpgpose_axes
    leg = ax.get_legend().get_window_extent()
    rows, cols = np.mgrid[0:480, 0:640]
    in_legend = (
        (cols >= leg.x0 - 2) & (cols <= leg.x1 + 2) & (480 - rows >= leg.y0 - 2)
        & (480 - rows <= leg.y1 + 2)
    )  # fmt: skip
    centres = []
    for i, t in enumerate((tA, tB)):
        col = hex_rgb(flags.pennant_color(i))
        hit = (np.linalg.norm(rgb - col, axis=2) < 45) & ~in_legend
        assert hit.sum() > 100, hit.sum()
        r = 0.03 + 5 * 0.002  # flag length + 5 sigma
        corners = t + r * np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
        uv = flags.data_to_pixels(ax, corners)
        lo, hi = uv.min(0) - 3, uv.max(0) + 3
        inside = (
            (cols[hit] >= lo[0])
            & (cols[hit] <= hi[0])
            & (rows[hit] >= lo[1])
            & (rows[hit] <= hi[1])
        )
        assert inside.mean() >= 0.98, inside.mean()
        centres.append(flags.data_to_pixels(ax, t[None])[0])
        # the other set's position is outside this set's region
        other = flags.data_to_pixels(ax, (tB if i == 0 else tA)[None])[0]
        assert not np.all((other >= lo) & (other <= hi))
    assert np.linalg.norm(centres[0] - centres[1]) > 50


def test_flag_geometry_axes():
    q = np.array([[np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]])  # 90 deg about z
    poles, pennants = flags.flag_geometry(q, np.zeros((1, 3)), 1.0)
    np.testing.assert_allclose(poles[0, 1], [0, 0, 1], atol=1e-12)  # pole = z axis
    tip_dir = pennants[0, 2] - 0.5 * (pennants[0, 0] + pennants[0, 1])
    np.testing.assert_allclose(tip_dir, [0, 0.5, 0], atol=1e-12)  # pennant = x axis (now +y)


def test_view_ignores_uniform_samples_and_mode_of_samples():
    m = MPG.from_weights(
        np.array([[1.0, 0, 0, 0]]),
        np.array([[0, 0, 0, 0.1, 0.0, 0.5]]),
        np.diag([1e-4] * 3 + [1e-6] * 3)[None],
        [0.6],
        0.4,
        (np.array([-2.0, -2, 0]), np.array([2.0, 2, 4])),
    )
    s = posesets.from_mixture(m, 300, np.random.default_rng(3))
    centre, half, _ = flags.view_box([s])
    assert np.linalg.norm(centre - [0.1, 0.0, 0.5]) < 0.02 and half < 0.1
    ss = posesets.from_samples(s.q_cam, s.t_cam, s.component)
    assert np.linalg.norm(ss.mode_t - [0.1, 0.0, 0.5]) < 0.01


# ---------------------------------------------------------------------- files
def _png_size(path: Path) -> tuple[int, int]:
    img = cv2.imread(str(path))
    return img.shape[1], img.shape[0]


def test_files_sized_non_blank_and_deterministic(tmp_path):
    m = peaked(np.array([1.0, 0, 0, 0]), np.array([0.0, 0.0, 0.5]), 0.05, 0.01)
    out = {}
    for name, seed in (("a", 7), ("b", 7), ("c", 8)):
        s = posesets.from_mixture(m, 60, np.random.default_rng(seed))
        fig = flags.flags_figure([s], width_px=333, height_px=257)
        out[name] = (
            save_figure(fig, tmp_path / f"{name}.png"),
            save_figure(fig, tmp_path / f"{name}.svg"),
        )
    assert _png_size(out["a"][0]) == (333, 257)
    img = cv2.imread(str(out["a"][0]))
    assert (np.abs(img.astype(int) - 255).sum(2) > 30).mean() > 0.02  # not blank
    assert out["a"][0].read_bytes() == out["b"][0].read_bytes()
    assert out["a"][1].read_bytes() == out["b"][1].read_bytes()
    assert out["a"][0].read_bytes() != out["c"][0].read_bytes()
    svg = out["a"][1].read_text()
    assert 'width="239.76pt"' in svg and 'height="185.04pt"' in svg  # 333, 257 px at 100 dpi
    assert "<dc:date>" not in svg


def test_frame_posteriors_figure(tmp_path, frame):
    obj = peaked(frame["q"], frame["t"], 0.02, 0.003)
    feats = [peaked(frame["q"], frame["t"] + d, 0.1, 0.01) for d in np.eye(3) * 0.01]
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    for p in (a, b):
        plot_frame_posteriors(
            obj,
            feats,
            p,
            rng=np.random.default_rng(0),
            n_samples=60,
            camera=frame["K"],
            image=frame["image"],
            model=load_model(MODEL),
        )
    assert _png_size(a) == (1560, 520) and a.read_bytes() == b.read_bytes()
    plot_frame_posteriors(obj, [], tmp_path / "c.svg", rng=np.random.default_rng(0), n_samples=20)
    assert (tmp_path / "c.svg").read_text().startswith("<?xml")
    img = cv2.imread(str(a))
    green = np.linalg.norm(img[..., ::-1].astype(float) - hex_rgb(flags.FEATURE_POLE), axis=2) < 60
    assert green[:, :520].sum() > 50 and green[:, 520:1040].sum() == 0  # feature poles left only


# ---------------------------------------------------------------------- evaluation
def test_coverage_curve():
    c = evaluation.coverage_curve(np.array([0.05, 0.5, 0.5, 0.95]), [0.1, 0.5, 1.0])
    np.testing.assert_allclose(c["observed"], [0.25, 0.75, 1.0])


def test_evaluation_figures(tmp_path):
    rng = np.random.default_rng(0)
    errors = {
        "mpg": {
            "rotation_deg": np.abs(rng.normal(0, 2, 50)),
            "translation_mm": np.r_[np.abs(rng.normal(0, 5, 49)), np.nan],
        },
        "pnp": {"rotation_deg": np.abs(rng.normal(0, 4, 50))},
    }
    a = np.linspace(0.05, 0.95, 19)
    calib = {"mpg": {"nominal": a, "observed": a, "n": 50}}
    paths = evaluation.plot_evaluation({"errors": errors, "calibration": calib}, tmp_path / "ev")
    assert _png_size(paths["errors"]) == (900, 360) and _png_size(paths["calibration"]) == (
        420,
        420,
    )
    # the calibrated curve is drawn on the diagonal
    fig = evaluation.calibration_figure(calib)
    rgb = figure_to_rgb(fig).astype(float)
    hit = np.linalg.norm(rgb - hex_rgb(evaluation.METHOD_COLORS[0]), axis=2) < 40
    ax = fig.axes[0]
    leg = ax.get_legend().get_window_extent()
    rows, cols = np.nonzero(hit)
    keep = ~((cols >= leg.x0) & (cols <= leg.x1) & (420 - rows >= leg.y0) & (420 - rows <= leg.y1))
    xy = ax.transData.inverted().transform(np.column_stack([cols[keep], 420 - rows[keep]]))
    assert keep.sum() > 100 and np.abs(xy[:, 0] - xy[:, 1]).max() < 0.03
    with pytest.raises(Exception, match="nominal and observed"):
        evaluation.plot_evaluation({"calibration": {"nominal": [0.1], "observed": []}}, tmp_path)


# ---------------------------------------------------------------------- CLI
def run(args: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            main(args)
        except SystemExit as exc:
            return int(exc.code or 0), err.getvalue()
    return 0, err.getvalue()


def test_cli_plot(tmp_path, frame):
    m = peaked(frame["q"], frame["t"], 0.03, 0.005)
    m.save(tmp_path / "m.json")
    code, _ = run(
        [
            "sample",
            str(tmp_path / "m.json"),
            "-n",
            "40",
            "--seed",
            "1",
            "-o",
            str(tmp_path / "s.csv"),
        ]
    )
    assert code == 0
    out = tmp_path / "f.png"
    code, err = run(["plot", str(tmp_path / "m.json"), str(tmp_path / "s.csv"), "--labels", "mix",
                     "--labels", "samples", "--model", str(MODEL), "-o", str(out),
                     "--width-px", "500", "--height-px", "400"])  # fmt: skip
    assert code == 0, err
    assert _png_size(out) == (500, 400)
    # The old spelling --output (a hidden alias of -o/--out) draws the same figure.
    old = tmp_path / "f_old.png"
    code, err = run(["plot", str(tmp_path / "m.json"), str(tmp_path / "s.csv"), "--labels", "mix",
                     "--labels", "samples", "--model", str(MODEL), "--output", str(old),
                     "--width-px", "500", "--height-px", "400"])  # fmt: skip
    assert code == 0, err
    assert np.array_equal(cv2.imread(str(old)), cv2.imread(str(out)))
    ov = tmp_path / "o.svg"
    rgb, cam = str(SCENE / "rgb" / "000004.jpg"), str(SCENE / "scene_camera.json")
    code, err = run(["plot", str(tmp_path / "m.json"), "--model", str(MODEL), "--overlay", rgb,
                     "--camera", cam, "-o", str(ov)])  # fmt: skip
    assert code == 0, err
    assert ov.read_text().startswith("<?xml")
    for args, where in (
        (["-o", str(tmp_path / "x.jpg")], "x.jpg"),
        (["-o", str(out), "--labels", "a", "--labels", "b"], "--labels"),
        (["-o", str(out), "--overlay", str(SCENE / "rgb" / "000004.jpg")], "--overlay"),
        (["-o", str(out), "--camera-k", "600,600,320"], "--camera"),
        (["-o", str(out), "--kind", "robot"], "--kind"),
    ):
        code, err = run(["plot", str(tmp_path / "m.json"), *args])
        assert code == 2 and where in err and len(err.strip().splitlines()) == 1, err
