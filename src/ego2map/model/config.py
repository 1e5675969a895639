"""Settings of the Ego²-Map network: backbones, joint space, initialisation, objectives (paper §3.1–3.5)."""

from __future__ import annotations

from dataclasses import dataclass

from ego2map.errors import ConfigError

OBJECTIVES = ("angular", "explorable", "contrastive")
INITS = ("random", "clip", "imagenet21k")

# Input statistics of the weights each initialisation brings (OpenAI CLIP; Google's IN-21k ViTs use 0.5/0.5).
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
HALF_MEAN = (0.5, 0.5, 0.5)
HALF_STD = (0.5, 0.5, 0.5)


@dataclass(frozen=True)
class ModelConfig:
    """The network of paper §3.1–3.5.

    ``rgbd_vit`` and ``map_vit`` name any timm VisionTransformer; the optional ``rgbd_width/rgbd_depth/
    rgbd_heads/patch`` (and ``map_width/map_depth/map_heads/map_patch``) override its dimensions, so a CPU
    preset such as width 192, depth 4, heads 3, patch 16 at ``img_size`` 64 builds from the same name.
    ``init`` picks the RGBD encoder's start: ``random``, ``clip`` (an OpenAI CLIP / open_clip state dict in
    ``rgbd_weights``) or ``imagenet21k`` (a timm ViT checkpoint in ``rgbd_weights``); the map encoder takes
    ``map_weights`` (CLIP, as in the paper, or a timm checkpoint for the "+IN-21K map" ablation) whatever
    ``init`` says. The paper's own run is ``rgbd_vit=vit_base_patch16_clip_quickgelu_224`` with OpenAI's
    ViT-B/16 and ``map_vit=vit_base_patch32_clip_quickgelu_224`` with OpenAI's ViT-B/32 (OpenAI's towers use
    QuickGELU; open_clip's plain ``ViT-B-32`` uses GELU and matches ``vit_base_patch32_clip_224``).
    ``objectives`` switches the three losses (the paper's ablation models 1–7). ``drop_path`` is the RGBD
    encoder's stochastic-depth rate; the mostly frozen map encoder gets none. ``map_train_embeddings`` also
    trains the map encoder's patch and position embeddings, class token and pre-norm, which the paper keeps
    from CLIP; a randomly initialised map encoder needs it, or its frozen random position embeddings leave it
    nearly blind to where on the map anything lies.
    """

    rgbd_vit: str = "vit_small_patch16_224"
    map_vit: str = "vit_base_patch32_clip_224"
    img_size: int = 224
    map_img_size: int = 224
    embed_dim: int = 512
    map_trainable_blocks: int = 3
    map_train_embeddings: bool = False
    init: str = "random"
    rgbd_weights: str | None = None
    map_weights: str | None = None
    objectives: tuple[str, ...] = OBJECTIVES
    init_temperature: float = 0.07
    drop_path: float = 0.0
    rgbd_width: int | None = None
    rgbd_depth: int | None = None
    rgbd_heads: int | None = None
    patch: int | None = None
    map_width: int | None = None
    map_depth: int | None = None
    map_heads: int | None = None
    map_patch: int | None = None

    def __post_init__(self) -> None:
        if self.init not in INITS:
            raise ConfigError(f"model.init must be one of {', '.join(INITS)}, got {self.init!r}")
        if self.init != "random" and not self.rgbd_weights:
            raise ConfigError(f"model.init={self.init} needs model.rgbd_weights: the path of a local weights file")
        if self.init == "random" and self.rgbd_weights:
            raise ConfigError("model.rgbd_weights is set but model.init=random; set init to clip or imagenet21k")
        objectives = tuple(self.objectives)
        bad = sorted(set(objectives) - set(OBJECTIVES))
        if bad or not objectives or len(set(objectives)) != len(objectives):
            raise ConfigError(f"model.objectives must be a non-empty, duplicate-free subset of {', '.join(OBJECTIVES)},"
                              f" got {list(objectives)}")
        object.__setattr__(self, "objectives", objectives)
        for name in ("img_size", "map_img_size", "embed_dim", "rgbd_width", "rgbd_depth", "rgbd_heads", "patch",
                     "map_width", "map_depth", "map_heads", "map_patch"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or value < 1):
                raise ConfigError(f"model.{name} must be a positive integer, got {value!r}")
        if not isinstance(self.map_trainable_blocks, int) or self.map_trainable_blocks < 0:
            raise ConfigError(f"model.map_trainable_blocks must be an integer ≥ 0, got {self.map_trainable_blocks!r}")
        if not self.init_temperature > 0:
            raise ConfigError(f"model.init_temperature must be positive, got {self.init_temperature}")
        if not 0 <= self.drop_path < 1:
            raise ConfigError(f"model.drop_path must lie in [0, 1), got {self.drop_path}")

    def uses(self, objective: str) -> bool:
        """Whether ``objective`` (one of OBJECTIVES) is switched on."""
        return objective in self.objectives

    @property
    def rgb_mean_std(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Per-channel mean and std the RGB input is normalised with, matching the initial weights."""
        return (HALF_MEAN, HALF_STD) if self.init == "imagenet21k" else (CLIP_MEAN, CLIP_STD)
