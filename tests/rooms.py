"""Small box-built scenes for navigation tests: a room, a room split by a wall with a door, stacked floors."""

from __future__ import annotations

from ego2map.scenes import Scene
from ego2map.scenes.mesh_builder import MeshBuilder

WALL_T = 0.1
HEIGHT = 2.5


def room(w: float = 6.0, d: float = 4.0, door: tuple[float, float] | None = None, closed: bool = False,
         boxes: tuple = ()) -> Scene:
    """A w×d room with its floor top at y = 0 spanning [0, w]×[0, d], walls outside that rectangle.

    ``door`` adds a wall across the room at x = w/2 (faces at w/2 ± 0.05) with an opening over z in
    [lo, hi] (filled in when ``closed``); ``boxes`` adds obstacles as (lo, hi) corner pairs.
    """
    b = MeshBuilder()
    m = b.material("grey", (0.8, 0.8, 0.8))
    b.box((0, -0.05, 0), (w, 0, d), b.instance("floor", 2), m)
    wall = b.instance("wall", 1)
    t = WALL_T
    for lo, hi in (((-t, 0, -t), (w + t, HEIGHT, 0)), ((-t, 0, d), (w + t, HEIGHT, d + t)),
                   ((-t, 0, 0), (0, HEIGHT, d)), ((w, 0, 0), (w + t, HEIGHT, d))):
        b.box(lo, hi, wall, m)
    if door is not None:
        x0, (lo, hi) = w / 2 - t / 2, door
        b.box((x0, 0, 0), (x0 + t, HEIGHT, lo), wall, m)
        b.box((x0, 0, hi), (x0 + t, HEIGHT, d), wall, m)
        b.box((x0, 2.1, lo), (x0 + t, HEIGHT, hi), wall, m)
        if closed:
            b.box((x0, 0, lo), (x0 + t, 2.1, hi), wall, m)
    for lo, hi in boxes:
        b.box(lo, hi, b.instance("box", 7), m)
    return b.build([])
