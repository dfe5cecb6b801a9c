"""Reading a camera file (JSON or YAML) given on the command line as ``--camera``.

One entry of a BOP ``scene_camera.json`` (a mapping with a single ``"<im_id>": {...}`` entry) is
accepted as well as a bare mapping; the entry's key becomes the prefix of field names in errors.
A ``scene_camera.json`` of several entries is refused with a message saying so (which entry
would be meant is not for mpgpose to guess).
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
    if any(k in data for k in CAMERA_KEYS):
        return data, ""
    entries = [k for k, v in data.items() if isinstance(v, dict)]
    if len(data) == 1 and entries:
        ((key, val),) = data.items()
        return val, f"{key}."
    if len(entries) > 1:
        raise InputError(
            f"holds {len(entries)} camera entries (a scene_camera.json?); a single frame needs "
            f"one camera: cam_K or fx, fy, cx, cy at top level, or a one-entry scene_camera.json "
            f"(or give the scene folder as DATASET)",
            file=str(path),
        )
    return data, ""


# keys that make a mapping itself a camera (else it may be a scene_camera.json of entries)
CAMERA_KEYS = ("cam_K", "fx", "K1")
