"""One cell of a sweep, start to finish: train (or resume), evaluate the curve's checkpoints, evaluate.

A cell's folder, `DIR/cells/<algorithm>-seed<k>/`:

    run/          the `qrkit train` run folder (config.json, metrics.jsonl, checkpoints/, last)
    curve.json    the curve's points so far: one summary per evaluated checkpoint
    eval.json     the final eval report (`qrkit eval --out`'s format); written last, so it marks the
                  cell finished
    cell.log      progress lines

The baselines cell is `DIR/cells/baselines/eval.json`. Every file is replaced atomically, so a kill
at any point leaves what a rerun continues from exactly: training resumes from its last checkpoint,
the curve from its last point.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from qrkit.errors import QrkitError, check_format
from qrkit.files import open_appending, parse_json, read_regular, write_atomically
from qrkit.files import read_json as read_json_file
from qrkit.sweep.spec import Cell, SweepSpec, curve_steps, train_config
from qrkit.typed import plain

if TYPE_CHECKING:
    from qrkit.eval.metrics import Aggregate
    from qrkit.eval.report import EvalReport

CELLS = "cells"
EVAL = "eval.json"
CURVE = "curve.json"
CURVE_FORMAT = "qrkit-sweep-curve"
CURVE_VERSION = 1
MAX_JSON_BYTES = 256 * 1024 * 1024
"""An eval report of 100000 episodes is well below this; a larger file is not one qrkit wrote."""


def cell_dir(root: str | Path, cell: Cell) -> Path:
    return Path(root) / CELLS / cell.name


def is_finished(root: str | Path, cell: Cell) -> bool:
    return (cell_dir(root, cell) / EVAL).is_file()


def run_cell(root: str, spec: SweepSpec, cell: Cell) -> dict[str, Any]:
    """Do what is left of `cell` (training on the spec's threads for it); returns a summary for progress lines."""
    import torch

    torch.set_num_threads(spec.threads_for(cell))  # one by default: cells run side by side, one per core
    folder = cell_dir(root, cell)
    folder.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    log = _Log(folder / "cell.log")
    speed = None
    if cell.algorithm is None:
        report = _evaluate(spec, spec.eval.baselines, folder, names=spec.eval.baselines)
        log.write(f"baselines evaluated on {spec.eval.episodes} worlds")
    else:
        run = folder / "run"
        speed = _train(spec, cell, run, log)
        _curve(spec, cell, run, folder, log)
        report = _evaluate(spec, [str(run)], folder, names=[cell.algorithm])
        log.write(f"evaluated: {_brief(report.aggregate[cell.algorithm])}")
    return {"cell": cell.name, "seconds": time.perf_counter() - started, "steps_per_s": speed,
            "aggregate": report.aggregate}


def _train(spec: SweepSpec, cell: Cell, run: Path, log: _Log) -> float | None:
    """Train or resume to the spec's steps; the speed of the steps trained here (None if none were)."""
    from qrkit.train.config import resolve_device
    from qrkit.train.loop import train
    from qrkit.train.run import RUN_CONFIG

    assert cell.algorithm is not None and cell.seed is not None  # a training cell
    config = train_config(spec, cell.algorithm)
    resume = (run / RUN_CONFIG).exists()
    threads = spec.threads_for(cell)
    if resume:
        _check_threads(run, threads)
    device = resolve_device(spec.device, asked_by=f"{cell.name}: the spec")
    speeds: list[float] = []

    def progress(row: dict[str, Any]) -> None:
        speeds.append(row["steps_per_s"])
        success = "-" if row["success_rate"] is None else f"{row['success_rate']:.0%}"
        log.write(f"train step {row['step']}/{config.steps}: {row['steps_per_s']:.0f} steps/s, "
                  f"success {success}, loss {row['loss']:.3g}, Q {row['q_mean']:.3g}")

    log.write(("resuming" if resume else "training") + f" {cell.algorithm} seed {cell.seed} to {config.steps} steps "
              f"on {threads} torch thread{'s' if threads > 1 else ''}")
    train(run, config, seed=cell.seed, resume=resume, device=device, on_progress=progress)
    return speeds[-1] if speeds else None


def _check_threads(run: Path, threads: int) -> None:
    """Refuse to resume a run started on other torch threads than the cell's: threads split sums differently,
    so the cell would be neither the one its spec describes nor the one it started as."""
    from qrkit.train.run import RUN_CONFIG, read_settings

    machine = read_settings(run / RUN_CONFIG).get("machine")
    kernels = machine.get("kernels") if isinstance(machine, dict) else None
    started = kernels.get("torch_threads", 1) if isinstance(kernels, dict) else 1  # a cell's before they were logged
    if started != threads:
        raise QrkitError(f"{run}: started on {started} torch threads, and the spec trains this cell on {threads}; "
                         "threads change a run's numbers, so give the cell its threads in the spec's `threads`")


def _curve(spec: SweepSpec, cell: Cell, run: Path, folder: Path, log: _Log) -> None:
    from qrkit.eval import evaluate, summarize

    assert cell.algorithm is not None  # a training cell
    steps = curve_steps(spec, cell.algorithm)
    if not steps:
        return
    curve = spec.curve
    assert curve is not None  # the cell has curve steps
    path = folder / CURVE
    points = read_curve(path, folder)["points"] if path.exists() else []
    done = {point["step"] for point in points}
    sim = train_config(spec, cell.algorithm).sim
    for step in steps:
        if step in done:
            continue
        checkpoint = run / "checkpoints" / f"step_{step:09d}.pt"
        [evaluation] = evaluate(sim, [str(checkpoint)], curve.episodes, spec.eval.seed, epsilon=spec.eval.epsilon)
        aggregate = summarize(evaluation.evaluated)
        points.append({"step": step, **{k: v for k, v in plain(aggregate).items() if k != "rounds"}})
        write_atomically(path, _json({"format": CURVE_FORMAT, "format_version": CURVE_VERSION, "cell": cell.name,
                                      "episodes": curve.episodes, "seed": spec.eval.seed, "points": points}))
        log.write(f"curve at step {step}: {_brief(aggregate)}")


def _evaluate(spec: SweepSpec, policies: list[str], folder: Path, names: list[str]) -> EvalReport:
    """Evaluate `policies` (named `names` in the report), write eval.json, return the report."""
    from qrkit.eval import evaluate
    from qrkit.eval.report import build_report, write_report

    evaluation = spec.eval
    sim = spec.task.sim
    results = evaluate(sim, policies, evaluation.episodes, evaluation.seed, step_budget=evaluation.step_budget,
                       epsilon=evaluation.epsilon)
    # Reports name the algorithm, not the run's path, so that they do not depend on where DIR is.
    results = [dataclasses.replace(result, spec=name) for result, name in zip(results, names)]
    report = build_report(sim, results, seed=evaluation.seed, step_budget=evaluation.step_budget,
                          epsilon=evaluation.epsilon)
    write_report(folder / EVAL, report)
    return report


def read_curve(path: Path, root: str | Path) -> dict[str, Any]:
    return curve_from_bytes(read_regular(path, limit=MAX_JSON_BYTES, inside=Path(root)), path)


def curve_from_bytes(raw: bytes, path: Path) -> dict[str, Any]:
    """The learning curve in `raw`, read from `path`, checked as `read_curve` checks a file."""
    data = parse_json(raw, path, what="learning curve")
    check_format(data, path, "learning curve", CURVE_FORMAT, CURVE_VERSION, QrkitError)
    points = data.get("points")
    if not isinstance(points, list) or not all(_is_point(p) for p in points):
        raise QrkitError(f"{path}: a learning curve without a list of points (step, success_rate, mean_path_length)")
    steps = [point["step"] for point in points]
    if steps != sorted(set(steps)) or (steps and steps[0] < 1):
        raise QrkitError(f"{path}: a learning curve whose steps are not positive and increasing")
    return data


def check_cell_report(report: EvalReport, spec: SweepSpec, cell: Cell, path: Path) -> None:
    """Refuse, in one line, an eval report that does not hold what this sweep's evaluation of `cell` writes."""
    evaluation = spec.eval
    if (report.seed, report.episodes, report.step_budget, report.epsilon) != (
            evaluation.seed, evaluation.episodes, evaluation.step_budget, evaluation.epsilon):
        raise QrkitError(f"{path}: not this sweep's eval report (another evaluation's report: seed, episodes, step "
                         "budget or epsilon differ)")
    names = evaluation.baselines if cell.algorithm is None else [cell.algorithm]
    missing = [name for name in names if name not in report.aggregate]
    if missing:
        raise QrkitError(f"{path}: not this sweep's eval report (it has no policy {missing[0]!r})")


def check_cell_curve(curve: dict[str, Any], spec: SweepSpec, cell: Cell, path: Path) -> None:
    """Refuse, in one line, a finished cell's learning curve that is not this sweep's curve of `cell`."""
    assert cell.algorithm is not None and spec.curve is not None  # a training cell of a sweep with a curve
    steps = [point["step"] for point in curve["points"]]
    if (curve.get("cell"), curve.get("episodes"), curve.get("seed"), steps) != (
            cell.name, spec.curve.episodes, spec.eval.seed, curve_steps(spec, cell.algorithm)):
        raise QrkitError(f"{path}: not this sweep's learning curve of {cell.name} (its cell, episodes, seed or "
                         "steps differ)")


def _is_point(point: Any) -> bool:
    def number(value: Any) -> bool:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)

    return (isinstance(point, dict) and isinstance(point.get("step"), int) and not isinstance(point["step"], bool)
            and number(point.get("success_rate")) and 0 <= point["success_rate"] <= 1
            and (point.get("mean_path_length") is None
                 or (number(point["mean_path_length"]) and point["mean_path_length"] >= 0)))


def read_json(path: Path, kind: str, root: str | Path) -> Any:
    """A JSON file qrkit wrote in the sweep folder `root`, read with its size bounded and its numbers checked; a
    symlink leading out of the folder is refused (a shared folder is a stranger's); every failure is one line."""
    return read_json_file(path, limit=MAX_JSON_BYTES, what=kind, inside=Path(root))


def _brief(summary: Aggregate) -> str:
    route = summary.mean_path_length
    shown = "-" if route is None else f"{route:.2f} m"
    return f"success {summary.success_rate:.0%}, route {shown}, SPL {summary.spl:.2f}"


def _json(data: Any) -> bytes:
    return (json.dumps(data, indent=1, sort_keys=True, allow_nan=False) + "\n").encode()


class _Log:
    """Appends timestamped lines to the cell's log file (the sweep's own log says when cells end)."""

    def __init__(self, path: Path):
        self._path = path

    def write(self, line: str) -> None:
        with open_appending(self._path) as stream:  # never through a stranger's link
            stream.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {line}\n".encode())
