"""Regenerate every picture in the docs (guide.md, results.md) from committed results (run from the repository root):

    .venv/bin/python docs/images/regenerate.py

* paths-fast.png: the path plot of the small-task seed-0 evaluation (results/small-comparison/seed0.json);
* curves-fast.png: the learning curves of the 10-seed sweep (results/fast-comparison);
* view-overview.png and view-world.png: the real Rerun viewer under Xvfb (as tests/test_view_screenshot.py
  runs it): the overview of the paper-lidar run's training log (results/paper-lidar) with an evaluation of
  its committed weights against the scripted policy on two paper worlds, recorded with the agent's
  quantiles; and the first world's tab of that evaluation.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
IMAGES = ROOT / "docs" / "images"
sys.path.insert(0, str(ROOT / "tests"))


def plots() -> None:
    from qrkit.eval.plot import write_path_plot
    from qrkit.eval.report import read_report
    from qrkit.sweep.plot import write_curve_plot
    from qrkit.sweep.report import sweep_report

    write_path_plot(IMAGES / "paths-fast.png", read_report(ROOT / "results/small-comparison/seed0.json"), [0, 1, 2, 3])
    write_curve_plot(IMAGES / "curves-fast.png", sweep_report(ROOT / "results/fast-comparison"))


def screenshots(folder: Path) -> None:
    from PIL import Image

    import test_view_screenshot as shots  # the viewer, Xvfb and screen grab the screenshot test uses
    from qrkit.view import Outputs, view

    run = folder / "paper-lidar-seed0"
    run.mkdir()
    shutil.copy(ROOT / "results/paper-lidar/config-seed0.json", run / "config.json")
    shutil.copy(ROOT / "results/paper-lidar/metrics-seed0.jsonl", run / "metrics.jsonl")
    qrkit = Path(sys.executable).with_name("qrkit")
    subprocess.run([str(qrkit), "eval", str(ROOT / "results/paper-lidar/weights-seed0.pt"), "scripted", "--preset",
                    "paper", "--episodes", "2", "--out", str(folder / "report.json"), "--record",
                    str(folder / "episodes")], check=True, capture_output=True)
    evaluation = [folder / "report.json", folder / "episodes" / "weights-seed0"]
    # The world tab without the training run: the time panel is then on `step`, where the camera,
    # rewards and quantiles of the logged episode are.
    for name, inputs, tab in (("view-overview.png", [run, *evaluation], None), ("view-world.png", evaluation, 1)):
        recording = folder / f"{name}.rrd"
        view(inputs, Outputs(save=recording, spawn=False), open_tab=tab)
        started = time.monotonic()  # a software-rendered viewer needs a while to load and draw everything
        with shots.xvfb_display() as display:
            screen, _ = shots.viewer_screen(folder, display, [recording],
                                            lambda _, started=started: time.monotonic() - started > 30)
        Image.fromarray(np.asarray(screen)).save(IMAGES / name)
        print(f"{IMAGES / name}")


if __name__ == "__main__":
    plots()
    with tempfile.TemporaryDirectory() as folder:
        screenshots(Path(folder))
