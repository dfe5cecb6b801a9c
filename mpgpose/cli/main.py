"""Entry point of the ``mpgpose`` command.

User mistakes (:class:`mpgpose.errors.MpgposeError`) become one line on stderr and exit code 2,
never a traceback. Each command module registers its commands on the shared typer app when
imported; add new modules to ``_COMMAND_MODULES``.
"""

from __future__ import annotations

import importlib
import sys

from ..errors import MpgposeError
from ._app import app

_COMMAND_MODULES = [
    "mpgpose.cli.engine_cmds",
    "mpgpose.cli.fit_approx_cmd",
    "mpgpose.cli.teach_cmd",
    "mpgpose.cli.synth_cmd",
]

for _name in _COMMAND_MODULES:
    importlib.import_module(_name)


def main() -> None:
    try:
        app()
    except MpgposeError as exc:
        print(f"mpgpose: error: {exc}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("mpgpose: interrupted", file=sys.stderr)
        sys.exit(130)


if __name__ == "__main__":
    main()
