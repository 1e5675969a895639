"""Procedural houses: the built-in, licence-free scene source."""

from ego2map.scenes.procedural.config import HouseConfig
from ego2map.scenes.procedural.house import GENERATOR_VERSION, generate_house

__all__ = ["GENERATOR_VERSION", "HouseConfig", "generate_house"]
