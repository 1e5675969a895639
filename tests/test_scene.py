import json

import numpy as np
import pytest

from ego2map.errors import SceneError
from ego2map.scenes import Region, load_scene
from ego2map.scenes.mesh_builder import MeshBuilder
from ego2map.scenes.procedural import generate_house


def _tiny_scene():
    b = MeshBuilder()
    tex = b.add_texture(np.arange(4 * 4 * 3, dtype=np.uint8).reshape(4, 4, 3) * 5)
    red = b.material("red", (1.0, 0.1, 0.1), tex, tile=0.5)
    plain = b.material("plain", (0.2, 0.6, 0.3))
    table = b.instance("table_0", 5)
    b.box((0, 0, 0), (1, 0.75, 0.6), table, red)
    plant = b.instance("plant_0", 14, region=0)
    b.cylinder((2.0, 2.0), 0.0, 0.4, 0.15, plant, plain)
    b.ellipsoid((2.0, 0.7, 2.0), (0.3, 0.3, 0.3), plant, red)
    return b.build([Region(0, "kitchen", (-1.0, -1.0, 3.0, 3.0))], meta={"id": "tiny"})


def test_round_trip_keeps_geometry_ids_and_categories(tmp_path):
    scene = generate_house(11)
    scene.save(tmp_path / "h")
    back = load_scene(tmp_path / "h")
    canon = scene.canonical()
    np.testing.assert_array_equal(back.vertices, canon.vertices)
    np.testing.assert_array_equal(back.faces, canon.faces)
    np.testing.assert_allclose(back.uvs, canon.uvs, atol=1e-6)
    np.testing.assert_array_equal(back.face_instance, canon.face_instance)
    np.testing.assert_array_equal(back.face_material, canon.face_material)
    assert back.instances == scene.instances
    assert back.regions == scene.regions
    assert back.materials == scene.materials
    assert all(np.array_equal(a, b) for a, b in zip(back.textures, scene.textures, strict=True))
    assert back.meta == json.loads(json.dumps(scene.meta))
    np.testing.assert_array_equal(back.category_lut(), scene.category_lut())


def test_canonical_keeps_each_instance_surface(tmp_path):
    scene = _tiny_scene()
    canon = scene.canonical()
    for iid in scene.instances:
        a = np.sort(scene.vertices[scene.faces[scene.face_instance == iid]].reshape(-1, 3), axis=0)
        b = np.sort(canon.vertices[canon.faces[canon.face_instance == iid]].reshape(-1, 3), axis=0)
        np.testing.assert_array_equal(a, b)


def test_missing_scene_is_a_clear_error(tmp_path):
    with pytest.raises(SceneError, match="scene file not found"):
        load_scene(tmp_path / "nowhere")


def test_malformed_sidecar_and_mesh(tmp_path):
    _tiny_scene().save(tmp_path / "s")
    (tmp_path / "s/scene.json").write_text("{not json")
    with pytest.raises(SceneError, match="malformed scene sidecar"):
        load_scene(tmp_path / "s")
    _tiny_scene().save(tmp_path / "t")
    (tmp_path / "t/scene.glb").write_bytes(b"glTF garbage")
    with pytest.raises(SceneError, match="malformed scene mesh"):
        load_scene(tmp_path / "t")


def test_sidecar_naming_a_group_the_mesh_lacks(tmp_path):
    _tiny_scene().save(tmp_path / "s")
    side = json.loads((tmp_path / "s/scene.json").read_text())
    side["groups"].append("inst99_mat0")
    (tmp_path / "s/scene.json").write_text(json.dumps(side))
    with pytest.raises(SceneError, match="lacks the group"):
        load_scene(tmp_path / "s")


def test_inconsistent_arrays_are_rejected():
    scene = _tiny_scene()
    with pytest.raises(SceneError, match="instance table"):
        scene.face_instance = scene.face_instance + 100
        scene.validate()


def test_save_is_atomic_and_leaves_no_temporaries(tmp_path):
    _tiny_scene().save(tmp_path / "s")
    assert sorted(p.name for p in (tmp_path / "s").iterdir()) == ["scene.glb", "scene.json"]
