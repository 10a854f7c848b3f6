"""Learning curves of a sweep report as a PNG: per algorithm, the IQM over seeds and its 95 % band.

Drawn with OpenCV from the report alone, like the eval path plot; same report, same bytes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from qrkit.errors import QrkitError
from qrkit.eval.plot import PALETTE
from qrkit.files import write_atomically

_PANELS = (("success_rate", "success rate (IQM over seeds, 95% CI)", (0.0, 1.0)),
           ("mean_path_length", "route length over successes, m", None))
_W, _H, _LEFT, _RIGHT, _TOP, _BOTTOM = 560, 360, 64, 16, 34, 46
_TEXT, _GRID = (30, 30, 30), (225, 225, 225)


def curve_figure(report: dict[str, Any]) -> np.ndarray:
    curves = report.get("curves")
    if not curves or not any(curves.values()):
        raise QrkitError("the sweep has no learning-curve points yet (the spec needs a curve section)")
    names = list(curves)
    if len(names) > len(PALETTE):
        raise QrkitError(f"a curve plot shows at most {len(PALETTE)} algorithms, got {len(names)}")
    steps = [point["step"] for points in curves.values() for point in points]
    panels = [_panel(curves, key, title, bounds, max(steps)) for key, title, bounds in _PANELS]
    return np.vstack([_legend(names, report), np.hstack(panels)])


def write_curve_png(path: str | Path, report: dict[str, Any]) -> None:
    ok, data = cv2.imencode(".png", curve_figure(report))
    if not ok:
        raise QrkitError(f"{path}: could not encode the curve plot")
    write_atomically(Path(path), data.tobytes())


def _legend(names: list[str], report: dict[str, Any]) -> np.ndarray:
    image = np.full((34, 2 * _W, 3), 255, np.uint8)
    x = 12
    for i, name in enumerate(names):
        label = f"{name} ({len(report['finished'][name])} seeds)"
        cv2.rectangle(image, (x, 12), (x + 28, 22), PALETTE[i], -1)
        cv2.putText(image, label, (x + 36, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.5, _TEXT, 1, cv2.LINE_AA)
        x += 60 + 10 * len(label)
    return image


def _panel(curves: dict[str, list[dict]], key: str, title: str, bounds: tuple[float, float] | None,
           last_step: int) -> np.ndarray:
    image = np.full((_H, _W, 3), 255, np.uint8)
    values = [v for points in curves.values() for p in points for v in (p[key]["iqm"], *(p[key]["iqm_ci95"] or ()))
              if v is not None]
    low, high = bounds if bounds is not None else (min(values, default=0.0), max(values, default=1.0))
    if high <= low:
        low, high = low - 0.5, high + 0.5

    def px(step: float, value: float) -> tuple[int, int]:
        u = _LEFT + step / last_step * (_W - _LEFT - _RIGHT)
        v = _TOP + (high - value) / (high - low) * (_H - _TOP - _BOTTOM)
        return int(round(u)), int(round(v))

    for fraction in np.linspace(0, 1, 5):  # horizontal grid and value labels
        value = low + fraction * (high - low)
        cv2.line(image, px(0, value), px(last_step, value), _GRID, 1)
        label = f"{value:.0%}" if key == "success_rate" else f"{value:.1f}"
        cv2.putText(image, label, (6, px(0, value)[1] + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, _TEXT, 1, cv2.LINE_AA)
    for fraction in np.linspace(0, 1, 5):  # step labels
        step = fraction * last_step
        u = px(step, low)[0]
        label = f"{step / 1000:.0f}k" if last_step >= 10_000 else f"{step:.0f}"
        cv2.putText(image, label, (u - 10, _H - _BOTTOM + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.4, _TEXT,
                    1, cv2.LINE_AA)
    cv2.putText(image, "training steps", (_W // 2 - 50, _H - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45, _TEXT, 1, cv2.LINE_AA)
    cv2.putText(image, title, (_LEFT, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, _TEXT, 1, cv2.LINE_AA)
    cv2.rectangle(image, px(0, high), px(last_step, low), _TEXT, 1)
    for i, points in enumerate(curves.values()):
        banded = [p for p in points if p[key]["iqm_ci95"] is not None]
        if len(banded) >= 2:  # the band: the interval's upper edge out, its lower edge back
            outline = [px(p["step"], p[key]["iqm_ci95"][1]) for p in banded]
            outline += [px(p["step"], p[key]["iqm_ci95"][0]) for p in reversed(banded)]
            band = image.copy()
            cv2.fillPoly(band, [np.array(outline, np.int32)], PALETTE[i], cv2.LINE_AA)
            image = cv2.addWeighted(band, 0.2, image, 0.8, 0)
        line = [px(p["step"], p[key]["iqm"]) for p in points if p[key]["iqm"] is not None]
        if line:
            cv2.polylines(image, [np.array(line, np.int32).reshape(-1, 1, 2)], False, PALETTE[i], 2, cv2.LINE_AA)
            for point in line:
                cv2.circle(image, point, 3, PALETTE[i], -1, cv2.LINE_AA)
    return image
