"""Engine commands: ``fuse``, ``compose``, ``sample``, ``density``, ``reduce``, ``info``.

Each command reads mixture files (JSON or CSV, see ``docs/file-formats.md``), validates every
input and option before computing, and writes its output atomically, so a mistake leaves no
output file. Mistakes raise :class:`mpgpose.errors.InputError`, which ``mpgpose.cli.main`` turns
into one line naming the file and field, and exit code 2.
"""

# No "from __future__ import annotations": typer would eval every option's string annotation
# twice per command at each start (0.1 s CPU for all commands); evaluated once at import here.
import math
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from ..errors import InputError
from ..io.mixture_files import (
    load_mixture,
    load_poses,
    mixture_format,
    save_density,
    save_mixture,
    save_samples,
)
from ..mpg.composition import DEFAULT_SPLIT_TOLERANCE
from ..mpg.mixture import MPG
from ..mpg.modes import mean_poses
from ..units import MM
from ._app import app
from .options import MixtureFormat, OutAlias, enum_value, out_option, resolve_out

_OUT_HELP = "Output mixture file; its extension (.json or .csv) picks the format unless --format."


# ---------------------------------------------------------------------- option checks
def _check_range(name: str, value: float, lo: float | None = None, hi: float | None = None):
    if not math.isfinite(value):
        raise InputError(f"must be a finite number, got {value!r}", field=name)
    if lo is not None and value < lo:
        raise InputError(f"must be >= {lo:g}, got {value!r}", field=name)
    if hi is not None and value > hi:
        raise InputError(f"must be <= {hi:g}, got {value!r}", field=name)


def _output_format(output: Path, fmt: MixtureFormat | str | None) -> str:
    """Resolve the output format early, so a bad name fails before any work."""
    fmt = enum_value(fmt)
    try:
        return mixture_format(output, fmt)
    except InputError as exc:
        if fmt is not None:
            raise InputError(exc.message, field="--format") from None
        raise


def _check_output(output: Path) -> None:
    if output.is_dir():
        raise InputError("is a directory, expected an output file name", file=str(output))


def _reduce_settings(
    prune_mass: float,
    merge_distance: float,
    merge_angle_deg: float,
    max_components: int,
    min_weight: float,
) -> dict:
    _check_range("--prune-mass", prune_mass, 0.0, 1.0)
    _check_range("--merge-distance", merge_distance, 0.0)
    _check_range("--merge-angle-deg", merge_angle_deg, 0.0, 180.0)
    _check_range("--max-components", max_components, 1)
    _check_range("--min-weight", min_weight, 0.0, 1.0)
    return {
        "prune_mass": prune_mass,
        "merge_distance": merge_distance,
        "merge_angle": math.radians(merge_angle_deg),
        "max_components": max_components,
        "min_weight": min_weight,
    }


def _parse_pose(text: str, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``"qw,qx,qy,qz,tx,ty,tz"`` -> ``(q (4,), t (3,))``; the quaternion must be unit (1e-6)."""
    parts = [p.strip() for p in text.replace(";", ",").split(",")]
    if len(parts) != 7:
        raise InputError(
            f"expected 7 comma-separated numbers qw,qx,qy,qz,tx,ty,tz, got {len(parts)}", field=name
        )
    vals = []
    for label, p in zip(("qw", "qx", "qy", "qz", "tx", "ty", "tz"), parts, strict=True):
        try:
            v = float(p)
        except ValueError:
            raise InputError(f"{label} is not a number: {p!r}", field=name) from None
        if not math.isfinite(v):
            raise InputError(f"{label} must be finite, got {p!r}", field=name)
        vals.append(v)
    q, t = np.array(vals[:4]), np.array(vals[4:])
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > 1e-6:
        raise InputError(
            f"quaternion must have unit norm within 1e-6, got norm {norm:.9g} (give more digits)",
            field=name,
        )
    return q, t


def _print_reduction(report: dict) -> None:
    typer.echo(
        "reduction: {b} -> {a} components (pruned {p}, weight {pw:.3g} moved to uniform; "
        "merged {m}; capped {c})".format(
            b=report.get("components_before"),
            a=report.get("components_after"),
            p=report.get("pruned"),
            pw=float(report.get("pruned_weight", 0.0)),
            m=report.get("merged"),
            c=report.get("capped"),
        )
    )


# ---------------------------------------------------------------------- shared options
PruneMass = Annotated[
    float,
    typer.Option("--prune-mass", help="Largest total weight pruned onto the uniform component."),
]
MergeDistance = Annotated[
    float,
    typer.Option(
        "--merge-distance", help="Merge components within this Mahalanobis distance (0: never)."
    ),
]
MergeAngle = Annotated[
    float,
    typer.Option(
        "--merge-angle-deg",
        help="Never merge components whose tangent points differ more than this (degrees).",
    ),
]
MaxComponents = Annotated[
    int, typer.Option("--max-components", help="Keep at most this many components.")
]
MinWeight = Annotated[
    float, typer.Option("--min-weight", help="Always prune components lighter than this.")
]
Format = Annotated[
    MixtureFormat | None,
    typer.Option(
        "--format",
        help="Output format (default: from the output file's extension).",
        show_default=False,
        case_sensitive=False,  # as before the choice: --format JSON is json
    ),
]
MixtureIn = Annotated[Path, typer.Argument(help="Mixture file (JSON/CSV).", show_default=False)]


# ---------------------------------------------------------------------- fuse
@app.command()
def fuse(
    mixtures: Annotated[
        list[Path],
        typer.Argument(
            help="Two or more mixture files (JSON/CSV), fused left to right.", show_default=False
        ),
    ],
    out: Annotated[Path | None, out_option(_OUT_HELP)] = None,
    out_alias: OutAlias = None,
    iterations: Annotated[
        int, typer.Option("--iterations", help="Re-linearization rounds per fusion.")
    ] = 3,
    no_reduce: Annotated[
        bool, typer.Option("--no-reduce", help="Keep every pair product (no pruning/merging).")
    ] = False,
    prune_mass: PruneMass = 1e-3,
    merge_distance: MergeDistance = 0.5,
    merge_angle_deg: MergeAngle = 10.0,
    max_components: MaxComponents = 64,
    min_weight: MinWeight = 0.0,
    fmt: Format = None,
) -> None:
    """Fuse independent evidence on one pose: the normalized product of the mixtures.

    Prints the log evidence log ∫ p_A p_B dS dt of each step (how well the inputs agree).

    Their sum is stored in the output's meta as log_evidence.
    """
    output = resolve_out(out, out_alias)
    if len(mixtures) < 2:
        raise InputError(f"need at least two mixture files, got {len(mixtures)}", field="MIXTURES")
    _check_range("--iterations", iterations, 1, 100)
    settings = _reduce_settings(
        prune_mass, merge_distance, merge_angle_deg, max_components, min_weight
    )
    out_fmt = _output_format(output, fmt)
    _check_output(output)
    inputs = [load_mixture(p) for p in mixtures]
    from ..mpg.fusion import fuse as fuse_fn

    reduce_arg: bool | dict = False if no_reduce else settings
    result = inputs[0]
    steps = []
    for path, m in zip(mixtures[1:], inputs[1:], strict=True):
        result = fuse_fn(result, m, iterations=iterations, reduce=reduce_arg)
        step = float(result.meta["log_evidence"])
        steps.append(step)
        typer.echo(f"fuse {path}: log evidence {step:.6g}")
    total = float(sum(steps))
    result.meta["log_evidence"] = total
    result.meta["log_evidence_steps"] = steps
    result.meta["operation"] = "fuse"
    result.meta["inputs"] = [str(p) for p in mixtures]
    typer.echo(f"total log evidence: {total:.6g}")
    if "reduction" in result.meta:
        _print_reduction(result.meta["reduction"])
    save_mixture(result, output, format=out_fmt)
    typer.echo(
        f"wrote {output}: {len(result)} components, uniform weight {result.uniform_weight:.3g}"
    )


# ---------------------------------------------------------------------- compose
@app.command()
def compose(
    mixtures: Annotated[
        list[Path] | None,
        typer.Argument(
            help="Mixture files: A B, or one file together with --pose-a or --pose-b.",
            show_default=False,
        ),
    ] = None,
    out: Annotated[Path | None, out_option(_OUT_HELP)] = None,
    out_alias: OutAlias = None,
    pose_a: Annotated[
        str | None,
        typer.Option("--pose-a", help='Exactly known first pose "qw,qx,qy,qz,tx,ty,tz" (metres).'),
    ] = None,
    pose_b: Annotated[
        str | None,
        typer.Option("--pose-b", help='Exactly known second pose "qw,qx,qy,qz,tx,ty,tz" (metres).'),
    ] = None,
    split_tolerance: Annotated[
        float,
        typer.Option(
            "--split-tolerance",
            help="Split wide components whose lever-arm curvature exceeds this fraction of the "
            "translation spread (smaller = more accurate, more components).",
        ),
    ] = DEFAULT_SPLIT_TOLERANCE,
    fmt: Format = None,
) -> None:
    """Distribution of T_A ∘ T_B, e.g. T_cam_feat ∘ T_feat_obj = T_cam_obj.

    (q1,t1)∘(q2,t2) = (q1 q2, R(q1) t2 + t1); A and B are independent.
    """
    output = resolve_out(out, out_alias)
    paths = list(mixtures or [])
    if pose_a is not None and pose_b is not None:
        raise InputError("give at most one of --pose-a and --pose-b", field="--pose-a")
    n_needed = 2 if pose_a is None and pose_b is None else 1
    if len(paths) != n_needed:
        what = "two mixture files A B" if n_needed == 2 else "one mixture file with --pose-a/-b"
        raise InputError(f"expected {what}, got {len(paths)} file(s)", field="MIXTURES")
    _check_range("--split-tolerance", split_tolerance, 1e-6)
    out_fmt = _output_format(output, fmt)
    _check_output(output)
    exact_a = _parse_pose(pose_a, "--pose-a") if pose_a is not None else None
    exact_b = _parse_pose(pose_b, "--pose-b") if pose_b is not None else None
    loaded = [load_mixture(p) for p in paths]
    a = exact_a if exact_a is not None else loaded.pop(0)
    b = exact_b if exact_b is not None else loaded.pop(0)
    from ..mpg.composition import compose as compose_fn

    result = compose_fn(a, b, split_tolerance=split_tolerance)
    result.meta["operation"] = "compose"
    result.meta["inputs"] = [
        pose_a if exact_a is not None else str(paths[0]),
        pose_b if exact_b is not None else str(paths[-1]),
    ]
    save_mixture(result, output, format=out_fmt)
    typer.echo(
        f"wrote {output}: {len(result)} components, uniform weight {result.uniform_weight:.3g}"
    )


# ---------------------------------------------------------------------- sample
@app.command()
def sample(
    mixture: MixtureIn,
    n: Annotated[int, typer.Option("-n", "--number", help="Number of samples.")] = 1000,
    seed: Annotated[
        int, typer.Option("--seed", help="Seed of numpy.random.default_rng (deterministic).")
    ] = 0,
    out: Annotated[
        Path | None, out_option("Sample CSV to write (qw,qx,qy,qz,tx,ty,tz,component).")
    ] = None,
    out_alias: OutAlias = None,
) -> None:
    """Draw exact samples (shuffled); component -1 marks the uniform part."""
    output = resolve_out(out, out_alias)
    _check_range("-n", n, 1, 100_000_000)
    _check_range("--seed", seed, 0)
    _check_output(output)
    m = load_mixture(mixture)
    q, t, comp = m.sample(n, np.random.default_rng(seed))
    save_samples(output, q, t, comp)
    typer.echo(f"wrote {output}: {n} samples ({int(np.sum(comp < 0))} from the uniform part)")


# ---------------------------------------------------------------------- density
@app.command()
def density(
    mixture: MixtureIn,
    poses: Annotated[
        Path,
        typer.Option(
            "--poses",
            help="CSV with columns qw,qx,qy,qz,tx,ty,tz (others passed through).",
            show_default=False,
        ),
    ],
    out: Annotated[
        Path | None, out_option("CSV to write: the input columns plus density and log_density.")
    ] = None,
    out_alias: OutAlias = None,
) -> None:
    """Evaluate the density (w.r.t. dS dt, SO(3) volume π²) at given poses."""
    output = resolve_out(out, out_alias)
    _check_output(output)
    m = load_mixture(mixture)
    table = load_poses(poses)
    log_d = m.log_pdf(table.q, table.t) if len(table.rows) else np.zeros(0)
    save_density(output, table, np.exp(log_d), log_d)
    typer.echo(f"wrote {output}: {len(table.rows)} poses")


# ---------------------------------------------------------------------- reduce
@app.command("reduce")
def reduce_cmd(
    mixture: MixtureIn,
    out: Annotated[Path | None, out_option(_OUT_HELP)] = None,
    out_alias: OutAlias = None,
    prune_mass: PruneMass = 1e-3,
    merge_distance: MergeDistance = 0.5,
    merge_angle_deg: MergeAngle = 10.0,
    max_components: MaxComponents = 64,
    min_weight: MinWeight = 0.0,
    fmt: Format = None,
) -> None:
    """Prune, merge and cap a mixture; pruned weight moves onto the uniform component."""
    output = resolve_out(out, out_alias)
    settings = _reduce_settings(
        prune_mass, merge_distance, merge_angle_deg, max_components, min_weight
    )
    out_fmt = _output_format(output, fmt)
    _check_output(output)
    m = load_mixture(mixture)
    from ..mpg.reduction import reduce as reduce_fn

    result = reduce_fn(m, **settings)
    _print_reduction(result.meta["reduction"])
    save_mixture(result, output, format=out_fmt)
    typer.echo(f"wrote {output}")


# ---------------------------------------------------------------------- info
def _mode_pose(m: MPG) -> tuple[np.ndarray, np.ndarray, float] | None:
    """The component centre of highest mixture density: ``(q, t, log density)``."""
    if len(m) == 0:
        return None
    q, t = mean_poses(m)
    ld = m.log_pdf(q, t)
    k = int(np.argmax(ld))
    qk = q[k] if q[k, 0] >= 0 else -q[k]
    return qk, t[k], float(ld[k])


def _fmt_pose(q, t) -> str:
    return ",".join(f"{x:.5f}" for x in (*q, *t))


@app.command()
def info(
    mixture: MixtureIn,
    top: Annotated[
        int, typer.Option("--top", help="List at most this many components (heaviest).")
    ] = 10,
) -> None:
    """Print a short summary: weights, uniform part, mode pose, spreads per component."""
    _check_range("--top", top, 0)
    m = load_mixture(mixture)
    typer.echo(f"file: {mixture}")
    typer.echo(f"components: {len(m)}")
    box = m.box
    box_txt = "none" if box is None else (
        "[" + ", ".join(f"{x:.4g}" for x in box.lo) + "] .. ["
        + ", ".join(f"{x:.4g}" for x in box.hi) + "] m"
    )  # fmt: skip
    typer.echo(f"uniform weight: {m.uniform_weight:.6g} (box {box_txt})")
    if "log_evidence" in m.meta:
        typer.echo(f"log evidence (meta): {m.meta['log_evidence']}")
    mode = _mode_pose(m)
    if mode is not None:
        q, t, ld = mode
        typer.echo(f"mode pose qw,qx,qy,qz,tx,ty,tz: {_fmt_pose(q, t)} (log density {ld:.6g})")
    if len(m) == 0 or top == 0:
        return
    w = m.weights
    order = np.argsort(-w, kind="stable")[:top]
    lam_r = np.linalg.eigvalsh(m.cov[:, :3, :3])[:, -1]
    lam_t = np.linalg.eigvalsh(m.cov[:, 3:, 3:])[:, -1]
    rot_deg = np.degrees(2.0 * np.arctan(np.sqrt(np.maximum(lam_r, 0.0))))
    trans_mm = MM * np.sqrt(np.maximum(lam_t, 0.0))
    centres = mean_poses(m)[0]
    typer.echo(
        f"{'k':>4} {'weight':>10}  {'centre qw,qx,qy,qz,tx,ty,tz (m)':<62} {'rot sd*':>8} "
        f"{'trans sd':>9}"
    )
    for k in order:
        typer.echo(
            f"{k:>4} {w[k]:>10.4g}  {_fmt_pose(centres[k], m.mean[k, 3:]):<62} "
            f"{rot_deg[k]:>7.3g}° {trans_mm[k]:>7.3g}mm"
        )
    if len(m) > top:
        typer.echo(f"... {len(m) - top} more (use --top)")
    typer.echo(
        "* rot sd: 2·atan(sqrt(largest eigenvalue of Σ_rr)), from the Σ_rr parameter (not the "
        "covariance of the Gibbs vector); trans sd: sqrt(largest eigenvalue of Σ_tt)."
    )
