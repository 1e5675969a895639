"""Training settings: model, data, optimiser and schedule, as one dataclass read from YAML."""

from __future__ import annotations

from dataclasses import dataclass, field

from ego2map.errors import ConfigError
from ego2map.model.config import ModelConfig
from ego2map.train.data import DataOptions


@dataclass(frozen=True)
class OptimConfig:
    """AdamW with linear warm-up then cosine decay to ``min_lr_ratio`` × ``lr``, and gradient clipping.

    The paper names AdamW only; betas, epsilon and weight decay follow CLIP's training (open_clip's defaults
    for ViTs).
    """

    lr: float = 5e-4
    weight_decay: float = 0.2
    betas: tuple[float, float] = (0.9, 0.98)
    eps: float = 1e-6
    warmup_steps: int = 100
    min_lr_ratio: float = 0.0
    clip_grad: float = 1.0


@dataclass(frozen=True)
class TrainConfig:
    """One training run: ``steps`` (when > 0) or ``epochs`` over the training split."""

    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataOptions = field(default_factory=DataOptions)
    optim: OptimConfig = field(default_factory=OptimConfig)
    epochs: float = 1.0
    steps: int = 0
    seed: int = 0
    log_every: int = 10
    checkpoint_every: int = 500
    precision: str = "auto"  # auto: bf16 autocast on GPU, fp32 on CPU

    def __post_init__(self) -> None:
        if self.precision not in ("auto", "fp32", "bf16"):
            raise ConfigError(f"precision must be auto, fp32 or bf16, got {self.precision!r}")
        if self.steps < 0 or self.epochs <= 0:
            raise ConfigError("steps must be ≥ 0 and epochs > 0")
        if self.checkpoint_every < 1 or self.log_every < 1:
            raise ConfigError("checkpoint_every and log_every must be ≥ 1")
