"""Settings of the procedural house generator."""

from __future__ import annotations

from dataclasses import dataclass

from ego2map.errors import ConfigError


@dataclass(frozen=True)
class HouseConfig:
    """What kind of houses to generate.

    ``rooms`` is the inclusive range the room count is drawn from (3–9); ``size`` scales every room's area;
    ``clutter`` scales how many optional objects each room gets (0 keeps only the essential furniture).
    """

    rooms: tuple[int, int] = (4, 8)
    size: float = 1.0
    clutter: float = 1.0
    windows: bool = True
    wall_height: tuple[float, float] = (2.5, 3.0)

    def __post_init__(self) -> None:
        lo, hi = self.rooms
        if not 3 <= lo <= hi <= 9:
            raise ConfigError(f"rooms must be a range within 3..9 (min <= max), got {lo}-{hi}")
        if not 0.6 <= self.size <= 2.5:
            raise ConfigError(f"size must lie in [0.6, 2.5], got {self.size}")
        if not 0.0 <= self.clutter <= 3.0:
            raise ConfigError(f"clutter must lie in [0, 3], got {self.clutter}")
        if not 2.2 <= self.wall_height[0] <= self.wall_height[1] <= 4.0:
            raise ConfigError(f"wall_height must be a range within [2.2, 4.0] m, got {self.wall_height}")
