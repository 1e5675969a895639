"""`Scene`: a triangle mesh whose faces carry instance ids, with per-instance categories and materials.

On disk a scene is a folder holding ``scene.glb`` (one glTF mesh per (instance, material) group, textures
embedded, viewable in any glTF tool) and ``scene.json`` (instances, regions, materials and the group order).
Scans (HM3D, Matterport3D) are not saved this way: they are read from their original files every time (see
`ego2map.scenes.scans`), and their instance labels live on a separate `SemanticMesh`.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ego2map.errors import SceneError
from ego2map.fileio import atomic_write
from ego2map.scenes.categories import MPCAT40

FORMAT_VERSION = 1
GLB_NAME = "scene.glb"
JSON_NAME = "scene.json"


@dataclass
class Material:
    """A base colour (linear RGB in [0, 1]) optionally multiplied by a texture sampled with the mesh UVs."""

    name: str
    color: tuple[float, float, float]
    texture: int | None = None


@dataclass
class Instance:
    """One labelled object; ``category`` is an mpcat40 id, ``region`` the index of its room (-1 for none)."""

    id: int
    name: str
    category: int
    region: int = -1


@dataclass
class Region:
    """A room: its kind (``bedroom``, ``kitchen`` …) and axis-aligned floor bounds ``(xmin, zmin, xmax, zmax)``."""

    id: int
    kind: str
    bounds: tuple[float, float, float, float]
    floor_height: float = 0.0


@dataclass
class SemanticMesh:
    """The labelled geometry of a scan, separate from its RGB mesh (HM3D's ``.semantic.glb``, MP3D's PLY).

    A face takes its instance from ``id_textures[face_texture]`` sampled per pixel at the UVs with nearest
    filtering (images top row first, UVs with v up, as for `Scene` textures), or from ``face_instance``
    where ``face_texture`` is -1. For textured faces ``face_instance`` holds the instance at the face's
    centroid: good enough for bounding boxes and plans, never used for rendering.
    """

    vertices: np.ndarray  # (V, 3) float32
    faces: np.ndarray  # (F, 3) int32
    face_instance: np.ndarray  # (F,) int32
    uvs: np.ndarray | None = None  # (V, 2) float32; needed when any face is textured
    face_texture: np.ndarray | None = None  # (F,) int32, -1 for untextured faces; None: all untextured
    id_textures: list[np.ndarray] = field(default_factory=list)  # (H, W) int32 instance ids each

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float32)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int32)
        self.face_instance = np.ascontiguousarray(self.face_instance, dtype=np.int32)
        if self.face_texture is None:
            self.face_texture = np.full(len(self.faces), -1, np.int32)
        self.face_texture = np.ascontiguousarray(self.face_texture, dtype=np.int32)
        if self.uvs is None:
            self.uvs = np.zeros((len(self.vertices), 2), np.float32)
        self.uvs = np.ascontiguousarray(self.uvs, dtype=np.float32)
        self.id_textures = [np.ascontiguousarray(t, dtype=np.int32) for t in self.id_textures]

    def validate(self, instances: dict[int, Instance]) -> None:
        """Raise `SceneError` when arrays disagree or ids are missing from ``instances``."""
        v, f = self.vertices, self.faces
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
            raise SceneError(f"semantic mesh arrays have wrong shapes: vertices {v.shape}, faces {f.shape}")
        if self.uvs.shape != (len(v), 2):
            raise SceneError(f"semantic mesh uvs have shape {self.uvs.shape}, expected ({len(v)}, 2)")
        if self.face_instance.shape != (len(f),) or self.face_texture.shape != (len(f),):
            raise SceneError("semantic mesh face_instance and face_texture need one entry per face")
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            raise SceneError("semantic mesh faces reference vertices that do not exist")
        if len(f) and (self.face_texture.min() < -1 or self.face_texture.max() >= len(self.id_textures)):
            raise SceneError("semantic mesh faces reference id textures that do not exist")
        for t in self.id_textures:
            if t.ndim != 2:
                raise SceneError(f"semantic id textures must be (H, W) arrays, got {t.shape}")
        # Counting, not np.unique: id textures of scans hold tens of millions of texels.
        top = max(instances, default=0)
        seen = np.zeros(top + 1, bool)
        for ids in (self.face_instance, *self.id_textures):
            if ids.size and (ids.min() < 0 or ids.max() > top):
                raise SceneError(f"semantic mesh references instance ids outside 0..{top}")
            seen |= np.bincount(ids.ravel(), minlength=top + 1) > 0
        missing = set(np.flatnonzero(seen).tolist()) - set(instances) - {0}
        if missing:
            raise SceneError(f"semantic mesh references instances missing from the instance table: "
                             f"{sorted(missing)[:5]}")

    def instance_bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(lo (P, 3), hi (P, 3), instance (P,))``: the box of each instance's faces (by ``face_instance``)."""
        ids, part = np.unique(self.face_instance, return_inverse=True)
        tri = self.vertices[self.faces]
        lo, hi = np.full((len(ids), 3), np.inf, np.float32), np.full((len(ids), 3), -np.inf, np.float32)
        np.minimum.at(lo, part, tri.min(axis=1))
        np.maximum.at(hi, part, tri.max(axis=1))
        keep = ids != 0
        return lo[keep], hi[keep], ids[keep].astype(np.int32)


@dataclass
class Scene:
    """A labelled triangle mesh in the world frame (metres, y up).

    Instance id 0 is reserved for "no instance"; every face of a well-formed scene names a listed instance.
    ``lit`` says whether the renderer should shade by the light direction (procedural houses) or show the
    texture colours as they are (scans, whose lighting is baked in). ``semantic``, when set, is the labelled
    geometry the renderer draws the instance image from (scans); the main mesh's ``face_instance`` is then
    unused (0). ``closed_solids`` says whether every object is a closed surface with outward faces, which lets
    the navigation grid block the inside of solids; scans are open surfaces of uncertain winding.
    """

    vertices: np.ndarray  # (V, 3) float32
    faces: np.ndarray  # (F, 3) int32
    uvs: np.ndarray  # (V, 2) float32
    face_material: np.ndarray  # (F,) int32
    face_instance: np.ndarray  # (F,) int32
    materials: list[Material]
    textures: list[np.ndarray]  # (H, W, 3) uint8 each
    instances: dict[int, Instance]
    regions: list[Region] = field(default_factory=list)
    lit: bool = True
    light_dir: tuple[float, float, float] = (-0.4, -1.0, -0.3)
    meta: dict = field(default_factory=dict)
    semantic: SemanticMesh | None = None
    closed_solids: bool = True

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float32)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int32)
        self.uvs = np.ascontiguousarray(self.uvs, dtype=np.float32)
        self.face_material = np.ascontiguousarray(self.face_material, dtype=np.int32)
        self.face_instance = np.ascontiguousarray(self.face_instance, dtype=np.int32)
        self.validate()

    def validate(self) -> None:
        """Raise `SceneError` when arrays disagree in shape or reference missing entries."""
        v, f = self.vertices, self.faces
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
            raise SceneError(f"scene arrays have wrong shapes: vertices {v.shape}, faces {f.shape}")
        if self.uvs.shape != (len(v), 2):
            raise SceneError(f"scene uvs have shape {self.uvs.shape}, expected ({len(v)}, 2)")
        if self.face_material.shape != (len(f),) or self.face_instance.shape != (len(f),):
            raise SceneError("face_material and face_instance need one entry per face")
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            raise SceneError("faces reference vertices that do not exist")
        if len(f) and (self.face_material.min() < 0 or self.face_material.max() >= len(self.materials)):
            raise SceneError("faces reference materials that do not exist")
        missing = set(np.unique(self.face_instance).tolist()) - set(self.instances) - {0}
        if missing:
            raise SceneError(f"faces reference instances missing from the instance table: {sorted(missing)[:5]}")
        for m in self.materials:
            if m.texture is not None and not 0 <= m.texture < len(self.textures):
                raise SceneError(f"material {m.name!r} references texture {m.texture}, which does not exist")
        for inst in self.instances.values():
            if not 0 <= inst.category < len(MPCAT40):
                raise SceneError(f"instance {inst.id} has category {inst.category}, not an mpcat40 id")
        if self.semantic is not None:
            self.semantic.validate(self.instances)

    @property
    def scene_id(self) -> str:
        """A short identifier (``meta['id']``, else ``'scene'``)."""
        return str(self.meta.get("id", "scene"))

    def category_lut(self) -> np.ndarray:
        """Array mapping instance id -> mpcat40 category id (0 for unused ids and for id 0)."""
        lut = np.zeros(max(self.instances, default=0) + 1, dtype=np.int32)
        for inst in self.instances.values():
            lut[inst.id] = inst.category
        return lut

    def face_normals(self) -> np.ndarray:
        """Unit normal of every face (zero for degenerate faces)."""
        tri = self.vertices[self.faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)

    def bounds(self) -> np.ndarray:
        """``[[xmin, ymin, zmin], [xmax, ymax, zmax]]`` of the vertices."""
        return np.stack([self.vertices.min(0), self.vertices.max(0)])

    def part_bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Bounding boxes of the connected parts (faces linked by shared vertices) of the mesh.

        Returns ``(lo (P, 3), hi (P, 3), instance (P,))``; a part spanning several instances is listed under
        the last of them, which does not happen in procedural houses (every primitive has its own vertices).
        A scan's mesh is one connected sheet, so with a semantic mesh the parts are its instances instead.
        """
        if self.semantic is not None:
            return self.semantic.instance_bounds()
        f = self.faces
        nf, nv = len(f), len(self.vertices)
        rows = np.repeat(np.arange(nf), 3)
        graph = coo_matrix((np.ones(3 * nf), (rows, f.ravel() + nf)), shape=(nf + nv, nf + nv))
        _, labels = connected_components(graph, directed=False)
        _, part = np.unique(labels[:nf], return_inverse=True)
        tri = self.vertices[f]
        n = int(part.max()) + 1 if nf else 0
        lo, hi = np.full((n, 3), np.inf, np.float32), np.full((n, 3), -np.inf, np.float32)
        np.minimum.at(lo, part, tri.min(axis=1))
        np.maximum.at(hi, part, tri.max(axis=1))
        inst = np.zeros(n, np.int32)
        inst[part] = self.face_instance
        return lo, hi, inst

    def groups(self) -> list[tuple[int, int, np.ndarray]]:
        """Faces split by (instance, material), sorted by both: the order in which scenes are saved."""
        key = self.face_instance.astype(np.int64) * (len(self.materials) + 1) + self.face_material
        order = np.argsort(key, kind="stable")
        sorted_key = key[order]
        starts = np.flatnonzero(np.r_[True, sorted_key[1:] != sorted_key[:-1]])
        ends = np.r_[starts[1:], len(order)]
        return [
            (int(self.face_instance[order[s]]), int(self.face_material[order[s]]), order[s:e])
            for s, e in zip(starts, ends)
        ]

    def canonical(self) -> Scene:
        """The same scene with faces ordered by group and vertices re-indexed per group (what `load_scene` returns)."""
        parts = []
        for inst, mat, idx in self.groups():
            used, local = np.unique(self.faces[idx], return_inverse=True)
            parts.append((inst, mat, self.vertices[used], self.uvs[used], local.reshape(-1, 3)))
        return _assemble(
            parts, materials=list(self.materials), textures=list(self.textures), instances=dict(self.instances),
            regions=list(self.regions), lit=self.lit, light_dir=self.light_dir, meta=dict(self.meta),
            semantic=self.semantic, closed_solids=self.closed_solids,
        )

    def save(self, folder: str | os.PathLike) -> Path:
        """Write ``scene.glb`` and ``scene.json`` into ``folder`` (created), each atomically.

        Scenes with a semantic mesh (scans) are refused: they are read from their original files each time.
        """
        if self.semantic is not None:
            raise SceneError("scans are not saved as ego2map scenes: they are read from their original files; "
                             "pass the hm3d:PATH or mp3d:PATH spec wherever a scene is expected")
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        canon = self.canonical()
        pbr = [_pbr_material(m, canon.textures) for m in canon.materials]
        tm_scene = trimesh.Scene()
        names = []
        for inst, mat, idx in canon.groups():
            lo, hi = int(canon.faces[idx].min()), int(canon.faces[idx].max()) + 1
            mesh = trimesh.Trimesh(
                vertices=canon.vertices[lo:hi], faces=canon.faces[idx] - lo, process=False,
                visual=trimesh.visual.TextureVisuals(uv=canon.uvs[lo:hi], material=pbr[mat]),
            )
            name = f"inst{inst}_mat{mat}"
            tm_scene.add_geometry(mesh, geom_name=name, node_name=name)
            names.append(name)
        sidecar = {
            "format": "ego2map-scene",
            "version": FORMAT_VERSION,
            "groups": names,
            "materials": [asdict(m) for m in canon.materials],
            "instances": [asdict(i) for i in sorted(canon.instances.values(), key=lambda i: i.id)],
            "regions": [asdict(r) for r in canon.regions],
            "lit": canon.lit,
            "light_dir": list(canon.light_dir),
            "closed_solids": canon.closed_solids,
            "meta": canon.meta,
        }
        atomic_write(folder / GLB_NAME, tm_scene.export(file_type="glb"))
        atomic_write(folder / JSON_NAME, json.dumps(sidecar, indent=1).encode())
        return folder


def _pbr_material(m: Material, textures: list[np.ndarray]) -> trimesh.visual.material.PBRMaterial:
    image = Image.fromarray(textures[m.texture]) if m.texture is not None else None
    rgba = [*(float(c) for c in m.color), 1.0]
    return trimesh.visual.material.PBRMaterial(
        name=m.name, baseColorFactor=rgba, baseColorTexture=image, metallicFactor=0.0, roughnessFactor=1.0
    )


def load_scene(folder: str | os.PathLike) -> Scene:
    """Read a scene folder written by `Scene.save`; `SceneError` names the missing or malformed file."""
    folder = Path(folder)
    glb, side = folder / GLB_NAME, folder / JSON_NAME
    for p in (glb, side):
        if not p.is_file():
            raise SceneError(f"scene file not found: {p} (make one with `ego2map scene generate --out {folder}`)")
    try:
        meta = json.loads(side.read_text())
        if meta.get("format") != "ego2map-scene":
            raise ValueError("not an ego2map scene sidecar")
        if meta.get("version") != FORMAT_VERSION:
            raise ValueError(f"format version {meta.get('version')}, this ego2map reads {FORMAT_VERSION}")
        materials = [Material(m["name"], tuple(m["color"]), m["texture"]) for m in meta["materials"]]
        instances = {i["id"]: Instance(i["id"], i["name"], i["category"], i.get("region", -1))
                     for i in meta["instances"]}
        regions = [Region(r["id"], r["kind"], tuple(r["bounds"]), r.get("floor_height", 0.0))
                   for r in meta["regions"]]
        names = list(meta["groups"])
    except (ValueError, KeyError, TypeError) as exc:
        raise SceneError(f"malformed scene sidecar {side}: {exc}; regenerate or re-save the scene") from None
    try:
        tm_scene = trimesh.load(glb, file_type="glb", force="scene", process=False)
    except Exception as exc:  # trimesh raises many types for a bad file
        raise SceneError(f"malformed scene mesh {glb}: {exc}; regenerate or re-save the scene") from None
    n_textures = 1 + max((m.texture for m in materials if m.texture is not None), default=-1)
    textures: list[np.ndarray | None] = [None] * n_textures
    parts = []
    for name in names:
        geom = tm_scene.geometry.get(name)
        if geom is None:
            raise SceneError(f"scene mesh {glb} lacks the group {name!r} its sidecar lists; re-save the scene")
        inst, mat = (int(s) for s in name[len("inst"):].split("_mat"))
        uv = getattr(geom.visual, "uv", None)
        uv = np.zeros((len(geom.vertices), 2)) if uv is None else uv
        parts.append((inst, mat, np.asarray(geom.vertices), np.asarray(uv), np.asarray(geom.faces)))
        tex = materials[mat].texture
        if tex is not None and textures[tex] is None:
            image = getattr(geom.visual.material, "baseColorTexture", None)
            if image is None:
                raise SceneError(f"scene mesh {glb}: group {name!r} lost its texture; re-save the scene")
            textures[tex] = np.asarray(image.convert("RGB"), dtype=np.uint8)
    if any(t is None for t in textures):
        raise SceneError(f"scene mesh {glb} lacks textures its sidecar lists; re-save the scene")
    return _assemble(
        parts, materials=materials, textures=textures, instances=instances, regions=regions,
        lit=bool(meta.get("lit", True)), light_dir=tuple(meta.get("light_dir", (-0.4, -1.0, -0.3))),
        meta=dict(meta.get("meta", {})), closed_solids=bool(meta.get("closed_solids", True)),
    )


def _assemble(parts: list[tuple[int, int, np.ndarray, np.ndarray, np.ndarray]], **fields) -> Scene:
    """Build a scene from (instance, material, vertices, uvs, local faces) groups laid end to end."""
    offsets = np.cumsum([0] + [len(p[2]) for p in parts])
    if not parts:
        return Scene(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3)), uvs=np.zeros((0, 2)),
                     face_material=np.zeros(0), face_instance=np.zeros(0), **fields)
    return Scene(
        vertices=np.concatenate([p[2] for p in parts]),
        faces=np.concatenate([p[4] + off for p, off in zip(parts, offsets)]),
        uvs=np.concatenate([p[3] for p in parts]),
        face_material=np.concatenate([np.full(len(p[4]), p[1]) for p in parts]),
        face_instance=np.concatenate([np.full(len(p[4]), p[0]) for p in parts]),
        **fields,
    )
