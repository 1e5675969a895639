import math
import subprocess

import numpy as np
import pytest
import webdataset as wds

from ego2map.dataset.config import ViewpointConfig
from ego2map.dataset.semantic_map import FIRST_CLASS, FREE, OBSTACLE, UNEXPLORED, MapBuilder, MapSpec, draw_map
from ego2map.dataset.shards import FIELDS, decode_sample, encode_depth, encode_labels, encode_rgb, read_tar, write_tar
from ego2map.dataset.viewpoints import sample_viewpoints, viewpoint_cap
from ego2map.dataset.views import angular_offset, explorable_distance
from ego2map.scenes.categories import MPCAT40_TO_SMNET, mpcat40_id
from ego2map.scenes.mesh_builder import MeshBuilder
from ego2map.scenes.procedural import generate_house
from ego2map.sim.camera import CameraSpec, Pose
from ego2map.sim.pathfinder import PathFinder
from ego2map.sim.renderer import Renderer
from rooms import HEIGHT, room

SOFA = mpcat40_id("sofa")
SOFA_CODE = int(MPCAT40_TO_SMNET[SOFA]) + FIRST_CLASS - 1


@pytest.mark.parametrize(
    "theta0, theta1, expected",
    [(0.0, 0.5, 0.5), (0.5, 0.0, -0.5), (3.0, -3.0, 2 * math.pi - 6.0), (-3.0, 3.0, 6.0 - 2 * math.pi),
     (0.0, math.pi, -math.pi), (1.0, 1.0, 0.0)],
)
def test_angular_offset_sign_and_wrap(theta0, theta1, expected):
    got = angular_offset(theta0, theta1)
    assert got == pytest.approx(expected, abs=1e-9)
    assert -math.pi <= got < math.pi


def test_explorable_distance_wall_and_corridor():
    pf = PathFinder.from_scene(room(12.0, 3.0))
    # Facing the wall at x = 0 from x = 2.1: 2.0 m until the body (radius 0.1) touches it.
    assert explorable_distance(pf, np.array([2.1, 0.0, 1.5]), math.pi / 2) == pytest.approx(2.0, abs=0.1)
    # Down the 12 m corridor: capped at 5 m.
    assert explorable_distance(pf, np.array([1.0, 0.0, 1.5]), -math.pi / 2) == 5.0
    # Right against a wall: clamped up to the 0.5 m floor.
    assert explorable_distance(pf, np.array([0.15, 0.0, 1.5]), math.pi / 2) == 0.5


def _sofa_room(behind_wall: bool = False):
    """A 6×6 room with a sofa at x in [4, 5]; optionally a wall at x = 3 hides the sofa from x < 3."""
    b = MeshBuilder()
    m = b.material("grey", (0.8, 0.8, 0.8))
    b.box((0, -0.05, 0), (6, 0, 6), b.instance("floor", 2), m)
    wall = b.instance("wall", 1)
    for lo, hi in (((-0.1, 0, -0.1), (6.1, HEIGHT, 0)), ((-0.1, 0, 6), (6.1, HEIGHT, 6.1)),
                   ((-0.1, 0, 0), (0, HEIGHT, 6)), ((6, 0, 0), (6.1, HEIGHT, 6))):
        b.box(lo, hi, wall, m)
    if behind_wall:
        b.box((3.0, 0, 0), (3.1, HEIGHT, 6), wall, m)
    b.box((4.0, 0, 2.5), (5.0, 0.8, 3.5), b.instance("sofa", SOFA), m)
    return b.build([])


def _observe(scene, builder, poses):
    cam = CameraSpec(width=96, height=96)
    with Renderer(scene, cam) as r:
        frames = r.render_batch(poses, outputs=("depth", "semantic"))
    for i, p in enumerate(poses):
        builder.add_view(p, frames.depth[i], frames.category[i], cam)


def test_map_centre_free_floor_and_an_object_seen_only_from_the_turn():
    scene = _sofa_room()
    source = Pose((2.0, 0.0, 3.0), math.pi / 2)  # looks along −x, away from the sofa at x = 4..5
    builder = MapBuilder(source, MapSpec())
    _observe(scene, builder, [source])
    builder.add_walked(np.array([source.position]))
    before = builder.labels()
    assert before[120, 120] == FREE  # the source is the centre cell
    assert not (before == SOFA_CODE).any()
    # The 360° turn at the target sees the sofa, which then lies 2–3 m behind the source: below the centre
    # (the source heading points up, and the sofa is behind it).
    _observe(scene, builder, [Pose((2.0, 0.0, 3.0), math.pi / 2 + k * math.pi / 2) for k in range(1, 4)])
    after = builder.labels()
    rows, cols = np.nonzero(after == SOFA_CODE)
    assert len(rows) > 50
    assert 120 + 2.0 / 0.05 - 2 <= rows.mean() <= 120 + 3.0 / 0.05 + 2 and abs(cols.mean() - 120) < 12
    assert (after == OBSTACLE).any() and (after == FREE).sum() > 1000


def test_map_world_aligned_option_and_rotation():
    scene = _sofa_room()
    facing_sofa = Pose((2.0, 0.0, 3.0), -math.pi / 2)  # looks along +x at the sofa
    rotated = MapBuilder(facing_sofa, MapSpec())
    aligned = MapBuilder(facing_sofa, MapSpec(rotate=False))
    for b in (rotated, aligned):
        _observe(scene, b, [facing_sofa])
    rows, cols = np.nonzero(rotated.labels() == SOFA_CODE)
    assert rows.mean() < 120 - 30 and abs(cols.mean() - 120) < 12  # straight ahead = up
    rows, cols = np.nonzero(aligned.labels() == SOFA_CODE)
    assert cols.mean() > 120 + 30 and abs(rows.mean() - 120) < 12  # +x = right in world-aligned maps


def test_nothing_behind_an_unseen_wall_is_marked():
    scene = _sofa_room(behind_wall=True)
    source = Pose((1.5, 0.0, 3.0), -math.pi / 2)  # faces the wall at x = 3, the sofa beyond it
    builder = MapBuilder(source, MapSpec())
    _observe(scene, builder, [Pose(source.position, source.heading + k * math.pi / 2) for k in range(4)])
    labels = builder.labels()
    assert not (labels == SOFA_CODE).any()
    # Everything beyond the wall (more than 1.7 m ahead of the source) stays unexplored.
    assert (labels[: 120 - int(1.7 / 0.05)] == UNEXPLORED).all()


def test_draw_map_switches():
    labels = np.zeros((240, 240), np.uint8)
    labels[100:140, 100:140] = FREE
    labels[110:115, 110:115] = SOFA_CODE
    labels[130:135, 130:135] = OBSTACLE
    path = np.array([[120.5, 120.5], [60.5, 120.5]])
    full = draw_map(labels, path)
    assert full.shape == (240, 240, 3) and full.dtype == np.uint8
    assert tuple(full[112, 112]) != tuple(full[132, 132])
    plain = draw_map(labels, path, semantics=False)
    assert tuple(plain[112, 112]) == tuple(plain[132, 132])
    no_space = draw_map(labels, None, space=False)
    assert tuple(no_space[132, 132]) == tuple(no_space[0, 0]) and tuple(no_space[112, 112]) == tuple(full[112, 112])
    # The path runs from blue at the source to red at the target.
    assert full[120, 120, 2] > full[120, 120, 0] and full[61, 120, 0] > full[61, 120, 2]
    assert (draw_map(labels, None) != full).any()


def _sample(rng, i):
    rgb = (rng.random((32, 32, 3)) * 255).astype(np.uint8)
    depth = rng.uniform(0.5, 5.0, (32, 32)).astype(np.float32)
    labels = rng.integers(0, 15, (240, 240)).astype(np.uint8)
    members = {f"{v}.rgb.jpg": encode_rgb(rgb) for v in ("src", "tgt", "ang0", "ang1")}
    members |= {f"{v}.depth.png": encode_depth(depth) for v in ("src", "tgt", "ang0", "ang1")}
    members["map.labels.png"] = encode_labels(labels)
    members["meta.json"] = f'{{"index": {i}}}'.encode()
    return f"scene-1_{i:05d}", members, depth, labels


def test_shards_open_with_webdataset_and_tar(tmp_path):
    rng = np.random.default_rng(0)
    made = [_sample(rng, i) for i in range(3)]
    path = tmp_path / "train-000000.tar"
    assert write_tar(path, [(k, m) for k, m, _, _ in made]) == 3
    names = subprocess.run(["tar", "tf", str(path)], capture_output=True, text=True, check=True).stdout.split()
    assert names[: len(FIELDS)] == [f"scene-1_00000.{f}" for f in FIELDS] and len(names) == 3 * len(FIELDS)
    stock = list(wds.WebDataset(str(path), shardshuffle=False))
    assert [s["__key__"] for s in stock] == [k for k, _, _, _ in made]
    for (key, members, depth, labels), ours, theirs in zip(made, read_tar(path), stock):
        assert ours[0] == key and theirs["map.labels.png"] == members["map.labels.png"]
        decoded = decode_sample(ours[1])
        np.testing.assert_allclose(decoded["src_depth"], np.rint(depth * 1000) / 1000, atol=1e-6)
        np.testing.assert_array_equal(decoded["map_labels"], labels)
    again = tmp_path / "again.tar"
    write_tar(again, [(k, m) for k, m, _, _ in made])
    assert again.read_bytes() == path.read_bytes()


def test_viewpoint_rules_hold_on_every_kept_point():
    pf = PathFinder.from_scene(generate_house(3))
    cfg = ViewpointConfig(max_points=40)
    points = sample_viewpoints(pf, np.random.default_rng(0), cfg)
    assert 10 < len(points) <= min(cfg.max_points, viewpoint_cap(pf, cfg))
    main = pf.largest_island()
    assert all(pf.island_of(p) == main and pf.island_radius(p) >= 1.5 for p in points)
    for i, p in enumerate(points):
        geo = pf.geodesic_distances(np.delete(points, i, axis=0), p)
        assert geo.min() >= 0.40
    assert viewpoint_cap(pf, ViewpointConfig()) == min(500, int(4 * pf.navigable_area()))
    # A room too small for the island-radius rule gives none.
    assert len(sample_viewpoints(PathFinder.from_scene(room(2.0, 2.0)), np.random.default_rng(0), cfg)) == 0
