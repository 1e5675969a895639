"""The map encoder of paper §3.2: a ViT (ViT-B/32 from CLIP) with only its last blocks trainable."""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from ego2map.errors import ConfigError
from ego2map.model.config import ModelConfig
from ego2map.model.pretrained import load_vit_weights
from ego2map.model.rgbd_encoder import create_vit, split_tokens


class MapEncoder(nn.Module):
    """f_m = ViT(M) on the drawn semantic-map image (B, 3, Hm, Wm), normalised.

    Only the last ``cfg.map_trainable_blocks`` blocks and the final norm (and ``fc_norm`` for average-pooled
    ViTs) learn; the patch embedding, position embedding, CLS token, pre-norm and earlier blocks are frozen
    with ``requires_grad=False``, so they get no gradient and an optimiser leaves them untouched. With
    ``cfg.map_train_embeddings`` everything but the earlier blocks learns.
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        overrides = {"embed_dim": cfg.map_width, "depth": cfg.map_depth, "num_heads": cfg.map_heads,
                     "patch_size": cfg.map_patch}
        self.vit = create_vit(cfg.map_vit, overrides, img_size=cfg.map_img_size)
        self.width: int = self.vit.num_features
        depth = len(self.vit.blocks)
        if cfg.map_trainable_blocks > depth:
            raise ConfigError(f"model.map_trainable_blocks={cfg.map_trainable_blocks} exceeds the {depth} blocks "
                              f"of {cfg.map_vit}")
        self.vit.requires_grad_(cfg.map_train_embeddings)
        self.vit.blocks.requires_grad_(False)
        trainable = [*self.vit.blocks[depth - cfg.map_trainable_blocks:], self.vit.norm, self.vit.fc_norm]
        for module in trainable:
            module.requires_grad_(True)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """Pooled map features (B, width)."""
        return split_tokens(self.vit, image)[0]

    def load_weights(self, path: str | Path) -> str:
        """Initialise from a CLIP state dict or a timm ViT checkpoint at ``path``."""
        return load_vit_weights(self.vit, path, "any")
