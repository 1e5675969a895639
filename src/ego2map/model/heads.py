"""The MLP headers of paper §3.2–3.3: Π_i, Π_m (joint space), Π_θ (angular offset), Π_d (explorable distance).

The paper calls them MLPs without sizes; each is Linear – GELU – Linear with the input encoder's width as its
hidden size, as SimCLR's projection head (GELU rather than ReLU, as in the ViT blocks).
"""

from __future__ import annotations

import torch
from timm.layers import Mlp
from torch import nn


class Head(nn.Module):
    """A two-layer MLP applied to the concatenation of its inputs; a width-1 output is squeezed to (B,)."""

    def __init__(self, in_dim: int, hidden_dim: int, out_dim: int) -> None:
        super().__init__()
        self.mlp = Mlp(in_dim, hidden_dim, out_dim, act_layer=nn.GELU)
        self.out_dim = out_dim

    def forward(self, *features: torch.Tensor) -> torch.Tensor:
        out = self.mlp(torch.cat(features, dim=-1))
        return out.squeeze(-1) if self.out_dim == 1 else out


def views_head(width: int, embed_dim: int) -> Head:
    """Π_i: c^I = Π_i[f_s; f_t] in the joint space (eq. 3)."""
    return Head(2 * width, width, embed_dim)


def map_head(map_width: int, embed_dim: int) -> Head:
    """Π_m: c^M = Π_m[f_m] in the joint space (eq. 3)."""
    return Head(map_width, map_width, embed_dim)


def angle_head(width: int) -> Head:
    """Π_θ: θ^p = Π_θ[f_θ0; f_θ1], the angular offset in radians."""
    return Head(2 * width, width, 1)


def distance_head(width: int) -> Head:
    """Π_d: d^p = Π_d[f], the explorable distance in metres."""
    return Head(width, width, 1)
