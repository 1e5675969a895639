"""Matterport3D scenes of the habitat release (``<id>.glb``, ``<id>.house``, ``<id>_semantic.ply``).

The ``.house`` file (first line ``ASCII 1.1``) is Matterport's semantic description; the lines read here:

- ``R region_index level_index 0 0 label px py pz xlo ylo zlo xhi yhi zhi height ...``: a room and its
  one-letter label (``b`` bedroom, ``k`` kitchen …);
- ``C category_index category_mapping_index category_mapping_name mpcat40_index mpcat40_name ...``: a raw
  category (``#`` stands for a space in its name) and its mpcat40 class;
- ``O object_index region_index category_index px py pz a0x a0y a0z a1x a1y a1z r0 r1 r2 ...``: an object.

The PLY's faces carry ``object_id``, an ``O`` line's index; object k becomes instance k + 1 (0 is "no
instance"). All three files are z-up, like HM3D's GLBs (see `ego2map.scenes.scans.gltf`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ego2map.errors import SceneError
from ego2map.scenes.categories import MPCAT40, mpcat40_id
from ego2map.scenes.scans.categories import CategoryMapper
from ego2map.scenes.scans.common import region_boxes, regions_from, rgb_mesh, warn
from ego2map.scenes.scans.gltf import Z_UP, Glb
from ego2map.scenes.scene import Instance, Region, Scene, SemanticMesh

# Matterport's region labels (its data organisation notes), as ego2map room kinds.
REGION_KINDS = {
    "a": "bathroom", "b": "bedroom", "c": "closet", "d": "dining_room", "e": "entryway", "f": "family_room",
    "g": "garage", "h": "corridor", "i": "library", "j": "laundry_room", "k": "kitchen", "l": "living_room",
    "m": "meeting_room", "n": "lounge", "o": "office", "p": "porch", "r": "recreation_room", "s": "stairs",
    "t": "toilet", "u": "utility_room", "v": "tv_room", "w": "gym", "x": "outdoor", "y": "balcony",
    "z": "other_room", "B": "bar", "C": "classroom", "D": "dining_booth", "S": "spa", "Z": "junk",
}
_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def mp3d_files(folder: str | os.PathLike) -> tuple[Path, Path, Path]:
    """``(glb, house, semantic ply)`` of an MP3D scene folder; `SceneError` names a missing file."""
    folder = Path(folder)
    if not folder.is_dir():
        raise SceneError(f"MP3D scene folder not found: {folder} (expected a folder like .../mp3d/17DRP5sb8fy)")
    houses = sorted(folder.glob("*.house"))
    key = houses[0].stem if houses else folder.name
    files = (folder / f"{key}.glb", folder / f"{key}.house", folder / f"{key}_semantic.ply")
    for p in files:
        if not p.is_file():
            raise SceneError(f"MP3D file not found: {p} (the habitat release of Matterport3D, mp3d_habitat.zip, "
                             f"holds <id>.glb, <id>.house and <id>_semantic.ply)")
    return files


def read_house(path: str | os.PathLike) -> dict:
    """Categories, objects and regions of a ``.house`` file (coordinates z-up, as stored)."""
    path = Path(path)
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    if not lines or lines[0].strip() != "ASCII 1.1":
        raise SceneError(f"{path} does not start with 'ASCII 1.1'; is it a Matterport3D .house file?")
    categories: dict[int, tuple[str, int, str]] = {}
    objects: dict[int, tuple[int, int]] = {}
    regions: dict[int, tuple[str, list[float]]] = {}
    for number, line in enumerate(lines[1:], start=2):
        t = line.split()
        if not t or t[0] not in "CRO":
            continue
        try:
            if t[0] == "C":
                categories[int(t[1])] = (t[3].replace("#", " "), int(t[4]), t[5])
            elif t[0] == "O":
                objects[int(t[1])] = (int(t[2]), int(t[3]))
            else:
                regions[int(t[1])] = (t[5], [float(v) for v in t[9:15]])
        except (ValueError, IndexError):
            raise SceneError(f"{path}, line {number}: malformed {t[0]} line (see Matterport3D's "
                             f"data_organization.md for the layout)") from None
    return {"categories": categories, "objects": objects, "regions": regions}


def read_ply(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """``(vertices (V, 3), triangles (F, 3), per-face properties)`` of a triangle PLY (binary or ASCII)."""
    path = Path(path)
    data = path.read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise SceneError(f"{path} is not a PLY file (no 'ply' magic or no end_header)")
    header = data[:end].decode("ascii", errors="replace").splitlines()
    body = data[data.index(b"\n", end) + 1 :]
    fmt, elements = None, []
    for line in header:
        t = line.split()
        if t and t[0] == "format":
            fmt = t[1]
        elif t and t[0] == "element":
            elements.append((t[1], int(t[2]), []))
        elif t and t[0] == "property" and elements:
            elements[-1][2].append(t[1:])
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise SceneError(f"{path}: unsupported PLY format {fmt!r}")
    arrays: dict[str, np.ndarray] = {}
    if fmt == "ascii":
        values = np.array(body.split(), dtype=np.float64)
        pos = 0
        for name, count, props in elements:
            width = sum(1 + 3 if p[0] == "list" else 1 for p in props)
            arrays[name] = values[pos : pos + count * width].reshape(count, width)
            pos += count * width
        arrays = {name: _ascii_fields(arrays[name], props) for name, _, props in elements}
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        pos = 0
        for name, count, props in elements:
            fields = []
            for p in props:
                if p[0] == "list":  # only fixed triangles are read: count then three indices
                    fields += [(f"{p[3]}#n", order + _PLY_TYPES[p[1]]), (p[3], order + _PLY_TYPES[p[2]], 3)]
                else:
                    fields.append((p[1], order + _PLY_TYPES[p[0]]))
            dtype = np.dtype(fields)
            if pos + count * dtype.itemsize > len(body):
                raise SceneError(f"{path}: the PLY is truncated (element {name!r})")
            arrays[name] = np.frombuffer(body, dtype, count, pos)
            pos += count * dtype.itemsize
    try:
        vertex, face = arrays["vertex"], arrays["face"]
        vertices = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1).astype(np.float32)
        index_name = "vertex_indices" if "vertex_indices" in face.dtype.names else "vertex_index"
        counts = face[f"{index_name}#n"]
        triangles = np.asarray(face[index_name], np.int64)
    except (KeyError, TypeError, ValueError):
        raise SceneError(f"{path}: a PLY with vertex x, y, z and face vertex_indices is expected") from None
    if len(counts) and (counts != 3).any():
        raise SceneError(f"{path}: faces with other than 3 corners; triangulate the mesh first")
    if len(triangles) and (triangles.min() < 0 or triangles.max() >= len(vertices)):
        raise SceneError(f"{path}: faces reference vertices that do not exist")
    props = {n: np.asarray(face[n]) for n in face.dtype.names if n not in (index_name, f"{index_name}#n")}
    return vertices, triangles, props


def _ascii_fields(values: np.ndarray, props: list[list[str]]) -> np.ndarray:
    """An ASCII element's rows as a structured array like the binary path's (lists fixed at 3 entries)."""
    fields, columns, col = [], [], 0
    for p in props:
        if p[0] == "list":
            fields += [(f"{p[3]}#n", "f8"), (p[3], "f8", 3)]
            columns += [values[:, col], values[:, col + 1 : col + 4]]
            col += 4
        else:
            fields.append((p[1], "f8"))
            columns.append(values[:, col])
            col += 1
    out = np.empty(len(values), np.dtype(fields))
    for (name, *_), c in zip(fields, columns):
        out[name] = c
    return out


def load_mp3d(folder: str | os.PathLike, category_map: str | os.PathLike | None = None) -> Scene:
    """Read an MP3D scene folder; mpcat40 classes come from the ``.house`` (``category_map`` for stray names)."""
    glb_path, house_path, ply_path = mp3d_files(folder)
    house = read_house(house_path)
    meta: dict = {"id": f"mp3d-{house_path.stem}", "source": "mp3d", "folder": str(Path(folder))}
    mapper = CategoryMapper(category_map)
    instances: dict[int, Instance] = {}
    region_ids = sorted(house["regions"])
    region_of = {r: k for k, r in enumerate(region_ids)}
    for obj, (region, cat) in sorted(house["objects"].items()):
        raw, mpcat, mpname = house["categories"].get(cat, ("", -1, ""))
        if cat < 0:  # an object the annotators left without a category
            mpcat = mpcat40_id("unlabeled")
        elif not 0 <= mpcat < len(MPCAT40):
            mpcat = mapper(mpname or raw)
        instances[obj + 1] = Instance(obj + 1, raw or MPCAT40[mpcat], mpcat, region_of.get(region, -1))
    report = mapper.report()
    if report:
        warn(meta, f"{house_path}: {report}")
    vertices, triangles, props = read_ply(ply_path)
    if "object_id" not in props:
        raise SceneError(f"{ply_path} has no per-face object_id; is it the habitat release's _semantic.ply?")
    obj_ids = props["object_id"].astype(np.int64) + 1
    known = np.zeros(max(instances, default=0) + 1, bool)
    known[list(instances)] = True
    valid = (obj_ids > 0) & (obj_ids < len(known))
    valid[valid] = known[obj_ids[valid]]
    stray = int(((obj_ids > 0) & ~valid).sum())
    if stray:
        warn(meta, f"{ply_path}: {stray} faces name objects the .house does not list; they render as no instance")
    face_instance = np.where(valid, obj_ids, 0).astype(np.int32)
    world = (vertices.astype(np.float64) @ Z_UP[:3, :3].T).astype(np.float32)
    semantic = SemanticMesh(world, triangles, face_instance)
    rgb = rgb_mesh(Glb(glb_path))
    regions: list[Region] = []
    kinds = [REGION_KINDS.get(house["regions"][r][0], "room") for r in region_ids]
    lut_region = np.full(len(known), -1, np.int64)
    lut_category = np.zeros(len(known), np.int64)
    for iid, inst in instances.items():
        lut_region[iid], lut_category[iid] = inst.region, inst.category
    boxes = region_boxes(world, semantic.faces, lut_region[face_instance], lut_category[face_instance],
                         len(region_ids))
    # The house's own boxes (z-up: x, y, z -> x, z, -y) where a region has no faces of its own.
    for k, r in enumerate(region_ids):
        if boxes[k] is None:
            xlo, ylo, zlo, xhi, yhi, _ = house["regions"][r][1]
            boxes[k] = ((xlo, -yhi, xhi, -ylo), zlo)
    regions, index = regions_from(boxes, kinds)
    for inst in instances.values():
        inst.region = index.get(inst.region, -1)
    return Scene(**rgb, instances=instances, regions=regions, lit=False, meta=meta, semantic=semantic,
                 closed_solids=False)
