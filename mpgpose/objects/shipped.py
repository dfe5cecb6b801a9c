"""Generators of the two objects shipped in ``models/``: a printed salt box and a symmetric can.

Both are built from exact geometry with a procedural texture atlas (see
:mod:`mpgpose.objects.textures`), seeded, so ``scripts/make_models.py`` rewrites the same bytes.

* **salt box** (obj 1): cuboid 70 x 40 x 130 mm (x, y, z), centred at the origin, every face
  printed differently (title, words, logo, barcode, clutter): rich in SIFT features, no symmetry
  of appearance.
* **can** (obj 2): cylinder radius 33 mm, height 115 mm, axis z, centred. Its label repeats three
  times around the axis and the caps are plain metal, so it has few distinct features and a
  3-fold discrete symmetry (rotations by 120 and 240 degrees about z).
"""

from __future__ import annotations

import cv2
import numpy as np

from .mesh import TexturedMesh
from .textures import draw_text, logo, rand_color, value_noise

PX_PER_MM = 4.0
GUTTER = 8  # texels of padding around each atlas region (keeps mip levels from bleeding)


def _pad(img: np.ndarray, g: int = GUTTER) -> np.ndarray:
    return cv2.copyMakeBorder(img, g, g, g, g, cv2.BORDER_REPLICATE)


def make_salt_box(
    rng: np.random.Generator, size_mm: tuple[float, float, float] = (70.0, 40.0, 130.0)
) -> TexturedMesh:
    """Build the salt box: a textured cuboid in metres, centred, edges along the object axes.

    Parameters
    ----------
    rng
        Seeded generator driving the printed texture.
    size_mm
        Extents along x, y, z in millimetres.
    """
    sx, sy, sz = (float(s) for s in size_mm)
    half = np.array([sx, sy, sz]) / 2.0
    # (outward normal, up direction) per face; right = up x n so that right x up = n
    faces_def = [
        ("+x", (1, 0, 0), (0, 0, 1)),
        ("+y", (0, 1, 0), (0, 0, 1)),
        ("-x", (-1, 0, 0), (0, 0, 1)),
        ("-y", (0, -1, 0), (0, 0, 1)),
        ("+z", (0, 0, 1), (0, 1, 0)),
        ("-z", (0, 0, -1), (0, -1, 0)),
    ]
    titles = {"+x": "SALT", "+y": "SEA SALT", "-x": "IODIZED", "-y": "Meersalz",
              "+z": "OPEN", "-z": "LOT 42"}  # fmt: skip
    tiles = []
    geo = []
    for key, n, up in faces_def:
        n, up = np.array(n, float), np.array(up, float)
        right = np.cross(up, n)
        w_mm = float(np.abs(right) @ (2 * half))
        h_mm = float(np.abs(up) @ (2 * half))
        w_px, h_px = int(round(w_mm * PX_PER_MM)), int(round(h_mm * PX_PER_MM))
        from .textures import packaging_face

        tiles.append(_pad(packaging_face(w_px, h_px, rng, titles[key])))
        geo.append((n * half, right * w_mm / 2, up * h_mm / 2))
    # atlas: first four (side) tiles in a row, the two caps in a second row
    row1 = tiles[:4]
    row2 = tiles[4:]
    W = sum(t.shape[1] for t in row1)
    H = max(t.shape[0] for t in row1) + max(t.shape[0] for t in row2)
    atlas = np.zeros((H, W, 3), np.uint8)
    offsets = []
    x = 0
    for t in row1:
        atlas[: t.shape[0], x : x + t.shape[1]] = t
        offsets.append((x, 0))
        x += t.shape[1]
    x, y0 = 0, max(t.shape[0] for t in row1)
    for t in row2:
        atlas[y0 : y0 + t.shape[0], x : x + t.shape[1]] = t
        offsets.append((x, y0))
        x += t.shape[1]
    verts, uvs, tris = [], [], []
    for k, ((c, r, u), t, (ox, oy)) in enumerate(zip(geo, tiles, offsets, strict=True)):
        c_mm = c
        corners = [c_mm - r - u, c_mm + r - u, c_mm + r + u, c_mm - r + u]  # BL, BR, TR, TL
        h_t, w_t = t.shape[:2]
        x0, x1 = ox + GUTTER, ox + w_t - GUTTER
        y_top, y_bot = oy + GUTTER, oy + h_t - GUTTER
        tex = [(x0, y_bot), (x1, y_bot), (x1, y_top), (x0, y_top)]
        for p, (tx, ty) in zip(corners, tex, strict=True):
            verts.append(p / 1000.0)
            uvs.append((tx / W, 1.0 - ty / H))
        b = 4 * k
        tris += [(b, b + 1, b + 2), (b, b + 2, b + 3)]
    return TexturedMesh(
        vertices=np.array(verts), faces=np.array(tris), uv=np.array(uvs), texture=atlas,
        name="saltbox",
    )  # fmt: skip


def _can_label_tile(w: int, h: int, rng: np.random.Generator) -> np.ndarray:
    """One repeat of the can label: red with a white wave band, one word and an emblem."""
    img = np.zeros((h, w, 3), np.uint8)
    img[:] = (190, 25, 30)
    n = value_noise(h, w, rng, cell=40)[..., None]
    img = np.clip(img * (0.9 + 0.2 * n), 0, 255).astype(np.uint8)
    xs = np.arange(w)
    ys = (h * 0.62 + 0.06 * h * np.sin(2 * np.pi * xs / w)).astype(np.int32)
    pts = np.concatenate([np.stack([xs, ys], 1), np.stack([xs[::-1], ys[::-1] + h // 14], 1)])
    cv2.fillPoly(img, [pts.astype(np.int32)], (245, 245, 240), cv2.LINE_AA)
    draw_text(img, "FIZZ", (w // 8, int(h * 0.42)), h * 0.13, (250, 240, 220),
              font=cv2.FONT_HERSHEY_TRIPLEX)  # fmt: skip
    logo(img, rng, w // 2, int(h * 0.82), max(8, h // 16))
    return img


def make_symmetric_can(
    rng: np.random.Generator,
    radius_mm: float = 33.0,
    height_mm: float = 115.0,
    repeats: int = 3,
    segments: int = 96,
) -> tuple[TexturedMesh, list[np.ndarray]]:
    """Build the can: a cylinder about z whose label repeats ``repeats`` times.

    Returns
    -------
    mesh
        The textured mesh in metres (side with a seam of duplicated vertices, flat caps).
    symmetries
        ``repeats - 1`` 4x4 transforms ``T_obj_obj`` (translation in metres) that leave the
        appearance unchanged: rotations by ``360 k / repeats`` degrees about z. Identity excluded,
        as in BOP's ``symmetries_discrete``.
    """
    if segments % repeats:
        raise ValueError("segments must be a multiple of repeats")
    r, hh = radius_mm / 1000.0, height_mm / 2000.0
    circ = 2 * np.pi * radius_mm
    tile_w = int(round(circ / repeats * PX_PER_MM))
    tile_h = int(round(height_mm * PX_PER_MM))
    tile = _can_label_tile(tile_w, tile_h, rng)
    side = np.concatenate([tile] * repeats, axis=1)
    side = cv2.copyMakeBorder(side, GUTTER, GUTTER, 0, 0, cv2.BORDER_REPLICATE)
    side = np.concatenate([side[:, -GUTTER:], side, side[:, :GUTTER]], axis=1)  # wrap gutter
    cap_h = 32
    cap = np.zeros((cap_h, side.shape[1], 3), np.uint8)
    cap[:] = rand_color(np.random.default_rng(7), 150, 200)
    atlas = np.concatenate([side, cap], axis=0)
    H, W = atlas.shape[:2]
    ang = np.arange(segments + 1) * 2 * np.pi / segments
    u = (GUTTER + ang / (2 * np.pi) * (W - 2 * GUTTER)) / W
    v_bot = 1.0 - (GUTTER + tile_h) / H
    v_top = 1.0 - GUTTER / H
    x, y = r * np.cos(ang), r * np.sin(ang)
    bot = np.stack([x, y, np.full_like(x, -hh)], 1)
    top = np.stack([x, y, np.full_like(x, hh)], 1)
    verts = [bot, top]
    uvs = [np.stack([u, np.full_like(u, v_bot)], 1), np.stack([u, np.full_like(u, v_top)], 1)]
    m = segments + 1
    i = np.arange(segments)
    tris = [np.stack([i, i + 1, m + i + 1], 1), np.stack([i, m + i + 1, m + i], 1)]
    # caps: centre + ring, all mapped to the plain cap strip
    cap_uv = ((W / 2) / W, (cap_h / 2) / H)
    base = 2 * m
    for z, sign in ((hh, 1), (-hh, -1)):
        ring = np.stack([x[:-1], y[:-1], np.full(segments, z)], 1)
        verts += [np.array([[0.0, 0.0, z]]), ring]
        uvs += [np.array([cap_uv]), np.tile(cap_uv, (segments, 1))]
        c = base
        j = np.arange(segments)
        a, b = c + 1 + j, c + 1 + (j + 1) % segments
        tris.append(
            np.stack([np.full(segments, c), a, b] if sign > 0 else [np.full(segments, c), b, a], 1)
        )
        base += 1 + segments
    mesh = TexturedMesh(
        vertices=np.concatenate(verts), faces=np.concatenate(tris), uv=np.concatenate(uvs),
        texture=atlas, name="can",
    )  # fmt: skip
    syms = []
    for k in range(1, repeats):
        a = 2 * np.pi * k / repeats
        T = np.eye(4)
        T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
        syms.append(T)
    return mesh, syms
