"""Reading a JSON file whose mistakes are reported as :class:`InputError` naming the file."""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import InputError


def read_json(path: str | Path, *, missing: str = "file not found"):
    """Parse ``path`` as JSON (UTF-8); any JSON value is returned.

    Raises :class:`InputError` with ``missing`` when the file does not exist and with the
    parser's message, line and column when it is not valid JSON.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(missing, file=str(path))
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise InputError(f"invalid JSON: {exc}", file=str(path)) from None
