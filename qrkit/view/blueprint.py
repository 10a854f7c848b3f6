"""The one blueprint of a `qrkit view` recording: a tab per world, and one for training curves.

A world's tab has the map on the left (walls, cubes, reach of the obstacle term, goal, start and
every run's trajectory, robot and lidar hits), and on the right whatever its runs logged: camera
frames, reward terms, return, goal distance, return quantiles, and the outcome log.
"""

from __future__ import annotations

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


def build_blueprint(worlds: list[WorldTab], training: bool) -> rrb.Blueprint:
    tabs = [_world_tab(w) for w in worlds]
    if training:
        tabs.append(rrb.Grid(*[rrb.TimeSeriesView(name=title, origin=f"/training/{metric}")
                               for metric, (_, _, title) in CURVES.items()], name="training"))
    return rrb.Blueprint(
        tabs[0] if len(tabs) == 1 else rrb.Tabs(*tabs),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        # Episodes play on `step`; with only training runs there is nothing on it. Following the newest
        # data opens on complete paths (the overview), and tracks a live stream as it comes in.
        rrb.TimePanel(state="collapsed", timeline="step" if worlds else TIMELINE, play_state="following"),
    )


def _world_tab(world: WorldTab) -> rrb.Container:
    half = world.size / 2 + _MARGIN
    map_view = rrb.Spatial2DView(name="map", origin=world.root, contents=["+ $origin/map/**"],
                                 visual_bounds=rrb.VisualBounds2D(x_range=[-half, half], y_range=[-half, half]))
    logged = [r for r in world.runs if r.logged]
    side: list[rrb.View | rrb.Container] = []
    if logged:
        cameras = [rrb.Spatial2DView(name=f"camera ({r.run.label})", origin=f"{world.root}/camera/{r.run.key}")
                   for r in logged]
        side.append(cameras[0] if len(cameras) == 1 else rrb.Horizontal(*cameras))
        side.append(rrb.TimeSeriesView(name="reward terms", origin=f"{world.root}/reward"))
        side.append(rrb.Horizontal(rrb.TimeSeriesView(name="return so far", origin=f"{world.root}/return"),
                                   rrb.TimeSeriesView(name="goal distance (m)", origin=f"{world.root}/goal_distance")))
    with_quantiles = [r for r in world.runs if r.quantiles]
    if with_quantiles:
        side.append(rrb.Horizontal(
            *[rrb.BarChartView(name=f"return quantiles per action ({r.run.label}; chosen in white)",
                               origin=f"{world.root}/quantiles/{r.run.key}") for r in with_quantiles],
            rrb.TimeSeriesView(name="Q = mean of quantiles", origin=f"{world.root}/q_mean")))
    side.append(rrb.TextLogView(name="outcome", origin=f"{world.root}/outcome"))
    return rrb.Horizontal(map_view, rrb.Vertical(*side), column_shares=[3, 2], name=world.name)
