"""Renderer: z-depth and its clamping, labels, the heading and image-axis conventions, the pinhole model for
any size and field of view, batch/single agreement, shading, textures, fork safety, and frustum culling of
chunked meshes (conservative, merged draws, bit-identical frames)."""

from __future__ import annotations

import math
import multiprocessing

import numpy as np
import pytest

from ego2map.errors import ConfigError, RendererError
from ego2map.scenes.mesh_builder import MeshBuilder
from ego2map.scenes.procedural import generate_house
from ego2map.scenes.scene import Scene
from ego2map.sim import renderer as renderer_module
from ego2map.sim.camera import CameraSpec, Pose, forward_vector, projection_matrix, view_matrix
from ego2map.sim.renderer import (
    AMBIENT,
    BACKGROUND_RGB,
    BOUNCE,
    DIFFUSE,
    Chunks,
    Frame,
    Renderer,
    boxes_in_frustum,
    expand_scene,
    frustum_planes,
)

ORIGIN = Pose((0.0, 0.0, 0.0), 0.0)
EYE_Y = CameraSpec().sensor_height
TABLE, WALL, CHAIR = 5, 1, 3


def wall_scene(distance: float):
    """A wall far larger than the view, ``distance`` metres in front of the origin (along −z)."""
    b = MeshBuilder()
    wall, white = b.instance("wall", WALL), b.material("w", (1, 1, 1))
    b.box((-100, -100, -distance - 0.1), (100, 100, -distance), wall, white)
    return b.build([])


def boxes_scene(*boxes: tuple, lit: bool = True, light_dir=(-0.4, -1.0, -0.3)):
    """One instance per ``(lo, hi, category)`` box, in that order (ids 1, 2, …), each its own colour."""
    b = MeshBuilder()
    for k, (lo, hi, category) in enumerate(boxes):
        b.box(lo, hi, b.instance(f"box{k}", category), b.material(f"m{k}", (0.2 + 0.1 * k, 0.5, 0.8)))
    return b.build([], lit=lit, light_dir=light_dir)


def pinhole_bbox(lo, hi, spec: CameraSpec, eye=(0.0, EYE_Y, 0.0)) -> tuple[float, float, float, float]:
    """Image-plane bounds (u0, u1, v0, v1) in pixels of a box in front of a camera with heading 0, from the
    pinhole model alone: u grows to the right from the left edge, v downwards from the top edge."""
    f = spec.width / (2 * math.tan(spec.hfov / 2))
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    rel = corners - np.asarray(eye)
    u = spec.width / 2 + f * rel[:, 0] / -rel[:, 2]
    v = spec.height / 2 - f * rel[:, 1] / -rel[:, 2]
    return u.min(), u.max(), v.min(), v.max()


def mask_bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    return cols[0], cols[-1], rows[0], rows[-1]


def assert_covers(mask: np.ndarray, bbox: tuple[float, float, float, float]) -> None:
    """The mask is the set of pixels whose centres fall inside the analytic box, give or take one pixel."""
    u0, u1, v0, v1 = bbox
    expected = (math.ceil(u0 - 0.5), math.floor(u1 - 0.5), math.ceil(v0 - 0.5), math.floor(v1 - 0.5))
    got = mask_bbox(mask)
    assert np.allclose(got, expected, atol=1), (got, expected)
    c0, c1, r0, r1 = got
    assert mask[r0:r1 + 1, c0:c1 + 1].all()


@pytest.mark.parametrize(("distance", "expected"), [(3.0, 3.0), (7.0, 5.0), (0.3, 0.5), (1.7, 1.7)])
def test_depth_is_z_depth_clamped_to_range(distance: float, expected: float) -> None:
    with Renderer(wall_scene(distance)) as r:
        frame = r.render(ORIGIN)
    # Ray length would reach 3·√3 m at the corners of a 90° view; z-depth is the same at every pixel.
    assert frame.depth.dtype == np.float32 and frame.depth.shape == (320, 320)
    assert np.abs(frame.depth - expected).max() < 0.01
    assert (frame.instance == 1).all() and (frame.category == WALL).all()


def test_z_depth_on_an_oblique_wall() -> None:
    heading = 0.5
    with Renderer(wall_scene(3.0)) as r:
        depth = r.render(Pose((0.0, 0.0, 0.0), heading)).depth
    # Along the optical axis the wall is 3 / cos(h) away; a vertical wall's z-depth is the same down a column.
    centre = 3.0 / math.cos(heading)
    assert abs(depth[:, 159:161].mean() - centre) < 0.01
    assert np.allclose(depth[0], depth[-1], atol=1e-3)
    assert depth[160, 0] > depth[160, -1]  # turned left, so the wall recedes on the image's left


def test_empty_space_reads_max_depth_and_no_labels() -> None:
    spec = CameraSpec(max_depth=4.0)
    with Renderer(wall_scene(3.0), spec) as r:
        frame = r.render(Pose((0.0, 0.0, 0.0), math.pi))  # facing away from the only wall
    assert (frame.depth == 4.0).all()
    assert (frame.instance == 0).all() and (frame.category == 0).all()
    assert np.abs(frame.rgb.astype(int) - np.array(BACKGROUND_RGB) * 255).max() <= 1


def test_a_scene_without_faces_renders_background() -> None:
    empty = Scene(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3)), uvs=np.zeros((0, 2)),
                  face_material=np.zeros(0), face_instance=np.zeros(0), materials=[], textures=[],
                  instances={})
    with Renderer(empty) as r:
        for outputs in (("rgb", "depth", "semantic"), ("depth", "semantic")):
            frame = r.render(ORIGIN, outputs)
            assert (frame.depth == 5.0).all() and (frame.instance == 0).all() and (frame.category == 0).all()


def test_semantics_of_a_known_object() -> None:
    # Asymmetric about the optical axis, so a mirrored image would miss the analytic bounds.
    lo, hi = (-0.3, 1.0, -2.5), (0.2, 1.45, -2.0)
    scene = boxes_scene((lo, hi, TABLE), ((0.0, -10, -4.1), (10.0, 10, -4.0), WALL))
    with Renderer(scene) as r:
        frame = r.render(ORIGIN)
    assert frame.instance[160, 160] == 1 and frame.category[160, 160] == TABLE
    assert_covers(frame.instance == 1, pinhole_bbox(lo, hi, r.spec))
    assert (frame.instance[:, 170:] != 0).all()  # the wall fills the right half behind the table
    assert frame.instance[5, 5] == 0 and frame.category[5, 5] == 0  # nothing on the left
    assert np.array_equal(frame.category, scene.category_lut()[frame.instance])
    assert set(np.unique(frame.instance)) == {0, 1, 2}


def test_turning_left_brings_the_left_object_to_the_centre() -> None:
    scene = boxes_scene(((-3.2, 1.0, -0.2), (-2.8, 1.5, 0.2), CHAIR))
    with Renderer(scene) as r:
        assert not (r.render(ORIGIN).instance == 1).any()
        assert r.render(Pose((0.0, 0.0, 0.0), math.pi / 2)).instance[160, 160] == 1
        assert not (r.render(Pose((0.0, 0.0, 0.0), -math.pi / 2)).instance == 1).any()
    assert np.allclose(forward_vector(math.pi / 2), (-1, 0, 0), atol=1e-12)


def test_turning_left_moves_content_right_and_up_is_up() -> None:
    scene = boxes_scene(((-0.1, 1.15, -2.1), (0.1, 1.35, -1.9), CHAIR),
                        ((-0.1, 2.4, -2.1), (0.1, 2.6, -1.9), TABLE),
                        ((-0.1, -0.1, -2.1), (0.1, 0.1, -1.9), WALL))

    def centroid(frame: Frame, iid: int) -> tuple[float, float]:
        rows, cols = np.nonzero(frame.instance == iid)
        return rows.mean(), cols.mean()

    with Renderer(scene) as r:
        ahead = r.render(ORIGIN)
        left = r.render(Pose((0.0, 0.0, 0.0), 0.3))
        right = r.render(Pose((0.0, 0.0, 0.0), -0.3))
    assert abs(centroid(ahead, 1)[1] - 159.5) < 1
    assert centroid(left, 1)[1] > 200 and centroid(right, 1)[1] < 120
    assert centroid(ahead, 2)[0] < 80 and centroid(ahead, 3)[0] > 240  # above the eye at the top


def test_non_square_image_and_other_hfov_follow_the_pinhole_model() -> None:
    spec = CameraSpec(width=200, height=120, hfov=math.radians(60))
    lo, hi = (0.3, 1.3, -3.005), (0.5, 1.5, -2.995)
    scene = boxes_scene((lo, hi, TABLE))
    with Renderer(scene, spec) as r:
        frame = r.render(ORIGIN)
    assert frame.rgb.shape == (120, 200, 3) and frame.depth.shape == (120, 200)
    assert_covers(frame.instance == 1, pinhole_bbox(lo, hi, spec))


def test_set_spec_changes_resolution_and_field_of_view() -> None:
    lo, hi = (0.3, 1.3, -3.005), (0.5, 1.5, -2.995)
    with Renderer(boxes_scene((lo, hi, TABLE))) as r:
        spec = CameraSpec.from_dict({"width": 160, "height": 240, "hfov_deg": 75})
        r.set_spec(spec)
        frame = r.render(ORIGIN)
    assert frame.instance.shape == (240, 160)
    assert_covers(frame.instance == 1, pinhole_bbox(lo, hi, spec))


def test_render_batch_matches_single_renders_bitwise() -> None:
    b = MeshBuilder()
    checker = np.kron(np.indices((4, 4)).sum(0) % 2, np.ones((8, 8)))[..., None].repeat(3, 2)
    tex = b.add_texture((checker * 200 + 40).astype(np.uint8))
    b.box((-4, -0.1, -4), (4, 0, 4), b.instance("floor", 2), b.material("floor", (0.9, 0.8, 0.7), tex, 0.5))
    b.box((-4, 0, -4.1), (4, 2.5, -4), b.instance("wall", WALL), b.material("wall", (0.8, 0.8, 0.8)))
    b.box((-0.5, 0, -2), (0.5, 0.8, -1), b.instance("table", TABLE), b.material("tab", (0.6, 0.4, 0.2), tex))
    scene = b.build([])
    rng = np.random.default_rng(0)
    poses = [Pose((rng.uniform(-3, 3), 0.0, rng.uniform(-3, 3)), rng.uniform(-np.pi, np.pi))
             for _ in range(5)]
    with Renderer(scene) as r:
        batch = r.render_batch(poses)
        out = Frame(np.zeros_like(batch.rgb), np.zeros_like(batch.depth), np.zeros_like(batch.instance),
                    np.zeros_like(batch.instance))
        assert r.render_batch(poses, out=out) is out
        singles = [r.render(p) for p in poses]
        geometry = r.render_batch(poses, outputs=("depth", "semantic"))
    for name in ("rgb", "depth", "instance", "category"):
        stacked = np.stack([getattr(s, name) for s in singles])
        assert np.array_equal(getattr(batch, name), stacked), name
        assert np.array_equal(getattr(out, name), stacked), name
    assert batch.rgb.shape == (5, 320, 320, 3) and len(np.unique(batch.instance)) > 2
    # The depth-and-ids pass draws the same geometry without RGB.
    assert geometry.rgb is None
    assert np.array_equal(geometry.depth, batch.depth) and np.array_equal(geometry.instance, batch.instance)


def room_scene(lit: bool):
    """The inside of a closed box: camera-side normals of floor and ceiling point away from the box's own."""
    b = MeshBuilder()
    b.box((-3, 0, -3), (3, 2.5, 3), b.instance("room", WALL), b.material("white", (0.8, 0.8, 0.8)))
    return b.build([], lit=lit, light_dir=(0.0, -1.0, 0.0))


def test_lit_faces_facing_the_light_are_brighter() -> None:
    with Renderer(room_scene(lit=True)) as r:
        rgb = r.render(ORIGIN).rgb.astype(int)
    ceiling, floor = rgb[:20].mean(), rgb[-20:].mean()
    # The floor's inner side faces the downward light (ambient + diffuse); the ceiling's faces away from it and
    # gets only the ambient and the floor's bounce.
    assert abs(floor - 0.8 * (AMBIENT + DIFFUSE) * 255) < 2
    assert abs(ceiling - 0.8 * (AMBIENT + BOUNCE) * 255) < 2
    assert ceiling < floor - 20


def test_unlit_scene_shows_material_colour() -> None:
    with Renderer(room_scene(lit=False)) as r:
        rgb = r.render(ORIGIN).rgb.astype(int)
    assert np.abs(rgb - 204).max() <= 1


def test_texture_is_upright_and_tinted() -> None:
    image = np.zeros((16, 16, 3), np.uint8)
    image[:8] = (255, 0, 0)  # top half red
    image[8:] = (0, 0, 255)
    b = MeshBuilder()
    tex = b.add_texture(image)
    # Wall UVs map world y to v; a 2 m tile spans the wall's height once.
    b.box((-1, 0.0, -2.1), (1, 2.0, -2), b.instance("wall", WALL), b.material("w", (1.0, 1.0, 0.5), tex, 2.0))
    with Renderer(b.build([], lit=False)) as r:
        rgb = r.render(ORIGIN).rgb.astype(int)
    top, bottom = rgb[110, 160], rgb[210, 160]
    assert top[0] > 240 and top[2] < 10
    assert bottom[2] == pytest.approx(0.5 * 255, abs=2) and bottom[0] < 10


def test_outputs_are_validated_and_closed_renderer_refuses() -> None:
    r = Renderer(wall_scene(3.0))
    with pytest.raises(RendererError, match="subset"):
        r.render(ORIGIN, outputs=("rgb", "normals"))
    depth_only = r.render(ORIGIN, outputs=("depth",))
    assert depth_only.rgb is None and depth_only.instance is None and depth_only.category is None
    r.close()
    r.close()
    with pytest.raises(RendererError, match="closed"):
        r.render(ORIGIN)


def test_missing_egl_is_one_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    def fail(**_: object) -> None:
        raise Exception("eglGetDisplay failed\nsecond line")

    monkeypatch.setattr(renderer_module, "_CONTEXT", None)
    monkeypatch.setattr(renderer_module.moderngl, "create_standalone_context", fail)
    with pytest.raises(RendererError) as err:
        renderer_module.gl_context()
    assert "libegl1" in str(err.value) and "eglGetDisplay failed" in str(err.value)
    assert "\n" not in str(err.value)


def test_camera_spec_from_dict_and_view_matrix() -> None:
    spec = CameraSpec.from_dict({"hfov_deg": 90, "width": 64})
    assert spec.hfov == pytest.approx(math.pi / 2) and spec.width == 64 and spec.height == 320
    with pytest.raises(ConfigError):
        CameraSpec.from_dict({"hfov": 1.0, "hfov_deg": 60})
    with pytest.raises(ConfigError):
        CameraSpec.from_dict({"fov": 60})
    pose = Pose((1.0, 0.5, -2.0), 0.7)
    v = view_matrix(pose, spec).astype(np.float64)
    eye = np.array([1.0, 0.5 + spec.sensor_height, -2.0, 1.0])
    assert np.allclose(v @ eye, (0, 0, 0, 1), atol=1e-6)
    ahead = np.r_[eye[:3] + 2 * forward_vector(pose.heading), 1.0]
    assert np.allclose(v @ ahead, (0, 0, -2, 1), atol=1e-6)


_FORK_RENDERER: Renderer | None = None


def _render_in_child(_: int) -> float:
    return float(_FORK_RENDERER.render(ORIGIN, outputs=("depth",)).depth.mean())


def test_renderer_survives_a_fork() -> None:
    global _FORK_RENDERER
    _FORK_RENDERER = Renderer(wall_scene(3.0))
    try:
        before = _FORK_RENDERER.render(ORIGIN).depth.mean()
        with multiprocessing.get_context("fork").Pool(2) as pool:
            # A child that inherited llvmpipe's threads would hang; the timeout turns that into a failure.
            child = pool.map_async(_render_in_child, range(2)).get(timeout=60)
        after = _FORK_RENDERER.render(ORIGIN).depth.mean()
    finally:
        _FORK_RENDERER.close()
        _FORK_RENDERER = None
    assert child == pytest.approx([3.0, 3.0], abs=0.01)
    assert before == pytest.approx(3.0, abs=0.01) and after == pytest.approx(3.0, abs=0.01)


# -- chunked meshes and frustum culling -----------------------------------------------------------------------


def house_poses(scene: Scene, n: int, rng: np.random.Generator) -> list[Pose]:
    """``n`` poses with the feet in the scene's rooms and random headings, then two from 3 m outside the
    house: one facing it (sees nearly everything), one facing away (sees nothing)."""
    poses = []
    for _ in range(n):
        region = scene.regions[int(rng.integers(len(scene.regions)))]
        xmin, zmin, xmax, zmax = region.bounds
        position = (float(rng.uniform(xmin, xmax)), region.floor_height, float(rng.uniform(zmin, zmax)))
        poses.append(Pose(position, float(rng.uniform(-math.pi, math.pi))))
    lo, hi = scene.bounds()
    outside = (float(lo[0] + hi[0]) / 2, 0.0, float(hi[2]) + 3.0)
    return [*poses, Pose(outside, 0.0), Pose(outside, math.pi)]


def test_frustum_test_keeps_every_box_with_a_point_in_view() -> None:
    rng = np.random.default_rng(0)
    spec = CameraSpec(width=200, height=120, hfov=math.radians(70))
    proj = projection_matrix(spec, renderer_module.CLIP_NEAR, renderer_module.CLIP_FAR).astype(np.float64)
    kept = tested = 0
    for _ in range(20):
        pose = Pose(tuple(rng.uniform(-3, 3, 3)), float(rng.uniform(-math.pi, math.pi)))
        view_proj = proj @ view_matrix(pose, spec).astype(np.float64)
        lo = rng.uniform(-8, 8, (400, 3))
        hi = lo + rng.uniform(0.01, 2.0, (400, 3))
        keep = boxes_in_frustum(lo, hi, frustum_planes(view_proj))
        # Points strictly inside each box and its 8 corners; a box is seen when one lands in the clip volume.
        corners = np.stack(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij"), -1).reshape(1, 8, 3)
        t = np.concatenate([corners.repeat(len(lo), 0), rng.random((len(lo), 200, 3))], axis=1)
        points = lo[:, None] + t * (hi - lo)[:, None]
        clip = np.concatenate([points, np.ones((*points.shape[:2], 1))], -1) @ view_proj.T
        seen = (np.abs(clip[..., :3]) <= clip[..., 3:]).all(-1).any(-1)
        assert keep[seen].all()
        kept, tested = kept + keep.sum(), tested + len(keep)
    assert 0.05 < kept / tested < 0.6  # the test does cull: most random boxes are out of a 70° view


def test_visible_chunks_merge_into_one_draw_per_adjacent_run(monkeypatch: pytest.MonkeyPatch) -> None:
    # Six chunks over two textures' ranges; the mask stands in for the frustum test.
    zeros = np.zeros((6, 3))
    chunks = Chunks(np.array([0, 3, 9, 12, 18, 21]), np.array([3, 6, 3, 6, 3, 3]), zeros, zeros,
                    np.array([0, 0, 0, 1, 1, 1]))
    draws = renderer_module._DrawList([("a", 0, 12), ("b", 12, 12)], chunks)
    mask = np.ones(6, bool)
    monkeypatch.setattr(renderer_module, "boxes_in_frustum", lambda lo, hi, planes: mask)
    planes = np.zeros((6, 4))
    assert draws.textured(planes) == [("a", 0, 12), ("b", 12, 12)]  # a texture's range stays one draw
    assert draws.spans(planes) == [(0, 24)]  # without textures, one draw over the texture boundary
    mask[[2, 4]] = False
    assert draws.textured(planes) == [("a", 0, 9), ("b", 12, 6), ("b", 21, 3)]
    assert draws.spans(planes) == [(0, 9), (12, 6), (21, 3)]
    assert draws.drawn(planes) == 18
    assert draws.textured(None) == draws.draws and draws.spans(None) == [(0, 24)]


def test_chunks_tile_the_buffer_with_tight_boxes_and_keep_each_texture_range() -> None:
    scene = generate_house(seed=1)
    whole, chunked = expand_scene(scene), expand_scene(scene, cell=1.0)
    assert whole.chunks is None and chunked.draws == whole.draws
    c = chunked.chunks
    ends = c.first + c.count
    assert c.first[0] == 0 and np.array_equal(c.first[1:], ends[:-1]) and ends[-1] == len(chunked.vertices)
    assert 20 < len(c.first) < 2000
    pos = chunked.vertices["pos"]
    for k in range(len(c.first)):
        p = pos[c.first[k]:ends[k]]
        assert np.array_equal(c.lo[k], p.min(0)) and np.array_equal(c.hi[k], p.max(0))
        _, first, count = chunked.draws[c.draw[k]]
        assert first <= c.first[k] and ends[k] <= first + count
        centroid = p.reshape(-1, 3, 3).mean(1)[:, [0, 2]].astype(np.float64)
        assert (np.ptp(centroid, axis=0) < 1.0 + 1e-4).all()  # one grid cell
    # Per texture, the same vertex records, only reordered.
    records = f"V{chunked.vertices.dtype.itemsize}"
    for _, first, count in whole.draws:
        a, b = (np.sort(m.vertices[first:first + count].view(records)) for m in (whole, chunked))
        assert np.array_equal(a, b)


@pytest.mark.parametrize("outputs", [("rgb", "depth", "semantic"), ("depth", "semantic")])
def test_culled_chunked_frames_are_bitwise_those_drawing_everything(monkeypatch: pytest.MonkeyPatch,
                                                                     outputs: tuple[str, ...]) -> None:
    scene = generate_house(seed=0)
    poses = house_poses(scene, 24, np.random.default_rng(1))
    spec = CameraSpec(width=128, height=96, hfov=math.radians(80))
    with Renderer(scene, spec) as default, Renderer(scene, spec, chunk_triangles=None) as whole, \
            Renderer(scene, spec, chunk_triangles=0) as culled:
        # A procedural house is far below the threshold: one draw per texture, nothing culled.
        assert default.drawn_fraction(poses[-1]) == 1.0
        reference = whole.render_batch(poses, outputs)
        frame = culled.render_batch(poses, outputs)
        fractions = [culled.drawn_fraction(p) for p in poses]
        # The same chunked buffer with every chunk drawn: culling alone changes no pixel.
        monkeypatch.setattr(renderer_module, "boxes_in_frustum", lambda lo, hi, planes: np.ones(len(lo), bool))
        unculled = culled.render_batch(poses, outputs)
        assert culled.drawn_fraction(poses[0]) == 1.0
    for name in ("rgb", "depth", "instance", "category"):
        if getattr(reference, name) is not None:
            assert np.array_equal(getattr(frame, name), getattr(unculled, name)), name
    # The spatial sort only reorders faces across cells, which can flip a z-buffer tie where two faces meet:
    # at most a few such pixels, at the same depth.
    moved = reference.depth != frame.depth
    for name in ("rgb", "instance"):
        if getattr(reference, name) is not None:
            moved |= (getattr(reference, name) != getattr(frame, name)).reshape((*moved.shape, -1)).any(-1)
    assert moved.mean() < 1e-4
    assert np.abs(reference.depth - frame.depth).max() < 1e-3
    assert len(np.unique(frame.instance)) > 10
    assert np.mean(fractions[:-2]) < 0.6 and fractions[-1] == 0.0 and fractions[-2] > 0.8


def test_chunk_cell_must_be_positive() -> None:
    with pytest.raises(RendererError, match="chunk_cell"):
        Renderer(wall_scene(3.0), chunk_cell=0.0)
