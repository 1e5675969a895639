"""The Ego²-Map pre-training network (paper §3): RGBD encoder, map encoder, headers and the three objectives."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch import nn

from ego2map.model.config import ModelConfig
from ego2map.model.heads import angle_head, distance_head, map_head, views_head
from ego2map.model.losses import InfoNCE, regression_loss
from ego2map.model.map_encoder import MapEncoder
from ego2map.model.rgbd_encoder import RGBDEncoder

VIEWS = ("src", "tgt", "ang0", "ang1")  # the order of the columns of ``explorable``
VIEWS_USED = {"contrastive": ("src", "tgt"), "angular": ("ang0", "ang1"), "explorable": VIEWS}


class Ego2MapModel(nn.Module):
    """The RGBD encoder shared by all four views, the map encoder and the headers of the enabled objectives.

    Parts serving a switched-off objective are not built (the map encoder and Π_i, Π_m, τ without
    ``contrastive``; Π_θ without ``angular``; Π_d without ``explorable``), so every trainable parameter gets a
    gradient each step, as DistributedDataParallel requires, and the views no objective needs are not encoded.
    ``load_weights`` applies ``cfg.init`` / ``cfg.rgbd_weights`` / ``cfg.map_weights`` (what was loaded is in
    ``init_report``); pass False when a checkpoint will overwrite the weights anyway.
    """

    def __init__(self, cfg: ModelConfig, load_weights: bool = True) -> None:
        super().__init__()
        self.cfg = cfg
        self.rgbd = RGBDEncoder(cfg)
        width = self.rgbd.width
        contrastive = cfg.uses("contrastive")
        self.map_encoder = MapEncoder(cfg) if contrastive else None
        self.views_head = views_head(width, cfg.embed_dim) if contrastive else None
        self.map_head = map_head(self.map_encoder.width, cfg.embed_dim) if contrastive else None
        self.infonce = InfoNCE(cfg.init_temperature) if contrastive else None
        self.angle_head = angle_head(width) if cfg.uses("angular") else None
        self.distance_head = distance_head(width) if cfg.uses("explorable") else None
        needed = {view for name in cfg.objectives for view in VIEWS_USED[name]}
        self.views = tuple(v for v in VIEWS if v in needed)
        self.init_report = self.load_pretrained() if load_weights else []
        # Set by a distributed trainer to gather c^I and c^M from every process (with gradients), so that
        # negatives span the global batch; identity when training alone.
        self.gather: Callable[[torch.Tensor], torch.Tensor] | None = None

    def load_pretrained(self) -> list[str]:
        """Initialise the encoders from the weights files the config names; one line per file loaded."""
        report = []
        if self.cfg.init != "random":
            report.append(self.rgbd.load_weights(self.cfg.rgbd_weights, self.cfg.init))
        if self.map_encoder is not None and self.cfg.map_weights:
            report.append(self.map_encoder.load_weights(self.cfg.map_weights))
        return report

    def encode_rgbd(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """Pooled RGBD features f (B, width) of normalised images: the representation agents use downstream."""
        return self.rgbd(rgb, depth)

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Losses, accuracies and predictions of the enabled objectives for one batch.

        ``batch`` holds ``{view}_rgb`` (B, 3, H, W) and ``{view}_depth`` (B, 1, H, W) for the views in
        ``self.views``, plus ``map`` (B, 3, Hm, Wm), ``angle`` (B,) in radians and ``explorable`` (B, 4) in metres
        (columns in VIEWS order) as the objectives need. The result holds ``loss`` (the equal-weight sum of the
        enabled losses, paper §3.5) and, per enabled objective: ``loss_contrastive``, ``acc_i2m``, ``acc_m2i`` and
        ``temperature``; ``loss_angular`` and ``pred_angle`` (B,); ``loss_explorable`` and ``pred_explorable`` (B, 4).
        """
        rgb = torch.cat([batch[f"{v}_rgb"] for v in self.views])
        depth = torch.cat([batch[f"{v}_depth"] for v in self.views])
        # One encoder pass over all views: ViTs have no batch statistics, so this equals separate passes.
        features = dict(zip(self.views, self.rgbd(rgb, depth).chunk(len(self.views))))
        out: dict[str, torch.Tensor] = {}
        if self.infonce is not None:
            maps = self.map_head(self.map_encoder(batch["map"]))
            views = self.views_head(features["src"], features["tgt"])
            if self.gather is not None:
                views, maps = self.gather(views), self.gather(maps)
            result = self.infonce(views, maps)
            out.update(loss_contrastive=result.loss, acc_i2m=result.acc_i2m, acc_m2i=result.acc_m2i,
                       temperature=result.temperature)
        if self.angle_head is not None:
            out["pred_angle"] = self.angle_head(features["ang0"], features["ang1"])
            out["loss_angular"] = regression_loss(out["pred_angle"], batch["angle"])
        if self.distance_head is not None:
            out["pred_explorable"] = self.distance_head(torch.stack([features[v] for v in VIEWS], dim=1))
            out["loss_explorable"] = regression_loss(out["pred_explorable"], batch["explorable"])
        out["loss"] = sum(out[f"loss_{name}"] for name in self.cfg.objectives)
        return out

    def parameter_groups(self, weight_decay: float) -> list[dict[str, Any]]:
        """AdamW groups as CLIP and timm make them: no decay on gains, biases, tokens, position embeddings and
        the temperature (decay would pull τ towards 1); frozen parameters are left out."""
        decay, no_decay = [], []
        for name, param in self.named_parameters():
            if not param.requires_grad:
                continue
            exempt = param.ndim <= 1 or name.endswith(("pos_embed", "cls_token", "reg_token"))
            (no_decay if exempt else decay).append(param)
        return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
