"""Settings of the data generator, with the paper's Appendix A values as defaults."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field

from ego2map.dataset.semantic_map import MapSpec
from ego2map.errors import ConfigError
from ego2map.scenes.procedural import HouseConfig
from ego2map.sim.camera import CameraSpec
from ego2map.sim.navgrid import NavGridConfig


@dataclass(frozen=True)
class ViewpointConfig:
    """Viewpoint rules: largest island, island radius ≥ ``min_island_radius``, geodesic spacing ≥
    ``min_spacing``; at most min(``per_m2`` × navigable area, ``max_points``)."""

    min_island_radius: float = 1.5
    min_spacing: float = 0.40
    per_m2: float = 4.0
    max_points: int = 500
    tries_per_point: int = 20


@dataclass(frozen=True)
class PathConfig:
    """Path rules: targets within ``max_geodesic``; the follower's step, turn and stopping radius; success
    within ``success_distance`` (geodesic) in fewer than ``max_actions`` actions; ``target_tries`` targets per
    source."""

    max_geodesic: float = 7.0
    min_geodesic: float = 0.5
    step: float = 0.10
    turn_deg: float = 5.0
    goal_radius: float = 0.25
    success_distance: float = 0.5
    max_actions: int = 140
    target_tries: int = 5

    @property
    def turn(self) -> float:
        return math.radians(self.turn_deg)


@dataclass(frozen=True)
class DataConfig:
    """Everything that decides a dataset's bytes; its hash names the configuration in every sample."""

    seed: int = 0
    views_per_viewpoint: int = 4
    view_width: int = 320
    view_hfov_deg: float = 90.0
    min_depth: float = 0.5
    max_depth: float = 5.0
    explore_step: float = 0.10
    map_frame_size: int = 128  # depth + semantics frames along the path, for the map
    map_turn_deg: float = 30.0  # the 360° look-around at the target, in steps of this
    jpeg_quality: int = 95
    shard_size: int = 500
    viewpoints: ViewpointConfig = field(default_factory=ViewpointConfig)
    paths: PathConfig = field(default_factory=PathConfig)
    map: MapSpec = field(default_factory=MapSpec)
    nav: NavGridConfig = field(default_factory=NavGridConfig)
    house: HouseConfig = field(default_factory=HouseConfig)

    def __post_init__(self) -> None:
        if self.views_per_viewpoint < 4 or self.views_per_viewpoint % 2:
            raise ConfigError("views_per_viewpoint must be an even number ≥ 4 (two angular pairs and more)")
        if not 90 <= self.jpeg_quality <= 100:
            raise ConfigError(f"jpeg_quality must lie in [90, 100], got {self.jpeg_quality}")
        if self.shard_size < 1:
            raise ConfigError("shard_size must be positive")
        if min(self.view_width, self.map_frame_size) < 1 or not 0 < self.view_hfov_deg < 180:
            raise ConfigError(f"view_width and map_frame_size must be positive and view_hfov_deg in (0, 180), got "
                              f"{self.view_width}, {self.map_frame_size} and {self.view_hfov_deg}")
        if not 0 < self.min_depth < self.max_depth or self.explore_step <= 0 or self.map_turn_deg <= 0:
            raise ConfigError("need 0 < min_depth < max_depth, and explore_step and map_turn_deg > 0")

    def view_camera(self) -> CameraSpec:
        return CameraSpec(width=self.view_width, height=self.view_width, hfov=math.radians(self.view_hfov_deg),
                          min_depth=self.min_depth, max_depth=self.max_depth)

    def map_camera(self) -> CameraSpec:
        return CameraSpec(width=self.map_frame_size, height=self.map_frame_size,
                          hfov=math.radians(self.view_hfov_deg), min_depth=self.min_depth, max_depth=self.max_depth)

    def to_dict(self) -> dict:
        return asdict(self)

    def digest(self) -> str:
        """A short hash of the configuration (and the generator's version)."""
        from ego2map.dataset import GENERATOR_VERSION

        text = json.dumps({"config": self.to_dict(), "version": GENERATOR_VERSION}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]
