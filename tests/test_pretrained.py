"""Initialisation from local weights files: CLIP (open_clip / OpenAI TorchScript), timm checkpoints, errors."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import open_clip
import pytest
import safetensors.torch
import timm
import torch
from open_clip.transformer import VisionTransformer as ClipVisionTransformer
from torch import nn

from ego2map.errors import ConfigError
from ego2map.model import Ego2MapModel, MapEncoder, ModelConfig, RGBDEncoder

TINY_MAP = {"map_vit": "vit_base_patch32_clip_224", "map_width": 64, "map_depth": 2, "map_heads": 2,
            "map_patch": 16, "map_img_size": 32, "map_trainable_blocks": 1}
TINY_CLIP_RGBD = {"rgbd_vit": "vit_base_patch32_clip_224", "rgbd_width": 64, "rgbd_depth": 2, "rgbd_heads": 2,
                  "patch": 16, "img_size": 32}
TINY_TIMM_RGBD = {"rgbd_vit": "vit_tiny_patch16_224", "rgbd_depth": 2, "img_size": 32}


class Visual(nn.Module):
    """Holds a CLIP vision tower as ``visual``, so its state dict has CLIP's ``visual.*`` names."""

    def __init__(self, visual: nn.Module) -> None:
        super().__init__()
        self.visual = visual

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.visual(x)


class TakeRGB(nn.Module):
    """Stands in for Π_v and passes the RGB half of the concatenated tokens through unchanged."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.width = width

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return tokens[..., :self.width]


@torch.no_grad()
def perturb(module: nn.Module) -> None:
    """Move every weight off its initial value (norms start at 1 and 0, which hides a norm left unloaded)."""
    for p in module.parameters():
        p.add_(0.05 * torch.randn_like(p))


@contextmanager
def without_projection(visual: ClipVisionTransformer) -> Iterator[None]:
    """open_clip then returns the pooled output before ``proj``: its forward skips a ``proj`` that is None."""
    proj = visual.proj
    visual.proj = None
    try:
        yield
    finally:
        visual.proj = proj


def clip_pre_projection(visual: ClipVisionTransformer, x: torch.Tensor) -> torch.Tensor:
    with without_projection(visual):
        return visual(x)


def rgb_path(encoder: RGBDEncoder, rgb: torch.Tensor) -> torch.Tensor:
    """The RGBD encoder's features with zero depth and Π_v replaced by a pass-through of the RGB tokens."""
    encoder.vit.patch_embed.merge = TakeRGB(encoder.width)
    return encoder(rgb, torch.zeros_like(rgb[:, :1]))


def assert_same_features(ours: torch.Tensor, reference: torch.Tensor) -> None:
    assert ours.shape == reference.shape
    assert torch.nn.functional.cosine_similarity(ours, reference, dim=-1).min() > 0.9999
    torch.testing.assert_close(ours, reference, atol=1e-4, rtol=1e-4)


def tiny_clip(layers: int = 2, width: int = 64) -> ClipVisionTransformer:
    torch.manual_seed(1)
    visual = ClipVisionTransformer(image_size=32, patch_size=16, width=width, layers=layers, heads=2, mlp_ratio=4.0,
                                   output_dim=32)
    perturb(visual)
    return visual.eval()


def save_clip(visual: nn.Module, path: Path) -> Path:
    safetensors.torch.save_file(Visual(visual).state_dict(), str(path))
    return path


@pytest.fixture(scope="module")
def clip_b32(tmp_path_factory: pytest.TempPathFactory) -> tuple[nn.Module, Path]:
    """A randomly initialised, perturbed open_clip ViT-B/32 and its state dict saved with torch.save."""
    torch.manual_seed(0)
    model = open_clip.create_model("ViT-B-32", pretrained=None).eval()
    perturb(model.visual)
    # The vision tower plus a few text-side keys, which a full CLIP state dict also carries and we must skip.
    state = {k: v for k, v in model.state_dict().items()
             if k.startswith("visual.") or k in ("logit_scale", "text_projection", "ln_final.weight")}
    path = tmp_path_factory.mktemp("clip") / "ViT-B-32.bin"
    torch.save(state, path)
    return model, path


def test_clip_b32_map_encoder_matches_open_clip(clip_b32: tuple[nn.Module, Path]) -> None:
    model, path = clip_b32
    encoder = MapEncoder(ModelConfig(map_weights=str(path))).eval()
    assert "ViT-B/32 (12 blocks)" in encoder.load_weights(path)
    x = torch.randn(2, 3, 224, 224)
    with torch.no_grad(), without_projection(model.visual):
        assert_same_features(encoder(x), model.encode_image(x))


def test_clip_b32_rgb_path_of_the_rgbd_encoder(clip_b32: tuple[nn.Module, Path]) -> None:
    model, path = clip_b32
    torch.manual_seed(0)
    encoder = RGBDEncoder(ModelConfig(rgbd_vit="vit_base_patch32_clip_224", init="clip", rgbd_weights=str(path)))
    encoder.eval()
    embed = encoder.vit.patch_embed
    fresh = {k: v.clone() for k, v in embed.state_dict().items() if k.startswith(("depth.", "merge."))}
    report = encoder.load_weights(path, "clip")
    assert "kept random: patch_embed.depth, patch_embed.merge" in report
    # Paper §3.5: the RGB kernel is CLIP's, the depth kernel and Π_v keep their random start.
    assert torch.equal(encoder.vit.patch_embed.proj.weight, model.visual.conv1.weight)
    after = embed.state_dict()
    assert all(torch.equal(after[k], v) for k, v in fresh.items())
    rgb = torch.randn(2, 3, 224, 224)
    with torch.no_grad():
        assert_same_features(rgb_path(encoder, rgb), clip_pre_projection(model.visual, rgb))


@pytest.mark.filterwarnings("ignore::FutureWarning", "ignore::torch.jit.TracerWarning")
def test_openai_torchscript_archive(tmp_path: Path) -> None:
    visual = tiny_clip()
    x = torch.randn(2, 3, 32, 32)
    path = tmp_path / "ViT-tiny.pt"
    torch.jit.trace(Visual(visual), x, check_trace=False).save(str(path))
    encoder = MapEncoder(ModelConfig(**TINY_MAP)).eval()
    encoder.load_weights(path)
    with torch.no_grad():
        assert_same_features(encoder(x), clip_pre_projection(visual, x))


def test_clip_position_embedding_is_resampled_to_a_larger_map(tmp_path: Path) -> None:
    visual = tiny_clip()
    encoder = MapEncoder(ModelConfig(**{**TINY_MAP, "map_img_size": 64}))
    encoder.load_weights(save_clip(visual, tmp_path / "clip.safetensors"))
    assert encoder.vit.pos_embed.shape == (1, 17, 64)
    assert torch.equal(encoder.vit.cls_token.flatten(), visual.class_embedding)
    assert encoder(torch.randn(1, 3, 64, 64)).shape == (1, 64)


def test_whole_model_loads_both_encoders(tmp_path: Path) -> None:
    path = save_clip(tiny_clip(), tmp_path / "clip.safetensors")
    cfg = ModelConfig(**TINY_MAP, **TINY_CLIP_RGBD, init="clip", rgbd_weights=str(path), map_weights=str(path))
    model = Ego2MapModel(cfg)
    assert len(model.init_report) == 2
    assert torch.equal(model.rgbd.vit.blocks[1].mlp.fc2.weight, model.map_encoder.vit.blocks[1].mlp.fc2.weight)


def tiny_timm() -> nn.Module:
    torch.manual_seed(2)
    vit = timm.create_model("vit_tiny_patch16_224", pretrained=False, depth=2, img_size=32, num_classes=10)
    perturb(vit)
    return vit.eval()


def google_npz(vit: nn.Module) -> dict[str, np.ndarray]:
    """``vit`` in the layout of Google's ViT .npz checkpoints (the inverse of timm's ``_load_weights``)."""
    sd = {k: v.detach().numpy() for k, v in vit.state_dict().items()}
    width, heads = vit.num_features, vit.blocks[0].attn.num_heads
    out = {"embedding/kernel": sd["patch_embed.proj.weight"].transpose(2, 3, 1, 0),
           "embedding/bias": sd["patch_embed.proj.bias"], "cls": sd["cls_token"],
           "Transformer/posembed_input/pos_embedding": sd["pos_embed"],
           "Transformer/encoder_norm/scale": sd["norm.weight"], "Transformer/encoder_norm/bias": sd["norm.bias"]}
    for i in range(len(vit.blocks)):
        b, p = f"blocks.{i}.", f"Transformer/encoderblock_{i}/"
        attn = p + "MultiHeadDotProductAttention_1/"
        for name, kernel, bias in zip(("query", "key", "value"), np.split(sd[b + "attn.qkv.weight"], 3),
                                      np.split(sd[b + "attn.qkv.bias"], 3)):
            out[f"{attn}{name}/kernel"] = kernel.T.reshape(width, heads, -1)
            out[f"{attn}{name}/bias"] = bias.reshape(heads, -1)
        out[attn + "out/kernel"] = sd[b + "attn.proj.weight"].reshape(width, heads, -1).transpose(1, 2, 0)
        out[attn + "out/bias"] = sd[b + "attn.proj.bias"]
        for ln, norm in (("LayerNorm_0", "norm1"), ("LayerNorm_2", "norm2")):
            out[f"{p}{ln}/scale"], out[f"{p}{ln}/bias"] = sd[f"{b}{norm}.weight"], sd[f"{b}{norm}.bias"]
        for dense, fc in (("Dense_0", "fc1"), ("Dense_1", "fc2")):
            out[f"{p}MlpBlock_3/{dense}/kernel"] = sd[f"{b}mlp.{fc}.weight"].T
            out[f"{p}MlpBlock_3/{dense}/bias"] = sd[f"{b}mlp.{fc}.bias"]
    return out


@pytest.mark.parametrize("fmt", ["safetensors", "pth", "npz"])
def test_imagenet21k_timm_checkpoint_formats(tmp_path: Path, fmt: str) -> None:
    vit = tiny_timm()
    path = tmp_path / f"vit.{fmt}"
    if fmt == "safetensors":
        safetensors.torch.save_file(vit.state_dict(), str(path))
    elif fmt == "pth":  # a training checkpoint of a DDP-wrapped model
        torch.save({"epoch": 3, "state_dict": {f"module.{k}": v for k, v in vit.state_dict().items()}}, path)
    else:
        np.savez(path, **google_npz(vit))
    encoder = RGBDEncoder(ModelConfig(**TINY_TIMM_RGBD, init="imagenet21k", rgbd_weights=str(path))).eval()
    encoder.load_weights(path, "imagenet21k")
    rgb = torch.randn(2, 3, 32, 32)
    with torch.no_grad():
        assert_same_features(rgb_path(encoder, rgb), vit.forward_head(vit.forward_features(rgb), pre_logits=True))


def make_file(kind: str, tmp_path: Path) -> Path:
    """A weights file that does not fit the tiny CLIP map encoder, by kind."""
    path = tmp_path / f"{kind}.safetensors"
    if kind == "timm":
        safetensors.torch.save_file(tiny_timm().state_dict(), str(path))
    elif kind in ("wider", "deeper", "shallower"):
        visual = {"wider": tiny_clip(width=128), "deeper": tiny_clip(layers=3), "shallower": tiny_clip(layers=1)}[kind]
        save_clip(visual, path)
    elif kind == "garbage":
        path = path.with_suffix(".pt")
        path.write_bytes(b"not a checkpoint at all" * 10)
    elif kind == "pickled-module":  # a whole pickled object: weights_only must refuse to run its unpickling
        path = path.with_suffix(".pt")
        torch.save(nn.Linear(2, 2), path)
    elif kind == "npz":
        path = path.with_suffix(".npz")
        np.savez(path, **google_npz(tiny_timm()))
    return path


@pytest.mark.parametrize(("kind", "message"), [
    ("missing", "weights file not found"),
    ("timm", r"expected a ViT-w64/16 \(2 blocks\) CLIP state dict with visual\.\* keys"),
    ("wider", "patch kernel"),
    ("deeper", "unexpected"),
    ("shallower", "missing"),
    ("garbage", "cannot read weights"),
    ("pickled-module", "cannot read weights"),
    ("npz", "not a CLIP checkpoint"),
])
def test_unfit_clip_file_is_a_one_line_config_error(tmp_path: Path, kind: str, message: str) -> None:
    path = tmp_path / "nowhere" / "ViT-B-32.pt" if kind == "missing" else make_file(kind, tmp_path)
    cfg = ModelConfig(**TINY_MAP, **TINY_CLIP_RGBD, init="clip", rgbd_weights=str(path))
    with pytest.raises(ConfigError, match=message) as caught:
        Ego2MapModel(cfg)
    assert str(path) in str(caught.value) and "expected a" in str(caught.value)
    assert "\n" not in str(caught.value)


def test_torch_files_are_read_with_weights_only(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls = []
    real_load = torch.load

    def spy(*args: object, **kwargs: object) -> object:
        calls.append(kwargs.get("weights_only"))
        return real_load(*args, **kwargs)

    monkeypatch.setattr(torch, "load", spy)
    path = tmp_path / "vit.pth"
    torch.save(tiny_timm().state_dict(), path)
    RGBDEncoder(ModelConfig(**TINY_TIMM_RGBD)).load_weights(path, "imagenet21k")
    assert calls == [True]


def test_clip_file_is_not_an_imagenet21k_checkpoint(tmp_path: Path) -> None:
    path = save_clip(tiny_clip(), tmp_path / "clip.safetensors")
    with pytest.raises(ConfigError, match="expected a timm ViT-w64/16"):
        RGBDEncoder(ModelConfig(**TINY_CLIP_RGBD, init="imagenet21k", rgbd_weights=str(path))).load_weights(
            path, "imagenet21k")


def test_npz_of_another_depth_is_rejected(tmp_path: Path) -> None:
    path = make_file("npz", tmp_path)
    cfg = ModelConfig(**{**TINY_TIMM_RGBD, "rgbd_depth": 3}, init="imagenet21k", rgbd_weights=str(path))
    with pytest.raises(ConfigError, match="2 transformer blocks, the model has 3"):
        Ego2MapModel(cfg)


def test_weights_are_not_read_when_a_checkpoint_will_replace_them(tmp_path: Path) -> None:
    cfg = ModelConfig(**TINY_MAP, **TINY_CLIP_RGBD, init="clip", rgbd_weights=str(tmp_path / "gone.pt"))
    assert Ego2MapModel(cfg, load_weights=False).init_report == []
