"""Reading a camera file (JSON or YAML) given on the command line as ``--camera``.

One entry of a BOP ``scene_camera.json`` (a mapping with a single ``"<im_id>": {...}`` entry) is
accepted as well as a bare mapping; the entry's key becomes the prefix of field names in errors.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import InputError


def read_camera_mapping(path: str | Path) -> tuple[dict, str]:
    """Parse ``path`` into ``(mapping, field_prefix)``.

    Raises :class:`InputError` naming the file when it is missing, not JSON/YAML or not a
    mapping. ``field_prefix`` is ``"<key>."`` when a one-entry ``scene_camera.json`` was
    unwrapped, else ``""``.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("camera file not found", file=str(path))
    text = path.read_text(encoding="utf-8", errors="replace")
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except Exception as exc:  # json.JSONDecodeError, yaml.YAMLError
        raise InputError(f"cannot parse: {exc}".splitlines()[0], file=str(path)) from None
    if not isinstance(data, dict):
        raise InputError("expected a mapping at top level", file=str(path))
    if "cam_K" not in data and "K1" not in data and len(data) == 1:
        ((key, val),) = data.items()
        if isinstance(val, dict):
            return val, f"{key}."
    return data, ""
