"""A static picture of several policies' paths on the same worlds (the paper's Fig. 5), as a PNG.

Drawn with OpenCV from an eval report alone, so a saved report can be plotted again later. Same
report, same bytes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from qrkit.errors import QrkitError

# Distinct, colour-blind-friendly line colours (Okabe-Ito), as BGR for OpenCV.
PALETTE = [(178, 114, 0), (0, 94, 213), (115, 158, 0), (167, 121, 204), (0, 159, 230), (233, 180, 86),
           (66, 228, 240), (0, 0, 0)]
_FLOOR, _WALL, _CUBE, _GOAL, _TEXT = (255, 255, 255), (60, 60, 60), (120, 120, 120), (80, 175, 76), (30, 30, 30)


def path_figure(report: dict[str, Any], episodes: list[int], panel: int = 420) -> np.ndarray:
    """BGR image: one panel per episode's world, every policy's path on it, a legend on top."""
    names = [p["name"] for p in report["policies"]]
    if len(names) > len(PALETTE):
        raise QrkitError(f"a path plot shows at most {len(PALETTE)} policies, got {len(names)}")
    worlds = {w["episode"]: w["world"] for w in report["worlds"]}
    missing = [k for k in episodes if k not in worlds or k >= report["episodes"]]
    if missing:
        raise QrkitError(f"the report has no evaluation episode {missing[0]}")
    legend = _legend(names, width=panel * min(len(episodes), 2))
    panels = [_panel(worlds[k], k, [report["per_episode"][name][k] for name in names], panel) for k in episodes]
    while len(panels) % 2 and len(panels) > 1:
        panels.append(np.full_like(panels[0], 255))
    rows = [np.hstack(panels[i:i + 2]) for i in range(0, len(panels), 2)]
    return np.vstack([legend, *rows])


def write_path_png(path: str | Path, report: dict[str, Any], episodes: list[int]) -> None:
    ok, data = cv2.imencode(".png", path_figure(report, episodes))
    if not ok:
        raise QrkitError(f"{path}: could not encode the path plot")
    Path(path).write_bytes(data.tobytes())


def _legend(names: list[str], width: int) -> np.ndarray:
    line = 26
    image = np.full((10 + line * len(names), width, 3), 255, np.uint8)
    for i, name in enumerate(names):
        y = 22 + i * line
        cv2.line(image, (12, y - 5), (48, y - 5), PALETTE[i], 4, cv2.LINE_AA)
        cv2.putText(image, _shorten(name, width // 10), (58, y), cv2.FONT_HERSHEY_SIMPLEX, 0.55, _TEXT, 1, cv2.LINE_AA)
    return image


def _panel(world: dict[str, Any], episode: int, rows: list[dict[str, Any]], size: int) -> np.ndarray:
    margin, line = 12, 18
    # A title line, then each policy's length and outcome in its colour, two to a line.
    title = line * (1 + (len(rows) + 1) // 2) + 6
    extent = world["size"] + 2 * world["wall_thickness"]
    scale = (size - 2 * margin) / extent

    def px(xy) -> np.ndarray:  # world metres → pixels, y up
        xy = np.asarray(xy, dtype=np.float64)
        u = margin + (xy[..., 0] + extent / 2) * scale
        v = title + margin + (extent / 2 - xy[..., 1]) * scale
        return np.stack([u, v], axis=-1)

    image = np.full((size + title, size, 3), 255, np.uint8)
    h, t = world["size"] / 2, world["wall_thickness"]
    cv2.rectangle(image, _point(px((-h - t, h + t))), _point(px((h + t, -h - t))), _WALL, -1)
    cv2.rectangle(image, _point(px((-h, h))), _point(px((h, -h))), _FLOOR, -1)
    half = world["obstacle_size"] / 2
    for x, y in world["obstacles"]:
        cv2.rectangle(image, _point(px((x - half, y + half))), _point(px((x + half, y - half))), _CUBE, -1)
    goal = px(world["goal"])
    cv2.circle(image, _point(goal), max(2, round(world["goal_radius"] * scale)), _GOAL, -1, cv2.LINE_AA)
    start = px(world["start"][:2])
    cv2.drawMarker(image, _point(start), _TEXT, cv2.MARKER_TRIANGLE_UP, 12, 2, cv2.LINE_AA)
    for i, row in enumerate(rows):
        points = np.round(px(np.asarray(row["path"])[:, :2]) * 16).astype(np.int32)  # 4 fractional bits
        cv2.polylines(image, [points.reshape(-1, 1, 2)], False, PALETTE[i], 2, cv2.LINE_AA, shift=4)
        if row["outcome"] == "collision":
            cv2.drawMarker(image, _point(points[-1] / 16), PALETTE[i], cv2.MARKER_TILTED_CROSS, 12, 2, cv2.LINE_AA)
    _text(image, f"episode {episode}", (margin, line - 2), _TEXT)
    for i, row in enumerate(rows):
        position = (margin + (i % 2) * (size // 2), line * (2 + i // 2) - 2)
        _text(image, f"{row['path_length']:.1f} m, {row['outcome']}", position, PALETTE[i])
    return image


def _text(image: np.ndarray, text: str, origin: tuple[int, int], colour) -> None:
    cv2.putText(image, text, origin, cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)


def _point(xy) -> tuple[int, int]:
    return int(round(float(xy[0]))), int(round(float(xy[1])))


def _shorten(text: str, limit: int) -> str:
    return text if len(text) <= limit else "..." + text[-(limit - 3):]  # Hershey fonts are ASCII only
