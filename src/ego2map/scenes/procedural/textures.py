"""Procedural grey-level textures; a material's colour tints them, so a few textures serve a whole house."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter

SIZE = 128


def _noise(rng: np.random.Generator, sigma: float, size: int = SIZE) -> np.ndarray:
    """Smooth tileable noise in roughly [-1, 1] (wrap-mode filtering keeps it seamless under repeat)."""
    n = gaussian_filter(rng.standard_normal((size, size)), sigma, mode="wrap")
    return n / (np.abs(n).max() + 1e-9)


def _to_image(lum: np.ndarray) -> np.ndarray:
    return (np.clip(lum, 0, 1)[..., None].repeat(3, axis=2) * 255).astype(np.uint8)


def planks(rng: np.random.Generator) -> np.ndarray:
    """Wooden floor boards: four boards per repeat, each its own shade, with grain and dark seams."""
    y, x = np.mgrid[0:SIZE, 0:SIZE]
    board = y // (SIZE // 4)
    shade = rng.uniform(0.78, 1.0, 4)[board]
    grain = 0.06 * _noise(rng, 1.5)[:, :] * np.sin(x / SIZE * np.pi * rng.integers(6, 14)) + 0.05 * _noise(rng, 3)
    seam = (y % (SIZE // 4) < 2) | ((x + board * 37) % SIZE < 2)
    return _to_image(np.where(seam, 0.45, shade + grain))


def tiles(rng: np.random.Generator) -> np.ndarray:
    """Square ceramic tiles with light grout; tiles vary a little in shade."""
    n = int(rng.choice([2, 4]))
    y, x = np.mgrid[0:SIZE, 0:SIZE]
    cell = SIZE // n
    shade = rng.uniform(0.85, 1.0, (n, n))[y // cell, x // cell] + 0.03 * _noise(rng, 2)
    grout = (y % cell < 3) | (x % cell < 3)
    return _to_image(np.where(grout, 0.7, shade))


def carpet(rng: np.random.Generator) -> np.ndarray:
    """Soft speckled pile."""
    return _to_image(0.85 + 0.08 * _noise(rng, 0.7) + 0.05 * _noise(rng, 6))


def paint(rng: np.random.Generator) -> np.ndarray:
    """Nearly flat wall paint with faint roller mottling."""
    return _to_image(0.93 + 0.04 * _noise(rng, 8) + 0.015 * _noise(rng, 1))


def stripes(rng: np.random.Generator) -> np.ndarray:
    """Vertical wallpaper stripes (v is world-up on walls, so the stripes stand upright)."""
    x = np.mgrid[0:SIZE, 0:SIZE][1]
    period = int(rng.choice([16, 32]))
    lum = np.where((x % period) < period // 2, 0.95, 0.82) + 0.02 * _noise(rng, 2)
    return _to_image(lum)


def fabric(rng: np.random.Generator) -> np.ndarray:
    """Woven upholstery: a fine checked weave with slubs."""
    y, x = np.mgrid[0:SIZE, 0:SIZE]
    weave = 0.06 * ((x // 2 + y // 2) % 2) + 0.06 * _noise(rng, 1)
    return _to_image(0.88 + weave)


GENERATORS = {"planks": planks, "tiles": tiles, "carpet": carpet, "paint": paint, "stripes": stripes,
              "fabric": fabric}
