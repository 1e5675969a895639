import csv
import json
import math

import numpy as np
import pytest
import safetensors.torch
import timm
import torch

from ego2map.cli import main
from ego2map.errors import ConfigError, Ego2MapError
from ego2map.nav.bc import collect_demos
from ego2map.nav.benchmark import evaluate, load_policy
from ego2map.nav.config import NavConfig, load_nav_config
from ego2map.nav.encoders import load_extractor
from ego2map.nav.env import NavTaskConfig
from ego2map.nav.episodes import generate_episodes, load_episodes
from navkit import export_untrained

ENV = NavTaskConfig(image_size=32, max_steps=40)
SMALL = ["--task", "objectnav", "--train-scenes", "procedural:1000", "--val-scenes", "procedural:1001",
         "--train-per-scene", "3", "--val-per-scene", "2", "--no-progress", "--set", "env.image_size=32",
         "--set", "env.max_steps=40", "--set", "bc.epochs=2", "--set", "n_boot=50"]


@pytest.fixture(scope="module")
def encoder(tmp_path_factory):
    return export_untrained(tmp_path_factory.mktemp("nav-enc"), seed=5)


@pytest.fixture(autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _frames(n=3, size=32):
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8), rng.uniform(0.5, 6, (n, size, size)).astype(
        np.float32)


def test_feature_cache_is_reused_and_shared_between_encoders(tmp_path, encoder):
    episodes = generate_episodes("procedural:1000", "objectnav", 3, 0, ENV)
    first = load_extractor(str(encoder))
    demos = collect_demos(episodes, ENV, [first], tmp_path, chunk=2, num_envs=2, progress=False)[first.key]
    encoded = first.frames_encoded
    assert encoded == sum(len(d.labels) for d in demos) > 0
    files = sorted(tmp_path.rglob("*.safetensors"))
    assert len(files) == 2  # two chunks of episodes
    mtimes = [f.stat().st_mtime_ns for f in files]

    again = collect_demos(episodes, ENV, [first], tmp_path, chunk=2, num_envs=2, progress=False)[first.key]
    assert first.frames_encoded == encoded  # nothing went through the encoder
    assert [f.stat().st_mtime_ns for f in files] == mtimes
    for a, b in zip(demos, again):
        assert torch.equal(a.features, b.features) and torch.equal(a.labels, b.labels)

    # A second encoder is computed alone; the first one's chunks are read.
    other = load_extractor(f"random:{encoder}", seed=3)
    both = collect_demos(episodes, ENV, [first, other], tmp_path, chunk=2, num_envs=2, progress=False)
    assert first.frames_encoded == encoded and other.frames_encoded == encoded
    assert [torch.equal(a.labels, b.labels) for a, b in zip(both[first.key], both[other.key])] == [True] * 3
    # Another image size is another demonstration: not read from this cache.
    bigger = NavTaskConfig(image_size=40, max_steps=40)
    collect_demos(episodes, bigger, [first], tmp_path, chunk=2, num_envs=2, progress=False)
    assert first.frames_encoded > encoded


def test_compare_writes_one_row_per_encoder_and_resumes(tmp_path, encoder, capsys):
    out = tmp_path / "run"
    specs = [str(encoder), f"random:{encoder}"]
    assert main(["nav", "compare", "--encoders", *specs, "--out", str(out), *SMALL]) == 0
    table = json.loads((out / "table.json").read_text())
    assert [r["encoder"] for r in table["rows"]] == ["encoder", "random-encoder"]
    assert table["episodes"] == {"train": 3, "val": 2} and table["val_scenes_unseen"]
    for row in table["rows"]:
        assert row["episodes"] == 2 and set(row["metrics"]) >= {"SR", "SPL", "NE", "TL", "OSR", "collisions"}
        assert row["metrics"]["SR"]["lo"] <= row["metrics"]["SR"]["mean"] <= row["metrics"]["SR"]["hi"]
    markdown = (out / "table.md").read_text()
    assert sum(line.startswith("| ") for line in markdown.splitlines()) == 3  # header + two encoders
    assert (out / "table.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| random-encoder |" in capsys.readouterr().out

    # The saved policy, reloaded, walks the validation episodes as it did.
    policy = load_policy(out / "encoders" / "encoder")
    rows = evaluate(policy, load_extractor(str(encoder)), load_episodes(out / "episodes" / "val.jsonl"),
                    NavConfig(env=ENV), progress=False)
    with open(out / "encoders" / "encoder" / "episodes.csv") as fh:
        assert [float(r["steps"]) for r in csv.DictReader(fh)] == [r["steps"] for r in rows]

    # A rerun skips the finished encoders; the same seed in a fresh folder gives the same table.
    results = sorted((out / "encoders").rglob("result.json"))
    mtimes = [p.stat().st_mtime_ns for p in results]
    assert main(["nav", "compare", "--encoders", *specs, "--out", str(out), *SMALL]) == 0
    assert [p.stat().st_mtime_ns for p in results] == mtimes
    fresh = tmp_path / "fresh"
    assert main(["nav", "compare", "--encoders", *specs, "--out", str(fresh), "--set", f"cache={out / 'cache'}",
                 *SMALL]) == 0
    again = json.loads((fresh / "table.json").read_text())
    assert [r["metrics"] for r in again["rows"]] == [r["metrics"] for r in table["rows"]]

    # Another configuration in the same folder is refused.
    assert main(["nav", "compare", "--encoders", *specs, "--out", str(out), *SMALL, "--set", "seed=1"]) == 2
    assert "another configuration" in capsys.readouterr().err


@pytest.mark.parametrize("spec, message", [
    ("timm:vit_tiny_patch16_224", "timm:MODEL[@SIZE]:WEIGHTS_FILE"),
    ("timm:vit_tiny_patch16_224:/nowhere/clip.pt", "weights file not found"),
    ("timm:no_such_vit:{weights}", "unknown timm model"),
    ("/nowhere/encoder", "holds no exported encoder"),
    ("random:/nowhere/encoder", "holds no exported encoder"),
    ("hub:something", "bad encoder spec"),
])
def test_bad_encoder_specs_are_one_line_errors(tmp_path, capsys, spec, message):
    weights = tmp_path / "w.safetensors"
    weights.write_bytes(b"")
    argv = ["nav", "compare", "--encoders", spec.format(weights=weights), "--out", str(tmp_path / "run"), *SMALL]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("ego2map: error: ") and message in err and err.count("\n") == 1
    assert not (tmp_path / "run").exists()  # refused before any work


def test_random_spec_is_the_same_architecture_with_seeded_weights(encoder):
    rgb, depth = _frames()
    trained, a, b = load_extractor(str(encoder)), load_extractor(f"random:{encoder}"), load_extractor(
        f"r=random:{encoder}")
    assert a.dim == trained.dim and a.key == b.key and b.label == "r"
    before = depth.copy()
    assert torch.equal(a(rgb, depth), b(rgb, depth))
    assert np.array_equal(depth, before)  # the frames are left as they were, for the next encoder
    assert not torch.allclose(a(rgb, depth), trained(rgb, depth))
    assert load_extractor(f"random:{encoder}", seed=1).key != a.key


def test_timm_baseline_encodes_rgb_and_depth_separately_with_one_frozen_vit(tmp_path):
    vit = timm.create_model("test_vit", pretrained=False, num_classes=0)
    weights = tmp_path / "test_vit.safetensors"
    safetensors.torch.save_file({k: v.contiguous() for k, v in vit.state_dict().items()}, weights)
    extractor = load_extractor(f"timm:test_vit:{weights}", image_size=32)
    assert extractor.dim == 2 * 64 and extractor.label == "test_vit" and extractor.transform.size == 32
    rgb, depth = _frames()
    feats = extractor(rgb, depth)
    assert feats.shape == (3, 128)
    other = extractor(rgb, depth + 1.0)
    assert torch.equal(feats[:, :64], other[:, :64]) and not torch.allclose(feats[:, 64:], other[:, 64:])
    assert not any(p.requires_grad for p in extractor.module.parameters())
    assert load_extractor(f"timm:test_vit@48:{weights}").transform.size == 48
    with pytest.raises(Ego2MapError, match="bad encoder spec"):
        load_extractor(f"timm:test_vit@big:{weights}")


def test_nav_episodes_writes_a_jsonl_file(tmp_path, capsys):
    out = tmp_path / "eps" / "val.jsonl"
    argv = ["nav", "episodes", "--scenes", "procedural:1000", "--task", "r2r", "--per-scene", "2", "--out", str(out)]
    assert main(argv) == 0
    episodes = load_episodes(out)
    assert [e.task for e in episodes] == ["r2r", "r2r"] and all(e.instruction for e in episodes)
    assert "2 r2r episodes from 1 scenes" in capsys.readouterr().out


def test_nav_config_reads_the_preset_with_overrides_and_degrees():
    cfg = load_nav_config("configs/nav-cpu.yaml", ["env.turn_angle_deg=30", "bc.dagger_rounds=2"])
    assert cfg.env.turn_angle == pytest.approx(math.radians(30)) and cfg.bc.dagger_rounds == 2
    assert cfg.train_per_scene * 30 == 450 and cfg.val_per_scene * 20 == 200
    with pytest.raises(ConfigError, match="unknown key"):
        load_nav_config(None, ["bc.epoch=3"])
    with pytest.raises(ConfigError, match="text_encoder must be one of"):
        load_nav_config(None, ["policy.text_encoder=lstm"])
