"""Colours and entity-path names shared by everything `qrkit view` draws."""

from __future__ import annotations

import colorsys
import re

from qrkit.palette import Colour

# Run colours come from `qrkit.palette`, shared with the path plots.
# Reward terms keep one colour each in every run's plot, so that a term reads the same everywhere.
TERM_COLOURS = {
    "obstacle": (213, 94, 0), "progress": (86, 180, 233), "smoothness": (204, 121, 167), "goal": (0, 158, 115),
    "collision": (255, 64, 64),
}
WALL, CUBE, INFLUENCE = (150, 150, 150), (200, 200, 200), (110, 110, 110)
GOAL, GOAL_ZONE, START = (0, 190, 90), (0, 130, 60), (255, 255, 255)
CHOSEN = (255, 255, 255)
OUTCOME_LEVELS = {"success": "INFO", "timeout": "WARN", "collision": "ERROR"}

_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def hue(index: int, count: int) -> Colour:
    """The `index`-th of `count` colours evenly spaced around the hue circle (for actions)."""
    r, g, b = colorsys.hsv_to_rgb(index / max(count, 1), 0.65, 0.95)
    return round(r * 255), round(g * 255), round(b * 255)


def entity_name(label: str) -> str:
    """`label` as one entity-path part: characters Rerun would need escaped become `_`."""
    return _UNSAFE.sub("_", label).strip("_") or "_"
