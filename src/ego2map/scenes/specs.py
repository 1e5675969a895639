"""Scene specs on the command line: ``procedural:0-199`` (seeds, ranges and commas) or a saved scene folder."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ego2map.errors import ConfigError
from ego2map.scenes.scene import Scene, load_scene


@dataclass(frozen=True)
class SceneRef:
    """A scene to be loaded in whichever process needs it: ``kind`` is ``procedural`` or ``folder``."""

    kind: str
    arg: str

    @property
    def scene_id(self) -> str:
        return f"procedural-{self.arg}" if self.kind == "procedural" else Path(self.arg).name

    def load(self, house=None) -> Scene:
        """The scene; procedural houses are generated with ``house`` (a `HouseConfig`, default settings if None)."""
        if self.kind == "procedural":
            from ego2map.scenes.procedural import generate_house

            return generate_house(int(self.arg), house)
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


def parse_scenes(specs: str | list[str]) -> list[SceneRef]:
    """Scene references for one or more specs (a list, or one string with specs separated by spaces)."""
    items = specs.split() if isinstance(specs, str) else list(specs)
    refs: list[SceneRef] = []
    for spec in items:
        kind, sep, arg = spec.partition(":")
        if sep and kind == "procedural":
            refs.extend(SceneRef("procedural", str(s)) for s in _seeds(arg, spec))
        elif Path(spec).is_dir() and (Path(spec) / "scene.json").is_file():
            refs.append(SceneRef("folder", str(Path(spec))))
        else:
            raise ConfigError(f"bad scene spec {spec!r}: use procedural:0-199 or a folder written by "
                              f"`ego2map scene generate`")
    ids = [r.scene_id for r in refs]
    if len(set(ids)) != len(ids):
        raise ConfigError("the scene specs name the same scene twice")
    return refs
