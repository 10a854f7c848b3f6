"""Cells of another sweep that this one would compute again: copied instead of trained.

A cell is a pure function of its algorithm's resolved train config, its seed, its torch threads, the curve
and the evaluation (and, for the baselines, the task), so a finished cell of another sweep folder with all
of those equal holds what this sweep's cell would: an ablation ladder can take its reference algorithm's
cells from the comparison that trained them. The numbers are the same where the training code and the CPU's
kernels are (the same qrkit on the same kind of CPU, or `--reproducible` on both); each reused cell's log
says where it came from.

Only a cell not started here is reused (one that was started resumes from its own checkpoints), and only its
results: eval.json, curve.json and cell.log, each read as a stranger's file and checked, eval.json written
last because it marks the cell finished. Its run folder (checkpoints, hundreds of MB each) stays where it is.
"""

from __future__ import annotations

import os
import time
from dataclasses import replace
from pathlib import Path

from qrkit.files import open_appending, read_regular, write_atomically
from qrkit.sweep.cell import (
    CURVE,
    EVAL,
    MAX_JSON_BYTES,
    cell_dir,
    check_cell_curve,
    check_cell_report,
    curve_from_bytes,
    is_finished,
)
from qrkit.sweep.spec import Cell, SweepSpec, curve_steps

LOG = "cell.log"


def same_cell(source: SweepSpec, spec: SweepSpec, cell: Cell) -> bool:
    """Whether `cell` of `source` computes what `cell` of `spec` does."""
    if cell.algorithm is None:  # the baselines: the task and the evaluation
        return source.eval == spec.eval and source.task.sim.to_dict() == spec.task.sim.to_dict()
    # an algorithm's cell does not evaluate the baselines: another list of them leaves it the same
    return (replace(source.eval, baselines=[]) == replace(spec.eval, baselines=[])
            and source.algorithms.get(cell.algorithm) == spec.algorithms[cell.algorithm]
            and source.threads_for(cell) == spec.threads_for(cell)
            and source.curve == spec.curve and source.device == spec.device)


def copy_finished(root: Path, source_root: Path, source: SweepSpec, spec: SweepSpec, cell: Cell) -> bool:
    """Copy `cell`'s results from the sweep folder `source_root` into `root` where it is finished there, the
    same cell, and not started here; whether it was copied. Each file is read once, and the bytes checked are
    the bytes written."""
    from qrkit.eval.report import report_from_bytes

    folder, there = cell_dir(root, cell), cell_dir(source_root, cell)
    if os.path.lexists(folder) or not same_cell(source, spec, cell) or not is_finished(source_root, cell):
        return False
    files = {EVAL: read_regular(there / EVAL, limit=MAX_JSON_BYTES, inside=source_root)}
    check_cell_report(report_from_bytes(files[EVAL], there / EVAL), spec, cell, there / EVAL)
    if cell.algorithm is not None and curve_steps(spec, cell.algorithm):  # a finished cell has its whole curve
        files[CURVE] = read_regular(there / CURVE, limit=MAX_JSON_BYTES, inside=source_root)
        check_cell_curve(curve_from_bytes(files[CURVE], there / CURVE), spec, cell, there / CURVE)
    if os.path.lexists(there / LOG):  # a link, even a broken one, is read and refused, not passed over
        files[LOG] = read_regular(there / LOG, limit=MAX_JSON_BYTES, inside=source_root)
    folder.mkdir(parents=True)
    for name in (CURVE, LOG):
        if name in files:
            write_atomically(folder / name, files[name])
    with open_appending(folder / LOG) as stream:
        stream.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} reused from {there.absolute()} (its results, not its "
                     "run folder)\n".encode())
    write_atomically(folder / EVAL, files[EVAL])  # last: it marks the cell finished
    return True
