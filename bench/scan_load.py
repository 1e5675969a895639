"""Load a large synthetic HM3D-format scene: load time, peak memory, navigation-grid time, render frames/s.

A child process writes ``NNNNN-<hash>/`` into a temporary folder: a 20 m × 20 m house of 5 × 5 rooms whose
floor and walls are finely tessellated (about 1.8 M triangles), with four 1024² JPEG textures in the plain
GLB and two 1024² PNG instance textures in the semantic GLB (both z-up, as HM3D stores them). This process
then loads it with `load_hm3d`, builds the navigation grid and renders 320×320 RGB + depth + semantics from
32 poses an agent could take: feet on sampled navigable points (inside the rooms, clear of the walls), the
camera at its sensor height, random headings. It renders them twice: with the renderer's default frustum
culling of the chunked meshes (``..._culled``, with the mean fraction of triangles drawn) and drawing every
triangle (``chunk_triangles=None``, the figure before culling existed). Peak memory is the process's maximum
resident set size after each stage (``after_render``: the default renderer's). Prints one JSON line.

    python bench/scan_load.py [--cell 0.025]
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import resource
import struct
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from PIL import Image

ROOMS, ROOM, HEIGHT, TEX = 5, 4.0, 2.5, 1024


def _grid(n_u: int, n_v: int) -> tuple[np.ndarray, np.ndarray]:
    """(params (V, 2) in [0, 1]², triangles (T, 3)) of an n_u × n_v quad grid."""
    u, v = np.meshgrid(np.linspace(0, 1, n_u + 1), np.linspace(0, 1, n_v + 1), indexing="ij")
    params = np.stack([u.ravel(), v.ravel()], axis=1)
    i, j = np.meshgrid(np.arange(n_u), np.arange(n_v), indexing="ij")
    a = (i * (n_v + 1) + j).ravel()
    b, c, d = a + n_v + 1, a + n_v + 2, a + 1
    return params, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def _house(cell: float) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, int]]:
    """(world vertices, triangles, uvs, texture index) per part: 4 floor quadrants, then walls."""
    parts = []
    size = ROOMS * ROOM
    n = round(size / 2 / cell)
    params, tris = _grid(n, n)
    for q in range(4):  # floor quadrant q: CCW seen from above
        x0, z0 = (q % 2) * size / 2, (q // 2) * size / 2
        verts = np.stack([x0 + params[:, 0] * size / 2, np.zeros(len(params)), z0 + params[:, 1] * size / 2], 1)
        parts.append((verts, tris[:, ::-1], params.copy(), q))
    nw, nh = round(ROOM / (2 * cell)), round(HEIGHT / (2 * cell))
    wparams, wtris = _grid(nw, nh)
    for k in range(ROOMS + 1):
        for r in range(ROOMS):
            a = r * ROOM
            for along_x in (True, False):
                along = a + wparams[:, 0] * ROOM
                fixed = np.full(len(wparams), k * ROOM)
                y = wparams[:, 1] * HEIGHT
                verts = np.stack([along, y, fixed], 1) if along_x else np.stack([fixed, y, along], 1)
                parts.append((verts, wtris, wparams * 0.25, 0))
    return parts


def _glb(parts, images: list[tuple[bytes, str]]) -> bytes:
    """A GLB of one mesh with a primitive per part (z-up: world (x, y, z) stored as (x, −z, y))."""
    blobs, views, accessors, prims = [], [], [], []
    offset = 0

    def add(arr: np.ndarray, target: int | None, ctype: int, kind: str, minmax: bool = False) -> int:
        nonlocal offset
        data = np.ascontiguousarray(arr).tobytes()
        view = {"buffer": 0, "byteOffset": offset, "byteLength": len(data)}
        if target:
            view["target"] = target
        views.append(view)
        blobs.append(data + b"\0" * (-len(data) % 4))
        offset += len(blobs[-1])
        acc = {"bufferView": len(views) - 1, "componentType": ctype, "count": len(arr), "type": kind}
        if minmax:
            acc["min"], acc["max"] = arr.min(0).tolist(), arr.max(0).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    for verts, tris, uvs, tex in parts:
        stored = np.stack([verts[:, 0], -verts[:, 2], verts[:, 1]], 1).astype(np.float32)
        uv = np.stack([uvs[:, 0], 1 - uvs[:, 1]], 1).astype(np.float32)  # glTF's v runs down
        prims.append({"attributes": {"POSITION": add(stored, 34962, 5126, "VEC3", True),
                                     "TEXCOORD_0": add(uv, 34962, 5126, "VEC2")},
                      "indices": add(tris.astype(np.uint32).ravel(), 34963, 5125, "SCALAR"), "material": tex})
    image_entries = []
    for data, mime in images:
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(data)})
        blobs.append(data + b"\0" * (-len(data) % 4))
        offset += len(blobs[-1])
        image_entries.append({"bufferView": len(views) - 1, "mimeType": mime})
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
           "meshes": [{"primitives": prims}], "accessors": accessors, "bufferViews": views,
           "buffers": [{"byteLength": offset}], "images": image_entries,
           "textures": [{"source": i} for i in range(len(images))],
           "materials": [{"pbrMetallicRoughness": {"baseColorTexture": {"index": i}}} for i in range(len(images))]}
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    body = b"".join(blobs)
    return (b"glTF" + struct.pack("<II", 2, 12 + 8 + len(js) + 8 + len(body)) + struct.pack("<II", len(js), 0x4E4F534A)
            + js + struct.pack("<II", len(body), 0x004E4942) + body)


def _encode(image: np.ndarray, fmt: str) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format=fmt, **({"quality": 90} if fmt == "JPEG" else {}))
    return buf.getvalue()


def write_scene(root: Path, cell: float) -> Path:
    """Write the synthetic HM3D folder under ``root``; returns it."""
    folder = root / "00042-SynthHouse01"
    folder.mkdir(parents=True)
    parts = _house(cell)
    rng = np.random.default_rng(0)
    rgb = [_encode(rng.integers(0, 255, (TEX, TEX, 3), dtype=np.uint8), "JPEG") for _ in range(4)]
    (folder / "SynthHouse01.glb").write_bytes(_glb(parts, [(d, "image/jpeg") for d in rgb]))
    # Instance textures: texture 0 (floors) a 5 × 5 block per room per quadrant; texture 1 (walls) 8 × 8 blocks.
    lines, colors = ["HM3D Semantic Annotations"], {}
    for k in range(2 * 64):
        colors[k + 1] = int(rng.integers(1, 1 << 24))
        lines.append(f'{k + 1},{colors[k + 1]:06X},"{"floor" if k < 64 else "wall, painted"}",{k % 25}')
    (folder / "SynthHouse01.semantic.txt").write_text("\n".join(lines) + "\n")
    ids = np.arange(64).reshape(8, 8).repeat(TEX // 8, 0).repeat(TEX // 8, 1)
    ids_images = []
    for t in range(2):
        table = np.array([colors[t * 64 + k + 1] for k in range(64)])
        c = table[ids]
        ids_images.append(np.stack([(c >> 16) & 255, (c >> 8) & 255, c & 255], -1).astype(np.uint8))
    sem_parts = [(v, f, uv, 0 if i < 4 else 1) for i, (v, f, uv, _) in enumerate(parts)]
    (folder / "SynthHouse01.semantic.glb").write_bytes(
        _glb(sem_parts, [(_encode(im, "PNG"), "image/png") for im in ids_images]))
    return folder


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux reports KiB


def _fps(renderer, poses: list) -> float:
    """Frames per second of two batches of ``poses``, after one warm-up batch of four."""
    renderer.render_batch(poses[:4])
    start = time.perf_counter()
    for _ in range(2):
        renderer.render_batch(poses)
    return 2 * len(poses) / (time.perf_counter() - start)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cell", type=float, default=0.025, help="tessellation step in metres (smaller: more faces)")
    ap.add_argument("--write", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.write:
        write_scene(Path(args.write), args.cell)
        return
    from ego2map.scenes.scans import ScanWarning, load_hm3d
    from ego2map.sim.camera import CameraSpec, Pose, camera_position
    from ego2map.sim.pathfinder import PathFinder
    from ego2map.sim.renderer import CHUNK_CELL, Renderer

    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        subprocess.run([sys.executable, __file__, "--write", tmp, "--cell", str(args.cell)], check=True)
        write_s = time.perf_counter() - start
        folder = next(Path(tmp).iterdir())
        size_mb = sum(p.stat().st_size for p in folder.iterdir()) / 1e6
        rss0 = _rss_mib()
        start = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ScanWarning)
            scene = load_hm3d(folder)
        load_s = time.perf_counter() - start
        rss_load = _rss_mib()
        start = time.perf_counter()
        pf = PathFinder.from_scene(scene)
        nav_s = time.perf_counter() - start
        rss_nav = _rss_mib()
        spec = CameraSpec(width=320, height=320)
        rng = np.random.default_rng(0)
        poses = [Pose(tuple(pf.sample_navigable_point(rng)), float(rng.uniform(-math.pi, math.pi))) for _ in range(32)]
        eyes = np.array([camera_position(p, spec) for p in poses])
        size = ROOMS * ROOM
        if not (((eyes[:, [0, 2]] > 0) & (eyes[:, [0, 2]] < size)).all() and (eyes[:, 1] < HEIGHT).all()):
            raise SystemExit("bench poses must stand inside the house with the camera below the wall tops")
        start = time.perf_counter()
        renderer = Renderer(scene, spec)
        upload_s = time.perf_counter() - start
        drawn = float(np.mean([renderer.drawn_fraction(p) for p in poses]))
        culled_fps = _fps(renderer, poses)
        renderer.close()
        rss_render = _rss_mib()
        start = time.perf_counter()
        renderer = Renderer(scene, spec, chunk_triangles=None)
        whole_upload_s = time.perf_counter() - start
        fps = _fps(renderer, poses)
        renderer.close()
    print(json.dumps({
        "triangles_rgb": len(scene.faces), "triangles_semantic": len(scene.semantic.faces),
        "textures_rgb": len(scene.textures), "id_textures": len(scene.semantic.id_textures),
        "files_mb": round(size_mb, 1), "write_s": round(write_s, 1), "load_s": round(load_s, 2),
        "navgrid_s": round(nav_s, 2), "navigable_m2": round(pf.navigable_area(), 1),
        "renderer_upload_s": round(upload_s, 2), "renderer_upload_unchunked_s": round(whole_upload_s, 2),
        "render_fps_320_rgb_depth_semantic": round(fps, 1),
        "render_fps_320_rgb_depth_semantic_culled": round(culled_fps, 1),
        "cull_speedup": round(culled_fps / fps, 2), "triangles_drawn_fraction": round(drawn, 3),
        "chunk_cell_m": CHUNK_CELL,
        "peak_rss_mib": {"before_load": round(rss0), "after_load": round(rss_load), "after_navgrid": round(rss_nav),
                         "after_render": round(rss_render), "after_unculled_render": round(_rss_mib())},
        "lp_num_threads": os.environ.get("LP_NUM_THREADS", "default"),
    }))


if __name__ == "__main__":
    main()
