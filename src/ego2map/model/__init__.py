"""The Ego²-Map network: RGBD and map encoders, headers, losses, initialisation from local weights files."""

from ego2map.model.config import OBJECTIVES, ModelConfig
from ego2map.model.ego2map import VIEWS, Ego2MapModel
from ego2map.model.heads import Head
from ego2map.model.losses import ContrastiveResult, InfoNCE, regression_loss
from ego2map.model.map_encoder import MapEncoder
from ego2map.model.pretrained import load_vit_weights
from ego2map.model.rgbd_encoder import RGBDEncoder, RGBDPatchEmbed

__all__ = [
    "OBJECTIVES",
    "VIEWS",
    "ContrastiveResult",
    "Ego2MapModel",
    "Head",
    "InfoNCE",
    "MapEncoder",
    "ModelConfig",
    "RGBDEncoder",
    "RGBDPatchEmbed",
    "load_vit_weights",
    "regression_loss",
]
