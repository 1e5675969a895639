import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from ego2map.cli import main
from ego2map.config import load_config
from ego2map.dataset.config import DataConfig
from ego2map.dataset.inspect import iter_samples, read_manifest
from ego2map.dataset.pipeline import generate
from ego2map.dataset.shards import FIELDS, decode_sample, read_tar
from ego2map.scenes.specs import parse_scenes
from ego2map.sim.pathfinder import PathFinder
from rooms import room

# A small but complete configuration: every rule of the paper, fewer and smaller images.
SMALL = ["view_width=64", "map_frame_size=48", "viewpoints.max_points=8", "shard_size=5", "map_turn_deg=60",
         "house.rooms=[3, 4]"]


def _cfg(extra=()):
    return load_config(DataConfig, None, [*SMALL, *extra])


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("e2m")
    manifest = generate(out, parse_scenes("procedural:0-2"), parse_scenes("procedural:100"), _cfg(), progress=False)
    return out, manifest


def test_manifest_and_splits(dataset):
    out, manifest = dataset
    assert manifest == read_manifest(out)
    train, val = manifest["splits"]["train"], manifest["splits"]["val"]
    assert train["samples"] > 5 and val["samples"] > 0
    assert all(c <= 5 for c in train["shard_counts"]) and sum(train["shard_counts"]) == train["samples"]
    assert train["scenes"] == ["procedural-0", "procedural-1", "procedural-2"] and val["scenes"] == ["procedural-100"]
    keys = [k for k, _ in iter_samples(out, "train")]
    assert len(keys) == len(set(keys)) == train["samples"]
    assert not {k.split("_")[0] for k in keys} & {k.split("_")[0] for k, _ in iter_samples(out, "val")}
    # Shards interleave the scenes, so that batches mix environments.
    first = [k for k, _ in read_tar(out / train["shards"][0])]
    assert len({k.split("_")[0] for k in first}) > 1
    assert manifest["config_hash"] == _cfg().digest()


def test_samples_follow_the_rules(dataset):
    out, _ = dataset
    cfg = _cfg()
    finders = {}
    for _, members in iter_samples(out, "train"):
        assert sorted(members) == sorted(FIELDS)
        s = decode_sample(members)
        meta = s["meta"]
        scene = meta["scene"]
        if scene not in finders:
            finders[scene] = PathFinder.from_scene(parse_scenes(f"procedural:{scene.split('-')[1]}")[0].load(cfg.house))
        pf = finders[scene]
        assert s["src_rgb"].shape == (64, 64, 3) and s["map_labels"].shape == (240, 240)
        assert s["src_depth"].min() >= 0.5 - 1e-3 and s["src_depth"].max() <= 5.0 + 1e-3
        # Paths: start at the source, end within 0.5 m geodesic of the target, fewer than 140 actions.
        path = np.array(meta["path"])
        np.testing.assert_allclose(path[0], [120.5, 120.5], atol=1e-3)
        assert meta["actions"] < 140 and meta["geodesic"] <= 7.0 + 1e-6
        assert meta["path_length"] > 0
        # The path's cells are free floor in the map.
        cells = np.floor(path).astype(int)
        assert (s["map_labels"][cells[:, 0], cells[:, 1]] == 1).all()
        src, tgt = np.array(meta["positions"]["src"]), np.array(meta["positions"]["tgt"])
        assert pf.geodesic_distance(src, tgt) <= 7.0 + 0.1
        assert pf.geodesic_distance(np.array(meta["path_end"]), tgt) <= 0.5
        offset = meta["angular_offset"]
        expected = (meta["headings"]["ang1"] - meta["headings"]["ang0"] + np.pi) % (2 * np.pi) - np.pi
        assert offset == pytest.approx(expected, abs=1e-5) and -np.pi <= offset < np.pi
        assert all(0.5 <= d <= 5.0 for d in meta["explorable"].values())
        assert meta["positions"]["ang0"] == meta["positions"]["ang1"]


def test_each_image_is_a_source_or_target_at_most_once(dataset):
    out, _ = dataset
    used = [(m["scene"], tuple(m["positions"][r]), m["headings"][r])
            for _, members in iter_samples(out, "train") for m in [json.loads(members["meta.json"])]
            for r in ("src", "tgt")]
    assert len(used) == len(set(used))


def test_same_config_same_bytes_with_two_workers(dataset, tmp_path):
    out, _ = dataset
    generate(tmp_path, parse_scenes("procedural:0-2"), parse_scenes("procedural:100"), _cfg(), workers=2,
             progress=False)
    for name in [p.name for p in out.glob("*.tar")] + ["manifest.json"]:
        assert (tmp_path / name).read_bytes() == (out / name).read_bytes(), name


def test_ranks_share_the_work_and_the_last_assembles(dataset, tmp_path):
    out, _ = dataset
    args = (tmp_path, parse_scenes("procedural:0-2"), parse_scenes("procedural:100"), _cfg())
    assert generate(*args, rank=1, world_size=2, progress=False) is None
    assert generate(*args, rank=0, world_size=2, progress=False) is not None
    for name in [p.name for p in out.glob("*.tar")]:
        assert (tmp_path / name).read_bytes() == (out / name).read_bytes(), name


def test_kill_and_resume_gives_the_same_dataset(dataset, tmp_path):
    out, _ = dataset
    cmd = [sys.executable, "-m", "ego2map.cli", "data", "generate", "--scenes", "procedural:0-2",
           "--val-scenes", "procedural:100", "--out", str(tmp_path), "--no-progress"]
    for item in SMALL:
        cmd += ["--set", item]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not list((tmp_path / "parts").glob("*/*.json")):
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (tmp_path / "manifest.json").exists()
    assert not list(tmp_path.glob("*.tar"))  # no shard under its final name before the run completes
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    for name in [p.name for p in out.glob("*.tar")] + ["manifest.json"]:
        assert (tmp_path / name).read_bytes() == (out / name).read_bytes(), name


def test_another_config_in_the_same_folder_is_refused(dataset, capsys):
    out, _ = dataset
    argv = ["data", "generate", "--scenes", "procedural:0", "--out", str(out), "--no-progress"]
    assert main(argv + [a for item in SMALL for a in ("--set", item)] + ["--set", "seed=5"]) == 2
    assert "another configuration" in capsys.readouterr().err


def test_a_scene_too_small_is_skipped_with_a_warning(tmp_path, capsys):
    tiny = tmp_path / "tiny"
    room(2.0, 2.0).save(tiny)  # island radius under 1.5 m: no viewpoint qualifies
    argv = ["data", "generate", "--scenes", "procedural:0", str(tiny), "--out", str(tmp_path / "o"), "--no-progress"]
    assert main(argv + [a for item in SMALL for a in ("--set", item)]) == 0
    out = capsys.readouterr().out
    assert "1 scenes skipped" in out and "tiny" in out
    manifest = read_manifest(tmp_path / "o")
    assert manifest["splits"]["train"]["scenes_used"] == 1 and manifest["splits"]["train"]["samples"] > 0


def test_output_path_that_is_a_file_is_one_line(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    assert main(["data", "generate", "--scenes", "procedural:0", "--out", str(tmp_path / "file")]) == 2
    err = capsys.readouterr().err
    assert "output folder" in err and err.count("\n") == 1


@pytest.mark.parametrize("spec", ["procedural:5-2", "hm3d", "procedural:x"])
def test_bad_scene_spec_is_one_line(tmp_path, capsys, spec):
    assert main(["data", "generate", "--scenes", spec, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "bad scene spec" in err and err.count("\n") == 1


def test_stats_and_show(dataset, tmp_path, capsys):
    out, _ = dataset
    assert main(["data", "stats", str(out), "--out", str(tmp_path / "stats.png")]) == 0
    summary = json.loads(capsys.readouterr().out.splitlines()[0])
    assert summary["samples"] > 5 and 0.5 <= summary["explorable_mean"] <= 5.0
    assert main(["data", "show", str(out), "--n", "3", "--out", str(tmp_path / "samples.png")]) == 0
    assert (tmp_path / "stats.png").stat().st_size > 10_000 and (tmp_path / "samples.png").stat().st_size > 10_000


def test_ray_distributor_gives_the_same_bytes(dataset, tmp_path):
    # On a local Ray instance of two CPUs (the dev extras install Ray).
    out, _ = dataset
    generate(tmp_path, parse_scenes("procedural:0-2"), parse_scenes("procedural:100"), _cfg(), workers=2,
             progress=False, distributor="ray")
    for name in [p.name for p in out.glob("*.tar")] + ["manifest.json"]:
        assert (tmp_path / name).read_bytes() == (out / name).read_bytes(), name
