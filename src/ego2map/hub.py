"""The trained RGBD encoder on its own: export from a run folder, load for downstream use; never a pickle.

``ego2map export RUN --out DIR`` (`export_encoder`) writes ``DIR/encoder.safetensors`` (the weights) and
``DIR/encoder.json`` (architecture, input size, normalisation, depth range and units, feature width and
training provenance; no date, so the same run always exports the same bytes). `load_encoder` reads them back::

    encoder, dim, transform, meta = load_encoder("encoders/e2m-small")
    feats = encoder(transform(rgb_uint8, depth_metres))          # (B, dim)
    feats, tokens = encoder.forward_tokens(transform(rgb_uint8, depth_metres))   # and (B, N, dim)
"""

from __future__ import annotations

import hashlib
import json
import pickle
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import safetensors.torch
import torch
from torch import nn

from ego2map.config import from_dict
from ego2map.errors import Ego2MapError
from ego2map.fileio import atomic_write
from ego2map.model.config import ModelConfig
from ego2map.model.rgbd_encoder import RGBDEncoder
from ego2map.train.config import TrainConfig

# The training loader's own resize and normalisation, so that inference inputs cannot drift from training's.
from ego2map.train.data import _normalize, _resize
from ego2map.train.loop import CHECKPOINT

FORMAT, VERSION = "ego2map-encoder", 1
WEIGHTS, CONFIG = "encoder.safetensors", "encoder.json"
# The ModelConfig fields that fix the RGBD encoder's shape (and its stochastic depth, for fine-tuning).
ARCH_FIELDS = ("rgbd_vit", "img_size", "rgbd_width", "rgbd_depth", "rgbd_heads", "patch", "drop_path")
# Indoor depth rarely exceeds a few tens of metres; far larger readings are almost surely millimetres.
DEPTH_UNITS_LIMIT = 50.0


class InputError(Ego2MapError):
    """Images handed to `Transform` or `Encoder` have the wrong shape, dtype or units."""


def _one_line(exc: BaseException, limit: int = 200) -> str:
    """``exc``'s message on one line (torch's often span many), cut to ``limit`` characters."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _build(arch: dict[str, Any], tensors: dict[str, torch.Tensor], where: str) -> RGBDEncoder:
    """The RGBD encoder of ``arch`` (ModelConfig fields) holding ``tensors``; a mismatch is an Ego2MapError."""
    # Building initialises weights randomly first; keep the caller's RNG stream as it was.
    with torch.random.fork_rng(devices=[]):
        encoder = RGBDEncoder(from_dict(ModelConfig, arch, f"{where} architecture"))
    try:
        encoder.load_state_dict(tensors)
    except RuntimeError as exc:
        raise Ego2MapError(f"{where}: the weights do not fit the architecture ({_one_line(exc)})") from None
    return encoder


# -- export ---------------------------------------------------------------------------------------------------


def export_encoder(run: str | Path, out: str | Path) -> dict[str, Any]:
    """Write the RGBD encoder of run folder ``run``'s last checkpoint into folder ``out``; returns the JSON dict.

    Each file is written atomically, weights first; the JSON holds the weights' SHA-256, so a reader never
    takes a half-replaced pair for a whole one.
    """
    run, out = Path(run), Path(out)
    ckpt = run / "checkpoints" / CHECKPOINT
    if not ckpt.is_file():
        problem = "does not exist" if not run.is_dir() else f"has no checkpoints/{CHECKPOINT}"
        raise Ego2MapError(f"run folder {run} {problem}; train first: ego2map train --data DATA --out {run}")
    try:
        state = torch.load(ckpt, map_location="cpu", weights_only=True)
        raw_config, model_state = state["config"], state["model"]
        step, total_steps = int(state["step"]), int(state["total_steps"])
        config_dict = json.loads(raw_config)
    except (RuntimeError, EOFError, KeyError, TypeError, ValueError, pickle.UnpicklingError) as exc:
        raise Ego2MapError(f"{ckpt} is not a training checkpoint ({_one_line(exc)}); train again") from None
    config = from_dict(TrainConfig, config_dict, f"{ckpt} config")
    tensors = {k.removeprefix("rgbd."): v.contiguous() for k, v in model_state.items() if k.startswith("rgbd.")}
    arch = {name: getattr(config.model, name) for name in ARCH_FIELDS}
    encoder = _build(arch, tensors, str(ckpt))
    weights = safetensors.torch.save(tensors)
    data = config.data
    meta = {
        "format": FORMAT,
        "version": VERSION,
        "weights_sha256": _sha256(weights),
        "architecture": arch,
        "feature_dim": encoder.width,
        "patch_tokens": encoder.vit.patch_embed.num_patches,
        "input": {
            "img_size": config.model.img_size,
            "resize": "bilinear, antialiased, to img_size × img_size",
            "rgb": {"dtype": "uint8", "range": [0, 255], "mean": list(data.rgb_mean), "std": list(data.rgb_std),
                    "formula": "(rgb / 255 - mean) / std"},
            "depth": {"dtype": "float", "units": "metres", "range": [0.0, data.max_depth],
                      "formula": "clip(depth, range) / range[1]"},
        },
        "training": {
            "run": str(run.resolve()),
            "step": step,
            "total_steps": total_steps,
            # Of the checkpoint's config string: the one Trainer.resume compares to recognise a run.
            "config_sha256": _sha256(raw_config.encode()),
            "config": config_dict,
        },
    }
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / WEIGHTS, weights)
    atomic_write(out / CONFIG, (json.dumps(meta, indent=1, ensure_ascii=False) + "\n").encode())
    return meta


# -- inputs ---------------------------------------------------------------------------------------------------


class EncoderInput(NamedTuple):
    """What `Transform` returns and `Encoder` takes: normalised ``rgb`` (B, 3, S, S) and ``depth`` (B, 1, S, S)."""

    rgb: torch.Tensor
    depth: torch.Tensor


def _as_tensor(x: Any, name: str) -> torch.Tensor:
    """``x`` (numpy array or torch tensor) as a CPU tensor."""
    if isinstance(x, torch.Tensor):
        return x.detach().cpu()
    if not isinstance(x, np.ndarray):
        raise InputError(f"{name} must be a numpy array or torch tensor, got {type(x).__name__}")
    try:
        # torch takes neither negative strides nor (without a warning) read-only memory.
        return torch.from_numpy(np.ascontiguousarray(x) if x.flags.writeable else x.copy())
    except TypeError:
        raise InputError(f"{name} has unsupported dtype {x.dtype}") from None


def _rgb_batch(x: torch.Tensor) -> torch.Tensor:
    """(N, 3, H, W) of an RGB image HWC or CHW, or a batch of them."""
    if x.ndim not in (3, 4):
        raise InputError(f"rgb must be HWC, CHW or a batch of them, got shape {tuple(x.shape)}")
    batch = x if x.ndim == 4 else x[None]
    last, first = batch.shape[-1] == 3, batch.shape[1] == 3
    if last and first:
        raise InputError(f"rgb of shape {tuple(x.shape)} is ambiguous: 3 is both its first and last size")
    if not (last or first):
        raise InputError(f"rgb needs 3 channels (HWC or CHW), got shape {tuple(x.shape)}")
    return batch.permute(0, 3, 1, 2) if last else batch


def _depth_batch(x: torch.Tensor, batched: bool) -> torch.Tensor:
    """(N, 1, H, W) of a depth map (H, W), (H, W, 1) or (1, H, W), or (``batched``) a batch of them."""
    extra = x.ndim - batched
    if extra == 2:
        x = x.unsqueeze(-3)
    elif extra == 3 and x.shape[-3] != 1 and x.shape[-1] == 1:
        x = x.movedim(-1, -3)
    elif not (extra == 3 and x.shape[-3] == 1):
        forms = "(B, H, W), (B, H, W, 1) or (B, 1, H, W)" if batched else "(H, W), (H, W, 1) or (1, H, W)"
        kind = "a batch of rgb images" if batched else "a single rgb image"
        raise InputError(f"depth needs one channel: for {kind} pass {forms}, got shape {tuple(x.shape)}")
    return x if batched else x[None]


class Transform:
    """Raw RGB-D frames to `EncoderInput`, prepared exactly as the training loader prepared its views.

    ``rgb``: uint8 0–255 (or float 0..1), HWC or CHW; ``depth``: float metres, (H, W), (H, W, 1) or (1, H, W),
    pixel-aligned with ``rgb``; numpy or torch, one frame or a batch (a leading axis on both; one frame gives a
    batch of one). Both are resized to ``size`` × ``size`` (bilinear, antialiased, uint8 RGB resized as uint8
    as in training; non-square frames are stretched, so crop them first to keep the aspect). Depth is clipped
    to [0, max_depth], where the renderer saturated, and divided by ``max_depth``; RGB is scaled to [0, 1] and
    normalised with ``mean`` and ``std``. The work runs on the CPU, as the training loader's did; the result is
    moved to ``device``. Wrong channels, dtypes, batch sizes or depth units raise `InputError`.
    """

    def __init__(self, size: int, mean: tuple[float, ...], std: tuple[float, ...], max_depth: float,
                 device: torch.device | str | None = None) -> None:
        self.size, self.mean, self.std, self.max_depth = size, tuple(mean), tuple(std), float(max_depth)
        self.device = torch.device(device or "cpu")

    def __repr__(self) -> str:
        return (f"Transform(size={self.size}, mean={self.mean}, std={self.std}, max_depth={self.max_depth}, "
                f"device={self.device})")

    def __call__(self, rgb: np.ndarray | torch.Tensor, depth: np.ndarray | torch.Tensor) -> EncoderInput:
        """Normalised (B, 3, size, size) RGB and (B, 1, size, size) depth on ``device``."""
        rgb = _as_tensor(rgb, "rgb")
        batch = _rgb_batch(rgb)
        depth = _depth_batch(_as_tensor(depth, "depth"), batched=rgb.ndim == 4)
        if len(batch) != len(depth):
            raise InputError(f"rgb and depth batch sizes differ: {len(batch)} and {len(depth)}")
        if batch.shape[-2:] != depth.shape[-2:]:
            raise InputError(f"rgb is {tuple(batch.shape[-2:])} pixels but depth {tuple(depth.shape[-2:])}; "
                             "they must be pixel-aligned")
        return EncoderInput(self._rgb(batch).contiguous().to(self.device),
                            self._depth(depth).contiguous().to(self.device))

    def _rgb(self, rgb: torch.Tensor) -> torch.Tensor:
        if rgb.dtype == torch.uint8:
            unit = _resize(rgb, self.size).float().div_(255)
        elif rgb.is_floating_point():
            lo, hi = (float(v) for v in torch.aminmax(rgb))
            if not (lo >= 0 and hi <= 1):
                raise InputError(f"float rgb must lie in 0..1, got {lo:.4g}..{hi:.4g}; pass uint8 0–255 or divide "
                                 "by 255")
            unit = _resize(rgb.float(), self.size)
            if unit is rgb:  # neither converted nor resized: normalising in place would write into the caller's frames
                unit = unit.clone()
        else:
            raise InputError(f"rgb must be uint8 (0–255) or float (0..1), got {rgb.dtype}")
        return _normalize(unit, self.mean, self.std)

    def _depth(self, depth: torch.Tensor) -> torch.Tensor:
        if not depth.is_floating_point():
            raise InputError(f"depth must be float metres, got {depth.dtype} (integer depth images usually hold "
                             "millimetres: convert to float and divide by 1000)")
        depth = depth.float()
        if not torch.isfinite(depth).all():
            raise InputError("depth has NaN or infinite values; replace missing readings, e.g. with max_depth")
        lo, hi = (float(v) for v in torch.aminmax(depth))
        if lo < 0:
            raise InputError(f"depth has negative values (min {lo:.4g}); it must be distances in metres")
        limit = max(DEPTH_UNITS_LIMIT, 10 * self.max_depth)
        if hi > limit:
            raise InputError(f"depth reaches {hi:.4g}, beyond {limit:g} m: it must be in metres (millimetres? divide "
                             "by 1000)")
        return _resize(depth.clamp(0, self.max_depth), self.size).div_(self.max_depth)


# -- the encoder ----------------------------------------------------------------------------------------------


class Encoder(nn.Module):
    """The exported RGBD encoder: ``encoder(x)`` gives pooled features (B, dim) and ``encoder.forward_tokens(x)``
    those and the patch tokens (B, N, dim), where ``x`` is the `EncoderInput` that `Transform` returns."""

    def __init__(self, rgbd: RGBDEncoder, size: int) -> None:
        super().__init__()
        self.rgbd, self.size, self.dim = rgbd, size, rgbd.width

    def forward(self, x: EncoderInput) -> torch.Tensor:
        """Pooled features (B, dim)."""
        return self.forward_tokens(x)[0]

    def forward_tokens(self, x: EncoderInput) -> tuple[torch.Tensor, torch.Tensor]:
        """Pooled features (B, dim) and patch tokens (B, N, dim)."""
        rgb, depth = x
        s = self.size
        if rgb.shape[1:] != (3, s, s) or depth.shape[1:] != (1, s, s) or len(rgb) != len(depth):
            raise InputError(f"the encoder takes (B, 3, {s}, {s}) rgb and (B, 1, {s}, {s}) depth, got "
                             f"{tuple(rgb.shape)} and {tuple(depth.shape)}; pass frames through the transform "
                             "load_encoder returns")
        return self.rgbd.forward_tokens(rgb, depth)

    def train(self, mode: bool = True) -> Encoder:
        """Switch training mode; a frozen encoder stays in eval mode, so that an enclosing policy's ``.train()``
        never turns on its stochastic depth."""
        return super().train(mode and any(p.requires_grad for p in self.parameters()))


def load_encoder(path: str | Path, *, trainable: bool = False, device: torch.device | str | None = None
                 ) -> tuple[Encoder, int, Transform, dict[str, Any]]:
    """(encoder, feature width, transform, JSON config) of the folder ``export_encoder`` wrote.

    The encoder is frozen (no gradients, eval mode) unless ``trainable``; it and the transform's output live on
    ``device`` (default CPU). Only safetensors and JSON are read: no pickled code runs.
    """
    folder = Path(path)
    config_path, weights_path = folder / CONFIG, folder / WEIGHTS
    if not config_path.is_file() or not weights_path.is_file():
        raise Ego2MapError(f"{folder} holds no exported encoder ({CONFIG} + {WEIGHTS}); write one with "
                           f"`ego2map export RUN --out {folder}`")
    try:
        meta = json.loads(config_path.read_text())
        if (meta["format"], meta["version"]) != (FORMAT, VERSION):
            raise ValueError(f"format {meta['format']!r} version {meta['version']!r}")
        inputs = meta["input"]
        transform = Transform(inputs["img_size"], inputs["rgb"]["mean"], inputs["rgb"]["std"],
                              inputs["depth"]["range"][1], device)
        arch, dim, sha = meta["architecture"], int(meta["feature_dim"]), meta["weights_sha256"]
    except (ValueError, KeyError, TypeError, IndexError) as exc:
        raise Ego2MapError(f"{config_path} is not a version-{VERSION} {FORMAT} config ({_one_line(exc)}); "
                           "export the run again") from None
    weights = weights_path.read_bytes()
    if _sha256(weights) != sha:
        raise Ego2MapError(f"{weights_path} does not match {CONFIG} (an interrupted export?); export the run again")
    encoder = Encoder(_build(arch, safetensors.torch.load(weights), str(weights_path)), transform.size)
    encoder.to(transform.device).requires_grad_(trainable).train(trainable)
    return encoder, dim, transform, meta
