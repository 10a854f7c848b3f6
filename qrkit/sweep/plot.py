"""Learning curves of a sweep report: per algorithm, the IQM over seeds and its 95 % band.

Drawn with matplotlib from the report alone, like the eval path plot (`qrkit.eval.plot`), in its
colours and formats (PNG, SVG or PDF by suffix); same report, same bytes.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from qrkit.errors import QrkitError
from qrkit.eval.plot import save_figure
from qrkit.palette import RUN_COLOURS, unit_rgb

if TYPE_CHECKING:  # matplotlib loads only when a plot is drawn
    from matplotlib.figure import Figure

    from qrkit.sweep.report import SweepReport

_PANELS = (("success_rate", "success rate (IQM over seeds, 95% CI)", (0.0, 1.0)),
           ("mean_path_length", "route length over successes (m)", None))


def curve_figure(report: SweepReport) -> Figure:
    from matplotlib.figure import Figure
    from matplotlib.ticker import PercentFormatter

    curves = report.curves
    if not curves or not any(curves.values()):
        raise QrkitError("the sweep has no learning-curve points yet (the spec needs a curve section)")
    names = list(curves)
    if len(names) > len(RUN_COLOURS):
        raise QrkitError(f"a curve plot shows at most {len(RUN_COLOURS)} algorithms, got {len(names)}")
    figure = Figure(figsize=(9.0, 3.6), layout="constrained")
    for ax, (key, title, bounds) in zip(figure.subplots(1, 2), _PANELS):
        for i, (name, points) in enumerate(curves.items()):
            colour = unit_rgb(i)
            bands = [(p.step, interval) for p in points if (interval := getattr(p, key).iqm_ci95) is not None]
            if len(bands) >= 2:
                ax.fill_between([step for step, _ in bands], [low for _, (low, _) in bands],
                                [high for _, (_, high) in bands], color=colour, alpha=0.2, linewidth=0)
            line = [(p.step, getattr(p, key).iqm) for p in points if getattr(p, key).iqm is not None]
            if line:
                ax.plot(*zip(*line), color=colour, marker="o", markersize=3, linewidth=1.8,
                        label=_seeds(name, len(report.finished[name])))
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("training steps", fontsize=8)
        ax.grid(True, color="0.9")
        ax.tick_params(labelsize=7)
        if bounds is not None:
            ax.set_ylim(*bounds)
            ax.yaxis.set_major_formatter(PercentFormatter(1.0))
    handles, labels = figure.axes[0].get_legend_handles_labels()
    figure.legend(handles, labels, loc="outside upper center", ncols=len(labels), frameon=False, fontsize=8)
    return figure


def _seeds(name: str, count: int) -> str:
    return f"{name} ({count} seed{'' if count == 1 else 's'})"


def write_curve_plot(path: str | Path, report: SweepReport) -> None:
    save_figure(path, curve_figure(report))
