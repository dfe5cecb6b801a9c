"""``mpgpose plot``: pose samples as 3-D flags, or projected onto a colour frame.

Inputs are mixture files (JSON or mixture CSV, sampled ``--samples`` times with ``--seed``) or
sample CSVs (all their samples drawn). Figures are written atomically as PNG or SVG by the
extension of ``-o``; the same command writes the same bytes on the same machine and lock.
"""

# No "from __future__ import annotations": typer would eval every option's string annotation
# twice per command at each start (0.1 s CPU for all commands); evaluated once at import here.
import math
import re
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import numpy as np
import typer

from ..errors import InputError
from ._app import app
from .options import OutAlias, PoseKind, out_option, resolve_out

if TYPE_CHECKING:
    from ..objects.mesh import TexturedMesh

# The object models (Open3D, OpenCV) and the figures (matplotlib) are imported in the command
# itself: at module level they cost every `mpgpose` call, `--help` included, about 2 s.

_PLOT_HELP = (
    "Draw pose samples as flags: the pole is the sample's z axis, the pennant points along its "
    "x axis, the foot stands at the sample's position (camera frame, metres). Object-pose "
    "samples have silver-blue poles, feature-pose samples (--kind feature) green ones; each "
    "input has its own pennant colour and a legend entry.\n\n"
    "Without --overlay: a 3-D figure with equal axis scales, the camera frame shown with -y up, "
    "the view box centred on the samples (2nd-98th percentile of the non-uniform samples, so a "
    "uniform component does not blow it up; samples outside are not drawn and are counted in "
    "the legend). --model draws the mesh at each input's mode pose (of a mixture, its chosen "
    "mode's, as in results.csv; for a sample file the densest sample).\n\n"
    "With --overlay FRAME: the frame with the flags and, with --model, the model's silhouette "
    "outline at the mode pose (strong) and at --faint sampled poses (faint), projected with the "
    "camera intrinsics (--camera scene_camera.json [--im-id N], or --camera-k fx,fy,cx,cy).\n\n"
    "Same inputs, options and --seed give the same bytes (same machine and lock). "
    "Output format from the extension of "
    "-o: .png (exactly --width-px x --height-px pixels) or .svg (same aspect).\n\n"
    "\b\nExamples:\n"
    "  mpgpose plot post.json -o flags.png --model models/ --obj-id 1\n"
    "  mpgpose plot a.json b.csv --labels fused --labels PnP -o cmp.svg\n"
    "  mpgpose plot post.json -o over.png --overlay scene/rgb/000004.jpg \\\n"
    "      --camera scene/scene_camera.json --model models/taught/obj_000001"
)


def _load_object_mesh(path: Path, obj_id: int | None) -> "TexturedMesh":
    """Mesh (metres) from a taught folder, a BOP models folder (+ obj_id) or a mesh file."""
    from ..objects.mesh import load_mesh
    from ..objects.model import find_models, load_model

    if path.is_dir() and (path / "features.json").is_file():
        return load_model(path).mesh
    srcs = find_models(path, [obj_id] if obj_id is not None else None)
    if len(srcs) != 1:
        raise InputError(
            f"holds {len(srcs)} objects: choose one with --obj-id", file=str(path), field="--model"
        )
    return load_mesh(srcs[0].mesh_path, unit=srcs[0].unit)


def _parse_camera_k(text: str) -> np.ndarray:
    parts = [p for p in re.split(r"[,\s]+", text.strip()) if p]
    try:
        v = [float(p) for p in parts]
    except ValueError:
        raise InputError(
            f"expected 4 numbers fx,fy,cx,cy, got {text!r}", field="--camera-k"
        ) from None
    if len(v) != 4 or not all(math.isfinite(x) for x in v) or v[0] <= 0 or v[1] <= 0:
        raise InputError(
            f"expected 4 finite numbers fx,fy,cx,cy with fx, fy > 0, got {text!r}",
            field="--camera-k",
        )
    fx, fy, cx, cy = v
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _camera_K(camera: Path | None, im_id: int | None, camera_k: str | None, frame: Path):
    if camera is not None and camera_k is not None:
        raise InputError("give either --camera or --camera-k, not both", field="--camera-k")
    if camera_k is not None:
        return _parse_camera_k(camera_k)
    if camera is None:
        raise InputError(
            "needs the intrinsics: --camera scene_camera.json or --camera-k fx,fy,cx,cy",
            field="--overlay",
        )
    from ..io.bop import read_scene_camera

    cams = read_scene_camera(camera)
    if im_id is None:
        if len(cams) == 1:
            im_id = next(iter(cams))
        elif frame.stem.isdigit():
            im_id = int(frame.stem)
        else:
            raise InputError(
                "holds several images and the frame name is not a number: give --im-id",
                file=str(camera),
            )
    if im_id not in cams:
        raise InputError(f"no entry for image {im_id}", file=str(camera), field="--im-id")
    return cams[im_id].K


def _per_input(values: list[str] | None, n: int, name: str) -> list[str] | None:
    if not values:
        return None
    if len(values) == 1 and n > 1 and name == "--kind":
        return values * n
    if len(values) != n:
        raise InputError(f"got {len(values)} values for {n} inputs", field=name)
    return values


@app.command("plot", help=_PLOT_HELP)
def plot(
    inputs: Annotated[
        list[Path],
        typer.Argument(
            help="Mixture files (.json, mixture .csv) or sample CSVs.", show_default=False
        ),
    ],
    out: Annotated[
        Path | None, out_option("Figure file to write, .png or .svg (format from the extension).")
    ] = None,
    out_alias: OutAlias = None,
    samples: Annotated[
        int, typer.Option("--samples", "-n", help="Samples drawn per mixture input.")
    ] = 200,
    seed: Annotated[
        int, typer.Option("--seed", help="Seed of the sampling (same seed, same samples).")
    ] = 0,
    labels: Annotated[
        list[str] | None,
        typer.Option(
            "--labels", help="Legend name per input, repeat once per input (default: stems)."
        ),
    ] = None,
    kinds: Annotated[
        list[PoseKind] | None,
        typer.Option(
            "--kind",
            help="object (silver-blue poles) or feature (green); once for all inputs or per input.",
        ),
    ] = None,
    model: Annotated[
        Path | None,
        typer.Option(
            "--model",
            help="Object model: taught folder, BOP models/ folder (with --obj-id) or mesh file "
            "(mm).",
        ),
    ] = None,
    obj_id: Annotated[
        int | None, typer.Option("--obj-id", help="Object in a BOP models/ folder.")
    ] = None,
    overlay: Annotated[
        Path | None,
        typer.Option("--overlay", help="Colour frame to draw on instead of the 3-D view."),
    ] = None,
    camera: Annotated[
        Path | None,
        typer.Option("--camera", help="BOP scene_camera.json with the frame's intrinsics cam_K."),
    ] = None,
    im_id: Annotated[
        int | None,
        typer.Option(
            "--im-id",
            help="Entry of --camera (default: the only one, or the frame's numeric file name).",
        ),
    ] = None,
    camera_k: Annotated[
        str | None,
        typer.Option("--camera-k", help='Intrinsics "fx,fy,cx,cy" in pixels, instead of --camera.'),
    ] = None,
    faint: Annotated[
        int, typer.Option("--faint", help="Overlay: sampled poses outlined faintly.")
    ] = 5,
    flag_length: Annotated[
        float | None,
        typer.Option(
            "--flag-length",
            help="Pole length in metres (default 0.75 model diameters; without a model 30% of the "
            "samples' extent, >= 1.5 cm, in 3-D and 5 cm on overlays).",
        ),
    ] = None,
    width_px: Annotated[
        int | None,
        typer.Option(
            "--width-px", help="Figure width in pixels (default 800, overlay: frame width)."
        ),
    ] = None,
    height_px: Annotated[
        int | None,
        typer.Option(
            "--height-px", help="Figure height in pixels (default 600, overlay: frame height)."
        ),
    ] = None,
    elev: Annotated[float, typer.Option("--elev", help="3-D view elevation in degrees.")] = 25.0,
    azim: Annotated[float, typer.Option("--azim", help="3-D view azimuth in degrees.")] = -75.0,
) -> None:
    output = resolve_out(out, out_alias)
    labels, kind_names = _check_plot_options(
        output, len(inputs), samples, faint, flag_length, elev, azim, labels, kinds
    )
    if overlay is None and (camera is not None or camera_k is not None or im_id is not None):
        raise InputError("only used with --overlay", field="--camera")
    K = image = None
    if overlay is not None:
        from ..objects.mesh import read_image

        K = _camera_K(camera, im_id, camera_k, overlay)
        image = read_image(overlay)
    mesh = _load_object_mesh(model, obj_id) if model is not None else None
    n, n_sets = draw_pose_sets(
        inputs, output, samples=samples, rng=np.random.default_rng(seed), labels=labels,
        kinds=kind_names, mesh=mesh, image=image, K=K, faint=faint, flag_length=flag_length,
        width_px=width_px, height_px=height_px, elev=elev, azim=azim,
    )  # fmt: skip
    typer.echo(f"wrote {output}: {n} samples from {n_sets} input(s)")


def _check_plot_options(output, n_inputs, samples, faint, flag_length, elev, azim, labels, kinds):
    """Check the figure options before any input is read; ``(labels, kind names)`` per input."""
    from ..plots.figure import figure_format

    figure_format(output)
    if output.is_dir():
        raise InputError("is a directory, expected an output file name", file=str(output))
    if samples < 1:
        raise InputError(f"must be >= 1, got {samples}", field="--samples")
    if faint < 0:
        raise InputError(f"must be >= 0, got {faint}", field="--faint")
    if flag_length is not None and not (math.isfinite(flag_length) and flag_length > 0):
        raise InputError(
            f"must be a positive number of metres, got {flag_length}", field="--flag-length"
        )
    for name, v in (("--elev", elev), ("--azim", azim)):
        if not math.isfinite(v):
            raise InputError(f"must be a finite number, got {v}", field=name)
    labels = _per_input(labels, n_inputs, "--labels")
    names = [PoseKind(k).value for k in kinds] if kinds else None
    return labels, _per_input(names, n_inputs, "--kind") or ["object"] * n_inputs


def draw_pose_sets(
    inputs: list[Path],
    output: Path,
    *,
    samples: int,
    rng: np.random.Generator,
    labels: list[str] | None,
    kinds: list[str],
    mesh: "TexturedMesh | None",
    image: np.ndarray | None,
    K: np.ndarray | None,
    faint: int,
    flag_length: float | None,
    width_px: int | None,
    height_px: int | None,
    elev: float,
    azim: float,
) -> tuple[int, int]:
    """Load the pose sets and draw them: on the colour frame ``image`` (H, W, 3) with intrinsics
    ``K`` (3, 3, pixels), or as a 3-D view when ``image`` is None; ``(samples drawn, inputs)``.
    The other options are those of ``mpgpose plot``."""
    from ..plots.flags import plot_flags
    from ..plots.overlay import plot_overlay
    from ..plots.posesets import load_pose_set

    sets = [
        load_pose_set(p, samples, rng, label=None if labels is None else labels[i], kind=kinds[i])
        for i, p in enumerate(inputs)
    ]
    if image is not None:
        plot_overlay(image, K, sets, output, mesh=mesh, n_faint=faint,
                     flag_length=flag_length, width_px=width_px, height_px=height_px)  # fmt: skip
    else:
        plot_flags(sets, output, width_px=width_px or 800, height_px=height_px or 600, mesh=mesh,
                   flag_length=flag_length, elev=elev, azim=azim)  # fmt: skip
    return sum(len(s) for s in sets), len(sets)
