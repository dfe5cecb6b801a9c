"""The typer application object shared by all command modules."""

# No "from __future__ import annotations": typer would eval every option's string annotation
# twice per command at each start (0.1 s CPU for all commands); evaluated once at import here.
import re
from typing import Annotated

import typer
from typer.core import TyperGroup

# The first sentence: up to a full stop before a capital letter or the end (not "e.g.", "w.r.t.").
_SENTENCE_END = re.compile(r"(?<!e\.g)(?<!i\.e)(?<!w\.r\.t)\.(?=\s+[A-Z]|\s*$)")


def first_sentence(text: str) -> str:
    """The first sentence of a help text's first paragraph, on one line (``""`` for none)."""
    para = " ".join(text.strip().split("\n\n")[0].split())
    m = _SENTENCE_END.search(para)
    return para if m is None else para[: m.end()]


class _Group(TyperGroup):
    """The command group; its command list shows each command's first sentence, wrapped.

    click cuts the list's descriptions at the terminal width with "..." (and at the first word
    ending in a full stop, such as "e.g."); here they wrap instead.
    """

    def format_commands(self, ctx, formatter) -> None:
        rows = []
        for name in self.list_commands(ctx):
            cmd = self.get_command(ctx, name)
            if cmd is not None and not cmd.hidden:
                rows.append((name, cmd.short_help or first_sentence(cmd.help or "")))
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


app = typer.Typer(
    cls=_Group,
    name="mpgpose",
    help=(
        "6-DOF object pose estimation with full uncertainty: Mixtures of Projected Gaussians "
        "(MPG) over poses, fused and composed in closed form. Poses map object to camera "
        "coordinates, quaternions are scalar-first (qw,qx,qy,qz), units are metres and radians."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # Plain click help instead of rich panels: rich squeezes the descriptions into a narrow
    # column and cuts defaults with "…" at 80 columns; click wraps every line to the terminal
    # width (at most 100) and never truncates.
    rich_markup_mode=None,
    context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100},
)


def _version(value: bool) -> None:
    if value:
        from .. import __version__

        typer.echo(f"mpgpose {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option(
            "--version", help="Print the version and exit.", callback=_version, is_eager=True
        ),
    ] = False,
) -> None:
    """Keeps ``mpgpose`` a command group however many commands are registered."""
