"""Typed errors of mpgpose.

Library code raises these; only the command-line interface turns them into one line on stderr
and exit code 2. Each error can name the file and the field that is wrong, so a user sees at
once what to fix.
"""

from __future__ import annotations


class MpgposeError(Exception):
    """Base class of every error mpgpose raises on purpose."""


class InputError(MpgposeError, ValueError):
    """Bad user input: a file, a field in it, or an argument that is not what was expected.

    Parameters
    ----------
    message
        What is wrong and what was expected.
    file
        Path of the offending file, if any.
    field
        Dotted / indexed path of the offending field inside the file or object,
        e.g. ``components[3].cov``.
    """

    def __init__(self, message: str, *, file: str | None = None, field: str | None = None):
        self.message = message
        self.file = None if file is None else str(file)
        self.field = field
        super().__init__(self.one_line())

    def one_line(self) -> str:
        parts = [p for p in (self.file, self.field) if p]
        return ": ".join([*parts, self.message])

    def with_file(self, file: str) -> InputError:
        """Return a copy of the same class that also names ``file`` (used by loaders that
        validate in memory): a :class:`ValidationError` stays one."""
        return type(self)(self.message, file=str(file), field=self.field)


class OutputError(InputError):
    """An output cannot be written (a file where a folder should be, no permission, full disk).

    Reported like bad input (one line naming the file, exit code 2): it is for the user to fix,
    and nothing half-written is left behind.
    """


class ValidationError(InputError):
    """A distribution's parameters violate their invariants (non-unit quaternion, non-PSD, ...)."""
