"""Procedural houses: floor plan + walls with openings + floors and ceilings + furniture, as a `Scene`."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from ego2map.scenes.categories import mpcat40_id
from ego2map.scenes.mesh_builder import MeshBuilder
from ego2map.scenes.procedural import textures
from ego2map.scenes.procedural.config import HouseConfig
from ego2map.scenes.procedural.furnish import Item, furnish
from ego2map.scenes.procedural.furniture import Look, fabric_color, hsv, painted, wood
from ego2map.scenes.procedural.layout import Layout, Opening, generate_layout
from ego2map.scenes.scene import Region, Scene

GENERATOR_VERSION = "1"
FRAME = 0.05  # window frame width


class _Looks:
    """Turns `Look` requests into builder materials, generating each texture kind once per house."""

    def __init__(self, builder: MeshBuilder, rng: np.random.Generator) -> None:
        self.builder, self.rng = builder, rng
        self._tex: dict[str, int] = {}

    def __call__(self, look: Look) -> int:
        tex = None
        if look.texture is not None:
            if look.texture not in self._tex:
                self._tex[look.texture] = self.builder.add_texture(textures.GENERATORS[look.texture](self.rng))
            tex = self._tex[look.texture]
        return self.builder.material(look.name, look.color, tex, look.tile)


def _pieces(s0: float, s1: float, ops: list[Opening], height: float) -> list[tuple[float, float, float, float]]:
    """Wall pieces ``(a0, a1, y0, y1)`` of the span [s0, s1] once the openings are cut out."""
    out, cursor = [], s0
    for op in sorted(ops, key=lambda o: o.a0):
        a0, a1 = max(op.a0, s0), min(op.a1, s1)
        if a1 <= a0:
            continue
        if a0 > cursor:
            out.append((cursor, a0, 0.0, height))
        if op.bottom > 0:
            out.append((a0, a1, 0.0, op.bottom))
        if op.top < height:
            out.append((a0, a1, op.top, height))
        cursor = a1
    if s1 > cursor:
        out.append((cursor, s1, 0.0, height))
    return out


def _slab(builder, axis: int, c0: float, c1: float, piece, inst: int, mat: int) -> None:
    """A wall box across [c0, c1] on ``axis`` (0: x, 1: z) and along the other horizontal axis per ``piece``."""
    a0, a1, y0, y1 = piece
    if axis == 0:
        builder.box((c0, y0, a0), (c1, y1, a1), inst, mat)
    else:
        builder.box((a0, y0, c0), (a1, y1, c1), inst, mat)


def _on_line(ops: list[Opening], axis: int, line: float, side: int) -> list[Opening]:
    return [o for o in ops if o.axis == axis and abs(o.line - line) < 1e-6 and side in o.rooms]


def _structure(builder: MeshBuilder, looks: _Looks, layout: Layout, rng: np.random.Generator) -> None:
    """Floors, ceilings, walls (one half-thickness slab per room side, in that room's colours) and windows."""
    h, height, ops = layout.wall_thickness / 2, layout.wall_height, layout.openings
    ceiling = looks(Look("ceiling", hsv(0.1, rng.uniform(0, 0.08), rng.uniform(0.85, 0.97)), "paint", 2.0))
    for room in layout.rooms:
        x0, z0, x1, z1 = room.rect
        if room.kind in ("kitchen", "bathroom"):
            floor = Look("floor_tiles", hsv(rng.uniform(0, 1), rng.uniform(0, 0.25), rng.uniform(0.5, 0.9)), "tiles",
                         rng.uniform(0.6, 1.2))
        elif room.kind == "bedroom" and rng.random() < 0.5:
            floor = Look("carpet", fabric_color(rng), "carpet", 0.8)
        else:
            floor = Look("floor_wood", wood(rng), "planks", rng.uniform(1.0, 2.0))
        wet = room.kind in ("kitchen", "bathroom") and rng.random() < 0.5
        kind = "tiles" if wet else ("stripes" if rng.random() < 0.25 else "paint")
        wall = looks(Look("wall", painted(rng), kind, rng.uniform(0.5, 1.5)))
        fid = builder.instance(f"floor_{room.id}", mpcat40_id("floor"), room.id)
        builder.box((x0, -0.05, z0), (x1, 0.0, z1), fid, looks(floor))
        cid = builder.instance(f"ceiling_{room.id}", mpcat40_id("ceiling"), room.id)
        builder.box((x0, height, z0), (x1, height + 0.05, z1), cid, ceiling)
        wid = builder.instance(f"wall_{room.id}", mpcat40_id("wall"), room.id)
        for axis, line, inner, span in (
            (1, z0, (z0, z0 + h), (x0, x1)), (1, z1, (z1 - h, z1), (x0, x1)),
            (0, x0, (x0, x0 + h), (z0 + h, z1 - h)), (0, x1, (x1 - h, x1), (z0 + h, z1 - h)),
        ):
            for piece in _pieces(*span, _on_line(ops, axis, line, room.id), height):
                _slab(builder, axis, *inner, piece, wid, wall)
        lamp = builder.instance(f"lamp_{room.id}", mpcat40_id("lighting"), room.id)
        builder.cylinder(((x0 + x1) / 2, (z0 + z1) / 2), height - 0.08, height, 0.2, lamp,
                         looks(Look("lamp", (0.95, 0.93, 0.85))))
    bx0, bz0, bx1, bz1 = layout.bounds
    outside = looks(Look("exterior", hsv(0.1, rng.uniform(0.05, 0.25), rng.uniform(0.6, 0.85)), "paint", 2.0))
    eid = builder.instance("wall_exterior", mpcat40_id("wall"))
    for axis, line, outer, span in (
        (1, bz0, (bz0 - h, bz0), (bx0 - h, bx1 + h)), (1, bz1, (bz1, bz1 + h), (bx0 - h, bx1 + h)),
        (0, bx0, (bx0 - h, bx0), (bz0, bz1)), (0, bx1, (bx1, bx1 + h), (bz0, bz1)),
    ):
        for piece in _pieces(*span, _on_line(ops, axis, line, -1), height):
            _slab(builder, axis, *outer, piece, eid, outside)
    frame = looks(Look("window_frame", hsv(0.1, 0.05, rng.uniform(0.8, 0.95))))
    for k, op in enumerate(o for o in ops if o.kind == "window"):
        win = builder.instance(f"window_{k}", mpcat40_id("window"), op.rooms[0])
        mid = (op.a0 + op.a1) / 2
        for piece in ((op.a0, op.a1, op.bottom, op.bottom + FRAME), (op.a0, op.a1, op.top - FRAME, op.top),
                      (op.a0, op.a0 + FRAME, op.bottom + FRAME, op.top - FRAME),
                      (op.a1 - FRAME, op.a1, op.bottom + FRAME, op.top - FRAME),
                      (mid - FRAME / 2, mid + FRAME / 2, op.bottom + FRAME, op.top - FRAME)):
            _slab(builder, op.axis, op.line - h, op.line + h, piece, win, frame)


def _add_item(builder: MeshBuilder, looks: _Looks, item: Item) -> None:
    iid = builder.instance(item.name, mpcat40_id(item.spec.category), item.room)
    for part in item.model.parts:
        (lx0, ly0, lz0), (lx1, ly1, lz1) = part.lo, part.hi
        corners = [item.to_world(x, z) for x in (lx0, lx1) for z in (lz0, lz1)]
        wx0, wz0 = min(c[0] for c in corners), min(c[1] for c in corners)
        wx1, wz1 = max(c[0] for c in corners), max(c[1] for c in corners)
        y0, y1 = ly0 + item.y, ly1 + item.y
        mat = looks(part.look)
        if part.shape == "box":
            builder.box((wx0, y0, wz0), (wx1, y1, wz1), iid, mat)
        elif part.shape == "prism":
            builder.cylinder(((wx0 + wx1) / 2, (wz0 + wz1) / 2), y0, y1, min(wx1 - wx0, wz1 - wz0) / 2, iid, mat)
        else:
            centre = ((wx0 + wx1) / 2, (y0 + y1) / 2, (wz0 + wz1) / 2)
            builder.ellipsoid(centre, ((wx1 - wx0) / 2, (y1 - y0) / 2, (wz1 - wz0) / 2), iid, mat)


def generate_house(seed: int, cfg: HouseConfig | None = None) -> Scene:
    """The procedural house of ``seed``: the same seed and config always give the same bytes."""
    cfg = cfg or HouseConfig()
    # Separate streams, so that furnishing changes never move the walls and looks never move furniture.
    plan_rng, furnish_rng, look_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3))
    layout = generate_layout(plan_rng, cfg)
    items = furnish(layout, furnish_rng, cfg.clutter)
    builder = MeshBuilder()
    looks = _Looks(builder, look_rng)
    _structure(builder, looks, layout, look_rng)
    for item in items:
        _add_item(builder, looks, item)
    elevation, azimuth = look_rng.uniform(np.radians(35), np.radians(70)), look_rng.uniform(0, 2 * np.pi)
    light = (-np.cos(elevation) * np.sin(azimuth), -np.sin(elevation), -np.cos(elevation) * np.cos(azimuth))
    regions = [Region(r.id, r.kind, tuple(float(v) for v in r.rect)) for r in layout.rooms]
    meta = {
        "id": f"procedural-{seed}", "source": "procedural", "seed": int(seed),
        "generator_version": GENERATOR_VERSION, "config": asdict(cfg),
        "wall_height": layout.wall_height, "wall_thickness": layout.wall_thickness,
        "openings": [asdict(o) for o in layout.openings],
    }
    return builder.build(regions, lit=True, light_dir=tuple(float(v) for v in light), meta=meta)
