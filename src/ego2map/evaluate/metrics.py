"""The metrics of the paper's appendix table "Validation of the pre-training tasks": Δθ, Δd, I→M and M→I.

Δθ and Δd are the paper's "averaged discrepancy" between prediction and ground truth: the mean absolute
difference. Δθ is not wrapped at ±π: the network regresses the offset directly, trained with a plain MSE
against targets in [−π, π) (so +3 rad against −3 rad is a large error for the loss too), and a wrapped error
would flatter predictions that leave the target range.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def mean_absolute_error(prediction: torch.Tensor, target: torch.Tensor) -> float:
    """Mean of |prediction − target| over all elements: Δθ (rad, no wrap-around) and Δd (m, all four views)."""
    return (prediction.double() - target.double()).abs().mean().item()


def retrieval_top1(views_emb: torch.Tensor, maps_emb: torch.Tensor,
                   batch_size: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Row indices of the top-1 map of every view (I→M) and of the top-1 view of every map (M→I); row j of
    ``views_emb`` c^I (N, D) and of ``maps_emb`` c^M (N, D) is a positive pair, the other rows of its batch are
    the negatives.

    The rows are cut into consecutive batches of ``batch_size`` (default: one batch of all N) and the last
    partial batch is left out, as the paper evaluates with fixed batches of 128: both results cover the
    first ``batch_size × (N // batch_size)`` rows. Similarity is the cosine, as in training; the temperature
    scales every logit alike and cannot change the top-1.
    """
    size = batch_size or len(views_emb)
    batches = len(views_emb) // size
    if batches == 0:
        raise ValueError(f"{len(views_emb)} rows make no full batch of {size}")
    used = batches * size
    views = F.normalize(views_emb[:used].float(), dim=-1).view(batches, size, -1)
    maps = F.normalize(maps_emb[:used].float(), dim=-1).view(batches, size, -1)
    similarity = views @ maps.transpose(1, 2)  # (batches, views, maps)
    offset = torch.arange(batches, device=similarity.device)[:, None] * size
    return (similarity.argmax(dim=2) + offset).flatten(), (similarity.argmax(dim=1) + offset).flatten()


def retrieval_accuracy(views_emb: torch.Tensor, maps_emb: torch.Tensor,
                       batch_size: int | None = None) -> tuple[float, float]:
    """Top-1 accuracy (fractions) of I→M and M→I retrieval within batches, as `retrieval_top1` finds it."""
    i2m, m2i = retrieval_top1(views_emb, maps_emb, batch_size)
    return top1_accuracy(i2m), top1_accuracy(m2i)


def top1_accuracy(top1: torch.Tensor) -> float:
    """Fraction of rows whose top-1 (a `retrieval_top1` result) is their own pair: row j retrieving j."""
    return (top1 == torch.arange(len(top1), device=top1.device)).double().mean().item()
