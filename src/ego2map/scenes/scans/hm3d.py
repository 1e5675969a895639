"""HM3D v0.2 scene folders (``NNNNN-<hash>/``) with the HM3D-Semantics release, read into a `Scene`.

RGB comes from the plain ``<hash>.glb`` (JPEG/PNG textures); ``<hash>.basis.glb`` holds Basis-compressed
textures that cannot be decoded here. Labels come from ``<hash>.semantic.glb``, whose textures paint every
instance in its own colour, and ``<hash>.semantic.txt``: a header line with ``HM3D Semantic Annotations``,
then ``<id>,<RRGGBB>,"<raw category>",<region>`` per instance. Texels black or of a colour the txt does not
list are "no instance" (the second kind is counted in a warning). Both GLBs are z-up, as habitat-sim's HM3D
stage configs state; see `ego2map.scenes.scans.gltf`.
"""

from __future__ import annotations

import csv
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ego2map.errors import SceneError
from ego2map.scenes.categories import MPCAT40
from ego2map.scenes.scans.categories import CategoryMapper
from ego2map.scenes.scans.common import region_boxes, regions_from, rgb_mesh, warn
from ego2map.scenes.scans.gltf import Glb
from ego2map.scenes.scene import Instance, Scene, SemanticMesh

HEADER = "HM3D Semantic Annotations"
FOLDER = re.compile(r"^(\d{5})-([A-Za-z0-9]+)$")
SPLITS = {"train": range(0, 800), "val": range(800, 900)}
BASIS_HINT = "use the plain <hash>.glb of the HM3D v0.2 release (hm3d-<split>-glb-v0.2) instead"


@dataclass(frozen=True)
class HM3DFolder:
    """The files of one scene folder; ``number`` is the folder's 5-digit index (None if it has none)."""

    folder: Path
    number: int | None
    glb: Path
    semantic_glb: Path
    semantic_txt: Path


def hm3d_folder(folder: str | os.PathLike) -> HM3DFolder:
    """Locate the files of an HM3D scene folder; `SceneError` names what is missing and where to get it."""
    folder = Path(folder)
    if not folder.is_dir():
        raise SceneError(f"HM3D scene folder not found: {folder} (expected a folder like "
                         f".../hm3d/train/00006-HkseAnWCgqk)")
    m = FOLDER.match(folder.name)
    if m:
        number, key = int(m.group(1)), m.group(2)
    else:
        found = sorted(folder.glob("*.semantic.txt")) or sorted(folder.glob("*.semantic.glb"))
        if not found:
            raise SceneError(f"{folder} is not an HM3D scene folder: its name is not NNNNN-<hash> and it holds "
                             f"no <hash>.semantic.txt")
        number, key = None, found[0].name.split(".")[0]
    glb, basis = folder / f"{key}.glb", folder / f"{key}.basis.glb"
    if not glb.is_file():
        if basis.is_file():
            raise SceneError(f"{folder} has only {basis.name}, whose Basis-compressed textures ego2map cannot "
                             f"decode; {BASIS_HINT}")
        raise SceneError(f"HM3D mesh not found: {glb} (download the scene's plain GLB, hm3d-<split>-glb-v0.2)")
    sem_glb, sem_txt = folder / f"{key}.semantic.glb", folder / f"{key}.semantic.txt"
    for p in (sem_glb, sem_txt):
        if not p.is_file():
            raise SceneError(f"HM3D semantic file not found: {p}; only scenes of HM3D-Semantics v0.2 "
                             f"(hm3d-<split>-semantic-annots-v0.2) can be used")
    return HM3DFolder(folder, number, glb, sem_glb, sem_txt)


def read_semantic_txt(path: str | os.PathLike) -> list[tuple[int, int, str, int]]:
    """``(instance id, 0xRRGGBB colour, raw category, region)`` per line of an HM3D ``.semantic.txt``."""
    path = Path(path)
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    if not lines or HEADER not in lines[0]:
        raise SceneError(f"{path} does not start with the header {HEADER!r}; is it an HM3D-Semantics v0.2 "
                         f"annotation file?")
    rows, ids, colors = [], set(), set()
    for number, row in enumerate(csv.reader(lines[1:]), start=2):
        if not row or not "".join(row).strip():
            continue
        try:
            if len(row) != 4:
                raise ValueError(f"{len(row)} fields")
            iid, color, name, region = int(row[0]), int(row[1].strip().lstrip("#"), 16), row[2].strip(), int(row[3])
        except ValueError as exc:
            raise SceneError(f"{path}, line {number}: expected <id>,<RRGGBB>,\"<category>\",<region> ({exc})") from None
        if iid <= 0 or iid in ids or color in colors or not 0 <= color <= 0xFFFFFF:
            raise SceneError(f"{path}, line {number}: instance id {iid} or colour {row[1]} is invalid or repeated "
                             f"(ids start at 1; each id and colour appears once)")
        ids.add(iid)
        colors.add(color)
        rows.append((iid, color, name, region))
    return rows


class _ColorIds:
    """Instance ids of RGB colours through a dense 2^24-entry table (-1 for unlisted colours, black is 0)."""

    def __init__(self, rows: list[tuple[int, int, str, int]]) -> None:
        self.lut = np.full(1 << 24, -1, np.int32)
        self.lut[0] = 0
        for iid, color, _, _ in rows:
            self.lut[color] = iid

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        key = (rgb[..., 0].astype(np.int32) << 16) | (rgb[..., 1].astype(np.int32) << 8) | rgb[..., 2]
        return self.lut[key]


def _texel_ids(tex: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Nearest texels of ``tex`` (top row first) at UVs with v up, wrapping as GL_REPEAT does."""
    h, w = tex.shape
    col = np.floor(uv[:, 0] * w).astype(np.int64) % w
    row = (h - 1 - np.floor(uv[:, 1] * h).astype(np.int64)) % h
    return tex[row, col]


def semantic_mesh(glb: Glb, ids: _ColorIds, meta: dict) -> SemanticMesh:
    """The labelled mesh of a ``.semantic.glb``: id textures where a primitive has one, else vertex colours."""
    verts, faces, uvs, face_tex, face_inst = [], [], [], [], []
    id_textures: list[np.ndarray] = []
    by_image: dict[int, int] = {}
    unknown, texels, example, uncoloured, offset = 0, 0, None, 0, 0
    for p in glb.primitives():
        if not len(p.triangles):
            continue
        image = glb.base_color(p.material)[1] if p.material is not None else None
        n = len(p.triangles)
        uv = p.uvs if p.uvs is not None else np.zeros((len(p.positions), 2), np.float32)
        if image is not None and p.uvs is not None:
            if image not in by_image:
                rgb = glb.image(image)
                tex = ids(rgb)
                bad = tex < 0
                if bad.any():
                    unknown += int(bad.sum())
                    if example is None:
                        example = "#{:02x}{:02x}{:02x}".format(*rgb[bad][0])
                    tex[bad] = 0
                texels += tex.size
                if glb.image_is_lossy(image):
                    warn(meta, f"{glb.path}: semantic texture {image} is a JPEG, whose colours are not exact; "
                               f"instance edges may be wrong")
                by_image[image] = len(id_textures)
                id_textures.append(tex)
            t = by_image[image]
            centroid_uv = uv[p.triangles].mean(axis=1)
            face_inst.append(_texel_ids(id_textures[t], centroid_uv))
            face_tex.append(np.full(n, t, np.int32))
        else:
            if p.colors is not None:
                corner = ids(np.round(np.clip(p.colors, 0, 1) * 255).astype(np.uint8))[p.triangles]
                # A face whose corners disagree takes the colour two of them share, else its first corner's.
                inst = np.where(corner[:, 1] == corner[:, 2], corner[:, 1], corner[:, 0])
                unknown_faces = inst < 0
                unknown += int(unknown_faces.sum())
                texels += n
                inst = np.where(unknown_faces, 0, inst)
            else:
                uncoloured += n
                inst = np.zeros(n, np.int32)
            face_inst.append(inst.astype(np.int32))
            face_tex.append(np.full(n, -1, np.int32))
        verts.append(p.positions)
        uvs.append(uv)
        faces.append(p.triangles + offset)
        offset += len(p.positions)
    if not faces:
        raise SceneError(f"{glb.path} holds no triangles; is it the scene's .semantic.glb?")
    if unknown:
        warn(meta, f"{glb.path}: {unknown} of {texels} texels or faces ({100 * unknown / max(texels, 1):.2f} %) "
                   f"have colours the semantic.txt does not list (e.g. {example or 'in vertex colours'}); they "
                   f"render as no instance")
    if uncoloured:
        warn(meta, f"{glb.path}: {uncoloured} faces have neither an instance texture nor vertex colours; they "
                   f"render as no instance")
    return SemanticMesh(np.concatenate(verts), np.concatenate(faces), np.concatenate(face_inst),
                        uvs=np.concatenate(uvs), face_texture=np.concatenate(face_tex), id_textures=id_textures)


def load_hm3d(folder: str | os.PathLike, category_map: str | os.PathLike | None = None) -> Scene:
    """Read an HM3D scene folder; raw categories map to mpcat40 through ``category_map`` (see `CategoryMapper`)."""
    files = hm3d_folder(folder)
    rows = read_semantic_txt(files.semantic_txt)
    mapper = CategoryMapper(category_map)
    meta: dict = {"id": f"hm3d-{files.folder.name}", "source": "hm3d", "folder": str(files.folder)}
    rgb = rgb_mesh(Glb(files.glb, BASIS_HINT))
    semantic = semantic_mesh(Glb(files.semantic_glb, BASIS_HINT), _ColorIds(rows), meta)
    categories = {iid: mapper(name) for iid, _, name, _ in rows}
    report = mapper.report()
    if report:
        warn(meta, f"{files.semantic_txt}: {report}")
    meta["unmatched_categories"] = dict(mapper.unmatched)
    region_ids = sorted({r for _, _, _, r in rows if r >= 0})
    region_of = {r: k for k, r in enumerate(region_ids)}
    lut_region = np.full(max(categories, default=0) + 1, -1, np.int64)
    lut_category = np.zeros(len(lut_region), np.int64)
    for iid, _, _, r in rows:
        lut_region[iid] = region_of.get(r, -1)
        lut_category[iid] = categories[iid]
    face_region = np.where(semantic.face_instance > 0, lut_region[semantic.face_instance], -1)
    boxes = region_boxes(semantic.vertices, semantic.faces, face_region, lut_category[semantic.face_instance],
                         len(region_ids))
    regions, index = regions_from(boxes, ["room"] * len(region_ids))
    instances = {iid: Instance(iid, name or MPCAT40[categories[iid]], categories[iid],
                               index.get(region_of.get(r, -1), -1))
                 for iid, _, name, r in rows}
    return Scene(**rgb, instances=instances, regions=regions, lit=False, meta=meta, semantic=semantic,
                 closed_solids=False)
