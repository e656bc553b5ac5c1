"""Precision-recall curves as pictures: one panel, a curve per difficulty, with axes and a legend.

Pure function: arrays in, an RGB uint8 (H, W, 3) image out (writing is :func:`occdata.viz.text.write_png`).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from occdata.viz.colours import BACKGROUND_RGB, TEXT_RGB
from occdata.viz.text import SMALL, put_text, text_width

CURVE_RGB = ((90, 200, 120), (250, 190, 60), (240, 90, 80))
"""Easy, moderate, hard (or the first three curves of any set)."""
_GRID_RGB = (60, 60, 70)
_MARGIN = (56, 22, 46, 30)  # left, right, bottom, top, px


def pr_curve_figure(
    recall: np.ndarray,
    precision: np.ndarray,
    labels: Sequence[str],
    title: str,
    size: tuple[int, int] = (420, 560),
) -> np.ndarray:
    """A precision-recall panel.

    Parameters
    ----------
    recall, precision : (C, N) float in [0, 1]: C curves of N points each (NaN points are left out).
    labels : C legend texts, e.g. "moderate: AP_R40 71.2".
    title : the panel's title.
    size : (H, W) px.

    Returns
    -------
    (H, W, 3) uint8 RGB.
    """
    h, w = size
    left, right, bottom, top = _MARGIN
    out = np.empty((h, w, 3), np.uint8)
    out[:] = BACKGROUND_RGB
    x0, x1, y0, y1 = left, w - right, h - bottom, top

    def px(r: np.ndarray, p: np.ndarray) -> np.ndarray:
        return np.stack([x0 + r * (x1 - x0), y0 - p * (y0 - y1)], axis=-1)

    for v in np.linspace(0, 1, 6):
        (gx, gy) = px(np.array(v), np.array(v))
        cv2.line(out, (int(round(gx)), y0), (int(round(gx)), y1), _GRID_RGB, 1)
        cv2.line(out, (x0, int(round(gy))), (x1, int(round(gy))), _GRID_RGB, 1)
        put_text(out, f"{v:.1f}", (int(gx) - 9, y0 + 16), TEXT_RGB, SMALL)
        put_text(out, f"{v:.1f}", (x0 - 30, int(gy) + 4), TEXT_RGB, SMALL)
    cv2.rectangle(out, (x0, y1), (x1, y0), TEXT_RGB, 1)
    put_text(out, "recall", ((x0 + x1) // 2 - text_width("recall", SMALL) // 2, h - 8), TEXT_RGB, SMALL)
    put_text(out, "precision", (4, y1 - 8), TEXT_RGB, SMALL)
    put_text(out, title, (x0, 16), TEXT_RGB, 0.5)
    recall = np.atleast_2d(np.asarray(recall, dtype=np.float64))
    precision = np.atleast_2d(np.asarray(precision, dtype=np.float64))
    for c in range(len(recall)):
        colour = CURVE_RGB[c % len(CURVE_RGB)]
        ok = np.isfinite(recall[c]) & np.isfinite(precision[c])
        pts = px(np.clip(recall[c][ok], 0, 1), np.clip(precision[c][ok], 0, 1))
        if len(pts) > 1:
            cv2.polylines(out, [np.round(pts).astype(np.int32)], False, colour, 2, cv2.LINE_AA)
        elif len(pts) == 1:
            cv2.circle(out, tuple(int(v) for v in np.round(pts[0])), 3, colour, -1, cv2.LINE_AA)
        ly = y1 + 18 + 18 * c
        cv2.line(out, (x1 - 200, ly - 4), (x1 - 180, ly - 4), colour, 2, cv2.LINE_AA)
        put_text(out, labels[c] if c < len(labels) else "", (x1 - 174, ly), TEXT_RGB, SMALL)
    return out
