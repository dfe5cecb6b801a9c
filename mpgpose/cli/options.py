"""Option pieces shared by the ``mpgpose`` commands: one output convention, choices as enums.

The convention (issue 13): every command names its output ``-o/--out`` (a file or a folder,
whatever the command writes); options are declared as ``typing.Annotated[..., typer.Option(...)]``
as typer recommends; a choice is an :class:`enum.Enum` subclass, so ``--help`` lists the values and
a wrong value is typer's usage error (exit 2) before the command runs.

How to use it in a command module
---------------------------------
A command whose output is already ``--out`` needs only the new short name::

    from .options import out_option

    def depth_cmd(
        out: Annotated[Path, out_option("Output folder: depth/, depth_sd/, ...")],
        ...

A command that had another spelling (``--output``, a positional ``OUT``) keeps it as a hidden
alias: declare both as optional and merge them with :func:`resolve_out`, which also enforces
"required" (one InputError line, exit 2) and rejects two different values::

    from .options import OutAlias, out_option, resolve_out

    def fuse(
        out: Annotated[Path | None, out_option("Output mixture file (.json/.csv).")] = None,
        out_alias: OutAlias = None,  # the old -o/--output spelling, hidden from --help
        ...
    ) -> None:
        out = resolve_out(out, out_alias)

Leave ``from __future__ import annotations`` out of a command module: with it every
``Annotated[...]`` is a string that typer evaluates twice per command at each start (about
0.1 s CPU over all commands); quote only the names imported under ``TYPE_CHECKING``.

Choices: annotate with the enum, default a member, and pass ``.value`` on to the library::

    source: Annotated[DepthSource, typer.Option("--source", help="...")] = DepthSource.auto
    ... RunOptions(source=source.value)
"""

from __future__ import annotations

import enum
from pathlib import Path
from typing import Annotated, Any

import typer

from ..errors import InputError

OUT_NAMES = ("-o", "--out")


def out_option(help: str, *, metavar: str | None = None, **kwargs: Any) -> Any:
    """The ``-o/--out`` option of a command, with its own help text (what is written there).

    Parameters
    ----------
    help : str
        What the command writes at ``--out`` (file or folder, format); shown by ``--help``.
    metavar : str, optional
        The value's name in ``--help`` (e.g. ``DIR``, ``FILE``); default typer's (``PATH``).
    **kwargs
        Passed on to :func:`typer.Option` (e.g. ``show_default``).
    """
    kwargs.setdefault("show_default", False)
    return typer.Option(*OUT_NAMES, help=help, metavar=metavar, **kwargs)


def out_alias_option(*names: str) -> Any:
    """A hidden option holding an old spelling of ``-o/--out`` (default ``--output``)."""
    return typer.Option(
        *(names or ("--output",)),
        hidden=True,
        show_default=False,
        help="Old spelling of -o/--out, kept so existing command lines keep working.",
    )


# The common case: a command that spelled its output "--output" (fuse, compose, reduce, ...).
OutAlias = Annotated[Path | None, out_alias_option("--output")]


def resolve_out(
    out: Path | None,
    alias: Path | None,
    *,
    alias_name: str = "--output",
    required: bool = True,
) -> Path | None:
    """The output path given as ``-o/--out`` or by its old spelling ``alias_name``.

    Parameters
    ----------
    out, alias : Path or None
        The values of ``-o/--out`` and of the hidden old spelling.
    alias_name : str
        The old spelling, named in the error when both are given and differ.
    required : bool
        Neither given: an :class:`~mpgpose.errors.InputError` (exit 2) if True, else ``None``.

    Raises
    ------
    InputError
        Both given with different values, or neither given while ``required``.
    """
    if out is not None and alias is not None and Path(out) != Path(alias):
        raise InputError(
            f"given twice, as --out {out} and as {alias_name} {alias}: give one", field="--out"
        )
    chosen = out if out is not None else alias
    if chosen is None and required:
        raise InputError("missing: give the output with -o/--out", field="--out")
    return chosen


class MixtureFormat(enum.StrEnum):
    """File format of a written mixture (see docs/file-formats.md)."""

    json = "json"
    csv = "csv"


class DepthSource(enum.StrEnum):
    """Where ``estimate`` takes depth from: depth PNGs, stereo matching, or whichever exists."""

    rgbd = "rgbd"
    stereo = "stereo"
    auto = "auto"


class PoseKind(enum.StrEnum):
    """What a plotted pose set is: object poses or feature poses (pole colour of the flags)."""

    object = "object"
    feature = "feature"


class ImageFormat(enum.StrEnum):
    """File format of written colour images."""

    png = "png"
    jpg = "jpg"


def enum_value(value: enum.Enum | str | None) -> str | None:
    """The plain value of an enum member (``None`` and plain strings pass through)."""
    return value.value if isinstance(value, enum.Enum) else value
