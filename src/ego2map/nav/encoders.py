"""Frozen visual encoders for navigation agents, named by a spec string.

Specs (each optionally prefixed ``LABEL=`` to name its row in the table):

* ``DIR`` — an ``ego2map export`` folder, loaded with `ego2map.hub.load_encoder` (full model, objective
  ablations, map ablations alike);
* ``random:DIR`` — the same architecture and input transform as ``DIR``, its weights re-initialised from the
  benchmark's seed (the "no pre-training" row). `Ego2MapModel` builds its RGBD encoder first, so with the
  seed of a pre-training run that started from random weights these are that run's initial weights;
* ``timm:NAME:WEIGHTS`` (or ``timm:NAME@SIZE:WEIGHTS``) — the paper's Baseline (§4, Table 1): a frozen timm
  ViT (e.g. ``vit_base_patch16_clip_224.openai``) from a local weights file (read by
  `ego2map.model.pretrained.load_vit_weights`; never a download) encodes RGB and, separately, depth
  replicated to three channels; the two pooled features are concatenated and the policy's trainable visual
  layer fuses them. ``SIZE`` is the ViT's input size (default: the rendered frame size, with the position
  embedding resampled to it, which keeps a ViT-B affordable on a CPU).

Every extractor takes uint8 RGB (B, H, W, 3) and float depth in metres (B, H, W) and returns (B, dim) float32
features, in chunks of ``batch`` frames without gradients, and counts the frames it encoded.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ego2map.config import from_dict
from ego2map.errors import ConfigError, Ego2MapError
from ego2map.hub import CONFIG, Encoder, EncoderInput, Transform, load_encoder
from ego2map.model.config import ModelConfig
from ego2map.model.pretrained import load_vit_weights
from ego2map.model.rgbd_encoder import RGBDEncoder, create_vit, split_tokens

# Habitat's depth sensor range (and the pre-training data's): the Baseline's depth image is depth / 5 m.
BASELINE_MAX_DEPTH = 5.0


class TwoStreamViT(nn.Module):
    """One frozen ViT applied to RGB and to depth (replicated to three channels, normalised like RGB)."""

    def __init__(self, vit: nn.Module, mean: tuple[float, ...], std: tuple[float, ...]) -> None:
        super().__init__()
        self.vit = vit
        self.register_buffer("mean", torch.tensor(mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(std).view(1, 3, 1, 1), persistent=False)

    def forward(self, x: EncoderInput) -> torch.Tensor:
        rgb, depth = x
        depth_rgb = (depth.expand(-1, 3, -1, -1) - self.mean) / self.std
        features = split_tokens(self.vit, torch.cat([rgb, depth_rgb]))[0]
        return torch.cat(features.split(len(rgb)), dim=1)


class FeatureExtractor:
    """A frozen encoder and its input transform: ``extractor(rgb, depth) -> (B, dim)`` features.

    ``label`` names the row in tables; ``key`` identifies the weights and preprocessing exactly (feature caches
    are keyed by it); ``frames_encoded`` counts the frames that went through the network.
    """

    def __init__(self, label: str, key: str, module: nn.Module, dim: int, transform: Transform,
                 batch: int = 64) -> None:
        self.label, self.key, self.module, self.dim, self.transform = label, key, module, dim, transform
        self.batch = batch
        self.frames_encoded, self.seconds = 0, 0.0
        module.requires_grad_(False).eval()

    def __repr__(self) -> str:
        return f"FeatureExtractor({self.label!r}, dim={self.dim}, key={self.key[:12]})"

    @torch.no_grad()
    def __call__(self, rgb: np.ndarray, depth: np.ndarray) -> torch.Tensor:
        """(B, dim) float32 features on the CPU of B frames."""
        start, out = time.perf_counter(), []
        for i in range(0, len(rgb), self.batch):
            # A copy: the transform clips and scales depth in place where it needs no resize, and the same
            # frames go on to the next encoder of a shared demonstration pass.
            x = self.transform(rgb[i:i + self.batch], torch.tensor(depth[i:i + self.batch]))
            out.append(self.module(x).float().cpu())
        self.frames_encoded += len(rgb)
        self.seconds += time.perf_counter() - start
        return torch.cat(out) if out else torch.zeros(0, self.dim)


def _sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _key(*parts: object) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()


def split_label(spec: str) -> tuple[str | None, str]:
    """(label, spec) of ``LABEL=SPEC``; (None, spec) when there is no label (a ``=`` inside a path is not one)."""
    label, sep, rest = spec.partition("=")
    if sep and label and not any(c in label for c in "/\\:"):
        return label, rest
    return None, spec


def default_label(spec: str) -> str:
    """The table label of an unlabelled spec: the folder name, ``random-NAME`` or the timm model name."""
    if spec.startswith("random:"):
        return f"random-{Path(spec.removeprefix('random:')).name}"
    if spec.startswith("timm:"):
        return spec.removeprefix("timm:").split(":", 1)[0].split("@")[0]
    return Path(spec).name or spec


def _exported(spec: str, label: str, device: str, batch: int) -> FeatureExtractor:
    encoder, dim, transform, meta = load_encoder(spec, device=device)
    return FeatureExtractor(label, _key("exported", meta["weights_sha256"], transform.size, transform.mean,
                                       transform.std, transform.max_depth), encoder, dim, transform, batch)


def _random(folder: str, label: str, seed: int, device: str, batch: int) -> FeatureExtractor:
    path = Path(folder) / CONFIG
    if not path.is_file():
        raise Ego2MapError(f"random:{folder}: {folder} holds no exported encoder ({CONFIG}); name an "
                           "`ego2map export` folder")
    try:
        meta = json.loads(path.read_text())
        arch, inputs = meta["architecture"], meta["input"]
        transform = Transform(inputs["img_size"], inputs["rgb"]["mean"], inputs["rgb"]["std"],
                              inputs["depth"]["range"][1], device)
    except (ValueError, KeyError, TypeError, IndexError):
        raise Ego2MapError(f"random:{folder}: {path} is not an exported encoder's config; export again") from None
    # Weights from the benchmark seed alone, whatever the caller's RNG state, so reruns build the same network.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        rgbd = RGBDEncoder(from_dict(ModelConfig, arch, f"{path} architecture"))
    encoder = Encoder(rgbd, transform.size).to(transform.device)
    return FeatureExtractor(label, _key("random", arch, seed, transform.size, transform.mean, transform.std,
                                        transform.max_depth), encoder, encoder.dim, transform, batch)


def _timm(rest: str, label: str, image_size: int, device: str, batch: int) -> FeatureExtractor:
    name, sep, weights = rest.partition(":")
    name, _, size_text = name.partition("@")
    if not sep or not name or not weights:
        raise ConfigError(f"bad encoder spec 'timm:{rest}': use timm:MODEL[@SIZE]:WEIGHTS_FILE, e.g. "
                          "timm:vit_base_patch16_clip_224.openai:/models/clip-vit-b16.pt")
    try:
        size = int(size_text) if size_text else image_size
    except ValueError:
        raise ConfigError(f"bad encoder spec 'timm:{rest}': the size after @ must be an integer") from None
    path = Path(weights).expanduser()
    if not path.is_file():
        raise ConfigError(f"encoder timm:{rest}: weights file not found: {path}; pass a local CLIP or timm "
                          "ViT checkpoint (nothing is downloaded)")
    with torch.random.fork_rng(devices=[]):
        vit = create_vit(name, {}, img_size=size)
    load_vit_weights(vit, path, "any")
    cfg = vit.pretrained_cfg or {}
    mean, std = tuple(cfg.get("mean", (0.5, 0.5, 0.5))), tuple(cfg.get("std", (0.5, 0.5, 0.5)))
    transform = Transform(size, mean, std, BASELINE_MAX_DEPTH, device)
    module = TwoStreamViT(vit, mean, std).to(transform.device)
    return FeatureExtractor(label, _key("timm", name, size, _sha256_file(path), mean, std, BASELINE_MAX_DEPTH),
                            module, 2 * vit.num_features, transform, batch)


def load_extractor(spec: str, *, seed: int = 0, image_size: int = 64, device: str = "cpu",
                   batch: int = 64) -> FeatureExtractor:
    """The frozen feature extractor of encoder ``spec`` (see the module docstring); a bad spec or a missing
    file raises a one-line Ego2MapError naming it."""
    label, body = split_label(spec)
    label = label or default_label(body)
    if body.startswith("random:"):
        return _random(body.removeprefix("random:"), label, seed, device, batch)
    if body.startswith("timm:"):
        return _timm(body.removeprefix("timm:"), label, image_size, device, batch)
    if ":" in body.split("/")[0] and not Path(body).exists():
        raise ConfigError(f"bad encoder spec {spec!r}: use an export folder, random:FOLDER or "
                          "timm:MODEL[@SIZE]:WEIGHTS_FILE")
    return _exported(body, label, device, batch)
