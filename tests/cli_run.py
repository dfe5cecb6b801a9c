"""Run the ``mpgpose`` command line inside the test process and capture what it prints."""

from __future__ import annotations

import pytest

from mpgpose.cli.main import main


def cli(capfd, *args) -> tuple[int, str, str]:
    """``(exit code, stdout, stderr)`` of ``mpgpose ARGS`` run in this process."""
    capfd.readouterr()
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    out, err = capfd.readouterr()
    return e.value.code, out, err
