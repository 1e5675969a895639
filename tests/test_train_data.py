import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from ego2map.config import load_config
from ego2map.dataset.config import DataConfig
from ego2map.dataset.inspect import iter_samples
from ego2map.dataset.pipeline import generate
from ego2map.dataset.semantic_map import FIRST_CLASS, FREE, MAP_COLORS, OBSTACLE
from ego2map.errors import Ego2MapError
from ego2map.scenes.specs import parse_scenes
from ego2map.train.data import CLIP_MEAN, CLIP_STD, DataOptions, make_loader, map_image

SMALL = ["view_width=64", "map_frame_size=48", "viewpoints.max_points=8", "shard_size=5", "map_turn_deg=60",
         "house.rooms=[3, 4]"]
VIEWS = ("src", "tgt", "ang0", "ang1")
# 239: the drawn map less its first row and column, so the map is not resized and colours stay exact.
OPTS = DataOptions(img_size=32, map_img_size=239, batch_size=4, workers=0)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    out = tmp_path_factory.mktemp("e2m")
    generate(out, parse_scenes("procedural:0-2"), parse_scenes("procedural:100"),
             load_config(DataConfig, None, SMALL), progress=False)
    return out


def _metas(root, split):
    return {k: json.loads(m["meta.json"]) for k, m in iter_samples(root, split)}


def _by_key(loader):
    """Sample key -> that sample's tensors."""
    return {key: {k: v[i] for k, v in b.items() if k != "key"} for b in loader for i, key in enumerate(b["key"])}


def _unnormalize(x):
    return x * torch.tensor(CLIP_STD).view(3, 1, 1) + torch.tensor(CLIP_MEAN).view(3, 1, 1)


def _colors(map_tensor):
    """The set of RGB colours (0..255) of a map tensor."""
    rgb = (_unnormalize(map_tensor) * 255).round().to(torch.int64).permute(1, 2, 0).reshape(-1, 3)
    return {tuple(c) for c in rgb.tolist()}


def test_batches_have_the_documented_shapes_ranges_and_targets(data):
    metas = _metas(data, "val")
    loader = make_loader(data, "val", OPTS)
    batches = list(loader)
    assert len(batches) == len(loader) == 2 and loader.samples == 8
    assert [len(b["key"]) for b in batches] == [4, 4]
    for b in batches:
        for v in VIEWS:
            assert b[f"{v}_rgb"].shape == (4, 3, 32, 32) and b[f"{v}_rgb"].dtype == torch.float32
            assert b[f"{v}_depth"].shape == (4, 1, 32, 32) and b[f"{v}_depth"].dtype == torch.float32
            rgb = _unnormalize(b[f"{v}_rgb"])
            assert rgb.min() >= -1e-5 and rgb.max() <= 1 + 1e-5
            assert b[f"{v}_depth"].min() >= 0.1 - 1e-6 and b[f"{v}_depth"].max() <= 1 + 1e-6
        assert b["map"].shape == (4, 3, 239, 239) and b["map"].dtype == torch.float32
        assert b["angle"].shape == (4,) and b["explorable"].shape == (4, 4)
        for i, key in enumerate(b["key"]):
            meta = metas[key]
            assert b["angle"][i].item() == pytest.approx(meta["angular_offset"], abs=1e-6)
            np.testing.assert_allclose(b["explorable"][i].numpy(), [meta["explorable"][v] for v in VIEWS], rtol=1e-6)


def test_mirror_flips_every_view_and_the_map_and_negates_the_angle(data):
    metas = _metas(data, "train")
    plain = _by_key(make_loader(data, "train", replace(OPTS, augment=False)))
    mirrored = _by_key(make_loader(data, "train", replace(OPTS, mirror_prob=1.0, jitter=0.0)))
    assert plain.keys() == mirrored.keys() == metas.keys()
    names = [f"{v}_{kind}" for v in VIEWS for kind in ("rgb", "depth")] + ["map"]
    changed = dict.fromkeys(names, 0)
    for key, m in mirrored.items():
        p = plain[key]
        for name in names:
            torch.testing.assert_close(m[name], p[name].flip(-1), rtol=0, atol=0, msg=name)
            changed[name] += not torch.equal(m[name], p[name])
        assert m["angle"].item() == pytest.approx(-metas[key]["angular_offset"], abs=1e-6)
        torch.testing.assert_close(m["explorable"], p["explorable"])
    assert min(changed.values()) > len(metas) // 2, changed  # the views are not left-right symmetric


def test_the_map_is_mirrored_about_the_source():
    # The map's source is the centre of cell (120, 120) of the 240² grid; the image must have it at its centre
    # so that a left-right flip of the image is the reflection about the source's heading.
    labels = np.zeros((240, 240), np.uint8)
    labels[120, 120] = FIRST_CLASS
    image = map_image(labels, None, OPTS)
    assert image.shape == (239, 239, 3)
    assert np.argwhere((image == MAP_COLORS[FIRST_CLASS]).all(axis=-1)).tolist() == [[119, 119]]
    path = map_image(np.zeros((240, 240), np.uint8), np.array([[120.5, 120.5], [110.5, 120.5]]), OPTS)
    np.testing.assert_array_equal(path, path[:, ::-1])  # a path straight ahead is its own mirror image


def test_colour_jitter_changes_rgb_only(data):
    plain = _by_key(make_loader(data, "train", replace(OPTS, augment=False)))
    jittered = _by_key(make_loader(data, "train", replace(OPTS, mirror_prob=0.0, jitter=0.4)))
    for key, j in jittered.items():
        for v in VIEWS:
            assert not torch.equal(j[f"{v}_rgb"], plain[key][f"{v}_rgb"])
            torch.testing.assert_close(j[f"{v}_depth"], plain[key][f"{v}_depth"], rtol=0, atol=0)
        torch.testing.assert_close(j["map"], plain[key]["map"], rtol=0, atol=0)


def _stream(root, opts, **kw):
    return list(make_loader(root, "train", opts, **kw))


def _assert_same(a, b):
    assert [x["key"] for x in a] == [x["key"] for x in b]
    for x, y in zip(a, b):
        for k in x:
            if k != "key":
                torch.testing.assert_close(x[k], y[k], rtol=0, atol=0, msg=k)


def test_same_seed_and_epoch_give_the_same_batches_and_skipping_gives_the_tail(data):
    opts = replace(OPTS, workers=2, map_img_size=32)
    full = _stream(data, opts, epoch=1)
    assert len(full) == 24 // 4 and all(len(b["key"]) == 4 for b in full)
    _assert_same(full, _stream(data, opts, epoch=1))
    for k in (1, 2, 3, 5, 6, 9):
        _assert_same(_stream(data, opts, epoch=1, skip_batches=k), full[k:])
    other = _stream(data, opts, epoch=2)
    assert [b["key"] for b in other] != [b["key"] for b in full]
    assert sorted(k for b in other for k in b["key"]) == sorted(k for b in full for k in b["key"])
    # Augmentation is drawn afresh each epoch.
    this, that = _by_key(full), _by_key(other)
    assert all(not torch.equal(this[k]["src_rgb"], that[k]["src_rgb"]) for k in this)


@pytest.mark.filterwarnings("ignore:This DataLoader will create")
@pytest.mark.parametrize("workers", [0, 3])
def test_skipping_gives_the_tail_for_any_worker_count(data, workers):
    opts = replace(OPTS, workers=workers, map_img_size=32, batch_size=3)
    full = _stream(data, opts)
    assert len(make_loader(data, "train", opts)) == len(full) == 8
    for k in range(len(full) + 1):
        assert [b["key"] for b in _stream(data, opts, skip_batches=k)] == [b["key"] for b in full[k:]]


def test_val_keeps_every_sample_or_drops_the_short_batch(data):
    opts = replace(OPTS, batch_size=3, workers=2, map_img_size=32)
    keys = list(_metas(data, "val"))
    kept = list(make_loader(data, "val", opts))
    assert [len(b["key"]) for b in kept] == [3, 3, 2]
    assert sorted(k for b in kept for k in b["key"]) == sorted(keys)
    assert [len(b["key"]) for b in make_loader(data, "val", opts, drop_last=True)] == [3, 3]


def test_map_ablation_switches(data):
    def colours(**switches):
        batches = make_loader(data, "val", replace(OPTS, **switches))
        return set().union(*(_colors(m) for b in batches for m in b["map"]))

    classes = {tuple(c) for c in MAP_COLORS[FIRST_CLASS:].tolist()}
    space = {tuple(MAP_COLORS[FREE].tolist()), tuple(MAP_COLORS[OBSTACLE].tolist())}
    palette = {tuple(c) for c in MAP_COLORS.tolist()}  # every colour but the path's
    full = colours()
    assert full & classes and space <= full and full - palette
    no_semantics = colours(map_semantics=False)
    assert not no_semantics & classes and space <= no_semantics and no_semantics - palette
    no_space = colours(map_space=False)
    assert no_space & classes and not no_space & space and no_space - palette
    no_path = colours(map_path=False)
    assert no_path & classes and space <= no_path and no_path <= palette


def test_missing_root_and_unknown_split_are_one_line_errors(data, tmp_path):
    cases = [(tmp_path / "nowhere", "train", "does not exist"), (tmp_path, "train", "manifest.json"),
             (data, "test", "use one of train, val")]
    for root, split, words in cases:
        with pytest.raises(Ego2MapError) as info:
            make_loader(root, split, OPTS)
        message = str(info.value)
        assert words in message and "\n" not in message


def test_ranks_see_disjoint_samples(data):
    opts = replace(OPTS, map_img_size=32, batch_size=2)
    every = set(_metas(data, "train"))
    # Without drop_last the ranks together see every sample once.
    keys = [[k for b in make_loader(data, "train", opts, drop_last=False, rank=r, world_size=2) for k in b["key"]]
            for r in (0, 1)]
    assert not set(keys[0]) & set(keys[1]) and set(keys[0]) | set(keys[1]) == every
    assert sorted(map(len, keys)) == [12, 12]
    # With it (training's default), every rank takes the same number of full batches.
    opts = replace(opts, batch_size=5)
    loaders = [make_loader(data, "train", opts, rank=r, world_size=2) for r in (0, 1)]
    assert [len(loader) for loader in loaders] == [24 // (2 * 5)] * 2
    keys = [[k for b in loader for k in b["key"]] for loader in loaders]
    assert list(map(len, keys)) == [10, 10] and not set(keys[0]) & set(keys[1])
