"""Accumulates labelled primitives (boxes, cylinders, ellipsoids) into the arrays of a `Scene`."""

from __future__ import annotations

import numpy as np
import trimesh

from ego2map.scenes.scene import Instance, Material, Region, Scene

# For a face whose normal lies along axis a, the two in-plane axes whose UVs it takes: walls map world y to v so
# that stripes and planks stand upright.
_UV_AXES = {0: (2, 1), 1: (0, 2), 2: (0, 1)}


class MeshBuilder:
    """Collects triangles with per-face instance and material; `build` returns the `Scene`.

    Materials are deduplicated by (colour, texture, tile); ``tile`` is the texture's repeat length in metres,
    used to give every surface world-scaled UVs.
    """

    def __init__(self) -> None:
        self._verts: list[np.ndarray] = []
        self._uvs: list[np.ndarray] = []
        self._faces: list[np.ndarray] = []
        self._fmat: list[np.ndarray] = []
        self._finst: list[np.ndarray] = []
        self._n = 0
        self.materials: list[Material] = []
        self._tiles: list[float] = []
        self._mat_index: dict[tuple, int] = {}
        self.textures: list[np.ndarray] = []
        self.instances: dict[int, Instance] = {}

    def add_texture(self, image: np.ndarray) -> int:
        """Register an (H, W, 3) uint8 texture; returns its index."""
        self.textures.append(np.ascontiguousarray(image, dtype=np.uint8))
        return len(self.textures) - 1

    def material(self, name: str, color, texture: int | None = None, tile: float = 1.0) -> int:
        """Index of the material with this colour, texture and tile, created on first use."""
        rgb = tuple(round(float(c), 4) for c in color)
        key = (rgb, texture, round(tile, 4))
        if key not in self._mat_index:
            self._mat_index[key] = len(self.materials)
            self.materials.append(Material(name=name, color=rgb, texture=texture))
            self._tiles.append(tile)
        return self._mat_index[key]

    def instance(self, name: str, category: int, region: int = -1) -> int:
        """Create a new instance (ids count from 1) and return its id."""
        iid = len(self.instances) + 1
        self.instances[iid] = Instance(id=iid, name=name, category=category, region=region)
        return iid

    def _add(self, verts: np.ndarray, uv: np.ndarray, faces: np.ndarray, instance: int, material: int) -> None:
        self._verts.append(np.asarray(verts, np.float32))
        self._uvs.append(np.asarray(uv, np.float32) / self._tiles[material])
        self._faces.append(np.asarray(faces, np.int32) + self._n)
        self._fmat.append(np.full(len(faces), material, np.int32))
        self._finst.append(np.full(len(faces), instance, np.int32))
        self._n += len(verts)

    def box(self, lo, hi, instance: int, material: int) -> None:
        """An axis-aligned box from corner ``lo`` to corner ``hi``, outward-facing, 12 triangles."""
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        verts, uvs, faces = [], [], []
        for a in range(3):
            u, v = (a + 1) % 3, (a + 2) % 3
            for sign, plane in ((1, hi[a]), (-1, lo[a])):
                quad = np.empty((4, 3))
                quad[:, a] = plane
                corners = [(0, 0), (1, 0), (1, 1), (0, 1)] if sign > 0 else [(0, 0), (0, 1), (1, 1), (1, 0)]
                for k, (cu, cv) in enumerate(corners):
                    quad[k, u] = hi[u] if cu else lo[u]
                    quad[k, v] = hi[v] if cv else lo[v]
                base = len(verts) * 4
                verts.append(quad)
                uvs.append(quad[:, list(_UV_AXES[a])])
                faces.append(np.array([[0, 1, 2], [0, 2, 3]]) + base)
        self._add(np.concatenate(verts), np.concatenate(uvs), np.concatenate(faces), instance, material)

    def cylinder(self, center_xz, y0: float, y1: float, radius: float, instance: int, material: int,
                 segments: int = 12) -> None:
        """A vertical closed cylinder (a prism of ``segments`` sides) from height ``y0`` to ``y1``."""
        mesh = trimesh.creation.cylinder(radius=radius, height=y1 - y0, sections=segments)
        # trimesh builds it along z; stand it up along y and move it into place.
        mesh.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
        mesh.apply_translation([center_xz[0], (y0 + y1) / 2, center_xz[1]])
        self._add_mesh(mesh, instance, material)

    def ellipsoid(self, center, radii, instance: int, material: int) -> None:
        """A low-poly ellipsoid (an icosphere scaled per axis)."""
        mesh = trimesh.creation.icosphere(subdivisions=1)
        mesh.vertices = mesh.vertices * np.asarray(radii) + np.asarray(center)
        self._add_mesh(mesh, instance, material)

    def _add_mesh(self, mesh: trimesh.Trimesh, instance: int, material: int) -> None:
        v = np.asarray(mesh.vertices)
        # Cylinders and ellipsoids take a cylindrical projection: around the axis and up it.
        uv = np.stack([np.arctan2(v[:, 2] - v[:, 2].mean(), v[:, 0] - v[:, 0].mean()) * 0.2, v[:, 1]], axis=1)
        self._add(v, uv, np.asarray(mesh.faces), instance, material)

    def build(self, regions: list[Region], lit: bool = True, light_dir=(-0.4, -1.0, -0.3),
              meta: dict | None = None) -> Scene:
        """The accumulated `Scene`."""
        return Scene(
            vertices=np.concatenate(self._verts), faces=np.concatenate(self._faces),
            uvs=np.concatenate(self._uvs), face_material=np.concatenate(self._fmat),
            face_instance=np.concatenate(self._finst), materials=self.materials, textures=self.textures,
            instances=self.instances, regions=regions, lit=lit, light_dir=tuple(light_dir), meta=meta or {},
        )
