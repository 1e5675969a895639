"""Walkable free space of a mesh by slicing, for tests that check houses on their geometry."""

from __future__ import annotations

import numpy as np
import trimesh
from scipy import ndimage

from ego2map.scenes import Scene


def free_space(scene: Scene, cell: float = 0.05, radius: float = 0.1, top: float = 1.5):
    """Boolean grid of cells where an agent of ``radius`` fits: no mesh surface between 5 cm and ``top``.

    The mesh is sliced every 5 cm in that band and every slice segment is marked; the floor is taken to be
    the union of the scene's region rectangles. Returns (grid, origin_xz).
    """
    mesh = trimesh.Trimesh(scene.vertices, scene.faces, process=False)
    lo, hi = scene.bounds()
    origin = lo[[0, 2]]
    shape = (int(np.ceil((hi[2] - lo[2]) / cell)) + 1, int(np.ceil((hi[0] - lo[0]) / cell)) + 1)
    blocked = np.zeros(shape, bool)
    for y in np.arange(0.05, top + 1e-9, 0.05):
        segs = trimesh.intersections.mesh_plane(mesh, [0, 1, 0], [0, y, 0])
        if len(segs) == 0:
            continue
        a, b = segs[:, 0][:, [0, 2]], segs[:, 1][:, [0, 2]]
        n = int(np.ceil(np.linalg.norm(b - a, axis=1).max() / (cell / 3))) + 1
        t = np.linspace(0, 1, n)[None, :, None]
        pts = (a[:, None] + (b - a)[:, None] * t).reshape(-1, 2)
        idx = np.floor((pts - origin) / cell).astype(int)
        blocked[idx[:, 1], idx[:, 0]] = True
    floor = np.zeros(shape, bool)
    for r in scene.regions:
        x0, z0, x1, z1 = r.bounds
        (i0, j0), (i1, j1) = (np.round((np.array([z, x]) - origin[::-1]) / cell).astype(int)
                              for z, x in ((z0, x0), (z1, x1)))
        floor[i0:i1, j0:j1] = True
    k = int(np.ceil(radius / cell))
    yy, xx = np.mgrid[-k : k + 1, -k : k + 1]
    blocked = ndimage.binary_dilation(blocked | ~floor, structure=(xx**2 + yy**2) <= k * k)
    return ~blocked, origin
