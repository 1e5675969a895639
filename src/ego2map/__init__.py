"""ego2map: Ego²-Map pre-training data, models and evaluation on an ordinary CPU."""

from __future__ import annotations

from typing import Any

from ego2map.errors import Ego2MapError

__version__ = "0.1.0"

__all__ = ["Ego2MapError", "__version__", "load_encoder"]


def __getattr__(name: str) -> Any:
    # Imported on first use, so that ``import ego2map`` (the CLI, data tools) does not pay for torch.
    if name == "load_encoder":
        from ego2map.hub import load_encoder

        return load_encoder
    raise AttributeError(f"module 'ego2map' has no attribute {name!r}")
