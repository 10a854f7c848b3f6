"""The real Rerun viewer opens a `qrkit view` recording under Xvfb and draws the map and trajectory.

Needs Xvfb and a Vulkan or GL driver (on Debian: apt-get install xvfb xauth mesa-vulkan-drivers; Mesa's
lavapipe renders on the CPU). Skips, saying why, only when Xvfb or the viewer cannot start; a viewer
that runs but does not draw the map fails.
"""

from __future__ import annotations

import os
import select
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from qrkit.view import Outputs, view
from qrkit.palette import RUN_COLOURS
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


@pytest.fixture
def display():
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


def test_viewer_draws_the_map_and_the_trajectory(tmp_path, display):
    from PIL import Image, ImageGrab, features

    if not features.check("xcb"):
        pytest.skip("this Pillow was built without XCB, so it cannot grab the X screen")
    import rerun_cli

    # The viewer binary itself: the `rerun` script runs it as a child, which stopping the script
    # would leave running.
    viewer_binary = Path(rerun_cli.__file__).with_name("rerun")
    if not viewer_binary.exists():
        pytest.skip(f"no Rerun viewer binary at {viewer_binary}")
    recording = tmp_path / "sample.rrd"
    view([SAMPLE], Outputs(save=recording, spawn=False))
    home = tmp_path / "home"
    env = {key: value for key, value in os.environ.items() if key != "WAYLAND_DISPLAY"}
    # A fresh HOME keeps the user's viewer state and settings out of it, and analytics off in it.
    env.update(DISPLAY=display, HOME=str(home), XDG_CONFIG_HOME=str(home / ".config"),
               XDG_DATA_HOME=str(home / ".local/share"), XDG_CACHE_HOME=str(home / ".cache"))
    subprocess.run([str(viewer_binary), "analytics", "disable"], env=env, capture_output=True, timeout=30)
    log = (tmp_path / "viewer.log").open("wb")
    viewer = subprocess.Popen([str(viewer_binary), str(recording), "--hide-welcome-screen", "--window-size",
                               f"{WIDTH}x{HEIGHT}", "--port", "auto", "--bind", "127.0.0.1"],
                              env=env, stdout=log, stderr=subprocess.STDOUT)
    trajectory = RUN_COLOURS[0]
    try:
        deadline = time.monotonic() + DRAW_DEADLINE
        while True:
            time.sleep(0.5)
            if viewer.poll() is not None:
                tail = (tmp_path / "viewer.log").read_text(errors="replace").strip().splitlines()[-3:]
                pytest.skip(f"the Rerun viewer cannot run here (exit {viewer.returncode}): {' | '.join(tail)}")
            screen = np.asarray(ImageGrab.grab(xdisplay=display).convert("RGB"))
            # The map fills the left three fifths of the window, below the menu and tab bars.
            map_area = screen[int(0.1 * HEIGHT):int(0.9 * HEIGHT), :int(0.6 * WIDTH)]
            drawn = near(map_area, trajectory) >= 300 and near(map_area, GOAL) >= 300 and near(map_area, CUBE) >= 300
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
    Image.fromarray(screen).save(tmp_path / "screen.png")
    assert drawn, (f"no map drawn within {DRAW_DEADLINE:.0f} s: trajectory {near(map_area, trajectory)} px, "
                   f"goal {near(map_area, GOAL)} px, cubes {near(map_area, CUBE)} px; see {tmp_path / 'screen.png'}")
    assert distinct_colours(map_area) >= 5  # background, walls, cubes, rings, goal, trajectory, …
