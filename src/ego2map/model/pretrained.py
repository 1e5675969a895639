"""Initialisation of the ViTs from local weights files (paper §3.5): CLIP or ImageNet-21k; never a download.

Formats read: ``.safetensors``; ``torch.save`` files (``.pt/.pth/.bin``, read with ``weights_only=True``,
unwrapping ``state_dict``/``model`` and DDP prefixes as timm does); TorchScript archives (OpenAI's own CLIP
``.pt`` downloads, opened with ``torch.jit.load`` and reduced to their state dict, as open_clip does); and
Google's ``.npz`` ViT checkpoints (timm's ``load_pretrained``). CLIP (``visual.*`` keys, OpenAI or open_clip)
and timm-native state dicts are converted by timm's own ``checkpoint_filter_fn``, which also resamples the
position embedding to the model's grid (a CLIP ViT-B/32 serves a 64-pixel map encoder). The patch kernel must
match exactly: a file for another patch size or width is a mismatch, not something to resample silently.
"""

from __future__ import annotations

import warnings
import zipfile
from pathlib import Path

import numpy as np
import torch
from timm.models import load_state_dict
from timm.models.vision_transformer import VisionTransformer, checkpoint_filter_fn

from ego2map.errors import ConfigError

EXPECTS = ("clip", "imagenet21k", "any")
_SIZES = {192: "Ti", 384: "S", 512: "M", 768: "B", 1024: "L", 1280: "H"}
_KERNEL_KEYS = ("visual.conv1.weight", "visual.trunk.patch_embed.proj.weight", "patch_embed.proj.weight")
_NPZ_PREFIXES = ("", "opt/target/", "params/", "params/img/")


def describe(vit: VisionTransformer) -> str:
    """A short architecture label such as ``ViT-B/32 (12 blocks)``."""
    width, patch, depth = vit.num_features, vit.patch_embed.patch_size[0], len(vit.blocks)
    size = _SIZES.get(width, f"w{width}")
    return f"ViT-{size}/{patch} ({depth} blocks)"


def _expected(vit: VisionTransformer, expect: str) -> str:
    label = describe(vit)
    return {
        "clip": f"a {label} CLIP state dict with visual.* keys (OpenAI CLIP or open_clip)",
        "imagenet21k": f"a timm {label} checkpoint (.npz, or a state dict with patch_embed.* and blocks.* keys)",
        "any": f"a {label} CLIP state dict (visual.* keys) or timm checkpoint",
    }[expect]


def _is_torchscript(path: Path) -> bool:
    if not zipfile.is_zipfile(path):
        return False
    with zipfile.ZipFile(path) as archive:
        return any(name.rsplit("/", 1)[-1] == "constants.pkl" for name in archive.namelist())


def read_state_dict(path: Path, expected: str) -> dict[str, torch.Tensor]:
    """The tensors stored in ``path``, as float32 where floating point."""
    try:
        if _is_torchscript(path):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", FutureWarning)  # torch.jit is deprecated, but OpenAI ships it
                state = torch.jit.load(str(path), map_location="cpu").state_dict()
        else:
            state = load_state_dict(str(path), weights_only=True)
    except Exception as exc:  # any failure to parse a user's file is that file's problem, reported in one line
        raise ConfigError(f"{path}: cannot read weights ({_reason(exc)}); expected {expected}") from None
    return {k: v.float() if v.is_floating_point() else v for k, v in state.items() if isinstance(v, torch.Tensor)}


def _reason(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _examples(keys: list[str]) -> str:
    return ", ".join(keys[:3]) + (", …" if len(keys) > 3 else "") if keys else "none"


def _check_kernel(vit: VisionTransformer, kernel: tuple[int, ...], path: Path, expected: str) -> None:
    own = tuple(vit.patch_embed.proj.weight.shape)
    if tuple(kernel) != own:
        raise ConfigError(f"{path}: patch kernel {tuple(kernel)} does not fit the model's {own} (width, channels, "
                          f"patch, patch); expected {expected}")


def _load_torch(vit: VisionTransformer, path: Path, expect: str, fresh: tuple[str, ...]) -> None:
    expected = _expected(vit, expect)
    state = read_state_dict(path, expected)
    is_clip = any(k.startswith("visual.") for k in state)
    is_timm = "patch_embed.proj.weight" in state or any(k.startswith("blocks.") for k in state)
    if (expect == "clip" and not is_clip) or (expect == "imagenet21k" and not is_timm) or not (is_clip or is_timm):
        raise ConfigError(f"{path}: expected {expected}; found keys such as {_examples(sorted(state))}")
    kernel = next((state[k] for k in _KERNEL_KEYS if k in state), None)
    if kernel is None:
        raise ConfigError(f"{path}: no patch kernel ({' or '.join(_KERNEL_KEYS)}); expected {expected}")
    _check_kernel(vit, tuple(kernel.shape), path, expected)
    converted = {k: v for k, v in checkpoint_filter_fn(state, vit).items() if not k.startswith("head.")}
    own = vit.state_dict()
    missing = [k for k in own if k not in converted and not k.startswith(fresh)]
    unexpected = [k for k in converted if k not in own]
    reshaped = [f"{k} {tuple(converted[k].shape)} vs {tuple(own[k].shape)}"
                for k in converted if k in own and converted[k].shape != own[k].shape]
    problems = [f"{len(keys)} keys {what} ({_examples(keys)})" for what, keys in (
        ("missing", missing), ("unexpected", unexpected), ("of another shape", reshaped)) if keys]
    if problems:
        raise ConfigError(f"{path}: expected {expected}; {'; '.join(problems)}")
    vit.load_state_dict(converted, strict=False)


def _load_npz(vit: VisionTransformer, path: Path, expect: str) -> None:
    expected = _expected(vit, expect)
    if expect == "clip":
        raise ConfigError(f"{path}: a .npz file is not a CLIP checkpoint; expected {expected}")
    try:
        with np.load(path, allow_pickle=False) as weights:
            names = list(weights.files)
            prefix = next((p for p in _NPZ_PREFIXES if f"{p}embedding/kernel" in names), None)
            if prefix is None:
                raise ConfigError(f"{path}: no embedding/kernel array; expected {expected}")
            kernel = weights[f"{prefix}embedding/kernel"].shape
            stacked = f"{prefix}Transformer/encoderblock/LayerNorm_0/scale"
            depth = weights[stacked].shape[0] if stacked in names else len(
                {n[len(prefix):].split("/")[1] for n in names if n.startswith(f"{prefix}Transformer/encoderblock_")})
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ConfigError(f"{path}: cannot read weights ({_reason(exc)}); expected {expected}") from None
    # Flax stores (patch, patch, channels, width), torch (width, channels, patch, patch).
    _check_kernel(vit, tuple(kernel[i] for i in (3, 2, 0, 1)) if len(kernel) == 4 else kernel, path, expected)
    if depth != len(vit.blocks):
        raise ConfigError(f"{path}: {depth} transformer blocks, the model has {len(vit.blocks)}; expected {expected}")
    try:
        vit.load_pretrained(str(path))
    except (KeyError, RuntimeError, ValueError, AttributeError) as exc:
        raise ConfigError(f"{path}: does not fit the model ({_reason(exc)}); expected {expected}") from None


def load_vit_weights(vit: VisionTransformer, path: str | Path, expect: str, fresh: tuple[str, ...] = ()) -> str:
    """Load the weights file ``path`` into ``vit`` and say what was loaded.

    ``expect`` is ``clip``, ``imagenet21k`` or ``any`` (either); parameters whose names start with one of
    ``fresh`` keep their current (random) values. Raises a one-line ConfigError naming the file and what was
    expected when the file is missing, unreadable, of another format or of another architecture.
    """
    if expect not in EXPECTS:
        raise ValueError(f"expect must be one of {EXPECTS}, got {expect!r}")
    path = Path(path).expanduser()
    if not path.is_file():
        raise ConfigError(f"weights file not found: {path}; expected {_expected(vit, expect)}")
    if path.suffix == ".npz":
        _load_npz(vit, path, expect)
    else:
        _load_torch(vit, path, expect, fresh)
    kept = f", kept random: {', '.join(p.rstrip('.') for p in fresh)}" if fresh else ""
    return f"loaded {path} into {describe(vit)}{kept}"
