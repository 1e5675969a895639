"""R2R-style route descriptions generated from a reference path: rooms entered, turns, landmarks, a stop clause.

Everything said is read off the path and the scene: a room is named when the path stays in it for at least
``MIN_ROOM_STAY`` metres (by `Region.bounds`); a turn when the path, simplified to a polyline of legs
(Ramer–Douglas–Peucker, ``SIMPLIFY`` m), changes direction by more than ``MIN_TURN`` at a corner (corners
closer than ``MERGE_TURNS`` are added up, as one turn round a door jamb); an object when its footprint comes
within ``LANDMARK_DISTANCE`` of the path, by its mpcat40 name in plain words (only categories in
`LANDMARK_NAMES`: furniture one walks past, not pictures or towels). Phrasing is drawn from a few templates
with the caller's generator, so instructions are deterministic under its seed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ego2map.nav.env import footprint_distance, region_at
from ego2map.scenes.categories import mpcat40_id
from ego2map.scenes.scene import Scene
from ego2map.sim.agent import wrap_angle

LANDMARK_NAMES = {
    mpcat40_id(name): words for name, words in (
        ("chair", "chair"), ("table", "table"), ("cabinet", "cabinet"), ("sofa", "sofa"), ("bed", "bed"),
        ("chest_of_drawers", "chest of drawers"), ("plant", "plant"), ("sink", "sink"), ("toilet", "toilet"),
        ("tv_monitor", "tv"), ("bathtub", "bathtub"), ("shower", "shower"), ("counter", "counter"),
        ("fireplace", "fireplace"), ("shelving", "shelves"), ("stool", "stool"),
    )
}
LANDMARK_DISTANCE = 1.0  # m from the path to an object's footprint
STOP_DISTANCE = 1.0  # m from the last point to the object named in the stop clause
MIN_ROOM_STAY = 0.5  # m of path inside a room for it to count as entered
SIMPLIFY = 0.3  # m: polyline tolerance for finding the legs of the path
MIN_TURN = math.radians(40)
TURN_AROUND = math.radians(135)
MERGE_TURNS = 0.75  # m
MAX_LANDMARKS = 2  # "go past" clauses per instruction
STRAIGHT = 3.0  # m without an event that earns a "go straight"
TURN_INTO = 1.5  # m between a turn and a room entry for "turn left into the kitchen"

_TURN = {"left": ("turn left", "take a left", "make a left"), "right": ("turn right", "take a right", "make a right"),
         "around": ("turn around",), "sharp left": ("make a sharp left", "turn sharply left"),
         "sharp right": ("make a sharp right", "turn sharply right")}
_ENTER = ("walk into the {}", "enter the {}", "go into the {}")
_PASS = ("go past the {}", "walk past the {}", "pass the {}")
_STRAIGHT = ("go straight", "continue straight", "keep going straight")
_STOP_AT = ("stop by the {}", "stop next to the {}", "wait near the {}")
_STOP_IN = ("stop in the {}", "wait in the {}")
_STOP_THERE = ("stop there", "wait there")
_START = ("walk forward", "go straight ahead", "head forward")
_LEAVE = ("walk out of the {}", "leave the {}", "exit the {}")


@dataclass
class Instruction:
    """A route description and what it names: ``rooms`` are indices into ``scene.regions``, ``instances`` ids."""

    text: str
    rooms: list[int] = field(default_factory=list)
    instances: list[int] = field(default_factory=list)


def room_name(kind: str) -> str:
    """A region kind in plain words (``living_room`` -> ``living room``)."""
    return kind.replace("_", " ")


def _simplify(xz: np.ndarray, eps: float) -> list[int]:
    """Indices of the Ramer–Douglas–Peucker simplification of the (N, 2) polyline."""
    keep = {0, len(xz) - 1}
    stack = [(0, len(xz) - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        seg = xz[b] - xz[a]
        rel = xz[a + 1 : b] - xz[a]
        length = np.linalg.norm(seg)
        off = (np.abs(seg[0] * rel[:, 1] - seg[1] * rel[:, 0]) / length if length > 1e-9
               else np.linalg.norm(rel, axis=1))
        k = int(np.argmax(off))
        if off[k] > eps:
            keep.add(a + 1 + k)
            stack += [(a, a + 1 + k), (a + 1 + k, b)]
    return sorted(keep)


def _heading(d: np.ndarray) -> float:
    """Heading (radians, the agent's convention) of an x-z direction."""
    return math.atan2(-d[0], -d[1])


def _turn_word(angle: float, on_the_spot: bool) -> str | None:
    """How to say a turn by ``angle``; a U-bend on the way is a sharp turn, not turning round on the spot."""
    if abs(angle) >= TURN_AROUND:
        return "around" if on_the_spot else ("sharp left" if angle > 0 else "sharp right")
    if abs(angle) >= MIN_TURN:
        return "left" if angle > 0 else "right"
    return None


def _turns(xz: np.ndarray, arc: np.ndarray) -> list[tuple[float, str]]:
    """(arc position, left | right | around) of the path's turns."""
    corners = _simplify(xz, SIMPLIFY)
    raw = []  # (arc, signed angle) at each interior corner
    for a, k, b in zip(corners, corners[1:], corners[2:]):
        raw.append((arc[k], wrap_angle(_heading(xz[b] - xz[k]) - _heading(xz[k] - xz[a]))))
    merged: list[list[float]] = []
    for s, angle in raw:
        if merged and s - merged[-1][0] < MERGE_TURNS:
            merged[-1][1] += angle
        else:
            merged.append([s, angle])
    return [(s, word) for s, angle in merged if (word := _turn_word(angle, False)) is not None]


def _room_runs(scene: Scene, xz: np.ndarray, arc: np.ndarray) -> list[tuple[float, int]]:
    """(arc position of entry, region index) of the rooms the path passes through, in order."""
    rooms = region_at(scene, xz)
    runs: list[list] = []  # [start arc, end arc, region]
    for k, r in enumerate(rooms):
        if runs and runs[-1][2] == r:
            runs[-1][1] = arc[k]
        else:
            runs.append([arc[k], arc[k], int(r)])
    kept: list[tuple[float, int]] = []
    for i, (s0, s1, r) in enumerate(runs):
        last = i == len(runs) - 1
        if r < 0 or (s1 - s0 < MIN_ROOM_STAY and not last):
            continue
        if not kept or kept[-1][1] != r:
            kept.append((s0, r))
    return kept


def describe_path(scene: Scene, path: Sequence, start_heading: float, rng: np.random.Generator,
                  footprints: dict[int, np.ndarray]) -> Instruction:
    """An instruction for walking ``path`` ((N, 3) points) from ``start_heading``; see the module docstring.

    ``footprints`` maps instance ids to their x-z boxes (`ego2map.nav.env.instance_footprints`).
    """
    points = np.asarray(path, np.float64).reshape(-1, 3)
    xz = points[:, [0, 2]]
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xz, axis=0), axis=1))]
    total = float(arc[-1])
    pick = lambda options: options[int(rng.integers(len(options)))]  # noqa: E731
    mentioned = Instruction("")

    # Objects near the path: the one nearest the end for the stop clause, others as landmarks on the way.
    near = []  # (distance to path, arc of closest approach, distance to the end, id, name)
    for inst in sorted(scene.instances.values(), key=lambda i: i.id):
        name = LANDMARK_NAMES.get(inst.category)
        if name is None or inst.id not in footprints:
            continue
        d = footprint_distance(xz, footprints[inst.id])
        k = int(np.argmin(d))
        if d[k] <= LANDMARK_DISTANCE:
            near.append((float(d[k]), float(arc[k]), float(d[-1]), inst.id, name))
    stop_obj = min((n for n in near if n[2] <= STOP_DISTANCE), key=lambda n: (n[2], n[3]), default=None)
    landmarks = sorted((n for n in near if stop_obj is None or n[4] != stop_obj[4]), key=lambda n: (n[0], n[3]))
    seen_names: set[str] = set()
    passes = []
    for _, s, _, iid, name in landmarks:
        # One of each kind, met on the way (not where the walk starts or ends).
        if name in seen_names or not MIN_ROOM_STAY <= s <= total - MIN_ROOM_STAY or len(passes) >= MAX_LANDMARKS:
            continue
        seen_names.add(name)
        passes.append((s, iid, name))

    events: list[tuple[float, int, str]] = []  # (arc, order among equals, clause)
    rooms = _room_runs(scene, xz, arc)
    turns = _turns(xz, arc)
    entries = rooms[1:]
    used_entries = set()
    for s, word in turns:
        into = next((e for e in entries if e not in used_entries and 0 <= e[0] - s <= TURN_INTO), None)
        if into is not None:
            used_entries.add(into)
            mentioned.rooms.append(into[1])
            events.append((s, 1, f"{pick(_TURN[word])} into the {room_name(scene.regions[into[1]].kind)}"))
        else:
            events.append((s, 1, pick(_TURN[word])))
    for e in entries:
        if e not in used_entries:
            mentioned.rooms.append(e[1])
            events.append((e[0], 0, pick(_ENTER).format(room_name(scene.regions[e[1]].kind))))
    for s, iid, name in passes:
        mentioned.instances.append(iid)
        events.append((s, 2, pick(_PASS).format(name)))
    events.sort(key=lambda e: (e[0], e[1]))

    # Opening: face the first leg, then leave the first room or walk on.
    first_leg = next((xz[k] - xz[0] for k in range(1, len(xz)) if np.linalg.norm(xz[k] - xz[0]) > SIMPLIFY), None)
    clauses = []
    word = None if first_leg is None else _turn_word(wrap_angle(_heading(first_leg) - start_heading), True)
    if word is not None:
        clauses.append(pick(_TURN[word]))
    if len(rooms) > 1:
        mentioned.rooms.append(rooms[0][1])
        clauses.append(pick(_LEAVE).format(room_name(scene.regions[rooms[0][1]].kind)))
    elif word is None:
        clauses.append(pick(_START))
    last = 0.0
    for s, _, clause in events:
        if s - last >= STRAIGHT and clauses:
            clauses.append(pick(_STRAIGHT))
        clauses.append(clause)
        last = s
    end_room = int(region_at(scene, xz[-1:])[0])
    if stop_obj is not None:
        mentioned.instances.append(stop_obj[3])
        clauses.append(pick(_STOP_AT).format(stop_obj[4]))
    elif end_room >= 0 and not (entries and entries[-1][1] == end_room):
        mentioned.rooms.append(end_room)
        clauses.append(pick(_STOP_IN).format(room_name(scene.regions[end_room].kind)))
    else:  # the room was just named, or there is none
        clauses.append(pick(_STOP_THERE))
    mentioned.text = _sentences(clauses, rng)
    mentioned.rooms = sorted(set(mentioned.rooms))
    mentioned.instances = sorted(set(mentioned.instances))
    return mentioned


def _sentences(clauses: list[str], rng: np.random.Generator) -> str:
    """Clauses joined into sentences of two or three, as a person would say them."""
    out, k = [], 0
    while k < len(clauses):
        n = min(len(clauses) - k, 2 + int(rng.integers(2)))
        part = clauses[k : k + n]
        body = part[0] if n == 1 else ", ".join(part[:-1]) + " and " + part[-1]
        out.append(body[0].upper() + body[1:] + ".")
        k += n
    return " ".join(out)
