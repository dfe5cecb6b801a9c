"""Atomic file writing: write to a temporary file beside the target, then rename.

A reader (or a crashed run) therefore never sees a half-written output file. An
:class:`OSError` while writing (full disk, no permission) becomes an
:class:`~mpgpose.errors.OutputError` naming the target, after the temporary file is removed.
:func:`check_output_folder` finds an unwritable output folder before any work is done.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from ..errors import OutputError


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it onto ``path`` on success.

    On an exception the temporary file is removed and ``path`` is left untouched.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise output_error(exc, path) from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp creates 0600 files; give the output the permissions a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)
        os.replace(tmp_path, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        if isinstance(exc, OSError):
            raise output_error(exc, path) from None
        raise


def output_error(exc: OSError, path: str | os.PathLike) -> OutputError:
    """The :class:`OutputError` of ``exc`` raised while writing ``path``."""
    return OutputError(f"cannot write: {exc.strerror or exc}", file=str(path))


def check_output_folder(path: str | os.PathLike, option: str = "--out") -> None:
    """Raise :class:`OutputError` unless ``path`` is, or can be created as, a writable folder.

    The nearest existing ancestor must be a folder in which a file can be created: this is
    probed with a temporary file, removed at once (``os.access`` says yes to root on a
    read-only mount's folders and to any folder for root). Nothing else is created.
    """
    path = Path(path)
    probe = path
    while not probe.exists():
        if probe.is_symlink():
            raise OutputError("is a broken symbolic link", file=str(probe), field=option)
        probe = probe.parent
    if not probe.is_dir():
        what = "is a file" if probe == path else f"is under a file ({probe})"
        raise OutputError(f"output folder {what}", file=str(path), field=option)
    try:
        fd, tmp = tempfile.mkstemp(prefix=".mpgpose-probe-", dir=probe)
    except OSError as exc:
        where = "" if probe == path else f" (its nearest existing folder {probe})"
        raise OutputError(f"output folder cannot be written{where}: {exc.strerror or exc}",
                          file=str(path), field=option) from None  # fmt: skip
    os.close(fd)
    os.unlink(tmp)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
