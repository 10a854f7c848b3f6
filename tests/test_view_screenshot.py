"""The real Rerun viewer opens a `qrkit view` recording under Xvfb and draws the map and trajectory.

Needs Xvfb and a Vulkan or GL driver (on Debian: apt-get install xvfb xauth mesa-vulkan-drivers; Mesa's
lavapipe renders on the CPU). Skips, saying why, only when Xvfb or the viewer cannot start; a viewer
that runs but does not draw the map fails.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import json
import os
import select
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from qrkit.config import preset
from qrkit.eval import evaluate
from qrkit.eval.report import build_report, write_report
from qrkit.palette import RUN_COLOURS
from qrkit.view import Outputs, view
from qrkit.view.style import CUBE, GOAL

SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "sample-small"
WIDTH, HEIGHT = 1280, 800
DRAW_DEADLINE = 60.0  # seconds for a software-rendered viewer to start, load and draw


def near(image: np.ndarray, rgb, tolerance: int = 40) -> int:
    """Pixels of `image` (H, W, 3) within `tolerance` of `rgb` in every channel."""
    return int(np.count_nonzero(np.all(np.abs(image.astype(np.int16) - np.array(rgb)) <= tolerance, axis=2)))


def distinct_colours(image: np.ndarray, min_pixels: int = 50) -> int:
    """Colours (quantised to 8 levels a channel) that cover at least `min_pixels` pixels."""
    quantised = (image // 32).reshape(-1, 3).astype(np.int32)
    _, counts = np.unique(quantised[:, 0] * 64 + quantised[:, 1] * 8 + quantised[:, 2], return_counts=True)
    return int(np.count_nonzero(counts >= min_pixels))


@contextlib.contextmanager
def xvfb_display() -> Iterator[str]:
    """A fresh Xvfb display number; Xvfb picks a free one and reports it once it accepts clients."""
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        pytest.skip("Xvfb is not installed (apt-get install xvfb xauth mesa-vulkan-drivers)")
    read, write = os.pipe()
    # Without Composite there is no 32-bit ARGB visual, so the viewer's window has the root's depth
    # and grabbing the root shows it (a 32-bit child of a 24-bit root grabs as black).
    server = subprocess.Popen([xvfb, "-displayfd", str(write), "-screen", "0", f"{WIDTH}x{HEIGHT}x24", "-nolisten",
                               "tcp", "-extension", "Composite"], pass_fds=(write,), stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE)
    os.close(write)
    try:
        ready, _, _ = select.select([read], [], [], 20.0)
        number = os.read(read, 32).decode().strip() if ready else ""
        if not number:
            server.kill()
            pytest.skip(f"Xvfb did not start: {server.communicate()[1].decode(errors='replace').strip()[-300:]}")
        yield f":{number}"
    finally:
        os.close(read)
        server.terminate()
        server.wait(timeout=10)


@pytest.fixture
def display():
    with xvfb_display() as number:
        yield number


def viewer_screen(tmp_path: Path, display: str, files: list[Path], ready) -> tuple[np.ndarray, bool]:
    """Open `files` in the real viewer and grab the screen until `ready(screen)` or the deadline."""
    from PIL import Image, ImageGrab, features

    if not features.check("xcb"):
        pytest.skip("this Pillow was built without XCB, so it cannot grab the X screen")
    import rerun_cli

    # The viewer binary itself: the `rerun` script runs it as a child, which stopping the script
    # would leave running.
    viewer_binary = Path(rerun_cli.__file__).with_name("rerun")
    if not viewer_binary.exists():
        pytest.skip(f"no Rerun viewer binary at {viewer_binary}")
    home = tmp_path / "home"
    env = {key: value for key, value in os.environ.items() if key != "WAYLAND_DISPLAY"}
    # A fresh HOME keeps the user's viewer state and settings out of it, and analytics off in it.
    env.update(DISPLAY=display, HOME=str(home), XDG_CONFIG_HOME=str(home / ".config"),
               XDG_DATA_HOME=str(home / ".local/share"), XDG_CACHE_HOME=str(home / ".cache"))
    subprocess.run([str(viewer_binary), "analytics", "disable"], env=env, capture_output=True, timeout=30)
    log_path = tmp_path / f"viewer-{files[0].stem}.log"
    log = log_path.open("wb")
    viewer = subprocess.Popen([str(viewer_binary), *map(str, files), "--hide-welcome-screen", "--window-size",
                               f"{WIDTH}x{HEIGHT}", "--port", "auto", "--bind", "127.0.0.1"],
                              env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + DRAW_DEADLINE
        while True:
            time.sleep(0.5)
            park_pointer(display)  # again each time: only a window that exists sees the pointer leave
            if viewer.poll() is not None:
                tail = log_path.read_text(errors="replace").strip().splitlines()[-3:]
                pytest.skip(f"the Rerun viewer cannot run here (exit {viewer.returncode}): {' | '.join(tail)}")
            screen = np.asarray(ImageGrab.grab(xdisplay=display).convert("RGB"))
            drawn = ready(screen)
            if drawn or time.monotonic() > deadline:
                break
    finally:
        viewer.terminate()
        try:
            viewer.wait(timeout=10)
        except subprocess.TimeoutExpired:
            viewer.kill()
            viewer.wait()
        log.close()
    Image.fromarray(screen).save(tmp_path / f"screen-{files[0].stem}.png")
    return screen, drawn


def park_pointer(display: str) -> None:
    """Move the pointer to the screen's bottom-right corner: Xvfb starts it mid-screen, where the viewer
    would show a hover tooltip over whatever is drawn there."""
    try:
        x11 = ctypes.CDLL(ctypes.util.find_library("X11") or "libX11.so.6")
    except OSError:
        return
    x11.XOpenDisplay.restype = ctypes.c_void_p
    x11.XDefaultRootWindow.restype = ctypes.c_ulong
    x11.XDefaultRootWindow.argtypes = [ctypes.c_void_p]
    x11.XWarpPointer.argtypes = [ctypes.c_void_p, ctypes.c_ulong, ctypes.c_ulong] + [ctypes.c_int] * 2 + \
        [ctypes.c_uint] * 2 + [ctypes.c_int] * 2
    x11.XFlush.argtypes = x11.XCloseDisplay.argtypes = [ctypes.c_void_p]
    connection = x11.XOpenDisplay(display.encode())
    if connection:
        x11.XWarpPointer(connection, 0, x11.XDefaultRootWindow(connection), 0, 0, 0, 0, WIDTH - 1, HEIGHT - 1)
        x11.XFlush(connection)
        x11.XCloseDisplay(connection)


def map_area(screen: np.ndarray) -> np.ndarray:
    """The map fills the left three fifths of the window, below the menu and tab bars."""
    return screen[int(0.1 * HEIGHT):int(0.9 * HEIGHT), :int(0.6 * WIDTH)]


def test_viewer_draws_the_map_and_the_trajectory(tmp_path, display):
    recording = tmp_path / "sample.rrd"
    view([SAMPLE], Outputs(save=recording, spawn=False), open_tab=1)  # tab 0 is the overview
    trajectory = RUN_COLOURS[0]

    def ready(screen):
        area = map_area(screen)
        return near(area, trajectory) >= 300 and near(area, GOAL) >= 300 and near(area, CUBE) >= 300

    screen, drawn = viewer_screen(tmp_path, display, [recording], ready)
    area = map_area(screen)
    assert drawn, (f"no map drawn within {DRAW_DEADLINE:.0f} s: trajectory {near(area, trajectory)} px, "
                   f"goal {near(area, GOAL)} px, cubes {near(area, CUBE)} px; see {tmp_path}")
    assert distinct_colours(area) >= 5  # background, walls, cubes, rings, goal, trajectory, …


def _training_run(root: Path, steps: int = 15000) -> Path:
    """A run folder whose success rate climbs over `steps`: its curve must span the whole plot."""
    root.mkdir()
    (root / "config.json").write_text("{}\n")
    rows = []
    for k in range(100, steps + 1, 100):
        rows.append({"kind": "episode", "step": k - 50, "return": 40 * k / steps - 20, "outcome": "success"})
        rows.append({"kind": "train", "step": k, "loss": 1.0 / (1 + k / 1000), "success_rate": min(1.0, k / steps),
                     "epsilon": max(0.1, 1 - k / steps)})
    (root / "metrics.jsonl").write_text("".join(json.dumps(row) + "\n" for row in rows))
    return root


def _report(path: Path) -> Path:
    config = preset("small")
    evaluations = evaluate(config, ["scripted", "random"], 2, seed=0)
    write_report(path, build_report(config, evaluations, seed=0, step_budget=None))
    return path


def test_the_overview_shows_training_over_its_whole_range_and_a_world_every_policys_path(tmp_path, display):
    recording = tmp_path / "overview.rrd"
    run, report = _training_run(tmp_path / "demo-run"), _report(tmp_path / "report.json")
    summary = view([run, report], Outputs(save=recording, spawn=False))
    assert (summary.training_runs, summary.episodes) == (1, 4)
    curve = RUN_COLOURS[0]

    def coverage(screen) -> float:
        """Share of the pixel columns below the table in which the training curves' colour shows: four
        plots each drawn over the run's whole range cover most; curves cut to their last steps do not."""
        plots = screen[int(0.35 * HEIGHT):int(0.95 * HEIGHT)]
        return float(np.all(np.abs(plots.astype(np.int16) - curve) <= 40, axis=2).any(axis=0).mean())

    screen, _ = viewer_screen(tmp_path, display, [recording], lambda s: coverage(s) > 0.7)
    assert coverage(screen) > 0.7, f"the training curves cover {coverage(screen):.0%} of the width; see {tmp_path}"

    # The first world's tab: both policies' paths, whichever timeline is selected (here train_step).
    world = tmp_path / "world.rrd"
    view([run, report], Outputs(save=world, spawn=False), open_tab=1)
    policies = RUN_COLOURS[1], RUN_COLOURS[2]

    def both(screen) -> bool:
        return all(near(map_area(screen), colour) >= 150 for colour in policies)

    screen, drawn = viewer_screen(tmp_path, display, [world], both)
    assert drawn, (f"paths on the world tab: {[near(map_area(screen), c) for c in policies]} px of the two "
                   f"policies' colours; see {tmp_path}")
