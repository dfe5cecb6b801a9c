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


def _version(value: bool) -> None:
    if value:
        from .. import __version__

        typer.echo(f"mpgpose {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", help="Print the version and exit.", callback=_version, is_eager=True
    ),
) -> None:
    """Keeps ``mpgpose`` a command group however many commands are registered."""
