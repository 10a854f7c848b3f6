"""The one blueprint of a `qrkit view` recording: an overview tab first, then a tab per world.

The overview holds the table of runs (episodes, how they ended, route over successes) and every
training run's curves. A world's tab has the map on the left (walls, cubes, reach of the obstacle
term, goal, start and every run's trajectory, robot and lidar hits) with the 3D scene in a second
tab behind it, and on the right whatever its runs logged: camera frames, reward terms, return, goal
distance, return quantiles, and the outcome log. Tabs are named by the world and how its runs ended.

The time panel opens on `train_step` when there are training curves (views plot against the one
timeline the viewer has selected, so the curves would be blank on `step`), else on `step`. Paths
are also logged static, so every world tab shows them whichever is selected; `step` plays them.
"""

from __future__ import annotations

from collections.abc import Set as AbstractSet
from dataclasses import dataclass, field

import rerun.blueprint as rrb

from qrkit.view.runs import Run
from qrkit.view.training import CURVES, TIMELINE

_MARGIN = 1.0  # metres of map shown around the walls


@dataclass
class RunPanels:
    run: Run
    logged: bool  # an episode log (camera, rewards), not an eval report's path
    quantiles: bool = False


@dataclass
class WorldTab:
    root: str
    name: str
    size: float
    runs: list[RunPanels] = field(default_factory=list)
    outcomes: list[str] = field(default_factory=list)

    @property
    def title(self) -> str:
        counts = {outcome: self.outcomes.count(outcome) for outcome in dict.fromkeys(self.outcomes)}
        ended = ", ".join(f"{outcome}" + (f" ×{n}" if n > 1 else "") for outcome, n in counts.items())
        return f"{self.name}: {ended}" if ended else self.name


OVERVIEW_TABLE = "/overview/table"
# Where each training curve's legend covers the least: success and Q rise, ε and usually the loss fall.
_LEGEND_CORNERS = {"return": rrb.Corner2D.RightBottom, "success_rate": rrb.Corner2D.RightBottom,
                   "loss": rrb.Corner2D.RightTop, "q_mean": rrb.Corner2D.RightBottom,
                   "epsilon": rrb.Corner2D.RightTop}


def build_blueprint(worlds: list[WorldTab], training_steps: int | None, training_curves: AbstractSet[str],
                    table: bool = True, active_tab: int | None = None) -> rrb.Blueprint:
    """`training_steps`: the last step of the training curves (None without any); `training_curves`:
    the metrics of `CURVES` drawn, each a plot; `active_tab` opens on that tab instead of the first
    (0 is the overview)."""
    overview: list[rrb.View | rrb.Container] = []
    training = training_steps is not None
    if table:
        overview.append(rrb.TextDocumentView(name="runs", origin=OVERVIEW_TABLE))
    if training_steps is not None:
        # A fixed x range over the whole run: left to itself, the plot follows the time cursor and
        # shows only the last ~1000 steps.
        whole = rrb.TimeAxis(view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.absolute(seq=0),
                                                      end=rrb.TimeRangeBoundary.absolute(seq=training_steps)))
        overview.append(rrb.Grid(*[rrb.TimeSeriesView(name=title, origin=f"/training/{metric}", axis_x=whole,
                                                      plot_legend=rrb.PlotLegend(corner=_LEGEND_CORNERS[metric]))
                                   for metric, (_, _, title) in CURVES.items() if metric in training_curves]))
    tabs = ([rrb.Vertical(*overview, row_shares=[1, 3] if len(overview) == 2 else None,
                          name="overview")] if overview else []) + [_world_tab(w) for w in worlds]
    return rrb.Blueprint(
        tabs[0] if len(tabs) == 1 else rrb.Tabs(*tabs, active_tab=active_tab),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        # Following the newest data opens on complete paths, and tracks a live stream as it comes in.
        rrb.TimePanel(state="collapsed", timeline=TIMELINE if training or not worlds else "step",
                      play_state="following"),
    )


def _world_tab(world: WorldTab) -> rrb.Container:
    half = world.size / 2 + _MARGIN
    map_view = rrb.Spatial2DView(name="map", origin=world.root, contents=["+ $origin/map/**"],
                                 visual_bounds=rrb.VisualBounds2D(x_range=[-half, half], y_range=[-half, half]))
    scene = rrb.Spatial3DView(name="3D", origin=f"{world.root}/scene")
    logged = [r for r in world.runs if r.logged]
    several = len(world.runs) > 1  # a legend only where colours must be told apart
    side: list[rrb.View | rrb.Container] = []
    if logged:
        cameras = [rrb.Spatial2DView(name=f"camera ({r.run.label})", origin=f"{world.root}/camera/{r.run.key}")
                   for r in logged]
        side.append(cameras[0] if len(cameras) == 1 else rrb.Horizontal(*cameras))
        side.append(rrb.TimeSeriesView(name="reward terms", origin=f"{world.root}/reward",
                                       plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.LeftBottom)))
        side.append(rrb.Horizontal(
            rrb.TimeSeriesView(name="return so far", origin=f"{world.root}/return",
                               plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.LeftTop, visible=several)),
            rrb.TimeSeriesView(name="goal distance (m)", origin=f"{world.root}/goal_distance",
                               plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightTop, visible=several))))
    with_quantiles = [r for r in world.runs if r.quantiles]
    if with_quantiles:
        side.append(rrb.Horizontal(
            *[rrb.BarChartView(name="quantiles" if len(with_quantiles) == 1 else f"quantiles ({r.run.label})",
                               origin=f"{world.root}/quantiles/{r.run.key}",
                               plot_legend=rrb.PlotLegend(visible=False)) for r in with_quantiles],
            rrb.TimeSeriesView(name="Q per action", origin=f"{world.root}/q_mean",
                               plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.LeftBottom))))
    side.append(rrb.TextLogView(name="outcome", origin=f"{world.root}/outcome"))
    return rrb.Horizontal(rrb.Tabs(map_view, scene), rrb.Vertical(*side), column_shares=[3, 2], name=world.title)
