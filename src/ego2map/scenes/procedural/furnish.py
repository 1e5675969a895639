"""Furniture placement by room type: what each kind of room holds, and where it may stand.

Every item is an oriented rectangle in a room: backed against a wall, in a corner, free-standing, hung on a
wall, standing on another item's surface, or set in front of / around another item. A candidate position is
kept only if it stays inside the room, clear of other items (3-D boxes), of the floor space in front of doors
and of windows (for items taller than the sill), and if the room's doors stay connected to each other and to
most of its floor for an agent of 0.15 m radius.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ego2map.scenes.procedural.furniture import MODELS, Model
from ego2map.scenes.procedural.layout import Layout, Room

CELL = 0.05
PAD = 5  # grid cells of wall band around the interior, where doorways open
AGENT_CLEARANCE = 0.15
DOOR_CLEAR_DEPTH = 0.9
GAP = 0.02  # between an item and the wall or its neighbours
MIN_CONNECTED = 0.75  # share of a room's free floor that must stay reachable from its doors


@dataclass(frozen=True)
class Spec:
    """An item kind: its model, mpcat40 category name, size ranges (w, d, h) in metres and placement rule."""

    model: str
    category: str
    w: tuple[float, float]
    d: tuple[float, float]
    h: tuple[float, float]
    place: str = "wall"  # wall | corner | center | hang | on:<surface> | front | around
    elevation: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class Entry:
    """A program line: how many of ``spec`` (``count`` range), with what chance, and what goes with it."""

    spec: Spec
    count: tuple[int, int] = (1, 1)
    chance: float = 1.0
    required: bool = False
    children: tuple[Entry, ...] = ()
    gap: tuple[float, float] = (0.3, 0.5)  # for "front" children: distance from the parent's front


S = {
    "bed": Spec("bed", "bed", (1.4, 1.8), (1.9, 2.1), (0.9, 1.15)),
    "single_bed": Spec("bed", "bed", (0.9, 1.05), (1.9, 2.0), (0.8, 1.0)),
    "pillow": Spec("cushion", "cushion", (0.45, 0.6), (0.3, 0.4), (0.1, 0.15), "on:pillows"),
    "nightstand": Spec("chest_of_drawers", "chest_of_drawers", (0.4, 0.55), (0.38, 0.45), (0.45, 0.6)),
    "chest_of_drawers": Spec("chest_of_drawers", "chest_of_drawers", (0.8, 1.4), (0.42, 0.55), (0.75, 1.25)),
    "wardrobe": Spec("wardrobe", "cabinet", (0.9, 1.8), (0.55, 0.65), (1.9, 2.2)),
    "sofa": Spec("sofa", "sofa", (1.6, 2.4), (0.85, 1.0), (0.75, 0.95)),
    "sofa_cushion": Spec("cushion", "cushion", (0.38, 0.5), (0.12, 0.18), (0.35, 0.45), "on:seat"),
    "coffee_table": Spec("table", "table", (0.8, 1.3), (0.5, 0.7), (0.38, 0.48), "front"),
    "armchair": Spec("armchair", "chair", (0.75, 0.9), (0.75, 0.9), (0.75, 0.95)),
    "fireplace": Spec("fireplace", "fireplace", (1.1, 1.6), (0.35, 0.5), (0.95, 1.25)),
    "shelving": Spec("shelving", "shelving", (0.7, 1.6), (0.28, 0.4), (1.1, 2.0)),
    "tv_cabinet": Spec("cabinet", "cabinet", (1.1, 1.8), (0.38, 0.48), (0.42, 0.55)),
    "tv": Spec("tv_monitor", "tv_monitor", (0.8, 1.2), (0.2, 0.25), (0.5, 0.75), "on:top"),
    "monitor": Spec("tv_monitor", "tv_monitor", (0.45, 0.65), (0.15, 0.2), (0.3, 0.45), "on:top"),
    "plant": Spec("plant", "plant", (0.35, 0.6), (0.35, 0.6), (0.5, 1.5), "corner"),
    "small_plant": Spec("plant", "plant", (0.18, 0.28), (0.18, 0.28), (0.25, 0.4), "on:top"),
    "floor_lamp": Spec("floor_lamp", "lighting", (0.35, 0.45), (0.35, 0.45), (1.4, 1.7), "corner"),
    "picture": Spec("picture", "picture", (0.4, 1.1), (0.025, 0.035), (0.3, 0.8), "hang", (1.25, 1.6)),
    "dining_table": Spec("table", "table", (1.2, 2.0), (0.8, 1.0), (0.72, 0.78), "center"),
    "kitchen_table": Spec("table", "table", (0.7, 1.2), (0.7, 0.8), (0.72, 0.78), "center"),
    "chair": Spec("chair", "chair", (0.42, 0.5), (0.42, 0.5), (0.8, 0.95), "around"),
    "desk": Spec("table", "table", (1.1, 1.6), (0.6, 0.75), (0.72, 0.76)),
    "desk_chair": Spec("chair", "chair", (0.45, 0.55), (0.45, 0.55), (0.85, 1.0), "front"),
    "sideboard": Spec("cabinet", "cabinet", (1.0, 1.8), (0.4, 0.5), (0.75, 0.95)),
    "cabinet": Spec("cabinet", "cabinet", (0.5, 1.0), (0.4, 0.55), (0.8, 1.9)),
    "counter": Spec("counter", "counter", (1.6, 3.2), (0.58, 0.65), (0.88, 0.94)),
    "kitchen_sink": Spec("sink", "sink", (0.5, 0.8), (0.4, 0.48), (0.2, 0.3), "on:top"),
    "fridge": Spec("fridge", "appliances", (0.6, 0.8), (0.62, 0.72), (1.7, 2.0), "corner"),
    "stool": Spec("stool", "stool", (0.35, 0.42), (0.35, 0.42), (0.45, 0.75), "front"),
    "toilet": Spec("toilet", "toilet", (0.38, 0.45), (0.65, 0.75), (0.75, 0.85)),
    "vanity": Spec("cabinet", "cabinet", (0.6, 1.1), (0.45, 0.55), (0.78, 0.86)),
    "basin": Spec("sink", "sink", (0.42, 0.55), (0.35, 0.42), (0.15, 0.25), "on:top"),
    "mirror": Spec("mirror", "mirror", (0.5, 0.9), (0.02, 0.03), (0.6, 0.9), "hang", (1.15, 1.35)),
    "towel": Spec("towel", "towel", (0.3, 0.55), (0.03, 0.05), (0.5, 0.8), "hang", (0.9, 1.1)),
    "bathtub": Spec("bathtub", "bathtub", (1.4, 1.7), (0.68, 0.8), (0.5, 0.6), "corner"),
    "shower": Spec("shower", "shower", (0.8, 1.0), (0.8, 1.0), (1.95, 2.1), "corner"),
}

_BED = Entry(S["bed"], required=True, children=(Entry(S["pillow"], (1, 2), required=True),))
_SOFA = Entry(S["sofa"], required=True, children=(
    Entry(S["sofa_cushion"], (2, 3), required=True),
    Entry(S["coffee_table"], chance=0.85, children=(Entry(S["small_plant"], chance=0.3),)),
))
_COUNTER = Entry(S["counter"], required=True, children=(Entry(S["kitchen_sink"], required=True),
                                                        Entry(S["stool"], (0, 2), 0.4)))
_PICTURES = Entry(S["picture"], (0, 2), 0.7)
_PLANT = Entry(S["plant"], chance=0.5)

PROGRAMS: dict[str, tuple[Entry, ...]] = {
    "bedroom": (
        _BED, Entry(S["chest_of_drawers"], required=True), Entry(S["nightstand"], (1, 2), 0.7),
        Entry(S["wardrobe"], chance=0.6), Entry(S["shelving"], chance=0.35), _PLANT,
        Entry(S["desk"], chance=0.25, children=(Entry(S["desk_chair"], required=True),)),
        Entry(S["floor_lamp"], chance=0.2), _PICTURES,
    ),
    "living_room": (
        _SOFA, Entry(S["fireplace"], required=True), Entry(S["shelving"], required=True),
        Entry(S["plant"], (1, 2), required=True),
        Entry(S["tv_cabinet"], chance=0.7, children=(Entry(S["tv"], required=True),)),
        Entry(S["armchair"], (1, 2), 0.75), Entry(S["floor_lamp"], chance=0.4), _PICTURES,
    ),
    "kitchen": (
        _COUNTER, Entry(S["cabinet"], required=True), Entry(S["fridge"], chance=0.85),
        Entry(S["kitchen_table"], chance=0.6, children=(Entry(S["chair"], (2, 4), required=True),)),
        Entry(S["plant"], chance=0.3), Entry(S["picture"], chance=0.3),
    ),
    "dining_room": (
        Entry(S["dining_table"], required=True, children=(Entry(S["chair"], (4, 6), required=True),
                                                           Entry(S["small_plant"], chance=0.4))),
        Entry(S["sideboard"], chance=0.7, children=(Entry(S["small_plant"], chance=0.4),)),
        Entry(S["shelving"], chance=0.3), _PLANT, Entry(S["floor_lamp"], chance=0.3), _PICTURES,
    ),
    "bathroom": (
        Entry(S["toilet"], required=True),
        Entry(S["vanity"], required=True, children=(Entry(S["basin"], required=True),)),
        Entry(S["mirror"], chance=0.8), Entry(S["bathtub"], chance=0.5), Entry(S["shower"], chance=0.4),
        Entry(S["towel"], (1, 2), 0.7), Entry(S["cabinet"], chance=0.3), Entry(S["plant"], chance=0.2),
    ),
    "office": (
        Entry(S["desk"], required=True, children=(Entry(S["desk_chair"], required=True),
                                                  Entry(S["monitor"], chance=0.8))),
        Entry(S["shelving"], required=True), Entry(S["cabinet"], chance=0.6), _PLANT,
        Entry(S["armchair"], chance=0.2), _PICTURES,
    ),
    "corridor": (Entry(S["plant"], chance=0.5), Entry(S["cabinet"], chance=0.4), Entry(S["picture"], (0, 2), 0.8)),
}
KITCHENETTE = (_COUNTER, Entry(S["cabinet"], required=True))


@dataclass
class Item:
    """A placed item: its rectangle ``(x, z)``–``(x + W, z + D)`` in the world, facing, height and model.

    ``facing`` 0..3: the item's front looks along +z, +x, -z, -x.
    """

    name: str
    spec: Spec
    facing: int
    x: float
    z: float
    y: float
    w: float
    d: float
    h: float
    model: Model
    room: int

    @property
    def size_xz(self) -> tuple[float, float]:
        return (self.w, self.d) if self.facing % 2 == 0 else (self.d, self.w)

    def lo_hi(self) -> tuple[np.ndarray, np.ndarray]:
        sx, sz = self.size_xz
        return np.array([self.x, self.y, self.z]), np.array([self.x + sx, self.y + self.h, self.z + sz])

    def to_world(self, px: float, pz: float) -> tuple[float, float]:
        """An item-local (x, z) point in world coordinates (a proper rotation, never a mirror)."""
        if self.facing == 0:
            return self.x + px, self.z + pz
        if self.facing == 1:
            return self.x + pz, self.z + self.w - px
        if self.facing == 2:
            return self.x + self.w - px, self.z + self.d - pz
        return self.x + self.d - pz, self.z + px


def _overlap(alo, ahi, blo, bhi, gap: float) -> bool:
    return bool(np.all(alo < bhi + gap) and np.all(blo < ahi + gap))


class RoomPlanner:
    """Places items in one room; ``items`` holds what has been placed so far."""

    def __init__(self, room: Room, layout: Layout, rng: np.random.Generator) -> None:
        h = layout.wall_thickness / 2
        x0, z0, x1, z1 = room.rect
        self.room, self.rng, self.height = room, rng, layout.wall_height
        self.interior = (x0 + h, z0 + h, x1 - h, z1 - h)
        self.items: list[Item] = []
        self.keep_out: list[tuple[np.ndarray, np.ndarray]] = []
        ix0, iz0, ix1, iz1 = self.interior
        nx, nz = round((ix1 - ix0) / CELL), round((iz1 - iz0) / CELL)
        self.blocked = np.ones((nz + 2 * PAD, nx + 2 * PAD), bool)
        self.blocked[PAD:-PAD, PAD:-PAD] = False
        self.seeds: list[tuple[np.ndarray, np.ndarray]] = []
        for op in layout.openings:
            if room.id in op.rooms:
                self._add_opening(op)

    def _add_opening(self, op) -> None:
        ix0, iz0, ix1, iz1 = self.interior
        low = abs(op.line - self.room.rect[op.axis]) < 1e-6  # the wall at the room's low x (or z) side
        depth = DOOR_CLEAR_DEPTH if op.kind == "door" else 0.1
        a0, a1 = (op.a0 - 0.15, op.a1 + 0.15) if op.kind == "door" else (op.a0, op.a1)
        # Low furniture (a headboard, a sideboard) may stand under a window, as it does in real rooms.
        bottom = op.bottom if op.kind == "door" else op.bottom + 0.3
        if op.axis == 0:
            xs = (ix0, ix0 + depth) if low else (ix1 - depth, ix1)
            lo, hi = np.array([xs[0], bottom, a0]), np.array([xs[1], op.top + 0.1, a1])
        else:
            zs = (iz0, iz0 + depth) if low else (iz1 - depth, iz1)
            lo, hi = np.array([a0, bottom, zs[0]]), np.array([a1, op.top + 0.1, zs[1]])
        self.keep_out.append((lo, hi))
        if op.kind != "door":
            return
        # Open the wall band of the grid at the doorway and remember its outermost cells as seeds.
        origin = (ix0 - PAD * CELL, iz0 - PAD * CELL)
        c0 = int(np.ceil((op.a0 - origin[1 - op.axis]) / CELL))
        c1 = int(np.floor((op.a1 - origin[1 - op.axis]) / CELL))
        if op.axis == 0:
            cols = slice(0, PAD) if low else slice(self.blocked.shape[1] - PAD, None)
            self.blocked[c0:c1, cols] = False
            edge = 0 if low else self.blocked.shape[1] - 1
            self.seeds.append((np.arange(c0, c1), np.full(c1 - c0, edge)))
        else:
            rows = slice(0, PAD) if low else slice(self.blocked.shape[0] - PAD, None)
            self.blocked[rows, c0:c1] = False
            edge = 0 if low else self.blocked.shape[0] - 1
            self.seeds.append((np.full(c1 - c0, edge), np.arange(c0, c1)))

    # -- checks ---------------------------------------------------------------------------------------------

    def _fits(self, item: Item, parent: Item | None) -> bool:
        lo, hi = item.lo_hi()
        ix0, iz0, ix1, iz1 = self.interior
        if lo[0] < ix0 + GAP / 2 or lo[2] < iz0 + GAP / 2 or hi[0] > ix1 - GAP / 2 or hi[2] > iz1 - GAP / 2:
            return False
        if hi[1] > self.height - 0.05:
            return False
        on_floor = parent is None or item.spec.place in ("front", "around")
        if on_floor and any(_overlap(lo, hi, klo, khi, 0.0) for klo, khi in self.keep_out):
            return False
        gap = 1e-4 if item.spec.place.startswith("on:") else GAP
        return not any(_overlap(lo, hi, *other.lo_hi(), gap) for other in self.items if other is not parent)

    def _footprint(self, item: Item) -> tuple[slice, slice]:
        lo, hi = item.lo_hi()
        ix0, iz0 = self.interior[:2]
        c = lambda v, o: int(np.floor((v - o) / CELL)) + PAD  # noqa: E731
        return slice(c(lo[2], iz0), c(hi[2], iz0) + 1), slice(c(lo[0], ix0), c(hi[0], ix0) + 1)

    def _walkable_with(self, item: Item) -> bool:
        if not self.seeds:
            return True
        blocked = self.blocked.copy()
        blocked[self._footprint(item)] = True
        r = int(np.ceil(AGENT_CLEARANCE / CELL))
        yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
        free = ~ndimage.binary_dilation(blocked, structure=(xx**2 + yy**2) <= r * r)
        labels, _ = ndimage.label(free)
        seed_labels = [set(labels[rows, cols].tolist()) - {0} for rows, cols in self.seeds]
        if any(not s for s in seed_labels):
            return False
        common = set.intersection(*seed_labels)
        if not common:
            return False
        inner = labels[PAD:-PAD, PAD:-PAD]
        main = np.isin(inner, list(common)).sum()
        return main >= MIN_CONNECTED * free[PAD:-PAD, PAD:-PAD].sum()

    # -- candidates -----------------------------------------------------------------------------------------

    def _make(self, spec: Spec, name: str, facing: int, x: float, z: float, y: float, w, d, h) -> Item:
        model = MODELS[spec.model](self.rng, w, d, h)
        return Item(name, spec, facing, float(x), float(z), float(y), float(w), float(d), float(h), model,
                    self.room.id)

    def _against_wall(self, facing: int, t: float, w: float, d: float) -> tuple[float, float]:
        ix0, iz0, ix1, iz1 = self.interior
        if facing == 0:
            return ix0 + t, iz0 + GAP
        if facing == 2:
            return ix0 + t, iz1 - GAP - d
        if facing == 1:
            return ix0 + GAP, iz0 + t
        return ix1 - GAP - d, iz0 + t

    def _candidates(self, spec: Spec, w: float, d: float, parent: Item | None, k: int, n: int, gap: float):
        """Yield (facing, x, z, y) positions to try for one item."""
        ix0, iz0, ix1, iz1 = self.interior
        rng = self.rng
        place = spec.place
        if place in ("wall", "corner", "hang"):
            for _ in range(60):
                facing = int(rng.integers(4))
                length = (ix1 - ix0) if facing % 2 == 0 else (iz1 - iz0)
                if length < w + 2 * GAP:
                    continue
                span = length - w - 2 * GAP
                t = GAP + (span * float(rng.integers(2)) if place == "corner" else rng.uniform(0, span))
                x, z = self._against_wall(facing, t, w, d)
                y = rng.uniform(*spec.elevation) if place == "hang" else 0.0
                yield facing, x, z, y
        elif place == "center":
            for _ in range(40):
                facing = int(rng.integers(4))
                sx, sz = (w, d) if facing % 2 == 0 else (d, w)
                if ix1 - ix0 < sx + 1.2 or iz1 - iz0 < sz + 1.2:
                    continue
                yield facing, rng.uniform(ix0 + 0.6, ix1 - 0.6 - sx), rng.uniform(iz0 + 0.6, iz1 - 0.6 - sz), 0.0
        elif place.startswith("on:"):
            surf = parent.model.surfaces.get(place[3:])
            if surf is None or surf.x1 - surf.x0 < w or surf.z1 - surf.z0 < d:
                return
            for _ in range(10):
                # Several children on one surface (cushions) share it in equal slots.
                slot = (surf.x1 - surf.x0) / n
                px = surf.x0 + slot * k + rng.uniform(0, max(0.0, slot - w)) if slot >= w else None
                if px is None:
                    px = rng.uniform(surf.x0, surf.x1 - w)
                yield self._child_rect(parent, parent.facing, px, surf.z0, w, d, surf.y + parent.y)
        elif place == "front":
            pw, pd = parent.w, parent.d
            for _ in range(10):
                px = pw / 2 - w / 2 + rng.uniform(-0.15, 0.15) * pw
                g = rng.uniform(*gap)
                # A seat in front of a desk or counter faces it; a coffee table faces the same way as the sofa.
                facing = parent.facing if spec.model == "table" else (parent.facing + 2) % 4
                yield self._child_rect(parent, facing, px, pd + g, w, d, 0.0)
        elif place == "around":
            plo, phi = parent.lo_hi()
            sides = [(0, plo[2], phi[0] - plo[0]), (2, phi[2], phi[0] - plo[0]),
                     (1, plo[0], phi[2] - plo[2]), (3, phi[0], phi[2] - plo[2])]
            sides.sort(key=lambda s: -s[2])
            slots = [(f, line, length, j) for f, line, length in sides
                     for j in range(max(0, int((length - 0.1) // 0.6)))]
            if k >= len(slots):
                return
            facing, line, length, j = slots[k]
            per = max(1, int((length - 0.1) // 0.6))
            centre = (j + 0.5) * length / per - w / 2
            g = rng.uniform(0.03, 0.12)
            if facing == 0:
                yield facing, plo[0] + centre, line - g - d, 0.0
            elif facing == 2:
                yield facing, plo[0] + centre, line + g, 0.0
            elif facing == 1:
                yield facing, line - g - d, plo[2] + centre, 0.0
            else:
                yield facing, line + g, plo[2] + centre, 0.0

    @staticmethod
    def _child_rect(parent: Item, facing: int, px, pz, w, d, y):
        """World (facing, x, z, y) of the w×d rectangle whose parent-local corner is (px, pz)."""
        corners = [parent.to_world(cx, cz) for cx in (px, px + w) for cz in (pz, pz + d)]
        return facing, min(c[0] for c in corners), min(c[1] for c in corners), y

    # -- placing --------------------------------------------------------------------------------------------

    def place(self, entry: Entry, clutter: float, parent: Item | None = None) -> None:
        """Place ``entry`` and its children, appending to ``items`` what fits."""
        rng = self.rng
        chance = 1.0 if entry.required else min(1.0, entry.chance * clutter)
        if rng.random() >= chance:
            return
        lo, hi = entry.count
        hi = lo + round((hi - lo) * min(1.0, clutter)) if not entry.required else hi
        n = int(rng.integers(lo, hi + 1))
        for k in range(n):
            spec = entry.spec
            name = f"{spec.model}_{self.room.id}_{len(self.items)}"
            sampled = tuple(float(rng.uniform(*r)) for r in (spec.w, spec.d, spec.h))
            # The drawn size first; if nothing fits, the smallest of its kind.
            for w, d, h in (sampled, (spec.w[0], spec.d[0], sampled[2])):
                item = self._first_fit(spec, name, w, d, h, parent, k, n, entry.gap)
                if item is not None:
                    for child in entry.children:
                        self.place(child, clutter, item)
                    break

    def _first_fit(self, spec: Spec, name: str, w, d, h, parent: Item | None, k: int, n: int, gap) -> Item | None:
        floor_item = not spec.place.startswith("on:") and spec.d[1] > 0.05
        for facing, x, z, y in self._candidates(spec, w, d, parent, k, n, gap):
            item = self._make(spec, name, facing, x, z, y, w, d, h)
            if not self._fits(item, parent) or (floor_item and y < 1.5 and not self._walkable_with(item)):
                continue
            if floor_item and y < 1.5:
                self.blocked[self._footprint(item)] = True
            self.items.append(item)
            return item
        return None


def furnish(layout: Layout, rng: np.random.Generator, clutter: float) -> list[Item]:
    """Furniture for every room of ``layout``: essentials first, the rest in random order."""
    items = []
    for room in layout.rooms:
        planner = RoomPlanner(room, layout, rng)
        program = list(KITCHENETTE + PROGRAMS[room.kind]) if room.kitchenette else list(PROGRAMS[room.kind])
        required = [e for e in program if e.required]
        optional = [e for e in program if not e.required]
        order = rng.permutation(len(optional))
        for entry in required + [optional[i] for i in order]:
            planner.place(entry, clutter)
        items.extend(planner.items)
    return items
