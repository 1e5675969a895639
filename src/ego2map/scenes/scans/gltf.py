"""A small binary-glTF (GLB) reader for scans: triangles, UVs, vertex colours and base-colour textures.

Written against the glTF 2.0 specification rather than through trimesh, for three reasons: arrays are
read as views of the file's binary chunk (millions of triangles load in about a second), node transforms
are applied exactly as the scene graph states them, and what cannot be decoded (Basis/KTX2 textures, Draco
or meshopt compression, missing images) is reported by name instead of being dropped.

Positions come out in the world frame of ego2map: the node transforms first, then `Z_UP`, the rotation
that habitat-sim applies to MP3D and HM3D stages (their configs declare up +z, front +y; habitat's frame
has up +y, front −z), which maps an asset point (x, y, z) to (x, z, −y). UVs come out with v up (glTF's
v runs down from the image's top row), the convention of `Scene.uvs`.
"""

from __future__ import annotations

import base64
import io
import json
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from ego2map.errors import SceneError

Z_UP = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], np.float64)

_COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
_BASIS = ("image/ktx2", "image/x-basis", "image/basis")
_UNSUPPORTED = {"KHR_draco_mesh_compression": "Draco-compressed meshes",
                "EXT_meshopt_compression": "meshopt-compressed buffers",
                "KHR_mesh_quantization": "quantised vertex attributes"}


@dataclass
class Primitive:
    """One triangle list in the world frame; ``uvs`` (v up) and ``colors`` (RGB in [0, 1]) may be absent."""

    positions: np.ndarray  # (N, 3) float32
    triangles: np.ndarray  # (T, 3) int64, indices into positions
    uvs: np.ndarray | None
    colors: np.ndarray | None
    material: int | None


class Glb:
    """A parsed GLB file; `SceneError` names the file and what is wrong with it."""

    def __init__(self, path: str | Path, basis_hint: str = "") -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise SceneError(f"scan file not found: {self.path}")
        data = self.path.read_bytes()
        if len(data) < 20 or data[:4] != b"glTF":
            raise SceneError(f"{self.path} is not a binary glTF (GLB) file; re-export or re-download it")
        version, length = struct.unpack_from("<II", data, 4)
        if version != 2 or length > len(data):
            raise SceneError(f"{self.path}: glTF version {version}, or truncated ({len(data)} of {length} "
                             f"bytes); ego2map reads complete glTF 2.0 GLB files")
        self.json: dict = {}
        self.bin = memoryview(b"")
        offset = 12
        while offset + 8 <= length:
            size, kind = struct.unpack_from("<II", data, offset)
            chunk = memoryview(data)[offset + 8 : offset + 8 + size]
            if kind == 0x4E4F534A:
                try:
                    self.json = json.loads(bytes(chunk))
                except ValueError as exc:
                    raise SceneError(f"{self.path}: malformed glTF JSON ({exc})") from None
            elif kind == 0x004E4942:
                self.bin = chunk
            offset += 8 + size + (-size % 4)
        self._basis_hint = basis_hint or "use the plain GLB of the same release"
        self._check_extensions()
        self._images: dict[int, np.ndarray] = {}

    def _check_extensions(self) -> None:
        used = set(self.json.get("extensionsUsed", [])) | set(self.json.get("extensionsRequired", []))
        basis = any("basis" in e.lower() for e in used) or any(
            im.get("mimeType") in _BASIS or str(im.get("uri", "")).endswith((".ktx2", ".basis"))
            for im in self.json.get("images", []))
        if basis:
            raise SceneError(f"{self.path} has Basis-compressed textures, which ego2map cannot decode; "
                             f"{self._basis_hint}")
        for ext, what in _UNSUPPORTED.items():
            if ext in used:
                raise SceneError(f"{self.path} uses {what} ({ext}), which ego2map cannot read; decompress it "
                                 f"first (e.g. `gltf-transform copy in.glb out.glb`)")

    # -- accessors ----------------------------------------------------------------------------------------------

    def accessor(self, index: int) -> np.ndarray:
        """The accessor's elements as an (count, width) array (normalised integers scaled to [0, 1])."""
        try:
            acc = self.json["accessors"][index]
            dtype = np.dtype(_COMPONENTS[acc["componentType"]])
            width, count = _WIDTH[acc["type"]], int(acc["count"])
        except (KeyError, IndexError, TypeError):
            raise SceneError(f"{self.path}: accessor {index} is missing or malformed") from None
        if "sparse" in acc:
            raise SceneError(f"{self.path}: sparse accessors are not supported; re-export the file without them")
        if "bufferView" not in acc:
            out = np.zeros((count, width), dtype)
        else:
            view = self.json["bufferViews"][acc["bufferView"]]
            if view.get("buffer", 0) != 0 or "uri" in self.json["buffers"][view.get("buffer", 0)]:
                raise SceneError(f"{self.path}: external buffers are not supported; pack the file as one GLB")
            start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
            stride = view.get("byteStride") or dtype.itemsize * width
            end = start + stride * (count - 1) + dtype.itemsize * width if count else start
            if end > len(self.bin) or end > view.get("byteOffset", 0) + view["byteLength"]:
                raise SceneError(f"{self.path}: accessor {index} runs past its buffer; the file is truncated")
            out = np.ndarray((count, width), dtype, buffer=self.bin, offset=start, strides=(stride, dtype.itemsize))
        if acc.get("normalized") and dtype.kind in "iu":
            return out.astype(np.float32) / np.float32(np.iinfo(dtype).max)
        return out

    # -- scene graph --------------------------------------------------------------------------------------------

    def primitives(self) -> list[Primitive]:
        """Every triangle primitive the default scene instantiates, transformed into the world frame."""
        nodes = self.json.get("nodes", [])
        scenes = self.json.get("scenes")
        if scenes:
            roots = scenes[self.json.get("scene", 0)].get("nodes", [])
        else:  # no scene: every node that is nobody's child is a root
            children = {c for n in nodes for c in n.get("children", [])}
            roots = [i for i in range(len(nodes)) if i not in children]
        out: list[Primitive] = []
        stack = [(int(r), Z_UP) for r in roots]
        while stack:
            index, parent = stack.pop()
            node = nodes[index]
            world = parent @ _node_matrix(node)
            stack.extend((int(c), world) for c in node.get("children", []))
            if "mesh" in node:
                for prim in self.json["meshes"][node["mesh"]].get("primitives", []):
                    p = self._primitive(prim, world)
                    if p is not None:
                        out.append(p)
        return out

    def _primitive(self, prim: dict, world: np.ndarray) -> Primitive | None:
        attrs = prim.get("attributes", {})
        mode = prim.get("mode", 4)
        if mode not in (4, 5, 6) or "POSITION" not in attrs:
            return None  # points and lines carry no surface
        pos = self.accessor(attrs["POSITION"]).astype(np.float64)
        positions = (pos @ world[:3, :3].T + world[:3, 3]).astype(np.float32)
        idx = (self.accessor(prim["indices"]).reshape(-1).astype(np.int64) if "indices" in prim
               else np.arange(len(pos), dtype=np.int64))
        triangles = _triangles(idx, mode)
        if len(triangles) and (triangles.min() < 0 or triangles.max() >= len(pos)):
            raise SceneError(f"{self.path}: a primitive indexes vertices that do not exist")
        if np.linalg.det(world[:3, :3]) < 0:  # a mirroring transform flips the winding
            triangles = triangles[:, ::-1]
        material = prim.get("material")
        uvs = None
        coord = self.base_color(material)[2] if material is not None else 0
        if f"TEXCOORD_{coord}" in attrs:
            uv = self.accessor(attrs[f"TEXCOORD_{coord}"]).astype(np.float32)
            uvs = np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1)
        colors = self.accessor(attrs["COLOR_0"])[:, :3].astype(np.float32) if "COLOR_0" in attrs else None
        return Primitive(positions, triangles, uvs, colors, material)

    # -- materials and images -----------------------------------------------------------------------------------

    def base_color(self, material: int) -> tuple[tuple[float, float, float], int | None, int]:
        """(colour factor, image index or None, texcoord set) of a material's base (or diffuse) colour."""
        try:
            mat = self.json["materials"][material]
        except (KeyError, IndexError, TypeError):
            raise SceneError(f"{self.path}: a primitive names material {material}, which does not exist") from None
        pbr = mat.get("pbrMetallicRoughness", {})
        gloss = mat.get("extensions", {}).get("KHR_materials_pbrSpecularGlossiness", {})
        factor = pbr.get("baseColorFactor", gloss.get("diffuseFactor", [1.0, 1.0, 1.0, 1.0]))
        ref = pbr.get("baseColorTexture", gloss.get("diffuseTexture"))
        image = None
        if ref is not None:
            try:
                texture = self.json["textures"][ref["index"]]
            except (KeyError, IndexError, TypeError):
                raise SceneError(f"{self.path}: material {material} names a texture that does not exist; the "
                                 f"file is damaged, re-download it") from None
            ext = texture.get("extensions", {})
            if any("basis" in e.lower() for e in ext):
                raise SceneError(f"{self.path} has Basis-compressed textures, which ego2map cannot decode; "
                                 f"{self._basis_hint}")
            image = texture.get("source")
            if image is None or not 0 <= image < len(self.json.get("images", [])):
                raise SceneError(f"{self.path}: material {material} has a texture without an image (missing "
                                 f"texture); the file is damaged, re-download it")
        return (float(factor[0]), float(factor[1]), float(factor[2])), image, int((ref or {}).get("texCoord", 0))

    def image(self, index: int) -> np.ndarray:
        """Image ``index`` decoded to (H, W, 3) uint8, top row first (decoded once, then cached)."""
        if index not in self._images:
            im = self.json["images"][index]
            if "bufferView" in im:
                view = self.json["bufferViews"][im["bufferView"]]
                start = view.get("byteOffset", 0)
                raw = bytes(self.bin[start : start + view["byteLength"]])
            elif str(im.get("uri", "")).startswith("data:"):
                raw = base64.b64decode(im["uri"].split(",", 1)[1])
            elif "uri" in im:
                file = self.path.parent / im["uri"]
                if not file.is_file():
                    raise SceneError(f"{self.path}: texture image {file} is missing; put it beside the GLB")
                raw = file.read_bytes()
            else:
                raise SceneError(f"{self.path}: image {index} has no data (missing texture)")
            try:
                with Image.open(io.BytesIO(raw)) as pil:
                    self._images[index] = np.asarray(pil.convert("RGB"), dtype=np.uint8)
            except Exception as exc:  # PIL raises many types for undecodable data
                raise SceneError(f"{self.path}: texture image {index} cannot be decoded ({exc}); the file is "
                                 f"damaged or uses an unsupported image format") from None
        return self._images[index]

    def image_is_lossy(self, index: int) -> bool:
        """Whether image ``index`` is stored as JPEG (whose colours are not exact)."""
        im = self.json["images"][index]
        return im.get("mimeType") == "image/jpeg" or str(im.get("uri", "")).lower().endswith((".jpg", ".jpeg"))


def _node_matrix(node: dict) -> np.ndarray:
    if "matrix" in node:
        return np.asarray(node["matrix"], np.float64).reshape(4, 4).T  # stored column by column
    x, y, z, w = node.get("rotation", (0.0, 0.0, 0.0, 1.0))
    rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    m = np.eye(4)
    m[:3, :3] = rot * np.asarray(node.get("scale", (1.0, 1.0, 1.0)), np.float64)
    m[:3, 3] = node.get("translation", (0.0, 0.0, 0.0))
    return m


def _triangles(idx: np.ndarray, mode: int) -> np.ndarray:
    """Triangle corner indices of a list (4), strip (5) or fan (6) of indices."""
    if mode == 4:
        return idx[: len(idx) // 3 * 3].reshape(-1, 3)
    k = np.arange(max(len(idx) - 2, 0))
    if mode == 5:  # every other strip triangle is wound the other way
        even = k % 2 == 0
        return np.stack([idx[k], np.where(even, idx[k + 1], idx[k + 2]), np.where(even, idx[k + 2], idx[k + 1])], 1)
    return np.stack([np.full(len(k), idx[0]), idx[k + 1], idx[k + 2]], axis=1)
