"""`qrkit sweep run|report`: multi-seed experiments and their statistics across seeds."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import click

from qrkit.parallel import MAX_WORKERS

from .common import reproducible_option
from .progress import duration

if TYPE_CHECKING:  # the library loads only when a command runs, so that --help stays fast
    from qrkit.eval.metrics import Metric
    from qrkit.sweep.report import SweepReport
    from qrkit.sweep.runner import Progress as SweepProgress


@click.group("sweep")
def sweep() -> None:
    """Train and evaluate every algorithm × seed of a spec, and report across seeds (docs/sweeps.md).

    \b
    qrkit sweep run examples/sweeps/smoke.yaml --out runs/smoke --workers 2
    qrkit sweep report runs/smoke --plot runs/smoke-curves.png
    """


@sweep.command("run")
@click.argument("spec_path", type=click.Path(dir_okay=False), metavar="SPEC")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), metavar="DIR",
              help="The sweep folder: spec.json, sweep.log and cells/<algorithm>-seed<k>/ (run/, curve.json, "
                   "eval.json). Rerun with the same DIR to continue: finished cells are skipped, killed ones "
                   "resume exactly.")
@click.option("--backend", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="local: worker processes on this machine; ray: one Ray task per cell (pip install "
                   "'qrkit[ray]').")
@click.option("--workers", type=click.IntRange(min=1, max=MAX_WORKERS), default=1, show_default=True,
              help="Cells at once (each on the cores of its torch threads: the spec's `threads`, one by "
                   "default). With --backend ray and no --address: the CPUs of the local "
                   "Ray instance (at least a cell's threads).")
@click.option("--address", default=None, metavar="ADDRESS",
              help="An existing Ray cluster (e.g. auto, or HEAD_IP:6379); its nodes must all see DIR.")
@click.option("--reuse", "reuse", multiple=True, type=click.Path(file_okay=False), metavar="DIR2",
              help="Another sweep folder: each cell not started in DIR that DIR2 finished with the same train "
                   "config, seed, curve and evaluation is copied from there (its results, not its checkpoints) "
                   "instead of trained. It holds what training would give where the training code and the "
                   "CPU's kernels are the same (the same qrkit on the same kind of CPU, or --reproducible on "
                   "both). Repeatable.")
@reproducible_option
def run_command(spec_path: str, out: str, backend: str, workers: int, address: str | None,
                reuse: tuple[str, ...], reproducible: bool) -> None:
    """Run the cells of SPEC that are not finished in DIR; the results do not depend on the backend or
    the number of workers. Progress: a line per finished cell on stderr and in DIR/sweep.log; each
    cell's training progress in its cell.log."""
    from qrkit.sweep.cell import is_finished
    from qrkit.sweep.runner import run_sweep
    from qrkit.sweep.spec import cells, load_spec

    spec = load_spec(spec_path, reproducible=reproducible)
    click.echo(f"sweep {spec_path}: {len(spec.algorithms)} algorithms x {len(spec.seeds)} seeds "
               f"({len(cells(spec))} cells) into {out}, {backend} backend, {workers} workers", err=True)
    threads = max((spec.threads_for(cell) for cell in cells(spec) if not is_finished(out, cell)), default=1)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    if backend == "local" and workers * threads > cores:
        click.echo(f"note: {workers} workers with up to {threads} torch threads each is more than the {cores} cores "
                   "this process may use; cells will slow each other (their numbers do not change)", err=True)

    def progress(p: SweepProgress) -> None:
        eta = "" if p.eta is None else f", about {duration(p.eta)} left"
        summary = p.summary
        speed = "" if summary["steps_per_s"] is None else f", trained at {summary['steps_per_s']:.0f} steps/s"
        rates = ", ".join(f"{name} success {a.success_rate:.0%}" for name, a in summary["aggregate"].items())
        click.echo(f"[{p.finished}/{p.total}] {summary['cell']}: {duration(summary['seconds'])}{speed}; "
                   f"{rates}{eta}", err=True)

    summaries = run_sweep(spec, out, backend=backend, workers=workers, address=address, on_cell=progress,
                          reuse=reuse)
    click.echo(f"{out}: {len(summaries)} cells run, all {len(cells(spec))} finished; "
               f"report: qrkit sweep report {out}")


@sweep.command("report")
@click.argument("root", type=click.Path(exists=True, file_okay=False), metavar="DIR")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON instead of tables.")
@click.option("--plot", "plot", type=click.Path(dir_okay=False), default=None, metavar="FILE",
              help="Draw the learning curves (IQM over seeds with 95% bands) into FILE, replacing it: a .png, "
                   "or .svg / .pdf for papers.")
def report_command(root: str, as_json: bool, plot: str | None) -> None:
    """Per algorithm and metric across seeds: mean and IQM with 95% bootstrap intervals; each algorithm
    against the first: probability of improvement and the paired per-seed differences. Uses only
    DIR's spec.json, eval.json and curve.json files, so a committed sweep reports without its
    checkpoints."""
    from qrkit.errors import QrkitError
    from qrkit.eval.plot import FORMATS as PLOT_FORMATS
    from qrkit.files import output_file
    from qrkit.sweep.report import sweep_report

    plot_file = output_file(plot, overwrite=True, option="--plot") if plot is not None else None
    if plot_file is not None and plot_file.suffix.lower() not in PLOT_FORMATS:
        raise QrkitError(f"--plot {plot_file}: give a .png, .svg or .pdf file")
    report = sweep_report(root)
    if as_json:
        from qrkit.typed import plain

        click.echo(json.dumps(plain(report), indent=1, sort_keys=True, allow_nan=False))
    else:
        click.echo(report_text(report))
    if plot_file is not None:
        from qrkit.sweep.plot import write_curve_plot

        write_curve_plot(plot_file, report)
        click.echo(f"learning curves: {plot_file}", err=True)  # stdout stays the report alone


def _by_threads(report: SweepReport) -> dict[int, list[str]]:
    """The finished cells trained on more than one torch thread, by their threads, in the spec's cell order."""
    grouped: dict[int, list[str]] = {}
    for seed in report.seeds:
        for name in report.algorithms:
            threads = report.threads.get(f"{name}-seed{seed}")
            if threads is not None:
                grouped.setdefault(threads, []).append(f"{name}-seed{seed}")
    return dict(sorted(grouped.items()))


def _threads_line(threads: int, names: list[str], shown: int = 6) -> str:
    listed = ", ".join(names[:shown]) + (f" and {len(names) - shown} more" if len(names) > shown else "")
    return f"trained on {threads} torch threads: {listed}"


def report_text(report: SweepReport) -> str:
    from qrkit.sweep.report import sweep_metrics

    metrics = sweep_metrics(report.eval)
    evaluation = report.eval
    budget = "" if evaluation.step_budget is None else f", rounds within {evaluation.step_budget} steps"
    protocol = f"{evaluation.epsilon}-greedy" if evaluation.epsilon else "greedy"
    lines = [f"{len(report.algorithms)} algorithms x {len(report.seeds)} seeds; each evaluated {protocol} on "
             f"{evaluation.episodes} held-out worlds (seed {evaluation.seed}){budget}",
             f"mean and IQM over seeds with 95% bootstrap intervals ({report.bootstrap.resamples} resamples)"]
    lines += [_threads_line(threads, names) for threads, names in _by_threads(report).items()]
    lines.append("")
    header = f"{'metric':<30} {'algorithm':<12} {'seeds':>5} {'mean [95% CI]':>27} {'IQM [95% CI]':>27}"
    lines += [header, "-" * len(header)]
    for metric in metrics:
        for name in report.algorithms:
            entry = report.per_algorithm[name][metric.name]
            lines.append(f"{metric.heading:<30} {name:<12} {entry.seeds:>5} "
                         f"{_estimate(entry.mean, entry.mean_ci95, metric):>27} "
                         f"{_estimate(entry.iqm, entry.iqm_ci95, metric):>27}")
        for baseline, values in (report.baselines or {}).items():
            lines.append(f"{metric.heading:<30} {baseline:<12} {'-':>5} {metric.format(values[metric.name]):>27}")
    labels = [metric.label for metric in metrics if metric.over == "successes"]
    on_successes = " and ".join(filter(None, (", ".join(labels[:-1]), labels[-1])))
    for comparison in report.comparisons:
        lines += ["", f"{comparison.algorithm} vs {comparison.baseline}: P(improvement) over seeds, and the "
                      f"paired per-seed difference ({on_successes} on the worlds both reached)"]
        header = (f"{'metric':<30} {'P(improvement) [95% CI]':>25} {'paired diff: IQM [95% CI]':>32} "
                  f"{'seeds better/worse':>19}")
        lines += [header, "-" * len(header)]
        for metric in metrics:
            paired = comparison.metrics[metric.name]
            poi = "-" if paired.probability_of_improvement is None else (
                f"{paired.probability_of_improvement:.2f}"
                + _interval(paired.probability_of_improvement_ci95, "{:.2f}".format))

            # the unit is said once, after the IQM
            def bound(value: float, metric: Metric = metric) -> str:
                return _difference(value, metric).removesuffix(" pts")

            diff = "-" if paired.iqm is None else (_difference(paired.iqm, metric) + _interval(paired.iqm_ci95, bound))
            lines.append(f"{metric.heading:<30} {poi:>25} {diff:>32} "
                         f"{str(paired.seeds_better) + '/' + str(paired.seeds_worse):>19}")
    unfinished = {name: len(report.seeds) - len(done) for name, done in report.finished.items()}
    if any(unfinished.values()):
        lines += ["", "unfinished cells: " + ", ".join(f"{name} {n}" for name, n in unfinished.items() if n)]
    return "\n".join(lines)


def _estimate(value: float | None, interval: tuple[float, float] | None, metric: Metric) -> str:
    if value is None:
        return "-"
    return metric.format(value, estimate=True) + _interval(interval, lambda x: metric.format(x, estimate=True))


def _difference(value: float, metric: Metric) -> str:
    """Relative differences as a share of the baseline's value, success in percentage points."""
    if metric.paired == "relative":
        return f"{value:+.1%}"
    return f"{value * 100:+.1f} pts" if metric.name == "success_rate" else f"{value:+.3f}"


def _interval(interval: Sequence[float] | None, show: Callable[[float], str]) -> str:
    return "" if interval is None else f" [{show(interval[0])}, {show(interval[1])}]"
