import numpy as np
import pytest
from scipy import ndimage

from ego2map.errors import ConfigError
from ego2map.scenes import MPCAT40, SMNET_CLASSES, mpcat40_id
from ego2map.scenes.procedural import HouseConfig, generate_house
from geometry import free_space

STRUCTURE = {mpcat40_id(c) for c in ("wall", "floor", "ceiling", "window", "lighting")}
SEEDS = range(50)


@pytest.fixture(scope="module")
def houses():
    return [generate_house(s) for s in SEEDS]


def _arrays(scene):
    return [scene.vertices, scene.faces, scene.uvs, scene.face_material, scene.face_instance, *scene.textures]


def test_same_seed_same_bytes(tmp_path):
    a, b = generate_house(7), generate_house(7)
    for x, y in zip(_arrays(a), _arrays(b), strict=True):
        assert x.tobytes() == y.tobytes()
    a.save(tmp_path / "a")
    b.save(tmp_path / "b")
    assert (tmp_path / "a/scene.glb").read_bytes() == (tmp_path / "b/scene.glb").read_bytes()
    assert (tmp_path / "a/scene.json").read_bytes() == (tmp_path / "b/scene.json").read_bytes()


def test_different_seeds_differ():
    a, b = generate_house(1), generate_house(2)
    assert a.vertices.shape != b.vertices.shape or not np.array_equal(a.vertices, b.vertices)
    assert [r.bounds for r in a.regions] != [r.bounds for r in b.regions]


def test_room_counts_and_kinds(houses):
    kinds = {"bedroom", "living_room", "kitchen", "bathroom", "dining_room", "office", "corridor"}
    for h in houses:
        assert 4 <= len(h.regions) <= 8
        assert {r.kind for r in h.regions} <= kinds
        assert {"living_room", "bedroom", "bathroom", "kitchen"} <= {r.kind for r in h.regions}
    sizes = {tuple(np.round(np.subtract(r.bounds[2:], r.bounds[:2]), 1)) for h in houses for r in h.regions}
    assert len(sizes) > 100  # a real variety of room shapes, not one box repeated


def test_all_rooms_reachable_through_doors(houses):
    for h in houses:
        free, origin = free_space(h)
        labels, _ = ndimage.label(free)
        main = np.bincount(labels.ravel())[1:].argmax() + 1
        for r in h.regions:
            x0, z0, x1, z1 = r.bounds
            i0, i1 = int((z0 - origin[1]) / 0.05), int((z1 - origin[1]) / 0.05)
            j0, j1 = int((x0 - origin[0]) / 0.05), int((x1 - origin[0]) / 0.05)
            reachable = (labels[i0:i1, j0:j1] == main).sum() * 0.05**2
            assert reachable > 1.0, f"house {h.scene_id}: room {r.id} ({r.kind}) unreachable"


def test_no_object_intersects_wall_or_object(houses):
    tol = 1e-3
    for h in houses:
        lo, hi, inst = h.part_bounds()
        lut = h.category_lut()
        is_object = ~np.isin(lut[inst], list(STRUCTURE))
        overlap = np.all((lo[:, None] < hi[None] - tol) & (lo[None] < hi[:, None] - tol), axis=2)
        different = inst[:, None] != inst[None]
        bad = overlap & different & (is_object[:, None] | is_object[None])
        i, j = np.nonzero(bad)
        assert len(i) == 0, (
            f"house {h.scene_id}: {h.instances[inst[i[0]]].name} intersects {h.instances[inst[j[0]]].name}"
        )


def test_every_map_class_in_most_houses(houses):
    for name in SMNET_CLASSES:
        cat = mpcat40_id(name)
        share = np.mean([any(i.category == cat for i in h.instances.values()) for h in houses])
        assert share >= 0.8, f"{name} appears in only {share:.0%} of houses"


def test_objects_beyond_the_twelve_classes(houses):
    seen = {MPCAT40[i.category] for h in houses for i in h.instances.values()}
    assert {"toilet", "tv_monitor", "bathtub", "stool", "picture", "mirror"} <= seen


def test_visual_variety(houses):
    walls = {h.materials[h.face_material[h.face_instance == i.id][0]].color
             for h in houses[:10] for i in h.instances.values() if i.category == mpcat40_id("wall")}
    assert len(walls) > 30
    assert all(len(h.textures) >= 4 for h in houses)
    assert len({h.light_dir for h in houses}) == len(houses)


def test_config_knobs_change_houses():
    small = generate_house(3, HouseConfig(rooms=(3, 3)))
    big = generate_house(3, HouseConfig(rooms=(9, 9)))
    assert len(small.regions) == 3 and len(big.regions) == 9
    area = lambda h: sum((r.bounds[2] - r.bounds[0]) * (r.bounds[3] - r.bounds[1]) for r in h.regions)  # noqa: E731
    assert area(generate_house(3, HouseConfig(size=1.8))) > 1.4 * area(generate_house(3, HouseConfig(size=1.0)))
    sparse = len(generate_house(4, HouseConfig(clutter=0.0)).instances)
    dense = len(generate_house(4, HouseConfig(clutter=2.0)).instances)
    assert dense > sparse


@pytest.mark.parametrize("kwargs", [{"rooms": (2, 5)}, {"rooms": (6, 4)}, {"size": 5.0}, {"clutter": -1}])
def test_bad_config_is_a_clear_error(kwargs):
    with pytest.raises(ConfigError):
        HouseConfig(**kwargs)
