"""`ego2map scene show`: a scene's plan beside rendered RGB, depth and semantic views from a few rooms."""

from __future__ import annotations

import math
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from ego2map.scenes.categories import colorize
from ego2map.scenes.plan import draw_plan
from ego2map.scenes.scene import Scene
from ego2map.sim.camera import CameraSpec, Pose
from ego2map.sim.renderer import Renderer


def room_views(scene: Scene, n: int) -> list[Pose]:
    """Poses in the ``n`` largest rooms: a quarter of the way in from one end, looking along the room."""
    rooms = sorted(scene.regions, key=lambda r: -(r.bounds[2] - r.bounds[0]) * (r.bounds[3] - r.bounds[1]))
    poses = []
    for r in rooms[:n]:
        x0, z0, x1, z1 = r.bounds
        cx, cz = (x0 + x1) / 2, (z0 + z1) / 2
        if x1 - x0 >= z1 - z0:  # look along x: heading π/2 looks towards −x
            poses.append(Pose((cx + 0.25 * (x1 - x0), r.floor_height, cz), math.pi / 2))
        else:  # look along −z (heading 0)
            poses.append(Pose((cx, r.floor_height, cz + 0.25 * (z1 - z0)), 0.0))
    return poses


def show_scene(scene: Scene, out: str | os.PathLike, views: int = 4, spec: CameraSpec | None = None) -> None:
    """Write a PNG with the plan of ``scene`` and RGB / depth / semantics from ``views`` rooms."""
    spec = spec or CameraSpec()
    poses = room_views(scene, views)
    with Renderer(scene, spec) as renderer:
        frames = renderer.render_batch(poses)
    cols = max(len(poses), 1)
    fig = plt.figure(figsize=(3.0 * cols + 1.5, 5.0 + 3 * 2.9))
    grid = fig.add_gridspec(4, cols, height_ratios=[1.9, 1, 1, 1])
    ax = fig.add_subplot(grid[0, :])
    draw_plan(scene, ax)
    for k, p in enumerate(poses):
        x, _, z = p.position
        ax.annotate("", xy=(x - 0.8 * math.sin(p.heading), z - 0.8 * math.cos(p.heading)), xytext=(x, z),
                    arrowprops={"arrowstyle": "->", "color": "red", "lw": 2}, zorder=6)
        ax.text(x, z, f" {k + 1}", color="red", fontsize=10, zorder=6)
        images = [(frames.rgb[k], {}, "RGB"),
                  (frames.depth[k], {"cmap": "viridis", "vmin": spec.min_depth, "vmax": spec.max_depth},
                   "z-depth (m)"),
                  (colorize(frames.category[k]), {}, "semantics (mpcat40)")]
        for row, (img, kw, title) in enumerate(images):
            a = fig.add_subplot(grid[row + 1, k])
            shown = a.imshow(img, **kw)
            a.set_xticks([])
            a.set_yticks([])
            a.set_title(f"view {k + 1}: {title}", fontsize=8)
            if row == 1:
                fig.colorbar(shown, ax=a, fraction=0.046, pad=0.02)
    ax.set_title(f"{scene.scene_id}: {len(scene.regions)} rooms, {len(scene.instances)} instances, "
                 f"{len(scene.faces)} triangles", fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
