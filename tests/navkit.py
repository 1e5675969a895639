"""Encoders for navigation tests: an untrained model exported through the real export path."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import torch

from ego2map.config import load_config
from ego2map.hub import export_encoder
from ego2map.model.ego2map import Ego2MapModel
from ego2map.train.config import TrainConfig
from ego2map.train.loop import CHECKPOINT

# A 2-block width-32 ViT at 32 px on 8-px patches: milliseconds per batch of frames.
TINY = ["model.rgbd_vit=vit_tiny_patch16_224", "model.map_vit=vit_tiny_patch16_224", "model.img_size=32",
        "model.map_img_size=32", "model.rgbd_width=32", "model.rgbd_depth=2", "model.rgbd_heads=2",
        "model.patch=8", "model.map_width=32", "model.map_depth=1", "model.map_heads=2", "model.map_patch=16",
        "model.embed_dim=16", "model.map_trainable_blocks=1", "data.img_size=32", "data.map_img_size=32"]


def export_untrained(root: Path, config: str | None = None, overrides: list[str] = TINY, seed: int = 0) -> Path:
    """``root/encoder``: a randomly initialised model's RGBD encoder, via a step-0 checkpoint and `export_encoder`."""
    cfg = load_config(TrainConfig, config, overrides)
    torch.manual_seed(seed)
    model = Ego2MapModel(cfg.model, load_weights=False)
    ckpt = root / "run" / "checkpoints" / CHECKPOINT
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"model": model.state_dict(), "config": json.dumps(asdict(cfg)), "step": 0, "total_steps": 0}, ckpt)
    export_encoder(root / "run", root / "encoder")
    return root / "encoder"
