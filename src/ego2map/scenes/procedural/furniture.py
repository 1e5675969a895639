"""Furniture models built from boxes, prisms and ellipsoids in an item-local frame.

Local frame: x runs along the item's width ``w``, z from its back (z = 0, against a wall) to its front
(z = ``d``), y up from the floor. A model returns its parts and the named surfaces other items may stand on.
"""

from __future__ import annotations

import colorsys
import itertools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

Color = tuple[float, float, float]


@dataclass(frozen=True)
class Look:
    """A material request: a name, a colour and one of the texture kinds of `textures.GENERATORS` (or None)."""

    name: str
    color: Color
    texture: str | None = None
    tile: float = 1.0


@dataclass(frozen=True)
class Part:
    """A box (``lo``, ``hi`` corners), a prism (``lo``/``hi`` bound it; round in x–z) or an ellipsoid."""

    shape: str
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    look: Look


@dataclass(frozen=True)
class Surface:
    """A horizontal rectangle ``(x0, z0, x1, z1)`` at height ``y`` where a child item may be put."""

    x0: float
    z0: float
    x1: float
    z1: float
    y: float


@dataclass
class Model:
    parts: list[Part]
    surfaces: dict[str, Surface] = field(default_factory=dict)


def hsv(h: float, s: float, v: float) -> Color:
    return tuple(round(c, 4) for c in colorsys.hsv_to_rgb(h % 1.0, s, v))


def wood(rng: np.random.Generator) -> Color:
    return hsv(rng.uniform(0.05, 0.11), rng.uniform(0.35, 0.7), rng.uniform(0.25, 0.8))


def fabric_color(rng: np.random.Generator) -> Color:
    return hsv(rng.uniform(0, 1), rng.uniform(0.15, 0.65), rng.uniform(0.3, 0.85))


def painted(rng: np.random.Generator) -> Color:
    return hsv(rng.uniform(0, 1), rng.uniform(0.0, 0.3), rng.uniform(0.55, 0.95))


WHITE_CERAMIC = (0.93, 0.93, 0.91)
STEEL = (0.62, 0.64, 0.66)
DARK = (0.08, 0.08, 0.09)


def _box(x0, y0, z0, x1, y1, z1, look: Look) -> Part:
    return Part("box", (x0, y0, z0), (x1, y1, z1), look)


def _legs(w, d, h, t, look: Look, inset: float = 0.0) -> list[Part]:
    return [_box(x, 0, z, x + t, h, z + t, look)
            for x in (inset, w - t - inset) for z in (inset, d - t - inset)]


def bed(rng, w, d, h) -> Model:
    frame = Look("bed_frame", wood(rng), "planks", 0.8)
    sheet = Look("bedding", fabric_color(rng), "fabric", 0.5)
    top = 0.3 + rng.uniform(0.15, 0.25)
    parts = [_box(0, 0, 0, w, h, 0.06, frame),  # headboard
             _box(0, 0, 0.06, w, 0.3, d, frame),
             _box(0.02, 0.3, 0.08, w - 0.02, top, d - 0.02, sheet)]
    return Model(parts, {"pillows": Surface(0.05, 0.1, w - 0.05, 0.55, top)})


def sofa(rng, w, d, h) -> Model:
    cloth = Look("upholstery", fabric_color(rng), "fabric", 0.4)
    arm = rng.uniform(0.12, 0.22)
    seat = rng.uniform(0.4, 0.46)
    back = rng.uniform(0.18, 0.25)
    parts = [_box(0, 0, 0, w, h, back, cloth),
             _box(0, 0, back, arm, seat + 0.2, d, cloth), _box(w - arm, 0, back, w, seat + 0.2, d, cloth),
             _box(arm, 0, back, w - arm, seat, d, cloth)]
    return Model(parts, {"seat": Surface(arm + 0.02, back + 0.01, w - arm - 0.02, back + 0.3, seat)})


def cushion(rng, w, d, h) -> Model:
    return Model([_box(0, 0, 0, w, h, d, Look("cushion", fabric_color(rng), "fabric", 0.3))])


def table(rng, w, d, h) -> Model:
    look = Look("table_wood", wood(rng), "planks", 1.2)
    t = 0.04
    return Model([_box(0, h - t, 0, w, h, d, look), *_legs(w, d, h - t, 0.06, look, 0.04)],
                 {"top": Surface(0.05, 0.05, w - 0.05, d - 0.05, h)})


def chair(rng, w, d, h) -> Model:
    look = Look("chair", wood(rng) if rng.random() < 0.6 else fabric_color(rng), "planks", 0.6)
    seat = 0.45
    return Model([_box(0, seat - 0.05, 0, w, seat, d, look), _box(0, seat, 0, w, h, 0.05, look),
                  *_legs(w, d, seat - 0.05, 0.04, look)])


def armchair(rng, w, d, h) -> Model:
    cloth = Look("armchair", fabric_color(rng), "fabric", 0.4)
    return Model([_box(0, 0, 0, w, h, 0.18, cloth), _box(0, 0, 0.18, 0.14, 0.62, d, cloth),
                  _box(w - 0.14, 0, 0.18, w, 0.62, d, cloth), _box(0.14, 0, 0.18, w - 0.14, 0.44, d, cloth)])


def _carcass(rng, w, d, h, name: str, fronts: int, color: Color | None = None) -> Model:
    """A cabinet body with ``fronts`` drawer/door panels across its face and a handle on each."""
    body = Look(name, color or (wood(rng) if rng.random() < 0.6 else painted(rng)), "planks", 1.0)
    front = Look(f"{name}_front", tuple(min(1.0, c * 1.12) for c in body.color), "planks", 1.0)
    handle = Look("handle", STEEL)
    parts = [_box(0, 0.05, 0, w, h, d - 0.02, body),
             _box(0.02, 0, 0.02, w - 0.02, 0.05, d - 0.04, Look("plinth", DARK))]
    rows = np.linspace(0.07, h - 0.02, fronts + 1)
    for y0, y1 in itertools.pairwise(rows):
        parts.append(_box(0.02, y0 + 0.01, d - 0.02, w - 0.02, y1 - 0.01, d - 0.005, front))
        ym = (y0 + y1) / 2
        parts.append(_box(w / 2 - 0.06, ym - 0.01, d - 0.005, w / 2 + 0.06, ym + 0.01, d, handle))
    return Model(parts, {"top": Surface(0.03, 0.03, w - 0.03, d - 0.05, h)})


def chest_of_drawers(rng, w, d, h) -> Model:
    return _carcass(rng, w, d, h, "chest_of_drawers", int(np.clip(round(h / 0.22), 2, 6)))


def cabinet(rng, w, d, h) -> Model:
    return _carcass(rng, w, d, h, "cabinet", 1 if h < 1.0 else 2)


def wardrobe(rng, w, d, h) -> Model:
    return _carcass(rng, w, d, h, "wardrobe", 1)


def shelving(rng, w, d, h) -> Model:
    look = Look("shelving", wood(rng), "planks", 1.0)
    t = 0.03
    parts = [_box(0, 0, 0, t, h, d, look), _box(w - t, 0, 0, w, h, d, look), _box(t, 0, 0, w - t, h, 0.02, look)]
    levels = np.linspace(0, h - t, max(3, round(h / 0.38)) + 1)
    for k, y in enumerate(levels):
        parts.append(_box(t, y, 0.02, w - t, y + t, d, look))
        if k == len(levels) - 1:
            break
        # A row of books on every shelf but the top.
        x, gap = t + 0.02, levels[1] - levels[0] - t
        while x < w - t - 0.08:
            bw = float(rng.uniform(0.02, 0.06))
            bh = float(rng.uniform(0.5, 0.85) * gap)
            if rng.random() < 0.8:
                color = hsv(rng.uniform(0, 1), rng.uniform(0.3, 0.8), rng.uniform(0.25, 0.8))
                parts.append(_box(x, y + t, 0.04, x + bw, y + t + bh, d - 0.03, Look("book", color)))
            x += bw + 0.005
    return Model(parts)


def fireplace(rng, w, d, h) -> Model:
    stone = Look("fireplace", hsv(rng.uniform(0, 0.12), rng.uniform(0.0, 0.35), rng.uniform(0.35, 0.85)), "tiles", 0.6)
    soot = Look("firebox", DARK)
    ow = w * rng.uniform(0.45, 0.6)
    oh = h * rng.uniform(0.5, 0.65)
    x0 = (w - ow) / 2
    return Model([_box(0, 0, 0, x0, h, d, stone), _box(x0 + ow, 0, 0, w, h, d, stone),
                  _box(x0, oh, 0, x0 + ow, h, d, stone), _box(x0, 0, 0, x0 + ow, oh, d * 0.45, soot),
                  _box(x0, 0, d * 0.45, x0 + ow, 0.03, d, soot)])


def plant(rng, w, d, h) -> Model:
    r = min(w, d) / 2
    pot_r = r * rng.uniform(0.45, 0.65)
    pot_h = min(h * 0.4, rng.uniform(0.25, 0.45))
    pot = Look("pot", hsv(rng.uniform(0.0, 0.1), rng.uniform(0.3, 0.7), rng.uniform(0.3, 0.8)))
    leaf = Look("foliage", hsv(rng.uniform(0.22, 0.38), rng.uniform(0.4, 0.8), rng.uniform(0.25, 0.6)), "carpet", 0.3)
    cx, cz = w / 2, d / 2
    return Model([Part("prism", (cx - pot_r, 0, cz - pot_r), (cx + pot_r, pot_h, cz + pot_r), pot),
                  Part("ellipsoid", (cx - r, pot_h, cz - r), (cx + r, h, cz + r), leaf)])


def counter(rng, w, d, h) -> Model:
    body = _carcass(rng, w, d, h - 0.04, "counter_base", 1)
    top = Look("countertop", hsv(rng.uniform(0, 1), rng.uniform(0, 0.15), rng.uniform(0.2, 0.9)), "tiles", 2.0)
    parts = [*body.parts, _box(0, h - 0.04, 0, w, h, d, top)]
    return Model(parts, {"top": Surface(0.03, 0.03, w - 0.03, d - 0.03, h)})


def sink(rng, w, d, h) -> Model:
    basin = Look("sink", STEEL if rng.random() < 0.5 else WHITE_CERAMIC)
    return Model([_box(0, 0, 0.08, w, h * 0.5, d, basin), _box(0, 0, 0, w, h * 0.5, 0.08, basin),
                  _box(w / 2 - 0.02, h * 0.5, 0.02, w / 2 + 0.02, h, 0.06, Look("faucet", STEEL))])


def toilet(rng, w, d, h) -> Model:
    ceramic = Look("toilet", WHITE_CERAMIC)
    return Model([_box(0, 0, 0, w, h, 0.2, ceramic), _box(0.05, 0, 0.2, w - 0.05, 0.4, d, ceramic),
                  _box(0.03, 0.4, 0.22, w - 0.03, 0.43, d, Look("toilet_seat", (0.85, 0.85, 0.85)))])


def bathtub(rng, w, d, h) -> Model:
    ceramic = Look("bathtub", WHITE_CERAMIC, "tiles", 0.5)
    t = 0.08
    return Model([_box(0, 0, 0, w, 0.1, d, ceramic), _box(0, 0.1, 0, w, h, t, ceramic),
                  _box(0, 0.1, d - t, w, h, d, ceramic), _box(0, 0.1, t, t, h, d - t, ceramic),
                  _box(w - t, 0.1, t, w, h, d - t, ceramic)])


def shower(rng, w, d, h) -> Model:
    tray = Look("shower_tray", WHITE_CERAMIC)
    frame = Look("shower_frame", STEEL)
    return Model([_box(0, 0, 0, w, 0.08, d, tray),
                  *[_box(x, 0.08, z, x + 0.03, h, z + 0.03, frame) for x in (0, w - 0.03) for z in (d - 0.03,)],
                  _box(0, h - 0.03, 0, w, h, d, frame)])


def tv_monitor(rng, w, d, h) -> Model:
    return Model([_box(w * 0.4, 0, d * 0.2, w * 0.6, 0.05, d, Look("tv_stand", DARK)),
                  _box(0, 0.05, d * 0.35, w, h, d * 0.65, Look("screen", DARK))])


def fridge(rng, w, d, h) -> Model:
    return _carcass(rng, w, d, h, "fridge", 2, color=(0.9, 0.9, 0.9) if rng.random() < 0.6 else STEEL)


def stool(rng, w, d, h) -> Model:
    look = Look("stool", wood(rng) if rng.random() < 0.5 else fabric_color(rng))
    r = min(w, d) / 2
    return Model([Part("prism", (w / 2 - r, h - 0.05, d / 2 - r), (w / 2 + r, h, d / 2 + r), look),
                  *_legs(w, d, h - 0.05, 0.03, Look("stool_legs", DARK), 0.05)])


def floor_lamp(rng, w, d, h) -> Model:
    shade = Look("lampshade", hsv(rng.uniform(0.05, 0.15), rng.uniform(0.1, 0.4), rng.uniform(0.7, 0.95)), "fabric")
    cx, cz = w / 2, d / 2
    return Model([Part("prism", (cx - 0.15, 0, cz - 0.15), (cx + 0.15, 0.03, cz + 0.15), Look("lamp_base", DARK)),
                  _box(cx - 0.015, 0.03, cz - 0.015, cx + 0.015, h - 0.3, cz + 0.015, Look("lamp_pole", STEEL)),
                  Part("prism", (0, h - 0.3, 0), (w, h, d), shade)])


def flat(name: str, color_fn: Callable[[np.random.Generator], Color], texture: str | None = None):
    """A wall-hung panel (picture, mirror, towel, board) of the given look."""
    def build(rng, w, d, h) -> Model:
        parts = [_box(0, 0, 0, w, h, d, Look(name, color_fn(rng), texture, max(w, h)))]
        if name == "picture":
            parts.append(_box(0.04, 0.04, d, w - 0.04, h - 0.04, d + 0.005,
                              Look("canvas", hsv(rng.uniform(0, 1), rng.uniform(0.2, 0.9), rng.uniform(0.3, 0.95)),
                                   "stripes" if rng.random() < 0.5 else "carpet", max(w, h) / 2)))
        return Model(parts)
    return build


MODELS: dict[str, Callable[..., Model]] = {
    "bed": bed, "sofa": sofa, "cushion": cushion, "table": table, "chair": chair, "armchair": armchair,
    "chest_of_drawers": chest_of_drawers, "cabinet": cabinet, "wardrobe": wardrobe, "shelving": shelving,
    "fireplace": fireplace, "plant": plant, "counter": counter, "sink": sink, "toilet": toilet,
    "bathtub": bathtub, "shower": shower, "tv_monitor": tv_monitor, "fridge": fridge, "stool": stool,
    "floor_lamp": floor_lamp,
    "picture": flat("picture", wood, "planks"), "mirror": flat("mirror", lambda rng: (0.75, 0.8, 0.85)),
    "towel": flat("towel", fabric_color, "fabric"),
}
