"""ego2map: Ego²-Map pre-training data, models and evaluation on an ordinary CPU."""

from ego2map.errors import Ego2MapError

__version__ = "0.1.0"

__all__ = ["Ego2MapError", "__version__"]
