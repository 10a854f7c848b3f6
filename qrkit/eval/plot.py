"""Several policies' paths on the same worlds (the paper's Fig. 5), from an eval report alone.

Drawn with matplotlib: axes in metres, a legend of short policy names, a marker where each path
ended (× a collision, ○ a timeout; a success ends at the goal), and PNG, SVG or PDF by the file's
suffix, so that a figure can go into a paper as vector graphics. Hand-drawn OpenCV text could do
none of that legibly. A saved report can be plotted again later; same report, same bytes.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import TYPE_CHECKING, Any

from qrkit.errors import QrkitError
from qrkit.files import write_atomically
from qrkit.palette import RUN_COLOURS, unit_rgb
from qrkit.rollout.policies import policy_labels

if TYPE_CHECKING:  # matplotlib loads only when a plot is drawn
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from qrkit.eval.report import EpisodeRecord, EvalReport

FORMATS = (".png", ".svg", ".pdf")
_FLOOR, _WALL, _CUBE, _GOAL, _TEXT = "white", "0.25", "0.55", (0.31, 0.69, 0.30), "0.1"
_END_MARKERS = {"collision": ("X", "collision"), "timeout": ("o", "timeout")}


def write_path_plot(path: str | Path, report: EvalReport, episodes: list[int]) -> None:
    """One panel per episode's world with every policy's path on it; the format follows the suffix."""
    save_figure(path, path_figure(report, episodes))


def save_figure(path: str | Path, figure: Figure) -> None:
    """Write a matplotlib Figure as PNG, SVG or PDF by `path`'s suffix, with no dates or random ids
    in the file: the same figure gives the same bytes."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise QrkitError(f"{path}: a plot is {', '.join(FORMATS)}, not {suffix or 'a file without a suffix'!r}")
    import matplotlib

    metadata = {"png": {"Software": None}, "svg": {"Date": None}, "pdf": {"CreationDate": None, "ModDate": None}}
    buffer = io.BytesIO()
    with matplotlib.rc_context({"svg.hashsalt": "qrkit", "svg.fonttype": "none"}):
        figure.savefig(buffer, format=suffix[1:], dpi=150, metadata=metadata[suffix[1:]])
    write_atomically(path, buffer.getvalue())


def path_figure(report: EvalReport, episodes: list[int]) -> Figure:
    """The matplotlib Figure (not drawn on screen: no pyplot, no backend)."""
    from matplotlib.figure import Figure

    names = report.names
    if len(names) > len(RUN_COLOURS):
        raise QrkitError(f"a path plot shows at most {len(RUN_COLOURS)} policies, got {len(names)}")
    worlds = {w.episode: w.world for w in report.worlds}
    missing = [k for k in episodes if k not in worlds or k >= report.episodes]
    if missing:
        raise QrkitError(f"the report has no evaluation episode {missing[0]}")
    columns = min(len(episodes), 2)
    rows = -(-len(episodes) // columns)
    figure = Figure(figsize=(4.2 * columns, 4.4 * rows + 0.5), layout="constrained")
    axes = figure.subplots(rows, columns, squeeze=False).ravel()
    labels = policy_labels(names)
    for ax, episode in zip(axes, episodes):
        _panel(ax, worlds[episode], episode, [report.per_episode[name][episode] for name in names], labels)
    for ax in axes[len(episodes):]:
        ax.set_visible(False)
    from matplotlib.lines import Line2D

    handles = [line for line in axes[0].get_lines() if not line.get_label().startswith("_")]
    handles += [Line2D([], [], marker=marker, color=_TEXT, markerfacecolor="none" if marker == "o" else _TEXT,
                       linestyle="none", label=f"{name} here") for marker, name in _END_MARKERS.values()]
    figure.legend(handles=handles, loc="outside upper center", ncols=min(len(handles), 4), frameon=False)
    return figure


def _panel(ax: Axes, world: dict[str, Any], episode: int, rows: list[EpisodeRecord], labels: list[str]) -> None:
    from matplotlib.patches import Circle, Rectangle

    half, wall = world["size"] / 2, world["wall_thickness"]
    ax.add_patch(Rectangle((-half - wall, -half - wall), 2 * (half + wall), 2 * (half + wall), color=_WALL, zorder=0))
    ax.add_patch(Rectangle((-half, -half), 2 * half, 2 * half, color=_FLOOR, zorder=0))
    side = world["obstacle_size"]
    for x, y in world["obstacles"]:
        ax.add_patch(Rectangle((x - side / 2, y - side / 2), side, side, color=_CUBE, zorder=1))
    ax.add_patch(Circle(world["goal"], world["goal_radius"], color=_GOAL, zorder=2))
    ax.plot(*world["start"][:2], marker="^", color=_TEXT, markersize=8, linestyle="none", zorder=4,
            label="start")
    for i, (row, label) in enumerate(zip(rows, labels)):
        x, y = zip(*((p[0], p[1]) for p in row.path))
        colour = unit_rgb(i)
        ax.plot(x, y, color=colour, linewidth=1.8, zorder=3, label=label)
        marker = _END_MARKERS.get(row.outcome)
        if marker is not None:
            ax.plot(x[-1], y[-1], marker=marker[0], markersize=9,
                    markerfacecolor="none" if marker[0] == "o" else colour,
                    markeredgecolor=colour, markeredgewidth=2, linestyle="none", zorder=5)
    lines = "\n".join(f"{label}: {row.path_length:.1f} m, {row.outcome}" for row, label in zip(rows, labels))
    ax.set_title(f"episode {episode}\n{lines}", fontsize=8, color=_TEXT)
    limit = half + wall
    ax.set(xlim=(-limit, limit), ylim=(-limit, limit), aspect="equal", xlabel="x (m)", ylabel="y (m)")
    ax.tick_params(labelsize=7)
    ax.xaxis.label.set_fontsize(8)
    ax.yaxis.label.set_fontsize(8)
