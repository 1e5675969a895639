"""Top-down floor plans of scenes, drawn from the mesh: rooms, walls, windows and furniture footprints."""

from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes
from matplotlib.patches import Rectangle

from ego2map.scenes.categories import MPCAT40, MPCAT40_COLORS, mpcat40_id
from ego2map.scenes.scene import Scene

ROOM_COLORS = {"living_room": "#f3e6c8", "kitchen": "#e0f0d8", "dining_room": "#f6dcd0", "bedroom": "#dce4f4",
               "bathroom": "#d4eef0", "office": "#ece0f0", "corridor": "#eeeeee"}
_HIDDEN = {mpcat40_id(c) for c in ("floor", "ceiling")}


def draw_plan(scene: Scene, ax: Axes, max_height: float = 1.8, legend: bool = True) -> None:
    """Draw ``scene`` seen from above onto ``ax``: x to the right, z downwards (so −z, heading 0, is up)."""
    for r in scene.regions:
        x0, z0, x1, z1 = r.bounds
        ax.add_patch(Rectangle((x0, z0), x1 - x0, z1 - z0, color=ROOM_COLORS.get(r.kind, "#eeeeee"), zorder=0))
        ax.text((x0 + x1) / 2, (z0 + z1) / 2, r.kind.replace("_", " "), ha="center", va="center", fontsize=7,
                color="#555555", zorder=5)
    lo, hi, inst = scene.part_bounds()
    cat = scene.category_lut()[inst]
    # Draw tall things first so that what stands on them stays visible.
    order = np.argsort(-(hi[:, 1] - lo[:, 1]))
    shown = set()
    for p in order:
        c = int(cat[p])
        if c in _HIDDEN or lo[p, 1] > max_height:
            continue
        color = "#222222" if MPCAT40[c] == "wall" else MPCAT40_COLORS[c] / 255.0
        ax.add_patch(Rectangle((lo[p, 0], lo[p, 2]), hi[p, 0] - lo[p, 0], hi[p, 2] - lo[p, 2], color=color,
                               lw=0, zorder=2 if MPCAT40[c] != "wall" else 3))
        shown.add(c)
    (bx0, _, bz0), (bx1, _, bz1) = scene.bounds()
    ax.set_xlim(bx0 - 0.2, bx1 + 0.2)
    ax.set_ylim(bz1 + 0.2, bz0 - 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    if legend:
        handles = [Rectangle((0, 0), 1, 1, color=MPCAT40_COLORS[c] / 255.0) for c in sorted(shown)
                   if MPCAT40[c] != "wall"]
        labels = [MPCAT40[c] for c in sorted(shown) if MPCAT40[c] != "wall"]
        ax.legend(handles, labels, fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)

