"""Pinhole camera of the agent: its intrinsics (`CameraSpec`), its pose, and the matrices the renderer uses.

Matrices act on column vectors (``p_clip = P @ V @ p_world``), as in GLSL; upload them transposed (GLSL reads
column-major). The frame is Habitat's: right-handed, y up, heading 0 looks along −z, and the heading grows
counter-clockwise seen from above, so the camera-to-world rotation is the right-handed rotation about +y by
the heading and the forward vector is ``(−sin h, 0, −cos h)``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields

import numpy as np

from ego2map.errors import ConfigError


@dataclass(frozen=True)
class CameraSpec:
    """Image size in pixels, horizontal field of view in radians, height above the feet and depth range.

    Pixels are square: the vertical field of view follows from ``hfov`` and the aspect ratio.
    """

    width: int = 320
    height: int = 320
    hfov: float = math.radians(90)
    sensor_height: float = 1.25
    min_depth: float = 0.5
    max_depth: float = 5.0

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise ConfigError(f"camera size must be positive, got {self.width}x{self.height}")
        if not 0 < self.hfov < math.pi:
            raise ConfigError(f"camera hfov must lie in (0, 180) degrees, got {math.degrees(self.hfov):.3g}")
        if not 0 < self.min_depth < self.max_depth:
            raise ConfigError(f"camera depth range must satisfy 0 < min < max, got [{self.min_depth}, "
                              f"{self.max_depth}]")

    @classmethod
    def from_dict(cls, cfg: Mapping) -> CameraSpec:
        """Build from a config mapping; ``hfov_deg`` (degrees) is accepted in place of ``hfov`` (radians)."""
        cfg = dict(cfg)
        if "hfov_deg" in cfg:
            if "hfov" in cfg:
                raise ConfigError("camera config gives both hfov and hfov_deg; keep one")
            cfg["hfov"] = math.radians(float(cfg.pop("hfov_deg")))
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(cfg) - known)
        if unknown:
            raise ConfigError(f"unknown camera config keys {unknown}; known: {sorted(known)} and hfov_deg")
        return cls(**cfg)

    @property
    def focal_px(self) -> float:
        """Focal length in pixels (the same along both axes)."""
        return self.width / (2.0 * math.tan(self.hfov / 2.0))


@dataclass(frozen=True)
class Pose:
    """Agent pose: ``position`` is the ``(x, y, z)`` of the feet, ``heading`` the yaw in radians."""

    position: tuple[float, float, float]
    heading: float


def forward_vector(heading: float) -> np.ndarray:
    """Unit vector the camera looks along at this heading."""
    return np.array([-math.sin(heading), 0.0, -math.cos(heading)])


def camera_position(pose: Pose, spec: CameraSpec) -> np.ndarray:
    """World position of the optical centre: the feet raised by the sensor height."""
    x, y, z = pose.position
    return np.array([x, y + spec.sensor_height, z])


def view_matrix(pose: Pose, spec: CameraSpec) -> np.ndarray:
    """World-to-camera 4×4 float32 matrix (camera looks along its −z, y up)."""
    c, s = math.cos(pose.heading), math.sin(pose.heading)
    # Inverse of the rotation about +y by the heading is its transpose.
    rot = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = -rot @ camera_position(pose, spec)
    return m.astype(np.float32)


def projection_matrix(spec: CameraSpec, near: float, far: float) -> np.ndarray:
    """OpenGL perspective 4×4 float32 matrix with y negated, so that read-back row 0 is the image's top."""
    if not 0 < near < far:
        raise ConfigError(f"clip planes must satisfy 0 < near < far, got {near}, {far}")
    fx = 1.0 / math.tan(spec.hfov / 2.0)
    fy = fx * spec.width / spec.height
    m = np.zeros((4, 4))
    m[0, 0] = fx
    m[1, 1] = -fy
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2.0 * far * near / (near - far)
    m[3, 2] = -1.0
    return m.astype(np.float32)
