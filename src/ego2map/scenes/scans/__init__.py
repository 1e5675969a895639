"""Readers for real scans the user owns: HM3D v0.2 (with HM3D-Semantics) and Matterport3D's habitat release.

Scans are read from their original files every time they are needed (``SceneRef.load`` does it); they are
never converted into ego2map scene folders.
"""

from ego2map.scenes.scans.categories import ENV_VAR, CategoryMapper
from ego2map.scenes.scans.common import ScanWarning
from ego2map.scenes.scans.hm3d import load_hm3d
from ego2map.scenes.scans.mp3d import load_mp3d

__all__ = ["ENV_VAR", "CategoryMapper", "ScanWarning", "load_hm3d", "load_mp3d"]
