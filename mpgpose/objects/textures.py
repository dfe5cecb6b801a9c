"""Procedural, seeded texture images: printed packaging, clutter patterns and backgrounds.

All functions draw with OpenCV's Hershey fonts and primitives, driven only by the
``numpy.random.Generator`` passed in, so the same seed gives the same pixels on every machine.
Images are RGB (H, W, 3) uint8, row 0 at the top.
"""

from __future__ import annotations

import cv2
import numpy as np

_FONTS = [
    cv2.FONT_HERSHEY_SIMPLEX,
    cv2.FONT_HERSHEY_DUPLEX,
    cv2.FONT_HERSHEY_COMPLEX,
    cv2.FONT_HERSHEY_TRIPLEX,
    cv2.FONT_HERSHEY_PLAIN,
]
_WORDS = (
    "SEA SALT FINE IODIZED NATURAL MINERAL KOCHSALZ SEL DE MER 500g NET WT IODE FLUOR "
    "PURE CRYSTAL OCEAN HARVEST QUALITY SINCE 1897 KEEP DRY BEST BEFORE LOT ORIGIN ATLANTIC "
    "VALLEY FARM GOURMET KITCHEN CLASSIC TABLE GRAIN FLAKES ROCK PINK ALPINE"
).split()


def rand_color(rng: np.random.Generator, lo: int = 0, hi: int = 256) -> tuple[int, int, int]:
    """A random RGB colour with channels in [lo, hi)."""
    c = rng.integers(lo, hi, size=3)
    return int(c[0]), int(c[1]), int(c[2])


def value_noise(h: int, w: int, rng: np.random.Generator, cell: int = 16) -> np.ndarray:
    """(h, w) float32 smooth noise in [0, 1]: a random grid of ``cell`` px, bicubic upsampled."""
    gh, gw = h // cell + 3, w // cell + 3
    g = rng.random((gh, gw)).astype(np.float32)
    up = cv2.resize(g, (gw * cell, gh * cell), interpolation=cv2.INTER_CUBIC)
    return np.clip(up[cell : cell + h, cell : cell + w], 0.0, 1.0)


def draw_text(
    img: np.ndarray,
    text: str,
    org: tuple[int, int],
    height_px: float,
    color: tuple[int, int, int],
    rng: np.random.Generator | None = None,
    font: int | None = None,
    thickness: int | None = None,
) -> None:
    """Draw ``text`` with its baseline-left corner at ``org``, ``height_px`` tall (in place)."""
    if font is None:
        font = _FONTS[int(rng.integers(len(_FONTS)))] if rng is not None else _FONTS[0]
    (_, th), _ = cv2.getTextSize(text, font, 1.0, 1)
    scale = height_px / max(th, 1)
    if thickness is None:
        thickness = max(1, int(round(scale * 1.6)))
    cv2.putText(img, text, org, font, scale, color, thickness, cv2.LINE_AA)


def clutter(img: np.ndarray, rng: np.random.Generator, n: int, size: tuple[int, int]) -> None:
    """Draw ``n`` random circles, rectangles, polygons, lines and glyphs (in place)."""
    h, w = img.shape[:2]
    for _ in range(n):
        kind = int(rng.integers(6))
        col = rand_color(rng)
        cx, cy = int(rng.integers(w)), int(rng.integers(h))
        s = int(rng.integers(size[0], size[1] + 1))
        thick = -1 if rng.random() < 0.6 else int(rng.integers(1, 4))
        if kind == 0:
            cv2.circle(img, (cx, cy), max(s // 2, 1), col, thick, cv2.LINE_AA)
        elif kind == 1:
            cv2.rectangle(img, (cx - s // 2, cy - s // 3), (cx + s // 2, cy + s // 3), col, thick)
        elif kind == 2:
            k = int(rng.integers(3, 7))
            ang = rng.random() * 2 * np.pi + np.arange(k) * 2 * np.pi / k
            rad = s / 2 * (0.5 + 0.5 * rng.random(k))
            pts = np.stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)], 1).astype(np.int32)
            if thick < 0:
                cv2.fillPoly(img, [pts], col, cv2.LINE_AA)
            else:
                cv2.polylines(img, [pts], True, col, thick, cv2.LINE_AA)
        elif kind == 3:
            a = rng.random() * np.pi
            dx, dy = int(s * np.cos(a)), int(s * np.sin(a))
            cv2.line(img, (cx - dx, cy - dy), (cx + dx, cy + dy), col, int(rng.integers(1, 4)))
        elif kind == 4:
            ch = chr(int(rng.integers(33, 91)))
            draw_text(img, ch, (cx, cy), s * 0.8, col, rng)
        else:
            cv2.ellipse(
                img, (cx, cy), (max(s // 2, 1), max(s // 4, 1)), float(rng.random() * 180), 0,
                360, col, thick, cv2.LINE_AA,
            )  # fmt: skip


def barcode(img: np.ndarray, rng: np.random.Generator, x0: int, y0: int, w: int, h: int) -> None:
    """Draw a random barcode (black bars on white) in the box (x0, y0, w, h) (in place)."""
    cv2.rectangle(img, (x0, y0), (x0 + w, y0 + h), (255, 255, 255), -1)
    x = x0 + 4
    while x < x0 + w - 6:
        bw = int(rng.integers(1, 5))
        if rng.random() < 0.55:
            cv2.rectangle(img, (x, y0 + 3), (x + bw - 1, y0 + h - 12), (0, 0, 0), -1)
        x += bw
    digits = "".join(str(int(d)) for d in rng.integers(0, 10, 12))
    draw_text(img, digits, (x0 + 4, y0 + h - 2), 8, (0, 0, 0), font=cv2.FONT_HERSHEY_PLAIN)


def logo(img: np.ndarray, rng: np.random.Generator, cx: int, cy: int, r: int) -> None:
    """Draw a random emblem: rings, a star and rays around (cx, cy) with radius r (in place)."""
    c1, c2, c3 = rand_color(rng), rand_color(rng), rand_color(rng)
    cv2.circle(img, (cx, cy), r, c1, -1, cv2.LINE_AA)
    cv2.circle(img, (cx, cy), int(r * 0.8), c2, max(2, r // 10), cv2.LINE_AA)
    k = int(rng.integers(5, 9))
    ang = np.arange(2 * k) * np.pi / k + rng.random()
    rad = np.where(np.arange(2 * k) % 2 == 0, 0.65 * r, 0.3 * r)
    pts = np.stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)], 1).astype(np.int32)
    cv2.fillPoly(img, [pts], c3, cv2.LINE_AA)
    for a in np.linspace(0, 2 * np.pi, int(rng.integers(8, 16)), endpoint=False):
        p0 = (int(cx + 0.85 * r * np.cos(a)), int(cy + 0.85 * r * np.sin(a)))
        p1 = (int(cx + 0.97 * r * np.cos(a)), int(cy + 0.97 * r * np.sin(a)))
        cv2.line(img, p0, p1, c3, 2, cv2.LINE_AA)


def packaging_face(w: int, h: int, rng: np.random.Generator, title: str) -> np.ndarray:
    """A printed-carton face of w x h px: tinted noise, title, words, logo, barcode, clutter."""
    base = np.array(rand_color(rng, 120, 256), np.float32)
    tint = np.array(rand_color(rng, 0, 160), np.float32)
    n = value_noise(h, w, rng, cell=max(8, min(w, h) // 8))[..., None]
    img = (base * (1 - 0.45 * n) + tint * 0.45 * n).astype(np.uint8)
    clutter(img, rng, n=int(w * h / 900), size=(6, max(8, min(w, h) // 6)))
    # a band with the title
    by = int(rng.integers(h // 10, h // 3))
    bh = max(24, h // 7)
    cv2.rectangle(img, (0, by), (w, by + bh), rand_color(rng, 0, 120), -1)
    draw_text(img, title, (6, by + int(bh * 0.8)), bh * 0.6, rand_color(rng, 180, 256), rng)
    y = by + bh + 20
    while y < h - 20:
        words = " ".join(rng.choice(_WORDS, size=int(rng.integers(1, 4))))
        draw_text(img, words, (int(rng.integers(2, max(3, w // 4))), y),
                  float(rng.integers(9, 22)), rand_color(rng, 0, 110), rng)  # fmt: skip
        y += int(rng.integers(18, 40))
    logo(img, rng, int(rng.integers(w // 4, 3 * w // 4 + 1)), int(rng.integers(h // 5, h // 2)),
         max(10, min(w, h) // 5))  # fmt: skip
    if h > 200 and w > 120:
        bw, bh2 = min(w - 10, 130), 48
        barcode(img, rng, int(rng.integers(4, w - bw - 3)), h - bh2 - 6, bw, bh2)
    return img


def background(h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    """A cluttered, textured background (wood-like noise + shapes + words), RGB uint8."""
    n1 = value_noise(h, w, rng, cell=int(rng.integers(24, 80)))
    n2 = value_noise(h, w, rng, cell=int(rng.integers(4, 12)))
    c1 = np.array(rand_color(rng, 40, 220), np.float32)
    c2 = np.array(rand_color(rng, 40, 220), np.float32)
    mix = (0.7 * n1 + 0.3 * n2)[..., None]
    img = (c1 * (1 - mix) + c2 * mix).astype(np.uint8)
    clutter(img, rng, n=int(h * w / 2500), size=(8, max(10, min(h, w) // 8)))
    for _ in range(int(h * w / 40000) + 1):
        words = " ".join(rng.choice(_WORDS, size=int(rng.integers(1, 3))))
        draw_text(img, words, (int(rng.integers(0, w)), int(rng.integers(0, h))),
                  float(rng.integers(10, 40)), rand_color(rng), rng)  # fmt: skip
    return img
