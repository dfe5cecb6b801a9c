"""Cheap checks of image files before they are decoded: complete files, 16-bit depth.

OpenCV decodes a truncated JPEG into an image whose missing part is grey, and says so only in a
libjpeg warning on stderr; it reads an 8-bit depth PNG as depth values in 0..255. Both give a
confident wrong pose, so every image is checked here first, from its bytes alone (header and
last bytes, no decoding), and a bad one raises :class:`~mpgpose.errors.InputError` naming it.

* JPEG: starts with SOI ``FF D8`` and ends with EOI ``FF D9`` (trailing NUL padding allowed).
  Inside the entropy-coded data an ``FF`` byte is always followed by ``00`` or a restart
  marker, so a file cut anywhere before its end does not end in ``FF D9``.
* PNG: the signature, an ``IHDR`` chunk first and an ``IEND`` chunk last; for depth images the
  IHDR says 16 bits per sample, one grey channel (colour type 0), as BOP's depth PNGs are.
"""

from __future__ import annotations

import struct
from pathlib import Path

from ..errors import InputError

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_IEND = b"\x00\x00\x00\x00IEND\xae\x42\x60\x82"
JPEG_SOI, JPEG_EOI = b"\xff\xd8", b"\xff\xd9"
_TAIL = 64  # bytes read from the end of a file
_COLOR_TYPES = {0: "grey", 2: "RGB", 3: "palette", 4: "grey + alpha", 6: "RGBA"}


def _head_tail(path: Path) -> tuple[bytes, bytes]:
    try:
        with path.open("rb") as fh:
            head = fh.read(32)
            fh.seek(0, 2)
            size = fh.tell()
            fh.seek(max(0, size - _TAIL))
            tail = fh.read()
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", file=str(path)) from None
    return head, tail


def _png_header(head: bytes, path: Path) -> tuple[int, int, int, int]:
    """``(width, height, bit_depth, color_type)`` of a PNG from its first 26+ bytes."""
    if len(head) < 26 or head[12:16] != b"IHDR":
        raise InputError("not a PNG file (no IHDR chunk)", file=str(path))
    w, h, bits, ctype = struct.unpack(">IIBB", head[16:26])
    return w, h, bits, ctype


def check_image_file(path: str | Path, *, depth: bool = False) -> None:
    """Raise :class:`InputError` unless ``path`` is a complete image file (see module doc).

    Parameters
    ----------
    path
        An image file (``.png``, ``.jpg``/``.jpeg``; other types are only checked to exist).
    depth
        The file is a depth image: it must be a 16-bit single-channel PNG (``.npy`` and
        ``.tif`` files are checked when they are read).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("depth image not found" if depth else "image not found", file=str(path))
    head, tail = _head_tail(path)
    if head.startswith(PNG_SIGNATURE):
        _, _, bits, ctype = _png_header(head, path)
        if depth and (bits != 16 or ctype != 0):
            raise InputError(
                f"depth PNG is {bits}-bit {_COLOR_TYPES.get(ctype, f'type {ctype}')}; expected "
                f"16-bit grey (BOP depth: uint16, depth_mm = value * depth_scale)",
                file=str(path),
            )
        if not tail.endswith(PNG_IEND):
            raise InputError("truncated PNG (no IEND chunk at the end)", file=str(path))
        return
    if head.startswith(JPEG_SOI):
        if depth:
            raise InputError("depth image is a JPEG; expected a 16-bit grey PNG (BOP depth)",
                             file=str(path))  # fmt: skip
        if not tail.rstrip(b"\x00").endswith(JPEG_EOI):
            raise InputError("truncated JPEG (no end-of-image marker FF D9)", file=str(path))
        return
    suffix = path.suffix.lower()
    if suffix == ".png":
        raise InputError("not a PNG file (bad signature)", file=str(path))
    if suffix in (".jpg", ".jpeg"):
        raise InputError("not a JPEG file (bad signature)", file=str(path))
    if depth and suffix not in (".npy", ".tif", ".tiff"):
        raise InputError("expected a 16-bit grey PNG or a .npy depth image", file=str(path))
