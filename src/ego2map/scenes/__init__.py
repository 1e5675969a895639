"""Scenes: triangle meshes with instance and category labels, procedural houses, readers for real scans."""

from ego2map.scenes.categories import MPCAT40, SMNET_CLASSES, mpcat40_id
from ego2map.scenes.scene import Instance, Material, Region, Scene, load_scene

__all__ = ["MPCAT40", "SMNET_CLASSES", "Instance", "Material", "Region", "Scene", "load_scene", "mpcat40_id"]
