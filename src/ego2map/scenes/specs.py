"""Scene specs on the command line.

- ``procedural:0-199``: built-in houses by seed (seeds, ranges and commas);
- ``hm3d:PATH``: an HM3D v0.2 scene folder (``.../train/00006-HkseAnWCgqk``), or a directory of them (also
  one level down, as in ``hm3d/{train,val}/``), of which the annotated scenes (those with a
  ``.semantic.txt``) are taken; a split keeps the folders whose number HM3D assigns to it (train 0–799, val
  800–899);
- ``mp3d:PATH``: a Matterport3D scene folder of the habitat release (``.../mp3d/17DRP5sb8fy``), or a
  directory of them;
- a folder written by ``ego2map scene generate``.

Scans are read from their original files by `SceneRef.load`; raw HM3D categories map to mpcat40 through the
table named by ``category_map`` (else the ``EGO2MAP_CATEGORY_MAP`` environment variable, else by name).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from ego2map.errors import ConfigError
from ego2map.scenes.scans.categories import ENV_VAR
from ego2map.scenes.scans.hm3d import FOLDER, SPLITS
from ego2map.scenes.scene import Scene, load_scene

SPEC_KINDS = ("procedural", "hm3d", "mp3d")


@dataclass(frozen=True)
class SceneRef:
    """A scene to be loaded in whichever process needs it: ``kind`` is ``procedural``, ``folder``, ``hm3d`` or
    ``mp3d``; ``category_map`` is the mapping table scans are read with (it travels with the reference)."""

    kind: str
    arg: str
    category_map: str | None = None

    @property
    def scene_id(self) -> str:
        if self.kind == "folder":
            return Path(self.arg).name
        return f"{self.kind}-{self.arg if self.kind == 'procedural' else Path(self.arg).name}"

    def load(self, house=None) -> Scene:
        """The scene; procedural houses are generated with ``house`` (a `HouseConfig`, default settings if None)."""
        if self.kind == "procedural":
            from ego2map.scenes.procedural import generate_house

            return generate_house(int(self.arg), house)
        if self.kind == "hm3d":
            from ego2map.scenes.scans.hm3d import load_hm3d

            return load_hm3d(self.arg, self.category_map)
        if self.kind == "mp3d":
            from ego2map.scenes.scans.mp3d import load_mp3d

            return load_mp3d(self.arg, self.category_map)
        scene = load_scene(self.arg)
        scene.meta.setdefault("id", self.scene_id)
        return scene


def _seeds(text: str, spec: str) -> list[int]:
    seeds: list[int] = []
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        try:
            a, b = int(lo), int(hi) if sep else int(lo)
        except ValueError:
            raise ConfigError(f"bad scene spec {spec!r}: expected procedural:N, procedural:A-B or a list of "
                              f"those separated by commas") from None
        if b < a or a < 0:
            raise ConfigError(f"bad scene spec {spec!r}: range {part!r} is empty or negative")
        seeds.extend(range(a, b + 1))
    return seeds


def _is_scan_folder(path: Path, kind: str) -> bool:
    if kind == "hm3d":
        return bool(FOLDER.match(path.name)) or any(path.glob("*.semantic.txt"))
    return any(path.glob("*.house"))


def _scan_folders(kind: str, root: Path, split: str | None, spec: str) -> list[Path]:
    """The scene folders a scan spec names: the folder itself, or those inside it (and one level down)."""
    if not root.is_dir():
        example = "hm3d:/data/hm3d/train/00006-HkseAnWCgqk" if kind == "hm3d" else "mp3d:/data/mp3d/17DRP5sb8fy"
        raise ConfigError(f"bad scene spec {spec!r}: {root} is not a folder (give the scene folder, e.g. "
                          f"{example}, or a folder of them)")
    if _is_scan_folder(root, kind):
        return [root]
    found = []
    for child in sorted(p for p in root.iterdir() if p.is_dir()):
        found += [child] if _is_scan_folder(child, kind) else sorted(
            p for p in child.iterdir() if p.is_dir() and _is_scan_folder(p, kind))
    if kind == "hm3d":
        found = [p for p in found if any(p.glob("*.semantic.txt"))]  # only annotated scenes have labels
        if split is not None:
            keep = SPLITS[split]
            found = [p for p in found if (m := FOLDER.match(p.name)) and int(m.group(1)) in keep]
    elif split is not None:
        raise ConfigError(f"bad scene spec {spec!r}: --split follows HM3D's numbering; Matterport3D folders have "
                          f"none, so list the scenes of the split instead")
    if not found:
        what = "annotated HM3D scene folders (NNNNN-<hash> with a .semantic.txt)" if kind == "hm3d" else \
            "Matterport3D scene folders (<id>/<id>.house)"
        raise ConfigError(f"bad scene spec {spec!r}: no {what} in {root}"
                          + (f" in the {split} split" if split else ""))
    return found


def parse_scenes(specs: str | list[str], split: str | None = None,
                 category_map: str | os.PathLike | None = None) -> list[SceneRef]:
    """Scene references for one or more specs (a list, or one string with specs separated by spaces).

    ``split`` (``train`` or ``val``) filters the folders of HM3D directory specs by their number; a spec
    naming one scene folder is taken as it is. ``category_map`` defaults to ``$EGO2MAP_CATEGORY_MAP``.
    """
    if split is not None and split not in SPLITS:
        raise ConfigError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
    table = category_map if category_map is not None else os.environ.get(ENV_VAR) or None
    if table is not None and not Path(table).is_file():
        raise ConfigError(f"category mapping table not found: {table} (the TSV habitat-sim distributes, with "
                          f"raw_category and mpcat40 columns)")
    table = None if table is None else str(Path(table).resolve())
    items = specs.split() if isinstance(specs, str) else list(specs)
    refs: list[SceneRef] = []
    for spec in items:
        kind, sep, arg = spec.partition(":")
        if sep and kind == "procedural":
            refs.extend(SceneRef("procedural", str(s)) for s in _seeds(arg, spec))
        elif sep and kind in ("hm3d", "mp3d"):
            refs.extend(SceneRef(kind, str(p), table) for p in _scan_folders(kind, Path(arg), split, spec))
        elif Path(spec).is_dir() and (Path(spec) / "scene.json").is_file():
            refs.append(SceneRef("folder", str(Path(spec))))
        else:
            raise ConfigError(f"bad scene spec {spec!r}: use procedural:0-199, hm3d:PATH, mp3d:PATH or a folder "
                              f"written by `ego2map scene generate`")
    ids = [r.scene_id for r in refs]
    if len(set(ids)) != len(ids):
        raise ConfigError("the scene specs name the same scene twice")
    return refs
