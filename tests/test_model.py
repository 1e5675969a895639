"""The Ego²-Map network: shapes, InfoNCE, freezing, objective switches, memorising a batch, config checks."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator

import pytest
import torch

from ego2map.config import from_dict
from ego2map.errors import ConfigError
from ego2map.model import OBJECTIVES, VIEWS, Ego2MapModel, InfoNCE, MapEncoder, ModelConfig, RGBDEncoder

TINY = {"img_size": 32, "rgbd_width": 64, "rgbd_depth": 2, "rgbd_heads": 2, "patch": 16,
        "map_img_size": 32, "map_width": 64, "map_depth": 2, "map_heads": 2, "map_patch": 16,
        "map_trainable_blocks": 1, "embed_dim": 32}


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    """Tiny models run fastest on one thread, and then do not stall when other jobs share the cores."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def tiny(**changes: object) -> ModelConfig:
    return ModelConfig(**{**TINY, **changes})


def make_batch(n: int, size: int = 32, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    batch = {f"{v}_{kind}": torch.randn(n, ch, size, size, generator=g)
             for v in VIEWS for kind, ch in (("rgb", 3), ("depth", 1))}
    batch["map"] = torch.randn(n, 3, size, size, generator=g)
    batch["angle"] = (torch.rand(n, generator=g) * 2 - 1) * math.pi
    batch["explorable"] = 0.5 + 4.5 * torch.rand(n, 4, generator=g)
    return batch


def test_rgbd_encoder_shapes_for_a_named_vit() -> None:
    torch.manual_seed(0)
    enc = RGBDEncoder(ModelConfig(rgbd_vit="vit_tiny_patch16_224", img_size=64))
    rgb, depth = torch.randn(2, 3, 64, 64), torch.randn(2, 1, 64, 64)
    pooled, tokens = enc.forward_tokens(rgb, depth)
    assert enc.width == 192
    assert pooled.shape == (2, 192) and tokens.shape == (2, 16, 192)
    assert torch.equal(enc(rgb, depth), pooled)
    # The CLS token after the final norm is the pooled feature.
    assert torch.equal(pooled, enc.vit.forward_features(torch.cat([rgb, depth], 1))[:, 0])


def test_depth_changes_the_features() -> None:
    torch.manual_seed(0)
    enc = RGBDEncoder(tiny())
    rgb, depth = torch.randn(2, 3, 32, 32), torch.randn(2, 1, 32, 32)
    assert not torch.allclose(enc(rgb, depth), enc(rgb, torch.zeros_like(depth)))


VIEWS_HAND = [[-0.1, 0.8, 0.9], [-1.1, 1.7, -0.9], [-0.4, 1.2, 0.1], [-1.7, 0.3, 0.1]]
MAPS_HAND = [[0.1, 0.2, 1.4], [1.3, 2.4, 0.2], [2.5, 2.0, 1.8], [-0.9, -0.5, -0.7]]


def test_infonce_equals_hand_computation() -> None:
    tau = 0.07
    def cos(a: list[float], b: list[float]) -> float:
        return sum(x * y for x, y in zip(a, b)) / math.sqrt(sum(x * x for x in a) * sum(y * y for y in b))
    s = [[cos(v, m) / tau for m in MAPS_HAND] for v in VIEWS_HAND]
    i2m = [-s[j][j] + math.log(sum(math.exp(s[j][k]) for k in range(4))) for j in range(4)]
    m2i = [-s[j][j] + math.log(sum(math.exp(s[k][j]) for k in range(4))) for j in range(4)]
    expected = sum(a + b for a, b in zip(i2m, m2i)) / 4

    result = InfoNCE(tau)(torch.tensor(VIEWS_HAND, dtype=torch.float64), torch.tensor(MAPS_HAND, dtype=torch.float64))
    assert result.loss.item() == pytest.approx(expected, rel=1e-6)
    # By hand: rows 0, 2, 3 pick their own map (I→M 3/4); columns 0 and 2 pick their own views (M→I 2/4).
    assert result.acc_i2m.item() == 0.75 and result.acc_m2i.item() == 0.5
    assert result.temperature.item() == pytest.approx(tau)


def test_temperature_is_learned_and_clamped_at_100() -> None:
    loss_fn = InfoNCE(0.07)
    views, maps = torch.tensor(VIEWS_HAND), torch.tensor(MAPS_HAND)
    loss_fn(views, maps).loss.backward()
    assert loss_fn.logit_scale.grad is not None and loss_fn.logit_scale.grad.abs() > 0

    loss_fn.logit_scale.data.fill_(math.log(1000.0))
    loss_fn.logit_scale.grad = None
    result = loss_fn(views, maps)
    result.loss.backward()
    assert result.temperature.item() == pytest.approx(0.01)
    assert loss_fn.logit_scale.grad.item() == 0.0


def test_map_encoder_freezes_all_but_its_last_blocks() -> None:
    torch.manual_seed(0)
    model = Ego2MapModel(tiny(map_depth=3, map_trainable_blocks=2))
    frozen = {n: p.detach().clone() for n, p in model.map_encoder.named_parameters() if not p.requires_grad}
    trainable = {n: p.detach().clone() for n, p in model.map_encoder.named_parameters() if p.requires_grad}
    assert {n.split(".")[1] for n in trainable} == {"blocks", "norm"}
    assert {n.split(".")[2] for n in trainable if ".blocks." in n} == {"1", "2"}
    assert any(".blocks.0." in n for n in frozen) and "vit.patch_embed.proj.weight" in frozen

    optimiser = torch.optim.AdamW(model.parameters(), lr=1e-2, weight_decay=0.1)
    batch = make_batch(4)
    for _ in range(3):
        optimiser.zero_grad()
        model(batch)["loss"].backward()
        depth_grad = model.rgbd.vit.patch_embed.depth.proj.weight.grad
        assert depth_grad is not None and depth_grad.abs().sum() > 0
        optimiser.step()

    params = dict(model.map_encoder.named_parameters())
    assert all(torch.equal(params[n], v) for n, v in frozen.items())
    assert all(not torch.equal(params[n], v) for n, v in trainable.items())


def test_map_embeddings_learn_when_asked() -> None:
    encoder = MapEncoder(tiny(map_depth=3, map_trainable_blocks=2, map_train_embeddings=True))
    frozen = {n for n, p in encoder.named_parameters() if not p.requires_grad}
    assert frozen and all(n.startswith("vit.blocks.0.") for n in frozen)
    for name in ("vit.patch_embed.proj.weight", "vit.pos_embed", "vit.cls_token"):
        assert encoder.get_parameter(name).requires_grad


def test_too_many_trainable_map_blocks_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="exceeds the 2 blocks"):
        MapEncoder(tiny(map_trainable_blocks=3))


SUBSETS = [c for r in (1, 2, 3) for c in itertools.combinations(OBJECTIVES, r)]


@pytest.mark.parametrize("objectives", SUBSETS, ids=["+".join(s) for s in SUBSETS])
def test_objective_switches(objectives: tuple[str, ...]) -> None:
    torch.manual_seed(0)
    model = Ego2MapModel(tiny(objectives=objectives))
    needs = {"contrastive": ("map",), "angular": ("angle",), "explorable": ("explorable",)}
    wanted = {k for name in objectives for k in needs[name]}
    # Leave out every input a disabled objective would read: forward must not touch it.
    batch = {k: v for k, v in make_batch(4).items()
             if k in wanted or any(k.startswith(f"{view}_") for view in model.views)}
    out = model(batch)

    assert {k for k in out if k.startswith("loss_")} == {f"loss_{name}" for name in objectives}
    assert out["loss"] == sum(out[f"loss_{name}"] for name in objectives)
    assert ("acc_i2m" in out) == ("contrastive" in objectives) == (model.map_encoder is not None)
    assert ("pred_angle" in out) == ("angular" in objectives) == (model.angle_head is not None)
    assert ("pred_explorable" in out) == ("explorable" in objectives) == (model.distance_head is not None)
    if "explorable" in objectives:
        assert out["pred_explorable"].shape == (4, 4)

    out["loss"].backward()
    # A disabled objective's head does not exist, and every parameter that does exist learns.
    no_grad = [n for n, p in model.named_parameters() if p.requires_grad and (p.grad is None or not p.grad.any())]
    assert no_grad == []


def test_overfits_a_fixed_batch() -> None:
    torch.manual_seed(0)
    model = Ego2MapModel(tiny())
    batch = make_batch(16)
    optimiser = torch.optim.AdamW(model.parameter_groups(0.01), lr=2e-3)
    for _ in range(300):
        optimiser.zero_grad()
        out = model(batch)
        out["loss"].backward()
        optimiser.step()
    model.eval()
    with torch.no_grad():
        out = model(batch)
    assert out["acc_i2m"].item() == 1.0 and out["acc_m2i"].item() == 1.0
    assert out["loss_angular"].item() < 1e-3
    assert out["loss_explorable"].item() < 1e-3


def test_deterministic_under_manual_seed() -> None:
    outs = []
    for _ in range(2):
        torch.manual_seed(3)
        model = Ego2MapModel(tiny())
        outs.append((model.state_dict(), model(make_batch(4))["loss"]))
    (a, loss_a), (b, loss_b) = outs
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert torch.equal(loss_a, loss_b)


def test_parameter_groups_spare_the_temperature_and_skip_frozen() -> None:
    model = Ego2MapModel(tiny())
    decay, no_decay = model.parameter_groups(0.1)
    ids = [id(p) for group in (decay, no_decay) for p in group["params"]]
    assert sorted(ids) == sorted(id(p) for p in model.parameters() if p.requires_grad)
    assert any(p is model.infonce.logit_scale for p in no_decay["params"])
    assert decay["weight_decay"] == 0.1 and no_decay["weight_decay"] == 0.0


def test_encode_rgbd_is_the_shared_encoder() -> None:
    model = Ego2MapModel(tiny())
    rgb, depth = torch.randn(3, 3, 32, 32), torch.randn(3, 1, 32, 32)
    assert model.encode_rgbd(rgb, depth).shape == (3, 64)
    assert torch.equal(model.encode_rgbd(rgb, depth), model.rgbd(rgb, depth))


@pytest.mark.parametrize(("changes", "message"), [
    ({"init": "dino"}, "model.init must be one of"),
    ({"init": "clip"}, "needs model.rgbd_weights"),
    ({"rgbd_weights": "w.pt"}, "init=random"),
    ({"objectives": ()}, "non-empty"),
    ({"objectives": ("angular", "depth")}, "subset"),
    ({"objectives": ("angular", "angular")}, "duplicate-free"),
    ({"rgbd_width": 0}, "positive integer"),
    ({"map_trainable_blocks": -1}, "≥ 0"),
    ({"init_temperature": 0.0}, "positive"),
    ({"drop_path": 1.0}, r"\[0, 1\)"),
])
def test_config_rejects(changes: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        ModelConfig(**changes)


def test_config_from_yaml_mapping() -> None:
    cfg = from_dict(ModelConfig, {"objectives": ["contrastive", "angular"], "init": "clip", "rgbd_weights": "x.pt"})
    assert cfg.objectives == ("contrastive", "angular")
    assert cfg.uses("angular") and not cfg.uses("explorable")
    assert cfg.rgb_mean_std[0] == pytest.approx((0.48145466, 0.4578275, 0.40821073))


@pytest.mark.parametrize(("name", "message"), [("no_such_vit", "unknown timm model"),
                                                ("resnet18", "cannot build|not a VisionTransformer")])
def test_backbone_must_be_a_timm_vit(name: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        RGBDEncoder(ModelConfig(rgbd_vit=name, img_size=32))
