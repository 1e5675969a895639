"""What the scan readers share: the RGB mesh from a GLB, warnings, and room boxes from labelled faces."""

from __future__ import annotations

import warnings

import numpy as np

from ego2map.errors import SceneError
from ego2map.scenes.categories import mpcat40_id
from ego2map.scenes.scans.gltf import Glb
from ego2map.scenes.scene import Material, Region

FLOOR = mpcat40_id("floor")


class ScanWarning(UserWarning):
    """Something in a scan was read with a loss that the user should know of (counted, one line)."""


def warn(meta: dict, message: str) -> None:
    """Record ``message`` in the scene's ``meta['warnings']`` and issue it as a `ScanWarning`."""
    meta.setdefault("warnings", []).append(message)
    warnings.warn(message, ScanWarning, stacklevel=3)


def rgb_mesh(glb: Glb) -> dict:
    """The fields of a `Scene` for the textured mesh of ``glb`` (every face instance 0, one material each).

    Vertex colours of the RGB mesh are not used: HM3D and MP3D colour their meshes with textures.
    """
    prims = [p for p in glb.primitives() if len(p.triangles)]
    if not prims:
        raise SceneError(f"{glb.path} holds no triangles; is it the scan's mesh?")
    materials: list[Material] = []
    textures: list[np.ndarray] = []
    by_material: dict[int | None, int] = {}
    by_image: dict[int, int] = {}
    verts, faces, uvs, face_material = [], [], [], []
    offset = 0
    for p in prims:
        if p.material not in by_material:
            color, image, texture = (1.0, 1.0, 1.0), None, None
            if p.material is not None:
                color, image, _ = glb.base_color(p.material)
            if image is not None:
                if image not in by_image:
                    by_image[image] = len(textures)
                    textures.append(glb.image(image))
                texture = by_image[image]
            by_material[p.material] = len(materials)
            materials.append(Material(f"material{p.material}", color, texture))
        verts.append(p.positions)
        uvs.append(p.uvs if p.uvs is not None else np.zeros((len(p.positions), 2), np.float32))
        faces.append(p.triangles + offset)
        face_material.append(np.full(len(p.triangles), by_material[p.material], np.int32))
        offset += len(p.positions)
    faces_all = np.concatenate(faces)
    return {"vertices": np.concatenate(verts), "faces": faces_all, "uvs": np.concatenate(uvs),
            "face_material": np.concatenate(face_material), "face_instance": np.zeros(len(faces_all), np.int32),
            "materials": materials, "textures": textures}


def region_boxes(vertices: np.ndarray, faces: np.ndarray, face_region: np.ndarray, face_category: np.ndarray,
                 n_regions: int) -> list[tuple[tuple[float, float, float, float], float] | None]:
    """Per region: ``((xmin, zmin, xmax, zmax), floor height)`` of its faces, or None when it has none.

    The box and the floor height come from the region's floor faces where it has any (walls of a scan reach
    into the neighbouring rooms), else from all its faces; the floor height is the median of their mid-heights.
    """
    ok = np.flatnonzero((face_region >= 0) & (face_region < n_regions))
    ok = ok[np.argsort(face_region[ok], kind="stable")]
    tri = vertices[faces[ok]]
    lo, hi, mid_y, cats = tri.min(axis=1), tri.max(axis=1), tri[:, :, 1].mean(axis=1), face_category[ok]
    bounds = np.searchsorted(face_region[ok], np.arange(n_regions + 1))
    out: list[tuple[tuple[float, float, float, float], float] | None] = []
    for r in range(n_regions):
        sel = slice(bounds[r], bounds[r + 1])
        if bounds[r] == bounds[r + 1]:
            out.append(None)
            continue
        floor = cats[sel] == FLOOR
        pick = floor if floor.any() else np.ones(len(floor), bool)
        a, b = lo[sel][pick], hi[sel][pick]
        box = (float(a[:, 0].min()), float(a[:, 2].min()), float(b[:, 0].max()), float(b[:, 2].max()))
        out.append((box, float(np.median(mid_y[sel][pick]))))
    return out


def regions_from(boxes: list, kinds: list[str]) -> tuple[list[Region], dict[int, int]]:
    """`Region`s for the regions that have faces, and the map from source region index to list position."""
    regions, index = [], {}
    for r, (found, kind) in enumerate(zip(boxes, kinds)):
        if found is not None:
            index[r] = len(regions)
            regions.append(Region(len(regions), kind, found[0], found[1]))
    return regions, index
