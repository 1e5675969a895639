import math

import numpy as np
import pytest

from ego2map.errors import SceneError
from ego2map.scenes.mesh_builder import MeshBuilder
from ego2map.scenes.procedural import generate_house
from ego2map.sim.navgrid import NavGridConfig, build_navgrid
from ego2map.sim.pathfinder import PathFinder
from rooms import WALL_T, room

R = 0.1


def _door_path(a, b, x0, x1, z_jamb):
    """Analytic shortest path from a (left of the wall) to b (right) around the jamb corners at z_jamb.

    The wall occupies x in [x0, x1] for z >= z_jamb; inflated by R its corners are arcs around (x0, z_jamb)
    and (x1, z_jamb): tangent, arc, the straight run under the wall at z_jamb - R, arc, tangent.
    """
    def wrap(px, pz, cx):
        dx, dz = abs(px - cx), pz - z_jamb  # mirror so the point is up-left of its corner
        dist = math.hypot(dx, dz)
        theta = math.atan2(dz, -dx) % (2 * math.pi)
        tangent_angle = theta + math.acos(R / dist)
        return math.sqrt(dist**2 - R**2) + R * max(0.0, 1.5 * math.pi - tangent_angle)
    return wrap(a[0], a[2], x0) + (x1 - x0) + wrap(b[0], b[2], x1)


def test_empty_room_geodesic_is_euclidean_and_area_is_eroded_floor():
    pf = PathFinder.from_scene(room(6.0, 4.0))
    assert pf.navigable_area() == pytest.approx((6 - 2 * R) * (4 - 2 * R), rel=0.03)
    rng = np.random.default_rng(0)
    for _ in range(20):
        a, b = pf.sample_navigable_point(rng), pf.sample_navigable_point(rng)
        euclid = np.linalg.norm(a - b)
        if euclid > 0.5:
            assert pf.geodesic_distance(a, b) == pytest.approx(euclid, rel=0.02)


def test_geodesic_through_a_door_matches_the_analytic_path():
    w, lo, hi = 6.0, 1.0, 2.0
    pf = PathFinder.from_scene(room(w, 4.0, door=(lo, hi)))
    x0, x1 = w / 2 - WALL_T / 2, w / 2 + WALL_T / 2
    for a, b in (((1.0, 0, 3.0), (5.0, 0, 3.0)), ((0.5, 0, 3.5), (4.0, 0, 2.6)), ((2.0, 0, 2.5), (5.5, 0, 3.8))):
        expected = _door_path(a, b, x0, x1, hi)
        assert pf.geodesic_distance(a, b) == pytest.approx(expected, rel=0.03)
        points, dist = pf.find_path(a, b)
        length = sum(np.linalg.norm(np.diff(np.array(points), axis=0), axis=1))
        assert length == pytest.approx(expected, rel=0.03)
        assert dist == pf.geodesic_distance(a, b)


def test_closed_door_is_unreachable():
    pf = PathFinder.from_scene(room(6.0, 4.0, door=(1.0, 2.0), closed=True))
    a, b = (1.0, 0, 3.0), (5.0, 0, 3.0)
    assert pf.geodesic_distance(a, b) == math.inf
    assert pf.find_path(a, b) == ([], math.inf)
    assert pf.island_of(a) != pf.island_of(b) and pf.num_islands == 2


def test_same_point_is_zero_and_symmetry():
    pf = PathFinder.from_scene(room(6.0, 4.0, door=(1.0, 2.0)))
    a, b = np.array([1.0, 0, 3.0]), np.array([5.0, 0, 3.0])
    assert pf.geodesic_distance(a, a) == 0.0
    assert pf.geodesic_distance(a, b) == pytest.approx(pf.geodesic_distance(b, a), rel=0.01)


def test_is_navigable_and_snap_point():
    pf = PathFinder.from_scene(room(6.0, 4.0))
    assert pf.is_navigable((3.0, 0.0, 2.0))
    assert not pf.is_navigable((0.05, 0.0, 2.0))  # within the radius of the wall
    assert not pf.is_navigable((3.0, 1.0, 2.0))  # too far above the floor
    assert not pf.is_navigable((30.0, 0.0, 2.0))
    snapped = pf.snap_point((-1.0, 0.3, 2.0))
    assert pf.is_navigable(snapped) and snapped[0] == pytest.approx(R, abs=0.05) and snapped[1] == 0.0
    np.testing.assert_allclose(pf.snap_point((3.0, 0.2, 2.0)), (3.0, 0.0, 2.0))


def test_island_radius_is_centroid_to_farthest_cell():
    pf = PathFinder.from_scene(room(6.0, 4.0))
    # Measured to cell centres, so up to a cell short of the exact boundary corner.
    assert pf.island_radius((3.0, 0.0, 2.0)) == pytest.approx(math.hypot(3 - R, 2 - R), abs=0.1)
    assert pf.island_radius((30.0, 0.0, 2.0)) == 0.0


def test_sampling_is_deterministic_and_uniform():
    pf = PathFinder.from_scene(room(6.0, 4.0))
    a = [pf.sample_navigable_point(np.random.default_rng(5)) for _ in range(3)]
    b = [pf.sample_navigable_point(np.random.default_rng(5)) for _ in range(3)]
    np.testing.assert_array_equal(a, b)
    rng = np.random.default_rng(1)
    pts = np.array([pf.sample_navigable_point(rng) for _ in range(4000)])
    assert pf.are_navigable(pts).all()
    # chi-squared over a 4x4 split of the navigable rectangle: 15 degrees of freedom, p = 0.001 at 37.7
    ix = np.clip(((pts[:, 0] - R) / ((6 - 2 * R) / 4)).astype(int), 0, 3)
    iz = np.clip(((pts[:, 2] - R) / ((4 - 2 * R) / 4)).astype(int), 0, 3)
    counts = np.bincount(ix * 4 + iz, minlength=16)
    chi2 = ((counts - len(pts) / 16) ** 2 / (len(pts) / 16)).sum()
    assert chi2 < 37.7


def test_obstacles_and_closed_solids_are_not_navigable():
    wardrobe = ((2.0, 0.0, 1.0), (3.0, 2.2, 2.0))  # taller than the agent: its top is above the band
    table_top = ((4.0, 0.72, 1.0), (5.0, 0.75, 2.0))  # a slab the agent cannot pass under
    pf = PathFinder.from_scene(room(6.0, 4.0, boxes=(wardrobe, table_top)))
    assert not pf.is_navigable((2.5, 0.0, 1.5))
    assert not pf.is_navigable((4.5, 0.0, 1.5))
    assert not pf.is_navigable((2.5, 0.0, 0.95))
    assert pf.is_navigable((2.5, 0.0, 0.85))
    assert pf.num_islands == 1


def test_climbable_step_and_impassable_ledge():
    step = ((3.0, 0.0, 0.0), (6.0, 0.15, 4.0))  # a 15 cm platform over the right half
    pf = PathFinder.from_scene(room(6.0, 4.0, boxes=(step,)))
    assert pf.is_navigable((4.5, 0.15, 2.0))
    assert pf.geodesic_distance((1.0, 0, 2.0), (5.0, 0.15, 2.0)) == pytest.approx(4.0, rel=0.03)
    ledge = ((3.0, 0.0, 0.0), (6.0, 0.4, 4.0))  # 40 cm: higher than the climb
    pf = PathFinder.from_scene(room(6.0, 4.0, boxes=(ledge,)))
    assert pf.geodesic_distance((1.0, 0, 2.0), (1.5, 0, 2.0)) < math.inf
    assert not pf.is_navigable((4.5, 0.0, 2.0))


def test_floor_level_is_chosen_by_height():
    b = MeshBuilder()
    m = b.material("grey", (0.8, 0.8, 0.8))
    b.box((0, -0.05, 0), (4, 0, 4), b.instance("floor", 2), m)
    b.box((0, 2.95, 0), (2, 3.0, 2), b.instance("upper floor", 2), m)  # a small floor 3 m up
    scene = b.build([])
    lower = build_navgrid(scene)
    upper = build_navgrid(scene, NavGridConfig(floor_height=3.0))
    assert lower.level == pytest.approx(0.0) and upper.level == pytest.approx(3.0)
    assert PathFinder(upper).is_navigable((1.0, 3.0, 1.0)) and not PathFinder(upper).is_navigable((3.0, 0.0, 3.0))
    assert PathFinder(lower).navigable_area() > 2 * PathFinder(upper).navigable_area()


def test_procedural_house_is_one_main_island_with_most_of_the_floor():
    house = generate_house(7)
    pf = PathFinder.from_scene(house)
    main = pf.largest_island()
    floor = sum((r.bounds[2] - r.bounds[0]) * (r.bounds[3] - r.bounds[1]) for r in house.regions)
    assert 0.3 * floor < pf.navigable_area(main) < floor
    assert pf.navigable_area(main) > 0.95 * pf.navigable_area()
    rng = np.random.default_rng(0)
    pts = [pf.sample_navigable_point(rng, island=main) for _ in range(30)]
    assert all(np.isfinite(pf.geodesic_distance(pts[0], p)) for p in pts[1:])


def test_bad_inputs_are_clear_errors():
    b = MeshBuilder()
    b.box((0, 0, 0), (1, 1, 1), b.instance("box", 7), b.material("m", (1, 1, 1)))
    scene = b.build([])
    with pytest.raises(SceneError, match="walkable"):
        # only the box top is horizontal and upward: it is the floor; remove it to have none
        scene.faces = scene.faces[scene.face_normals()[:, 1] < 0.5]
        scene.face_material = scene.face_material[: len(scene.faces)]
        scene.face_instance = scene.face_instance[: len(scene.faces)]
        build_navgrid(scene)
    with pytest.raises(SceneError, match="island"):
        PathFinder.from_scene(room()).sample_navigable_point(np.random.default_rng(0), island=9)
