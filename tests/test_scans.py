"""HM3D and Matterport3D scans read from real files written here (GLB, PLY, text), rendered and navigated."""

import math
import warnings

import numpy as np
import pytest
import trimesh
from PIL import Image

from ego2map.cli import main
from ego2map.config import load_config
from ego2map.dataset.config import DataConfig
from ego2map.dataset.scene_samples import SceneSampler
from ego2map.dataset.shards import decode_sample
from ego2map.errors import ConfigError, SceneError
from ego2map.scenes.categories import mpcat40_id
from ego2map.scenes.scans import ScanWarning, load_hm3d, load_mp3d
from ego2map.scenes.specs import SceneRef, parse_scenes
from ego2map.sim.camera import CameraSpec, Pose
from ego2map.sim.pathfinder import PathFinder
from ego2map.sim.renderer import Renderer

H = 2.5  # wall height
# Instance id -> (colour, raw category, region). Instance 5's name has a comma, as HM3D's names may.
INSTANCES = {1: (0x102030, "floor", 0), 2: (0x203040, "floor", 1), 3: (0x3040A0, "wall", 0),
             4: (0x40A050, "wall", 1), 5: (0xA05060, "shelf, wall-mounted", 0)}
UNLISTED = 0x0BADC0  # a colour the semantic.txt does not list
# Atlas blocks (4 × 4 texels each) along the top row: instances 1, 2, 3, 5, 4, the unlisted colour; black.
BLOCKS = [INSTANCES[k][0] for k in (1, 2, 3, 5, 4)] + [UNLISTED, 0, 0]
WALL_RGB, FLOOR_RGB = (200, 60, 60), (60, 200, 60)


def to_asset(p):
    """World (y up) -> the z-up frame HM3D and MP3D store: (x, y, z) -> (x, −z, y)."""
    p = np.asarray(p, np.float64)
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)


def quad(a, b, c, d):
    """Two triangles a-b-c, a-c-d (world corners)."""
    return [a, b, c, d], [[0, 1, 2], [0, 2, 3]]


def two_rooms(door=True):
    """(name, corners, faces) of two 4 × 4 m rooms along x with a dividing wall at x = 4 (door at z 1.5–2.5).

    The floor faces up in the world (corners counter-clockwise seen from above, i.e. from +y).
    """
    parts = [
        ("floor1", *quad((0, 0, 0), (0, 0, 4), (4, 0, 4), (4, 0, 0))),
        ("floor2", *quad((4, 0, 0), (4, 0, 4), (8, 0, 4), (8, 0, 0))),
        ("back1", *quad((0, 0, 0), (4, 0, 0), (4, H, 0), (0, H, 0))),  # z = 0, seen from +z
        ("back2", *quad((4, 0, 0), (8, 0, 0), (8, H, 0), (4, H, 0))),
        ("front", *quad((0, 0, 4), (0, H, 4), (8, H, 4), (8, 0, 4))),
        ("left", *quad((0, 0, 0), (0, H, 0), (0, H, 4), (0, 0, 4))),
        ("right", *quad((8, 0, 0), (8, 0, 4), (8, H, 4), (8, H, 0))),
        ("div_a", *quad((4, 0, 0), (4, 0, 1.5), (4, H, 1.5), (4, H, 0))),
        ("div_b", *quad((4, 0, 2.5), (4, 0, 4), (4, H, 4), (4, H, 2.5))),
    ]
    if not door:
        parts.append(("door", *quad((4, 0, 1.5), (4, 0, 2.5), (4, H, 2.5), (4, H, 1.5))))
    return parts


def block_uv(k, du=0.5, dv=0.5):
    """UV (v up, trimesh's convention) inside atlas block k of the 8 × 1 block row of a 32 × 32 atlas."""
    return ((k + du) / 8, 1 - dv / 8)


def textured(uvs, image):
    material = trimesh.visual.material.PBRMaterial(baseColorTexture=image, baseColorFactor=[1.0, 1.0, 1.0, 1.0])
    return trimesh.visual.TextureVisuals(uv=np.array(uvs), material=material)


def atlas(blocks=BLOCKS):
    img = np.zeros((32, 32, 3), np.uint8)
    for k, color in enumerate(blocks):
        img[0:4, 4 * k : 4 * k + 4] = [(color >> 16) & 255, (color >> 8) & 255, color & 255]
    return Image.fromarray(img)


def semantic_glb(path, parts, blocks=BLOCKS, transform=None):
    """The semantic GLB: one textured mesh; back1's single quad spans blocks 2 (wall) and 3 (shelf)."""
    block_of = {"floor1": 0, "floor2": 1, "back1": 2, "back2": 4, "front": 4, "left": 2, "right": 4, "div_a": 2,
                "div_b": 2, "door": 5}
    verts, faces, uvs = [], [], []
    for name, corners, tris in parts:
        k = block_of[name]
        if name == "back1":  # u runs over two blocks along x: the wall's left half is 3, its right half 5
            uv = [block_uv(2, 0.0), block_uv(3, 1.0), block_uv(3, 1.0), block_uv(2, 0.0)]
        else:
            uv = [block_uv(k)] * 4
        faces += [[len(verts) + i for i in t] for t in tris]
        verts += list(corners)
        uvs += uv
    mesh = trimesh.Trimesh(to_asset(verts), faces, process=False,
                           visual=textured(uvs, atlas(blocks)))
    scene = trimesh.Scene()
    scene.add_geometry(mesh, transform=transform)
    path.write_bytes(scene.export(file_type="glb"))


def rgb_glb(path, parts, transform=None, subdivide=True):
    """The plain GLB: the same rooms, triangulated differently, with a JPEG-like 2-texel texture."""
    tex = np.array([[WALL_RGB, FLOOR_RGB]], np.uint8)
    verts, faces, uvs = [], [], []
    for name, corners, _ in parts:
        c = np.asarray(corners, np.float64)
        centre = c.mean(axis=0)
        base = len(verts)
        verts += [*c, centre]
        faces += [[base + i, base + (i + 1) % 4, base + 4] for i in range(4)] if subdivide else [
            [base, base + 1, base + 2], [base, base + 2, base + 3]]
        u = 0.75 if name.startswith("floor") else 0.25
        uvs += [(u, 0.5)] * 5
    mesh = trimesh.Trimesh(to_asset(verts), faces, process=False,
                           visual=textured(uvs, Image.fromarray(tex)))
    scene = trimesh.Scene()
    scene.add_geometry(mesh, transform=transform)
    path.write_bytes(scene.export(file_type="glb"))


def semantic_txt(path, instances=INSTANCES, header="HM3D Semantic Annotations"):
    lines = [header] + [f'{i},{c:06X},"{name}",{r}' for i, (c, name, r) in instances.items()]
    path.write_text("\n".join(lines) + "\n")


def hm3d_scene(root, name="00006-HkseAnWCgqk", transform=None, **kw):
    folder = root / name
    folder.mkdir(parents=True)
    key = name.split("-")[1]
    parts = two_rooms(**kw)
    rgb_glb(folder / f"{key}.glb", parts, transform)
    semantic_glb(folder / f"{key}.semantic.glb", parts, transform=transform)
    semantic_txt(folder / f"{key}.semantic.txt")
    return folder


def load_quietly(folder, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScanWarning)
        return load_hm3d(folder, **kw)


# -- HM3D ---------------------------------------------------------------------------------------------------


def test_hm3d_two_rooms_load_with_categories_regions_and_lit_off(tmp_path):
    with pytest.warns(ScanWarning, match="texels or faces"):  # the unlisted block's texels
        scene = load_hm3d(hm3d_scene(tmp_path))
    assert scene.scene_id == "hm3d-00006-HkseAnWCgqk" and not scene.lit and not scene.closed_solids
    assert scene.semantic is not None and len(scene.semantic.id_textures) == 1
    cats = {i: inst.category for i, inst in scene.instances.items()}
    assert cats == {1: mpcat40_id("floor"), 2: mpcat40_id("floor"), 3: mpcat40_id("wall"), 4: mpcat40_id("wall"),
                    5: mpcat40_id("shelving")}
    assert scene.instances[5].name == "shelf, wall-mounted"
    # Two regions, boxed by their floors: room 1 is x 0–4, room 2 x 4–8 (z 0–4, floor at y = 0).
    assert len(scene.regions) == 2
    b0, b1 = sorted(r.bounds for r in scene.regions)
    assert b0 == pytest.approx((0, 0, 4, 4), abs=1e-5) and b1 == pytest.approx((4, 0, 8, 4), abs=1e-5)
    assert all(r.floor_height == pytest.approx(0.0, abs=1e-5) for r in scene.regions)
    _, _, inst = scene.part_bounds()
    assert set(inst.tolist()) >= {1, 2, 3, 4}
    # The world frame: y up, the rooms span y 0–2.5 and z 0–4.
    (x0, y0, z0), (x1, y1, z1) = scene.bounds()
    assert (x0, y0, z0, x1, y1, z1) == pytest.approx((0, 0, 0, 8, H, 4), abs=1e-5)
    with pytest.raises(SceneError, match="read from their original files"):
        scene.save(tmp_path / "saved")


def test_hm3d_renders_instance_per_texel_not_per_face(tmp_path):
    scene = load_quietly(hm3d_scene(tmp_path))
    spec = CameraSpec(width=64, height=64)
    with Renderer(scene, spec) as r:
        # From room 1's centre, looking along −z at the back wall z = 0, 2 m away: it fills the width (HFOV 90°).
        frame = r.render(Pose((2.0, 0.0, 2.0), 0.0))
        only_sem = r.render(Pose((2.0, 0.0, 2.0), 0.0), outputs=("semantic",))
    row = 32  # camera height (1.25 m): the wall
    # One quad, two instances: the left half of its texture is wall (3), the right half the shelf (5).
    assert frame.instance[row, 16] == 3 and frame.instance[row, 48] == 5
    assert frame.category[row, 16] == mpcat40_id("wall") and frame.category[row, 48] == mpcat40_id("shelving")
    assert (frame.instance[row, 4:28] == 3).all() and (frame.instance[row, 36:60] == 5).all()
    assert frame.instance[63, 32] == 1 and frame.category[63, 32] == mpcat40_id("floor")  # floor below
    assert frame.instance[0, 32] == 0  # no ceiling: nothing above the wall
    assert frame.depth[row, 32] == pytest.approx(2.0, abs=0.02)
    assert np.abs(frame.rgb[row, 16].astype(int) - WALL_RGB).max() < 12  # unlit: the texture as it is
    np.testing.assert_array_equal(only_sem.instance, frame.instance)


def test_hm3d_chunked_culled_render_matches_the_single_draw(tmp_path):
    # Both meshes chunked in 0.5 m cells (the rooms' faces are metres wide, so chunk boxes overlap cells).
    scene = load_quietly(hm3d_scene(tmp_path))
    rng = np.random.default_rng(0)
    poses = [Pose((float(rng.uniform(0.3, 7.7)), 0.0, float(rng.uniform(0.3, 3.7))), float(rng.uniform(-4, 4)))
             for _ in range(12)]
    poses += [Pose((2.0, 0.0, 2.0), -math.pi / 2), Pose((4.0, 0.0, 2.0), 0.0), Pose((4.0, 0.0, 9.0), 0.0)]
    spec = CameraSpec(width=48, height=40)
    with Renderer(scene, spec, chunk_triangles=None) as whole, \
            Renderer(scene, spec, chunk_triangles=0, chunk_cell=0.5) as culled:
        fractions = [culled.drawn_fraction(p) for p in poses]
        for outputs in (("rgb", "depth", "semantic"), ("semantic",)):
            expected, got = whole.render_batch(poses, outputs), culled.render_batch(poses, outputs)
            for name in ("rgb", "depth", "instance", "category"):
                if getattr(expected, name) is not None:
                    np.testing.assert_array_equal(getattr(got, name), getattr(expected, name), err_msg=name)
    assert len(np.unique(got.instance)) >= 4  # id texels of walls, shelf and floors
    assert min(fractions) < 0.7 and fractions[-1] > 0.9  # from z = 9, facing the house, it sees all or most


def test_hm3d_orientation_agent_stands_on_the_known_floor(tmp_path):
    # A node transform raises the whole asset by 0.5 m along its z (up): the floor comes out at y = 0.5.
    lift = trimesh.transformations.translation_matrix((0.0, 0.0, 0.5))
    scene = load_quietly(hm3d_scene(tmp_path, transform=lift))
    pf = PathFinder.from_scene(scene)
    assert pf.grid.level == pytest.approx(0.5, abs=0.02)
    assert pf.is_navigable((2.0, 0.5, 2.0)) and pf.is_navigable((6.0, 0.5, 2.0))
    assert not pf.is_navigable((2.0, 0.5, -2.0))  # −z of the back wall: outside (asset +y)
    snapped = pf.snap_point((2.0, 3.0, 2.0))
    assert snapped[1] == pytest.approx(0.5, abs=0.02)
    # Both rooms connect through the door; geodesics go round the dividing wall.
    d = pf.geodesic_distance((3.0, 0.5, 0.5), (5.0, 0.5, 0.5))
    assert 3.0 < d < 5.0
    with Renderer(scene, CameraSpec(width=32, height=32)) as r:
        frame = r.render(Pose((2.0, 0.5, 2.0), 0.0))
    assert frame.instance[31, 16] == 1  # looking level, the floor is below the image centre


def test_hm3d_navgrid_and_dataset_samples(tmp_path):
    scene = load_quietly(hm3d_scene(tmp_path))
    cfg = load_config(DataConfig, None, ["view_width=48", "map_frame_size=48", "viewpoints.max_points=6",
                                         "map_turn_deg=90", "paths.min_geodesic=1.0"])
    sampler = SceneSampler(scene, cfg)
    assert sampler.pathfinder.navigable_area() > 20.0
    samples = []
    for key, fields in sampler.samples():
        samples.append((key, decode_sample(fields)))
        if len(samples) == 3:
            break
    assert samples, "no samples from the scan"
    meta = samples[0][1]["meta"]
    assert meta["scene"] == "hm3d-00006-HkseAnWCgqk"
    assert samples[0][1]["map_labels"].max() >= 1


def test_hm3d_category_table_and_unmatched_counts(tmp_path):
    folder = hm3d_scene(tmp_path)
    semantic_txt(folder / "HkseAnWCgqk.semantic.txt",
                 {**INSTANCES, 5: (0xA05060, "whatsit, tall", 0), 6: (0x0BADC0, "whatsit, tall", 1)})
    with pytest.warns(ScanWarning, match=r"2 instances of 1 raw categories .*whatsit, tall' ×2"):
        scene = load_hm3d(folder)
    assert scene.instances[5].category == mpcat40_id("misc")
    assert scene.meta["unmatched_categories"] == {"whatsit, tall": 2}
    table = tmp_path / "map.tsv"
    table.write_text("index\traw_category\tcategory\tmpcat40\n1\twhatsit, tall\twhatsit\tplant\n"
                     "2\tfloor\tfloor\tfloor\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error", ScanWarning)  # every colour is listed now and every name maps
        scene = load_hm3d(folder, category_map=table)
    assert scene.instances[5].category == scene.instances[6].category == mpcat40_id("plant")
    # The table also reaches workers through the scene reference (and the environment variable).
    ref = parse_scenes([f"hm3d:{folder}"], category_map=table)[0]
    assert ref == SceneRef("hm3d", str(folder), str(table.resolve()))


@pytest.mark.parametrize("damage, message", [
    ("header", "does not start with the header"),
    ("line", "line 3: expected"),
    ("no_txt", "semantic file not found"),
    ("no_glb", "HM3D mesh not found"),
    ("basis_only", "Basis-compressed"),
    ("basis_texture", "Basis-compressed"),
    ("missing_texture", "missing texture"),
    ("not_glb", "not a binary glTF"),
])
def test_hm3d_malformed_files_give_one_line_errors(tmp_path, damage, message):
    folder = hm3d_scene(tmp_path)
    key = "HkseAnWCgqk"
    if damage == "header":
        semantic_txt(folder / f"{key}.semantic.txt", header="Some Other Annotations")
    elif damage == "line":
        (folder / f"{key}.semantic.txt").write_text('HM3D Semantic Annotations\n1,102030,"floor",0\n2,zz,"x"\n')
    elif damage == "no_txt":
        (folder / f"{key}.semantic.txt").unlink()
    elif damage == "no_glb":
        (folder / f"{key}.glb").unlink()
    elif damage == "basis_only":
        (folder / f"{key}.glb").rename(folder / f"{key}.basis.glb")
    elif damage in ("basis_texture", "missing_texture"):
        _patch_glb_json(folder / f"{key}.glb", damage)
    else:
        (folder / f"{key}.semantic.glb").write_bytes(b"not a glb at all")
    with pytest.raises(SceneError, match=message) as info:
        load_quietly(folder)
    assert "\n" not in str(info.value)


def _patch_glb_json(path, damage):
    """Rewrite a GLB's JSON chunk: images become KTX2 (Basis) or textures lose their image."""
    import json
    import struct

    data = path.read_bytes()
    size = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20 : 20 + size])
    if damage == "basis_texture":
        for im in doc["images"]:
            im["mimeType"] = "image/ktx2"
        doc.setdefault("extensionsUsed", []).append("KHR_texture_basisu")
    else:
        for tex in doc["textures"]:
            tex.pop("source", None)
    chunk = json.dumps(doc).encode()
    chunk += b" " * (-len(chunk) % 4)
    rest = data[20 + size :]
    body = struct.pack("<II", len(chunk), 0x4E4F534A) + chunk + rest
    path.write_bytes(b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body)


def test_hm3d_unknown_texture_colour_is_a_counted_warning(tmp_path):
    folder = hm3d_scene(tmp_path, door=False)  # the door quad is painted in the unlisted colour
    with pytest.warns(ScanWarning, match=r"16 of 1024 texels or faces .*#0badc0") as record:
        scene = load_hm3d(folder)
    assert len(record) == 1 and scene.meta["warnings"]
    with Renderer(scene, CameraSpec(width=32, height=32)) as r:
        frame = r.render(Pose((2.0, 0.0, 2.0), -math.pi / 2))  # facing +x: the door
    assert frame.instance[16, 16] == 0 and frame.depth[16, 16] == pytest.approx(2.0, abs=0.05)


# -- specs and the CLI --------------------------------------------------------------------------------------


def test_hm3d_directory_spec_and_split(tmp_path):
    root = tmp_path / "hm3d"
    hm3d_scene(root / "train", "00001-AAAAAAAAAAA")
    hm3d_scene(root / "val", "00850-BBBBBBBBBBB")
    unannotated = root / "train" / "00002-CCCCCCCCCCC"
    unannotated.mkdir()
    (unannotated / "CCCCCCCCCCC.glb").write_bytes(b"")
    ids = lambda refs: [r.scene_id for r in refs]  # noqa: E731
    assert ids(parse_scenes([f"hm3d:{root}"])) == ["hm3d-00001-AAAAAAAAAAA", "hm3d-00850-BBBBBBBBBBB"]
    assert ids(parse_scenes([f"hm3d:{root}"], split="train")) == ["hm3d-00001-AAAAAAAAAAA"]
    assert ids(parse_scenes([f"hm3d:{root}"], split="val")) == ["hm3d-00850-BBBBBBBBBBB"]
    assert ids(parse_scenes([f"hm3d:{root}/train/00002-CCCCCCCCCCC"])) == ["hm3d-00002-CCCCCCCCCCC"]
    with pytest.raises(ConfigError, match="no annotated HM3D"):
        parse_scenes([f"hm3d:{root}/train"], split="val")
    with pytest.raises(ConfigError, match="not a folder"):
        parse_scenes(["hm3d:/no/such/place"])
    with pytest.raises(ConfigError, match="unknown split"):
        parse_scenes(["procedural:0"], split="test")


def test_cli_scene_show_bad_scan_path_is_one_line(capsys):
    assert main(["scene", "show", "hm3d:/bad/path"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ego2map: error:") and err.count("\n") == 1 and "/bad/path" in err


def test_cli_scene_show_and_data_generate_on_scans(tmp_path, capsys):
    root = tmp_path / "hm3d"
    hm3d_scene(root, "00001-AAAAAAAAAAA")
    hm3d_scene(root, "00850-BBBBBBBBBBB")
    png = tmp_path / "show.png"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScanWarning)
        assert main(["scene", "show", f"hm3d:{root}", "--split", "val", "--out", str(png), "--views", "2",
                     "--width", "48"]) == 0
        assert Image.open(png).size[0] > 200
        out = tmp_path / "data"
        assert main(["data", "generate", "--scenes", f"hm3d:{root}", "--val-scenes", f"hm3d:{root}", "--split",
                     "train", "--out", str(out), "--no-progress", "--set", "view_width=32", "--set",
                     "map_frame_size=32", "--set", "viewpoints.max_points=4", "--set", "map_turn_deg=120"]) == 0
    printed = capsys.readouterr().out
    assert "train:" in printed and "from 1/1 scenes" in printed and "val:" in printed


# -- Matterport3D -------------------------------------------------------------------------------------------


def write_ply(path, vertices, faces, object_id):
    """A binary little-endian PLY like the habitat release's: x y z, then faces with object_id."""
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(vertices)}\nproperty float x\n"
              f"property float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
              f"element face {len(faces)}\nproperty list uchar int vertex_indices\nproperty int object_id\n"
              f"property int segment_id\nproperty int category_id\nend_header\n").encode()
    v = np.zeros(len(vertices), [("p", "<f4", 3), ("c", "u1", 3)])
    v["p"] = vertices
    f = np.zeros(len(faces), [("n", "u1"), ("i", "<i4", 3), ("o", "<i4"), ("s", "<i4"), ("k", "<i4")])
    f["n"], f["i"], f["o"] = 3, faces, object_id
    path.write_bytes(header + v.tobytes() + f.tobytes())


HOUSE = """ASCII 1.1
H 17DRP5sb8fy house 0 0 0 0 0 3 4 2 0 1  0 0 0 0 0  0 -4 0 8 0 2.5  0 0 0 0 0
L 0 2 - 4 -2 1.25  0 -4 0 8 0 2.5  0 0 0 0 0
R 0 0 0 0 b 2 -2 1.25  0 -4 0 4 0 2.5  2.5  0 0 0 0
R 1 0 0 0 k 6 -2 1.25  4 -4 0 8 0 2.5  2.5  0 0 0 0
C 0 2 floor 2 floor 0 0 0 0 0
C 1 1 wall 1 wall 0 0 0 0 0
C 2 35 kitchen#counter 26 counter 0 0 0 0 0
C 3 99 mystery#thing 99 nothing 0 0 0 0 0
O 0 0 0 2 -2 0  1 0 0  0 1 0  2 2 0.05 0 0 0 0 0 0 0 0
O 1 1 0 6 -2 0  1 0 0  0 1 0  2 2 0.05 0 0 0 0 0 0 0 0
O 2 0 1 4 -2 1.25  1 0 0  0 1 0  4 2 1.25 0 0 0 0 0 0 0 0
O 3 1 2 6 -0.5 0.5  1 0 0  0 1 0  1 0.3 0.5 0 0 0 0 0 0 0 0
E 0 0 1 16 2 -2 0 0 -4 0 4 0 0 0 0 0 0 0
"""


def test_mp3d_triple_resolves_categories_objects_and_regions(tmp_path):
    folder = tmp_path / "17DRP5sb8fy"
    folder.mkdir()
    parts = two_rooms()
    rgb_glb(folder / "17DRP5sb8fy.glb", parts, subdivide=False)
    (folder / "17DRP5sb8fy.house").write_text(HOUSE)
    verts, faces, objs = [], [], []
    obj_of = {"floor1": 0, "floor2": 1, "front": 42}  # 42: no such object
    for name, corners, tris in parts:
        faces += [[len(verts) + i for i in t] for t in tris]
        verts += list(corners)
        objs += [obj_of.get(name, 2)] * len(tris)
    write_ply(folder / "17DRP5sb8fy_semantic.ply", to_asset(verts), np.array(faces), np.array(objs))
    with pytest.warns(ScanWarning, match=r"2 faces name objects the \.house does not list"):
        scene = load_mp3d(folder)
    assert scene.scene_id == "mp3d-17DRP5sb8fy" and not scene.lit
    inst = scene.instances
    assert {i: v.category for i, v in inst.items()} == {1: mpcat40_id("floor"), 2: mpcat40_id("floor"),
                                                        3: mpcat40_id("wall"), 4: mpcat40_id("counter")}
    assert inst[4].name == "kitchen counter"
    kinds = [scene.regions[inst[k].region].kind for k in (1, 2)]
    assert kinds == ["bedroom", "kitchen"]
    # Region 1 (the kitchen) is x 4–8; its floor at y = 0 (the .house and PLY are z-up).
    kitchen = scene.regions[inst[2].region]
    assert kitchen.bounds[0] == pytest.approx(4, abs=1e-4) and kitchen.floor_height == pytest.approx(0, abs=1e-5)
    with Renderer(scene, CameraSpec(width=32, height=32)) as r:
        frame = r.render(Pose((6.0, 0.0, 2.0), 0.0))
    assert frame.instance[31, 16] == 2 and frame.instance[16, 16] == 3  # kitchen floor, then the back wall
    assert frame.category[16, 16] == mpcat40_id("wall")
    pf = PathFinder.from_scene(scene)
    assert pf.is_navigable((6.0, 0.0, 2.0)) and pf.grid.level == pytest.approx(0.0, abs=0.02)


def test_mp3d_bad_house_and_missing_files(tmp_path):
    folder = tmp_path / "abc"
    folder.mkdir()
    with pytest.raises(SceneError, match="MP3D file not found"):
        load_mp3d(folder)
    (folder / "abc.house").write_text("not a house\n")
    (folder / "abc.glb").write_bytes(b"")
    (folder / "abc_semantic.ply").write_bytes(b"")
    with pytest.raises(SceneError, match=r"ASCII 1\.1"):
        load_mp3d(folder)
