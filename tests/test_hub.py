import json
import pickle
import subprocess
import sys

import numpy as np
import pytest
import torch

from ego2map.cli import main
from ego2map.config import from_dict, load_config
from ego2map.dataset.config import DataConfig
from ego2map.dataset.inspect import iter_samples
from ego2map.dataset.pipeline import generate
from ego2map.dataset.shards import decode_sample
from ego2map.errors import Ego2MapError
from ego2map.hub import DEPTH_UNITS_LIMIT, Transform, load_encoder
from ego2map.model.ego2map import Ego2MapModel
from ego2map.scenes.specs import parse_scenes
from ego2map.train.config import TrainConfig
from ego2map.train.data import prepare_sample
from ego2map.train.loop import Trainer

# A tiny ViT at 32 px (as in test_train.py), on 48-pixel views so that the transform has to resize.
TINY = ["model.rgbd_vit=vit_tiny_patch16_224", "model.map_vit=vit_tiny_patch16_224", "model.img_size=32",
        "model.map_img_size=32", "model.rgbd_width=48", "model.rgbd_depth=2", "model.rgbd_heads=2",
        "model.patch=8", "model.map_width=48", "model.map_depth=2", "model.map_heads=2", "model.map_patch=8",
        "model.embed_dim=32", "model.map_trainable_blocks=1", "data.img_size=32", "data.map_img_size=32",
        "data.batch_size=4", "data.workers=0", "optim.warmup_steps=2", "log_every=1", "steps=2",
        # Not the model init's statistics: the export must take those the loader normalised with.
        "data.rgb_mean=[0.4, 0.45, 0.5]", "data.rgb_std=[0.2, 0.25, 0.3]"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """(dataset folder, run folder, config) of a 2-step training run."""
    root = tmp_path_factory.mktemp("hub")
    data_cfg = load_config(DataConfig, None, ["view_width=48", "map_frame_size=32", "viewpoints.max_points=10",
                                              "shard_size=6", "map_turn_deg=90", "house.rooms=[3, 4]"])
    generate(root / "data", parse_scenes("procedural:0"), [], data_cfg, progress=False)
    cfg = load_config(TrainConfig, None, TINY)
    Trainer(cfg, root / "data", root / "run").fit(progress=False)
    return root / "data", root / "run", cfg


@pytest.fixture(scope="module")
def exported(run, tmp_path_factory):
    out = tmp_path_factory.mktemp("enc") / "e2m-tiny"
    assert main(["export", str(run[1]), "--out", str(out)]) == 0
    return out


def _frames(n: int, size: int = 40, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` random HWC uint8 RGB frames and depth maps in metres (some beyond the 5 m training range)."""
    rng = np.random.default_rng(seed)
    return (rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8),
            rng.uniform(0.3, 8.0, (n, size, size)).astype(np.float32))


def test_round_trip_gives_the_trained_encoders_features(run, exported):
    _, run_dir, cfg = run
    model = Ego2MapModel(cfg.model, load_weights=False)
    model.load_state_dict(torch.load(run_dir / "checkpoints" / "last.pt", weights_only=True)["model"])
    model.eval()
    encoder, dim, transform, meta = load_encoder(exported)
    x = transform(*_frames(3))
    feats = encoder(x)
    assert dim == 48 and feats.shape == (3, dim)
    with torch.no_grad():
        want, want_tokens = model.rgbd.forward_tokens(x.rgb, x.depth)
    assert torch.equal(feats, want) and torch.equal(feats, model.encode_rgbd(*x))
    pooled, tokens = encoder.forward_tokens(x)
    assert tokens.shape == (3, meta["patch_tokens"], dim) == (3, 16, 48) and torch.equal(tokens, want_tokens)
    assert torch.equal(pooled, want)


def test_config_describes_inputs_and_provenance(run, exported):
    _, run_dir, cfg = run
    meta = json.loads((exported / "encoder.json").read_text())
    assert meta == load_encoder(exported)[3]
    assert meta["feature_dim"] == 48 and meta["input"]["img_size"] == 32
    assert meta["input"]["rgb"]["mean"] == list(cfg.data.rgb_mean) and meta["input"]["rgb"]["std"] == list(
        cfg.data.rgb_std)
    assert meta["input"]["depth"]["units"] == "metres" and meta["input"]["depth"]["range"] == [0.0, cfg.data.max_depth]
    train = meta["training"]
    assert train["run"] == str(run_dir.resolve()) and train["step"] == train["total_steps"] == 2
    assert from_dict(TrainConfig, train["config"]) == cfg
    assert len(train["config_sha256"]) == 64


def test_export_is_deterministic_and_holds_no_pickle(run, exported, tmp_path):
    assert sorted(p.name for p in exported.iterdir()) == ["encoder.json", "encoder.safetensors"]
    again = tmp_path / "again"
    assert main(["export", str(run[1]), "--out", str(again)]) == 0
    for name in ("encoder.json", "encoder.safetensors"):
        assert (again / name).read_bytes() == (exported / name).read_bytes()
    # A zip (torch.save) or pickle stream would start with PK or \x80; safetensors starts with its header size.
    head = (exported / "encoder.safetensors").read_bytes()[:9]
    assert int.from_bytes(head[:8], "little") > 0 and head[8:9] == b"{"


def test_loading_runs_no_pickle(exported, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("unpickling during load_encoder")

    for module, name in ((torch, "load"), (pickle, "load"), (pickle, "loads"), (pickle, "Unpickler")):
        monkeypatch.setattr(module, name, refuse)
    encoder, dim, transform, _ = load_encoder(exported)
    assert encoder(transform(*_frames(1))).shape == (1, dim)


def test_frozen_by_default_trainable_on_request(exported):
    encoder, *_ = load_encoder(exported)
    assert not encoder.training and not any(p.requires_grad for p in encoder.parameters())
    torch.nn.Sequential(encoder).train()  # an enclosing policy switching to training mode
    assert not encoder.training
    encoder, _, transform, _ = load_encoder(exported, trainable=True, device="cpu")
    assert encoder.training and all(p.requires_grad for p in encoder.parameters())
    encoder(transform(*_frames(2))).sum().backward()
    assert all(p.grad is not None for p in encoder.parameters())


def test_transform_prepares_views_exactly_as_training(run, exported):
    data_dir, _, cfg = run
    _, _, transform, _ = load_encoder(exported)
    key, members = next(iter_samples(data_dir))
    want = prepare_sample({**members, "__key__": key}, cfg.data, augment_seed=None)
    raw = decode_sample(members)
    x = transform(raw["src_rgb"], raw["src_depth"])
    assert raw["src_rgb"].shape == (48, 48, 3) and x.rgb.shape == (1, 3, 32, 32)
    assert torch.equal(x.rgb[0], want["src_rgb"]) and torch.equal(x.depth[0], want["src_depth"])


def test_transform_takes_every_layout_alike():
    transform = Transform(32, (0.4, 0.5, 0.6), (0.2, 0.25, 0.3), 5.0)
    rgb, depth = _frames(2)
    ref = transform(rgb, depth)
    assert ref.rgb.shape == (2, 3, 32, 32) and ref.depth.shape == (2, 1, 32, 32) and ref.rgb.dtype == torch.float32
    assert float(ref.depth.max()) == 1.0  # depth beyond max_depth saturates, as the renderer's did
    chw = torch.from_numpy(rgb).permute(0, 3, 1, 2)
    batches = [(chw, depth), (chw, torch.from_numpy(depth)[:, None]), (rgb, depth[..., None]),
               (rgb[:, ::-1][:, ::-1], depth), (chw.float() / 255, depth)]  # 4th: negative strides
    for r, d in batches:
        x = transform(r, d)
        torch.testing.assert_close(x.rgb, ref.rgb, atol=0.02, rtol=0)  # float RGB resizes before rounding
        assert torch.equal(x.depth, ref.depth)
    for r, d in batches[:4]:
        assert torch.equal(transform(r, d).rgb, ref.rgb)
    singles = [(rgb[0], depth[0]), (chw[0], depth[0][None]), (rgb[0], depth[0][..., None]),
               (chw[0], torch.from_numpy(depth[0]))]
    for r, d in singles:
        x = transform(r, d)
        assert torch.equal(x.rgb, ref.rgb[:1]) and torch.equal(x.depth, ref.depth[:1])


@pytest.mark.parametrize("case, message", [
    ("rgba", "3 channels"),
    ("gray", "HWC, CHW"),
    ("float_255", "0..1"),
    ("int_rgb", "uint8"),
    ("depth_mm", "metres"),
    ("depth_uint16", "float metres"),
    ("depth_uint8", "float metres"),
    ("depth_negative", "negative"),
    ("depth_nan", "NaN"),
    ("batch_mismatch", "batch sizes differ"),
    ("single_rgb_batch_depth", "single rgb image"),
    ("size_mismatch", "pixel-aligned"),
    ("list", "numpy array or torch tensor"),
])
def test_transform_rejects_bad_input_in_one_line(case, message):
    transform = Transform(32, (0.5,) * 3, (0.5,) * 3, 5.0)
    rgb, depth = _frames(2)
    bad = {
        "rgba": (np.concatenate([rgb, rgb[..., :1]], -1), depth),
        "gray": (rgb[0, ..., 0], depth[0]),
        "float_255": (rgb.astype(np.float32), depth),
        "int_rgb": (rgb.astype(np.int64), depth),
        "depth_mm": (rgb, depth * 1000),
        "depth_uint16": (rgb, (depth * 1000).astype(np.uint16)),
        "depth_uint8": (rgb, depth.astype(np.uint8)),
        "depth_negative": (rgb, depth - 1),
        "depth_nan": (rgb, np.where(depth > 7, np.nan, depth)),
        "batch_mismatch": (rgb, depth[:1]),
        "single_rgb_batch_depth": (rgb[0], depth),
        "size_mismatch": (rgb, depth[:, :20]),
        "list": (rgb.tolist(), depth),
    }[case]
    with pytest.raises(Ego2MapError, match=message) as info:
        transform(*bad)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("layout", ["numpy", "torch"])
def test_transform_leaves_the_callers_frames_alone(layout):
    # At the transform's own size nothing is resized, so in-place normalising would write into the input.
    transform = Transform(32, (0.4, 0.5, 0.6), (0.2, 0.25, 0.3), 5.0)
    rgb, depth = _frames(2, size=32)
    rgb = rgb.astype(np.float32) / 255
    frames = (rgb, depth) if layout == "numpy" else (torch.from_numpy(rgb), torch.from_numpy(depth))
    before = [f.copy() for f in (rgb, depth)]
    transform(*frames)
    for f, b in zip((rgb, depth), before):  # torch.from_numpy shares the arrays' memory
        np.testing.assert_array_equal(f, b)


def test_depth_unit_check_leaves_metres_alone():
    transform = Transform(32, (0.5,) * 3, (0.5,) * 3, 5.0)
    rgb, depth = _frames(1)
    transform(rgb, np.full_like(depth, DEPTH_UNITS_LIMIT))  # far, but plausibly metres
    with pytest.raises(Ego2MapError, match="millimetres"):
        transform(rgb, np.full_like(depth, DEPTH_UNITS_LIMIT + 1))


def test_encoder_rejects_untransformed_input(exported):
    encoder, *_ = load_encoder(exported)
    rgb, depth = _frames(1, size=32)
    with pytest.raises(Ego2MapError, match="through the transform"):
        encoder((torch.from_numpy(rgb).float(), torch.from_numpy(depth)))


@pytest.mark.parametrize("setup, message", [
    ("missing", "does not exist; train first"),
    ("empty", "has no checkpoints/last.pt; train first"),
])
def test_export_without_a_checkpoint_is_one_line_and_status_2(tmp_path, capsys, setup, message):
    run = tmp_path / "runs" / "x"
    if setup == "empty":
        run.mkdir(parents=True)
    assert main(["export", str(run), "--out", str(tmp_path / "enc")]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "enc").exists()


def test_export_prints_what_it_wrote(run, tmp_path, capsys):
    assert main(["export", str(run[1]), "--out", str(tmp_path / "e")]) == 0
    assert f"wrote {tmp_path / 'e'}: vit_tiny_patch16_224 RGBD encoder, 48-d features" in capsys.readouterr().out


@pytest.mark.parametrize("damage, message", [
    ("no_folder", "holds no exported encoder"),
    ("weights", "does not match encoder.json"),
    ("config", "is not a version-1 ego2map-encoder config"),
])
def test_load_refuses_damaged_exports(exported, tmp_path, damage, message):
    folder = tmp_path / "copy"
    if damage != "no_folder":
        folder.mkdir()
        for p in exported.iterdir():
            (folder / p.name).write_bytes(p.read_bytes())
    if damage == "weights":
        data = bytearray((folder / "encoder.safetensors").read_bytes())
        data[-1] ^= 1
        (folder / "encoder.safetensors").write_bytes(bytes(data))
    if damage == "config":
        meta = json.loads((folder / "encoder.json").read_text())
        del meta["input"]
        (folder / "encoder.json").write_text(json.dumps(meta))
    with pytest.raises(Ego2MapError, match=message) as info:
        load_encoder(folder)
    assert "\n" not in str(info.value)


def test_import_ego2map_does_not_import_torch():
    code = ("import sys, ego2map; assert 'torch' not in sys.modules; "
            "from ego2map import load_encoder; assert 'torch' in sys.modules and callable(load_encoder)")
    subprocess.run([sys.executable, "-c", code], check=True)
