"""The RGBD encoder of paper eqs. 1–2: separate RGB and depth patch convolutions, Π_v, then a timm ViT."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import timm
import torch
from timm.layers import Mlp, PatchEmbed
from timm.models.vision_transformer import VisionTransformer
from torch import nn

from ego2map.errors import ConfigError
from ego2map.model.config import ModelConfig
from ego2map.model.pretrained import load_vit_weights


class RGBDPatchEmbed(PatchEmbed):
    """timm ``embed_layer`` taking a 4-channel (RGB + depth) image.

    v_rgb = Conv_rgb(I_rgb) and v_d = Conv_d(I_d) (eq. 1), concatenated token-wise to 2·w channels, then merged
    by Π_v = Linear(2w, w) – GELU – Linear(w, w) (eq. 2). The paper says only "a non-linear projection"; a
    two-layer MLP with the token width as hidden size is the usual minimal choice (as SimCLR's projection head).
    The RGB convolution is the parent's ``proj``, exactly where a plain timm ViT keeps its patch kernel, so
    pretrained checkpoints load into it unchanged; ``depth`` and ``merge`` (listed in ``FRESH``) stay random.
    """

    FRESH = ("patch_embed.depth.", "patch_embed.merge.")

    def __init__(self, *, in_chans: int = 4, embed_dim: int = 768, **kwargs: Any) -> None:
        if in_chans != 4:
            raise ValueError(f"RGBDPatchEmbed takes RGB + depth (4 channels), got in_chans={in_chans}")
        super().__init__(in_chans=3, embed_dim=embed_dim, **kwargs)
        self.depth = PatchEmbed(in_chans=1, embed_dim=embed_dim, **kwargs)
        self.merge = Mlp(2 * embed_dim, embed_dim, embed_dim, act_layer=nn.GELU)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        tokens = torch.cat([super().forward(x[:, :3]), self.depth(x[:, 3:])], dim=-1)
        return self.merge(tokens)

    def set_input_size(self, img_size: Any = None, patch_size: Any = None) -> None:
        """Resize both branches together (timm's ``VisionTransformer.set_input_size`` calls this)."""
        super().set_input_size(img_size=img_size, patch_size=patch_size)
        self.depth.set_input_size(img_size=img_size, patch_size=patch_size)


def create_vit(name: str, overrides: dict[str, int | None], **kwargs: Any) -> VisionTransformer:
    """A randomly initialised timm VisionTransformer ``name`` with the non-None ``overrides`` applied."""
    if not timm.is_model(name):
        raise ConfigError(f"unknown timm model {name!r}; pick a ViT such as vit_small_patch16_224")
    kwargs.update({k: v for k, v in overrides.items() if v is not None})
    try:
        vit = timm.create_model(name, pretrained=False, num_classes=0, **kwargs)
    except (TypeError, ValueError, AssertionError) as exc:
        raise ConfigError(f"cannot build timm model {name!r} with {kwargs}: {exc}") from None
    if not isinstance(vit, VisionTransformer):
        raise ConfigError(f"timm model {name!r} is a {type(vit).__name__}, not a VisionTransformer")
    return vit


def split_tokens(vit: VisionTransformer, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Pooled pre-logits feature and patch tokens of ``vit`` on input ``x``."""
    tokens = vit.forward_features(x)
    return vit.forward_head(tokens, pre_logits=True), tokens[:, vit.num_prefix_tokens:]


class RGBDEncoder(nn.Module):
    """f = ViT(Π_v[Conv_rgb(I_rgb); Conv_d(I_d)]): the encoder shared by every view and kept for navigation.

    The pooled feature ``f`` is timm's ``forward_head(pre_logits=True)``: the CLS token after the final norm for
    token-pooled ViTs (CLIP's ``ln_post`` output before its projection). Inputs are normalised images,
    ``rgb`` (B, 3, H, W) and ``depth`` (B, 1, H, W) with H = W = ``cfg.img_size``.
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        overrides = {"embed_dim": cfg.rgbd_width, "depth": cfg.rgbd_depth, "num_heads": cfg.rgbd_heads,
                     "patch_size": cfg.patch}
        self.vit = create_vit(cfg.rgbd_vit, overrides, img_size=cfg.img_size, in_chans=4,
                              embed_layer=RGBDPatchEmbed, drop_path_rate=cfg.drop_path)
        self.width: int = self.vit.num_features

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """Pooled features (B, width)."""
        return self.forward_tokens(rgb, depth)[0]

    def forward_tokens(self, rgb: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Pooled features (B, width) and patch tokens (B, N, width)."""
        return split_tokens(self.vit, torch.cat([rgb, depth], dim=1))

    def load_weights(self, path: str | Path, expect: str) -> str:
        """Initialise the ViT and the RGB convolution from ``path`` (Conv_d and Π_v stay random, paper §3.5)."""
        return load_vit_weights(self.vit, path, expect, fresh=RGBDPatchEmbed.FRESH)
