"""Real photographs as dish and background material.

Every image comes from the CC0/public-domain photographs that scikit-image ships
inside its wheel (`skimage.data`: coffee, coins, grass, gravel, brick, astronaut,
chelsea, rocket, camera); nothing is fetched at run time. scikit-image is a
development dependency only (`pip install -e '.[dev]'`).

Colours are changed only by per-channel reflectance (a multiply), so texture,
shading and sensor grain stay the photograph's own.
"""

from __future__ import annotations

from functools import cache

import cv2
import numpy as np


def _skdata() -> object:
    try:
        import skimage.data as data
    except ImportError as e:  # pragma: no cover - the dev extra installs it
        raise SystemExit(
            "photorig needs scikit-image's bundled photographs: pip install -e '.[dev]'"
        ) from e
    return data


@cache
def photo(name: str) -> np.ndarray:
    """A bundled photograph as BGR uint8 (grey ones are replicated to 3 channels)."""
    im = getattr(_skdata(), name)()
    if im.ndim == 2:
        im = np.repeat(im[..., None], 3, axis=2)
    return np.ascontiguousarray(im[..., :3][..., ::-1])


def _tint(img: np.ndarray, rgb: tuple[float, float, float], gain: float = 1.0) -> np.ndarray:
    m = np.array(rgb[::-1], np.float32) * gain
    return np.clip(img.astype(np.float32) * m, 0, 255).astype(np.uint8)


def _disc_crop(img: np.ndarray, cx: float, cy: float, r: float, out: int) -> np.ndarray:
    """A square crop of side 2r around (cx, cy), resized to out x out."""
    x0, y0 = int(round(cx - r)), int(round(cy - r))
    side = int(round(2 * r))
    crop = img[max(0, y0) : y0 + side, max(0, x0) : x0 + side]
    return cv2.resize(crop, (out, out), interpolation=cv2.INTER_AREA)


def _patch(img: np.ndarray, x0: int, y0: int, side: int, out: int) -> np.ndarray:
    return cv2.resize(img[y0 : y0 + side, x0 : x0 + side], (out, out), interpolation=cv2.INTER_AREA)


# Dishes: (what it is, how it is made from the photographs)
DISHES = ("cup", "red", "dark-red", "brass", "wood", "gravel")


def dish_texture(kind: str, size: int) -> np.ndarray:
    """Top view of a dish, size x size BGR; the dish is the inscribed disc."""
    coffee = photo("coffee")
    if kind == "cup":  # the cup seen from above: white rim, crema
        return _disc_crop(coffee, 292, 118, 112, size)
    if kind == "red":  # the glazed red saucer, saturated
        return _patch(coffee, 60, 250, 90, size)
    if kind == "dark-red":  # the same glaze in shadow: the dark red cup
        return _tint(_patch(coffee, 60, 250, 90, size), (1, 1, 1), 0.4)
    if kind == "brass":  # a coin, tinted brass: metallic, with its own highlights
        coins = photo("coins")
        return _tint(_disc_crop(coins, 48, 53, 34, size), (1.15, 0.9, 0.5))
    if kind == "wood":  # the table's wood grain: a textured dish
        return _patch(coffee, 440, 0, 130, size)
    if kind == "gravel":  # stoneware: strong fine texture, grey
        return _tint(_patch(photo("gravel"), 100, 100, 220, size), (0.95, 0.9, 0.85))
    raise ValueError(f"unknown photo dish {kind!r}; choose from {', '.join(DISHES)}")


BACKGROUNDS = ("felt", "black", "rack", "clutter")


def background(kind: str, width: int, height: int, rng: np.random.Generator) -> np.ndarray:
    """The platform seen from above, BGR, with the guide's two rails along the top and
    bottom (bright metal, or black for `black`)."""
    if kind == "felt":  # green felt: the grass photograph, softened and tinted
        g = cv2.GaussianBlur(photo("grass"), (0, 0), 1.2)
        bg = _tint(cv2.resize(g, (width, height)), (0.35, 0.75, 0.35), 0.9)
    elif kind == "black":
        bg = _tint(cv2.resize(photo("brick"), (width, height)), (1, 1, 1), 0.12)
    elif kind == "rack":  # dark gravel under a metal rack of bars
        bg = _tint(cv2.resize(photo("gravel"), (width, height)), (1, 1, 1), 0.35)
        metal = cv2.resize(photo("coins"), (width, height))
        step = max(8, width // 14)
        bar = max(2, width // 120)
        m = np.zeros((height, width), bool)
        for x in range(step // 2, width, step):
            m[:, x : x + bar] = True
        for y in range(step // 2, height, step):
            m[y : y + bar, :] = True
        bg[m] = np.clip(metal[m].astype(np.int32) + 60, 0, 255).astype(np.uint8)
    elif kind == "clutter":  # the wooden table with photo prints on it, white borders
        bg = cv2.resize(_patch(photo("coffee"), 400, 0, 200, 200), (width, height))
        for name in ("astronaut", "chelsea", "rocket", "camera", "coffee"):
            p = photo(name)
            s = rng.uniform(0.18, 0.3) * width / max(p.shape[:2])
            pw, ph = max(4, int(p.shape[1] * s)), max(4, int(p.shape[0] * s))
            b = max(2, pw // 20)
            card = np.full((ph + 2 * b, pw + 2 * b, 3), 245, np.uint8)
            card[b : b + ph, b : b + pw] = cv2.resize(p, (pw, ph), interpolation=cv2.INTER_AREA)
            x = int(rng.integers(0, max(1, width - card.shape[1])))
            y = int(rng.integers(0, max(1, height - card.shape[0])))
            bg[y : y + card.shape[0], x : x + card.shape[1]] = card[: height - y, : width - x]
    else:
        raise ValueError(f"unknown photo background {kind!r}; choose from {', '.join(BACKGROUNDS)}")
    rail = max(3, height // 24)
    if kind == "black":
        colour = np.full((rail, width, 3), 8, np.uint8)
    else:
        colour = np.clip(cv2.resize(photo("coins"), (width, rail)).astype(np.int32) + 80, 0, 255)
    bg[:rail] = colour
    bg[-rail:] = colour
    return bg
