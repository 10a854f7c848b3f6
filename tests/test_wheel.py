"""The built wheel works on its own: installed into a fresh venv, run from outside the checkout."""

from __future__ import annotations

import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("dist")
    subprocess.run(
        [sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(out), str(ROOT)],
        check=True, capture_output=True, cwd=out,
    )
    (path,) = out.glob("qrkit-*.whl")
    return path


def test_wheel_has_no_stray_top_level_modules(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    top = {name.split("/")[0] for name in names if not name.split("/")[0].endswith((".dist-info", ".data"))}
    assert top == {"qrkit", "qrkit_cli"}
    assert "qrkit/schemas/qrkit_msgs/msg/Step.msg" in names
    source_packages = {str(p.parent.relative_to(ROOT)) for p in (ROOT / "qrkit").rglob("__init__.py")}
    wheel_packages = {name.rsplit("/", 1)[0] for name in names if name.endswith("/__init__.py")}
    assert source_packages <= wheel_packages, source_packages - wheel_packages
    assert "qrkit/schemas/sensor_msgs/msg/LaserScan.msg" in names


def test_installed_wheel_runs_from_outside_the_checkout(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    python = venv / "bin" / "python"
    # The fresh venv sees this environment's dependencies (torch included) through a .pth line, and
    # gets qrkit only from the wheel: a path line does not run the editable install's own hook.
    site = subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                          capture_output=True, text=True, check=True).stdout.strip()
    Path(site, "dependencies.pth").write_text(sysconfig.get_path("purelib") + "\n")
    subprocess.run([python, "-m", "pip", "install", "-q", "--no-deps", str(wheel)], check=True, cwd=tmp_path)
    qrkit = venv / "bin" / "qrkit"
    result = subprocess.run([qrkit, "--help"], capture_output=True, text=True, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "eval" in result.stdout
    where = subprocess.run(
        [python, "-c", "import qrkit, qrkit_cli; print(qrkit.__file__); print(qrkit_cli.__file__)"],
        capture_output=True, text=True, cwd=tmp_path, check=True,
    ).stdout.split()
    assert all(str(venv) in path for path in where), where
    smoke = subprocess.run(
        [qrkit, "eval", "scripted", "--preset", "small", "--episodes",
         "1"], capture_output=True, text=True, cwd=tmp_path
    )
    assert smoke.returncode == 0, smoke.stderr
    # Recording needs the .msg schemas, which must ship inside the wheel.
    for command in (["record", "--out", "ds", "--preset", "small", "--episodes", "1"], ["info", "ds"]):
        result = subprocess.run([qrkit, *command], capture_output=True, text=True, cwd=tmp_path)
        assert result.returncode == 0, result.stdout + result.stderr
