"""The typer application object shared by all command modules."""

from __future__ import annotations

import typer

app = typer.Typer(
    name="mpgpose",
    help=(
        "6-DOF object pose estimation with full uncertainty: Mixtures of Projected Gaussians "
        "(MPG) over poses, fused and composed in closed form. Poses map object to camera "
        "coordinates, quaternions are scalar-first (qw,qx,qy,qz), units are metres and radians."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)
