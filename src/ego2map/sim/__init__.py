"""Simulation: the headless renderer and the agent's camera (navigation and motion come later)."""

from ego2map.sim.camera import CameraSpec, Pose, projection_matrix, view_matrix
from ego2map.sim.renderer import Frame, Renderer

__all__ = ["CameraSpec", "Frame", "Pose", "Renderer", "projection_matrix", "view_matrix"]
