"""The mpcat40 category set, its colours, and the 12 Semantic-MapNet object classes drawn on maps."""

from __future__ import annotations

import numpy as np

# (name, colour) by mpcat40 index, as Matterport3D's mpcat40.tsv lists them.
_MPCAT40 = [
    ("void", "ffffff"), ("wall", "aec7e8"), ("floor", "708090"), ("chair", "98df8a"), ("door", "c5b0d5"),
    ("table", "ff7f0e"), ("picture", "d62728"), ("cabinet", "1f77b4"), ("cushion", "bcbd22"),
    ("window", "ff9896"), ("sofa", "2ca02c"), ("bed", "e377c2"), ("curtain", "de9ed6"),
    ("chest_of_drawers", "9467bd"), ("plant", "8ca252"), ("sink", "843c39"), ("stairs", "9edae5"),
    ("ceiling", "9c9ede"), ("toilet", "e7969c"), ("stool", "637939"), ("towel", "8c564b"),
    ("mirror", "dbdb8d"), ("tv_monitor", "d6616b"), ("shower", "cedb9c"), ("column", "e7ba52"),
    ("bathtub", "393b79"), ("counter", "a55194"), ("fireplace", "ad494a"), ("lighting", "b5cf6b"),
    ("beam", "5254a3"), ("railing", "bd9e39"), ("shelving", "c49c94"), ("blinds", "f7b6d2"),
    ("gym_equipment", "6b6ecf"), ("seating", "ffbb78"), ("board_panel", "c7c7c7"), ("furniture", "8c6d31"),
    ("appliances", "e7cb94"), ("clothes", "ce6dbd"), ("objects", "17becf"), ("misc", "7f7f7f"),
    ("unlabeled", "000000"),
]

MPCAT40: tuple[str, ...] = tuple(name for name, _ in _MPCAT40)
MPCAT40_COLORS = np.array([[int(c[i : i + 2], 16) for i in (0, 2, 4)] for _, c in _MPCAT40], dtype=np.uint8)

# Semantic-MapNet's 12 object classes (map class k = 1..12) as mpcat40 ids, and SMNet's palette for them.
SMNET_CLASSES: tuple[str, ...] = (
    "shelving", "chest_of_drawers", "bed", "cushion", "fireplace", "sofa",
    "table", "chair", "cabinet", "plant", "counter", "sink",
)
SMNET_PALETTE = np.array(
    [
        (106, 137, 204), (230, 126, 34), (7, 153, 146), (248, 194, 145), (76, 209, 55), (255, 168, 1),
        (184, 233, 148), (39, 174, 96), (229, 80, 57), (30, 55, 153), (24, 220, 255), (234, 32, 39),
    ],
    dtype=np.uint8,
)


def mpcat40_id(name: str) -> int:
    """Return the mpcat40 index of a category name (``KeyError`` naming the valid set otherwise)."""
    try:
        return MPCAT40.index(name)
    except ValueError:
        raise KeyError(f"unknown mpcat40 category {name!r}; expected one of {', '.join(MPCAT40)}") from None


# mpcat40 id -> SMNet class 1..12 (0 for every other category).
MPCAT40_TO_SMNET = np.zeros(len(MPCAT40), dtype=np.uint8)
for _k, _name in enumerate(SMNET_CLASSES, start=1):
    MPCAT40_TO_SMNET[mpcat40_id(_name)] = _k


def colorize(category: np.ndarray) -> np.ndarray:
    """An (…, 3) uint8 image of mpcat40 ids in Matterport's category colours (void drawn black)."""
    palette = MPCAT40_COLORS.copy()
    palette[0] = 0
    return palette[np.clip(category, 0, len(palette) - 1)]
