"""The colours of every picture qrkit makes (Rerun views, path plots, sweep curves), so that a policy
or an algorithm keeps its colour from one to the next.

Okabe-Ito's colour-blind-safe hues without black (it would vanish on Rerun's dark background), in
an order whose first hues read on both a dark and a white background. Runs beyond seven reuse them.
"""

from __future__ import annotations

Colour = tuple[int, int, int]
"""RGB, 0–255."""

RUN_COLOURS: tuple[Colour, ...] = (
    (230, 159, 0), (86, 180, 233), (0, 158, 115), (213, 94, 0), (204, 121, 167), (0, 114, 178), (240, 228, 66),
)


def run_colour(index: int) -> Colour:
    return RUN_COLOURS[index % len(RUN_COLOURS)]


def unit_rgb(index: int) -> tuple[float, float, float]:
    """`run_colour(index)` as matplotlib takes it."""
    red, green, blue = run_colour(index)
    return red / 255, green / 255, blue / 255
