"""Objectives of paper §3.2–3.3: symmetric InfoNCE between views pairs and maps; MSE for angle and distance."""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

MAX_LOGIT_SCALE = 100.0  # CLIP's cap on 1/τ, which keeps the softmax from collapsing to one-hot early on


class ContrastiveResult(NamedTuple):
    """The batch's InfoNCE loss, its top-1 retrieval accuracies in both directions and the temperature τ."""

    loss: torch.Tensor
    acc_i2m: torch.Tensor
    acc_m2i: torch.Tensor
    temperature: torch.Tensor


class InfoNCE(nn.Module):
    """L_c = mean_j (L^{I→M}_{c,j} + L^{M→I}_{c,j}) over cosine similarities ⟨c^I, c^M⟩ / τ (eqs. 4–6).

    The two directions are summed as eq. 5 writes it (CLIP averages them, which only halves the gradient).
    τ is learnable the CLIP way: the parameter is log(1/τ), and exp of it is clamped at 100. Negatives are the
    other pairs in the batch given; gathering them across processes is the caller's choice.
    """

    def __init__(self, init_temperature: float = 0.07) -> None:
        super().__init__()
        self.logit_scale = nn.Parameter(torch.tensor(math.log(1.0 / init_temperature)))

    def forward(self, views: torch.Tensor, maps: torch.Tensor) -> ContrastiveResult:
        """``views`` c^I (N, D) and ``maps`` c^M (N, D), row j of each a positive pair."""
        scale = self.logit_scale.exp().clamp(max=MAX_LOGIT_SCALE)
        logits = scale * F.normalize(views, dim=-1) @ F.normalize(maps, dim=-1).T
        target = torch.arange(len(logits), device=logits.device)
        loss = F.cross_entropy(logits, target) + F.cross_entropy(logits.T, target)
        with torch.no_grad():
            acc_i2m = (logits.argmax(dim=1) == target).float().mean()
            acc_m2i = (logits.argmax(dim=0) == target).float().mean()
        return ContrastiveResult(loss, acc_i2m, acc_m2i, (1.0 / scale).detach())


def regression_loss(prediction: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L_θ and L_d: the mean squared error E[(p − t)²], the target cast to the prediction's dtype."""
    return F.mse_loss(prediction, target.to(prediction.dtype))
