"""Raw category names of scans -> mpcat40 ids: a mapping table, then mpcat40 names, then a few synonyms.

The table is the TSV that habitat-sim distributes beside HM3D-Semantics (and Matterport's
``category_mapping.tsv``): tab-separated with a header naming a ``raw_category`` column and an ``mpcat40``
(name) or ``mpcat40index`` column. Without a table, or for names it lacks, a name matches when, lower-cased
with spaces and dashes as underscores, it is an mpcat40 name, a synonym, or the singular of one, or when its
last word does ("kitchen cabinet" is a cabinet); names with commas are tried part by part
("chair, office"). Names that match nothing become ``misc`` and are counted, so
that a loader can report them.
"""

from __future__ import annotations

import csv
import os
import re
from collections import Counter
from pathlib import Path

from ego2map.errors import SceneError
from ego2map.scenes.categories import MPCAT40, mpcat40_id

ENV_VAR = "EGO2MAP_CATEGORY_MAP"
UNMATCHED = mpcat40_id("misc")

# Common raw names in HM3D and Matterport annotations whose mpcat40 class their words do not spell.
SYNONYMS: dict[str, str] = {
    "armchair": "chair", "office_chair": "chair", "couch": "sofa", "sectional": "sofa", "loveseat": "sofa",
    "tv": "tv_monitor", "television": "tv_monitor", "monitor": "tv_monitor", "computer_monitor": "tv_monitor",
    "lamp": "lighting", "light": "lighting", "chandelier": "lighting", "ceiling_light": "lighting",
    "pillow": "cushion", "dresser": "chest_of_drawers", "drawers": "chest_of_drawers",
    "nightstand": "chest_of_drawers", "bookshelf": "shelving", "bookcase": "shelving", "shelf": "shelving",
    "wardrobe": "cabinet", "cupboard": "cabinet", "desk": "table",
    "flower": "plant", "flowers": "plant", "tree": "plant", "painting": "picture", "photo": "picture",
    "poster": "picture", "frame": "picture", "rug": "floor", "carpet": "floor", "mat": "floor",
    "doorframe": "door", "door_frame": "door", "stair": "stairs", "step": "stairs", "steps": "stairs",
    "banister": "railing", "handrail": "railing", "bath": "bathtub", "tub": "bathtub", "basin": "sink",
    "washbasin": "sink", "kitchen_counter": "counter", "countertop": "counter", "worktop": "counter",
    "pillar": "column", "refrigerator": "appliances", "fridge": "appliances", "oven": "appliances",
    "stove": "appliances", "microwave": "appliances", "dishwasher": "appliances", "washing_machine": "appliances",
    "bench": "seating", "ottoman": "stool", "blind": "blinds", "drape": "curtain", "drapes": "curtain",
    "window_frame": "window", "ceiling_fan": "lighting", "wall_panel": "board_panel", "whiteboard": "board_panel",
    "exercise_equipment": "gym_equipment", "treadmill": "gym_equipment", "clothing": "clothes",
    "unknown": "unlabeled", "": "unlabeled",
}


def _normal(name: str) -> str:
    return re.sub(r"[\s\-]+", "_", name.strip().lower())


def _singular(word: str) -> str:
    if word.endswith("ies") and len(word) > 4:
        return word[:-3] + "y"
    if word.endswith(("ches", "shes", "sses", "xes")):
        return word[:-2]
    return word[:-1] if word.endswith("s") and not word.endswith("ss") else word


def read_mapping_table(path: str | os.PathLike) -> dict[str, int]:
    """Raw name (normalised) -> mpcat40 id from a habitat-style TSV; `SceneError` names a bad file."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"category mapping table not found: {path} (pass the TSV habitat-sim distributes, "
                         f"with raw_category and mpcat40 columns, or leave the option out)")
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f, delimiter="\t"))
    header = [h.strip().lower() for h in rows[0]] if rows else []
    if "raw_category" not in header or not ({"mpcat40", "mpcat40index"} & set(header)):
        raise SceneError(f"category mapping table {path} lacks a header with raw_category and mpcat40 (or "
                         f"mpcat40index) columns; got {header[:6]}")
    raw = header.index("raw_category")
    by_name = "mpcat40" in header
    col = header.index("mpcat40" if by_name else "mpcat40index")
    table: dict[str, int] = {}
    for line, row in enumerate(rows[1:], start=2):
        if len(row) <= max(raw, col) or not row[raw].strip():
            continue
        value = row[col].strip()
        try:
            cat = mpcat40_id(_normal(value)) if by_name else int(value)
        except (KeyError, ValueError):
            raise SceneError(f"category mapping table {path}, line {line}: {value!r} is not an mpcat40 "
                             f"{'name' if by_name else 'index'}") from None
        if not 0 <= cat < len(MPCAT40):
            raise SceneError(f"category mapping table {path}, line {line}: mpcat40 index {cat} out of range")
        table[_normal(row[raw])] = cat
    return table


class CategoryMapper:
    """Maps raw names to mpcat40 ids and counts the names that matched nothing."""

    def __init__(self, table: str | os.PathLike | None = None) -> None:
        table = table if table is not None else os.environ.get(ENV_VAR) or None
        self.table = read_mapping_table(table) if table is not None else {}
        self.unmatched: Counter[str] = Counter()

    def __call__(self, raw_name: str) -> int:
        key = _normal(raw_name)
        if key in self.table:
            return self.table[key]
        found = self._match(key)
        if found is None:
            self.unmatched[raw_name] += 1
            return UNMATCHED
        return found

    @staticmethod
    def _match(key: str) -> int | None:
        # "chair, office": each comma-separated part in turn, the head noun first.
        for part in [p.strip("_") for p in key.split(",")]:
            words = [w for w in re.split(r"[^a-z0-9]+", part) if w]
            last = words[-1] if words else ""
            for cand in (part, _singular(part), last, _singular(last)):
                if cand in MPCAT40:
                    return MPCAT40.index(cand)
                if cand in SYNONYMS:
                    return MPCAT40.index(SYNONYMS[cand])
        return None

    def report(self, limit: int = 5) -> str | None:
        """One line naming the most frequent unmatched names and their counts, or None when all matched."""
        if not self.unmatched:
            return None
        top = ", ".join(f"{name!r} ×{n}" for name, n in self.unmatched.most_common(limit))
        more = len(self.unmatched) - limit
        return (f"{sum(self.unmatched.values())} instances of {len(self.unmatched)} raw categories matched no "
                f"mpcat40 class and count as misc: {top}{f' and {more} more' if more > 0 else ''} (name a "
                f"mapping table with --category-map or {ENV_VAR})")
