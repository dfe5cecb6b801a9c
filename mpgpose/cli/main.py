"""Entry point of the ``mpgpose`` command.

User mistakes (:class:`mpgpose.errors.MpgposeError`) become one line on stderr and exit code 2,
never a traceback. Each command module registers its commands on the shared typer app when
imported; add new modules to ``_COMMAND_MODULES``.
"""

from __future__ import annotations

import importlib
import sys

import typer

from ..errors import MpgposeError
from ._app import app

# typer may vendor its own click; take the usage-error base class from what it raises.
_UsageError = typer.BadParameter.__mro__[1]

_COMMAND_MODULES = [
    "mpgpose.cli.engine_cmds",
    "mpgpose.cli.fit_approx_cmd",
    "mpgpose.cli.teach_cmd",
    "mpgpose.cli.synth_cmd",
    "mpgpose.cli.plot_cmd",
    "mpgpose.cli.evaluate_cmd",
    "mpgpose.cli.depth_cmd",
    "mpgpose.cli.estimate_cmd",
    "mpgpose.cli.export_bop_cmd",
    "mpgpose.cli.calibrate_cmd",
]

for _name in _COMMAND_MODULES:
    importlib.import_module(_name)


def main(argv: list[str] | None = None) -> None:
    """Run the CLI; user mistakes exit 2 with one line on stderr, never a traceback."""
    try:
        rv = app(args=argv, standalone_mode=False)
    except MpgposeError as exc:
        print(f"mpgpose: error: {exc}", file=sys.stderr)
        sys.exit(2)
    except _UsageError as exc:  # bad option values, unknown options, ...
        if type(exc).__name__ == "NoArgsIsHelpError":  # bare `mpgpose`: its help, as click does
            print(exc.format_message(), file=sys.stderr)
            sys.exit(2)
        where = exc.ctx.command_path if exc.ctx is not None else "mpgpose"
        msg = " ".join(exc.format_message().split())
        if msg:  # an empty message: bare `mpgpose`, whose help was just printed
            print(f"mpgpose: error: {msg} (see '{where} --help')", file=sys.stderr)
        sys.exit(2)
    except (KeyboardInterrupt, typer.Abort):
        print("mpgpose: interrupted", file=sys.stderr)
        sys.exit(130)
    sys.exit(rv if isinstance(rv, int) else 0)


if __name__ == "__main__":
    main()
