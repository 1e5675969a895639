"""Floor plans: typed rooms by recursive subdivision of the house footprint, doors along a spanning tree of
the room adjacency graph (plus a few loops), windows in exterior walls.

Rooms are split into a public zone (living, kitchen, dining) and a private zone (bedrooms, bathrooms, office),
as ProcTHOR's floor-plan generator does; a corridor, when there is one, runs the full width between the zones.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import minimum_spanning_tree

from ego2map.errors import SceneError
from ego2map.scenes.procedural.config import HouseConfig

# Target floor area range (m², at size 1) and shortest allowed side (m) of each kind of room.
ROOM_AREA = {"living_room": (16, 26), "kitchen": (8, 13), "dining_room": (9, 14), "bedroom": (9, 15),
             "bathroom": (4, 6.5), "office": (7, 11), "corridor": (0, 0)}
MIN_SIDE = {"living_room": 3.0, "kitchen": 2.5, "dining_room": 2.7, "bedroom": 2.7, "bathroom": 1.9,
            "office": 2.4, "corridor": 1.2}
PUBLIC = ("living_room", "kitchen", "dining_room")
MAX_ASPECT = 2.6

# How much a door between two kinds of room is wanted (lower is better) when choosing the spanning tree.
_DOOR_COST = {
    frozenset({"corridor"}): 0.3, frozenset({"living_room", "kitchen"}): 0.1,
    frozenset({"living_room", "dining_room"}): 0.1, frozenset({"kitchen", "dining_room"}): 0.1,
    frozenset({"bedroom", "bathroom"}): 0.6, frozenset({"kitchen", "bathroom"}): 3.0,
    frozenset({"dining_room", "bathroom"}): 3.0, frozenset({"bedroom"}): 2.0,
    frozenset({"bathroom"}): 4.0,
}
_OPEN_PLAN = {frozenset({"living_room", "kitchen"}), frozenset({"living_room", "dining_room"}),
              frozenset({"kitchen", "dining_room"})}


@dataclass
class Room:
    """A rectangular room; ``rect`` = (x0, z0, x1, z1) runs along the centre lines of its walls."""

    id: int
    kind: str
    rect: tuple[float, float, float, float]
    kitchenette: bool = False

    @property
    def width(self) -> float:
        return self.rect[2] - self.rect[0]

    @property
    def depth(self) -> float:
        return self.rect[3] - self.rect[1]


@dataclass
class Opening:
    """A door or window in the wall line ``axis = line`` (axis 0: x = line, axis 1: z = line).

    It spans ``[a0, a1]`` along the wall and ``[bottom, top]`` in height; ``rooms`` are the two sides
    (-1 for outside).
    """

    kind: str
    rooms: tuple[int, int]
    axis: int
    line: float
    a0: float
    a1: float
    bottom: float
    top: float


@dataclass
class Layout:
    """A floor plan: rooms tiling the footprint ``bounds``, openings, and the wall dimensions."""

    rooms: list[Room]
    openings: list[Opening]
    wall_height: float
    wall_thickness: float
    bounds: tuple[float, float, float, float]
    adjacency: list[tuple[int, int]] = field(default_factory=list)


def _room_kinds(rng: np.random.Generator, n: int) -> list[str]:
    kinds = ["living_room", "bedroom", "bathroom"] if n == 3 else ["living_room", "kitchen", "bedroom", "bathroom"]
    extras = ["bedroom", "bathroom", "dining_room", "office", "corridor"]
    weights = np.array([0.32, 0.14, 0.22, 0.17, 0.15])
    while len(kinds) < n:
        kind = str(rng.choice(extras, p=weights / weights.sum()))
        if kind == "corridor" and ("corridor" in kinds or sum(k not in PUBLIC for k in kinds) < 2):
            continue
        if kind == "dining_room" and "dining_room" in kinds:
            continue
        kinds.append(kind)
    return kinds


def _cut(rect, share: float, along_x: bool) -> tuple[tuple, tuple]:
    x0, z0, x1, z1 = rect
    if along_x:
        xm = round(x0 + share * (x1 - x0), 1)
        return (x0, z0, xm, z1), (xm, z0, x1, z1)
    zm = round(z0 + share * (z1 - z0), 1)
    return (x0, z0, x1, zm), (x0, zm, x1, z1)


def _misfit(rect, kinds: list[str], scale: float) -> float:
    """How far (m) a rectangle is from holding ``kinds``: its short side against theirs, and its shape."""
    short, long_ = sorted((rect[2] - rect[0], rect[3] - rect[1]))
    need = max(MIN_SIDE[k] for k in kinds) * scale
    bad = max(0.0, need - short)
    if len(kinds) == 1 and kinds[0] != "corridor":
        bad += max(0.0, long_ / max(short, 1e-6) - MAX_ASPECT)
    return bad


def _split(rect, areas: list[float], kinds: list[str], rng: np.random.Generator, prefer: int | None,
           scale: float) -> list[tuple]:
    """Recursively cut ``rect`` into one rectangle per room, in proportion to ``areas``.

    Every cut (which rooms go to which side, and along which axis) is scored by how well both halves can hold
    their rooms; among the cuts that fit, a random one is taken, favouring balanced ones and the zone boundary.
    """
    if len(areas) == 1:
        return [rect]
    total = sum(areas)
    options = []
    for k in range(1, len(areas)):
        share = sum(areas[:k]) / total
        for along_x in (True, False):
            a, b = _cut(rect, share, along_x)
            misfit = _misfit(a, kinds[:k], scale) + _misfit(b, kinds[k:], scale)
            weight = (3.0 if k == prefer else 1.0) / (0.2 + abs(share - 0.5))
            options.append((misfit, weight, k, along_x))
    best = min(o[0] for o in options)
    fitting = [o for o in options if o[0] <= best + 1e-9]
    weights = np.array([o[1] for o in fitting])
    _, _, k, along_x = fitting[int(rng.choice(len(fitting), p=weights / weights.sum()))]
    a, b = _cut(rect, sum(areas[:k]) / total, along_x)
    return _split(a, areas[:k], kinds[:k], rng, None, scale) + _split(b, areas[k:], kinds[k:], rng, None, scale)


def _valid(rooms: list[Room], scale: float) -> bool:
    for r in rooms:
        short, long_ = sorted((r.width, r.depth))
        if short < MIN_SIDE[r.kind] * scale - 1e-6:
            return False
        if r.kind != "corridor" and long_ / short > MAX_ASPECT:
            return False
    return True


def _plan_rooms(rng: np.random.Generator, cfg: HouseConfig) -> list[Room]:
    n = int(rng.integers(cfg.rooms[0], cfg.rooms[1] + 1))
    kinds = _room_kinds(rng, n)
    public = [k for k in kinds if k in PUBLIC]
    private = [k for k in kinds if k not in PUBLIC and k != "corridor"]
    rng.shuffle(private)
    has_corridor = "corridor" in kinds
    scale = min(1.0, float(np.sqrt(cfg.size)))
    for attempt in range(300):
        if has_corridor and attempt == 150:
            # Some room mixes do not fit along a corridor; such a house gets another bedroom instead.
            has_corridor, private = False, [*private, "bedroom"]
        # Mixes that keep failing get roomier, a little at a time.
        grow = cfg.size * (1.0 + 0.08 * (attempt // 25))
        pub_area = [rng.uniform(*ROOM_AREA[k]) * grow for k in public]
        priv_area = [rng.uniform(*ROOM_AREA[k]) * grow for k in private]
        total = sum(pub_area) + sum(priv_area)
        # With a corridor the footprint may also be deeper than wide, so the private zone can be squarer.
        aspect = rng.uniform(0.6 if has_corridor else 1.0, 1.7)
        width = round(float(np.sqrt(total * aspect)), 1)
        depth = round(total / width, 1)
        if has_corridor:
            cw = round(rng.uniform(1.2, 1.6), 1)
            zp = round(sum(pub_area) / width, 1)
            depth = round(zp + cw + sum(priv_area) / width, 1)
            pub_rects = _split((0.0, 0.0, width, zp), pub_area, public, rng, None, scale)
            priv_rects = _split((0.0, round(zp + cw, 1), width, depth), priv_area, private, rng, None, scale)
            rects = [*pub_rects, (0.0, zp, width, round(zp + cw, 1)), *priv_rects]
            names = [*public, "corridor", *private]
        else:
            rects = _split((0.0, 0.0, width, depth), pub_area + priv_area, public + private, rng, len(public),
                           scale)
            names = public + private
        # Centre the footprint on the origin so scenes sit around (0, 0, 0).
        cx, cz = round(width / 2, 1), round(depth / 2, 1)
        rooms = [Room(i, k, (r[0] - cx, r[1] - cz, r[2] - cx, r[3] - cz), kitchenette=(k == "living_room" and n == 3))
                 for i, (k, r) in enumerate(zip(names, rects))]
        if _valid(rooms, scale):
            return rooms
    raise SceneError(f"could not lay out {n} rooms at size {cfg.size}; try a larger size or fewer rooms")


def _shared_walls(rooms: list[Room]) -> list[tuple[int, int, int, float, float, float]]:
    """(i, j, axis, line, a0, a1) for every pair of rooms whose walls touch along a segment."""
    out = []
    for i, a in enumerate(rooms):
        for j in range(i + 1, len(rooms)):
            b = rooms[j]
            for axis, (lo, hi) in ((0, (0, 2)), (1, (1, 3))):
                other = (1, 3) if axis == 0 else (0, 2)
                for line_a, line_b in ((a.rect[hi], b.rect[lo]), (a.rect[lo], b.rect[hi])):
                    if abs(line_a - line_b) < 1e-6:
                        s0 = max(a.rect[other[0]], b.rect[other[0]])
                        s1 = min(a.rect[other[1]], b.rect[other[1]])
                        if s1 - s0 > 1e-6:
                            out.append((i, j, axis, line_a, s0, s1))
    return out


def _door_cost(a: str, b: str) -> float:
    if "corridor" in (a, b):
        return _DOOR_COST[frozenset({"corridor"})]
    return _DOOR_COST.get(frozenset({a, b}), 1.0)


def _doors(rng, rooms: list[Room], shared, thickness: float, height: float) -> list[Opening]:
    margin = 0.25 + thickness / 2
    usable = [s for s in shared if s[5] - s[4] >= 0.8 + 2 * margin]
    n = len(rooms)
    cost = np.array([_door_cost(rooms[s[0]].kind, rooms[s[1]].kind) + rng.uniform(0, 0.2) for s in usable])
    graph = coo_matrix((cost, ([s[0] for s in usable], [s[1] for s in usable])), shape=(n, n)).tocsr()
    tree = minimum_spanning_tree(graph).tocoo()
    chosen = {(min(i, j), max(i, j)) for i, j in zip(tree.row.tolist(), tree.col.tolist())}
    if len(chosen) != n - 1:
        raise SceneError("floor plan is not connected; this is a generator bug, please report the seed")
    doors = []
    for s, c in zip(usable, cost):
        i, j, axis, line, s0, s1 = s
        pair = frozenset({rooms[i].kind, rooms[j].kind})
        extra = (i, j) not in chosen and c < 0.5 and rng.random() < 0.5
        if (i, j) not in chosen and not extra:
            continue
        span = s1 - s0 - 2 * margin
        wide = pair in _OPEN_PLAN and rng.random() < 0.5
        width = min(span, rng.uniform(1.2, 2.2) if wide else rng.uniform(0.8, 1.0))
        a0 = s0 + margin + rng.uniform(0, span - width)
        top = min(height - 0.25, rng.uniform(2.05, 2.2))
        doors.append(Opening("door", (i, j), axis, line, round(a0, 3), round(a0 + width, 3), 0.0, round(top, 3)))
    return doors


def _windows(rng, rooms: list[Room], bounds, height: float) -> list[Opening]:
    out = []
    for r in rooms:
        if r.kind == "corridor":
            continue
        for axis, idx, other in ((0, 0, (1, 3)), (0, 2, (1, 3)), (1, 1, (0, 2)), (1, 3, (0, 2))):
            if abs(r.rect[idx] - bounds[idx]) > 1e-6:
                continue
            s0, s1 = r.rect[other[0]], r.rect[other[1]]
            if s1 - s0 < 1.6 or rng.random() > 0.6:
                continue
            width = rng.uniform(0.7, min(1.8, s1 - s0 - 0.9))
            a0 = s0 + 0.45 + rng.uniform(0, s1 - s0 - 0.9 - width)
            sill = rng.uniform(1.2, 1.4) if r.kind == "bathroom" else rng.uniform(0.75, 1.0)
            top = min(height - 0.2, rng.uniform(1.95, 2.25))
            out.append(Opening("window", (r.id, -1), axis, r.rect[idx], round(a0, 3), round(a0 + width, 3),
                               round(sill, 3), round(top, 3)))
    return out


def generate_layout(rng: np.random.Generator, cfg: HouseConfig) -> Layout:
    """A floor plan drawn from ``rng`` under ``cfg``."""
    rooms = _plan_rooms(rng, cfg)
    height = round(rng.uniform(*cfg.wall_height), 2)
    thickness = round(rng.uniform(0.1, 0.16), 3)
    xs = [v for r in rooms for v in (r.rect[0], r.rect[2])]
    zs = [v for r in rooms for v in (r.rect[1], r.rect[3])]
    bounds = (min(xs), min(zs), max(xs), max(zs))
    shared = _shared_walls(rooms)
    openings = _doors(rng, rooms, shared, thickness, height)
    if cfg.windows:
        openings += _windows(rng, rooms, bounds, height)
    return Layout(rooms, openings, height, thickness, bounds, [(s[0], s[1]) for s in shared])
