"""Precision-recall curves as pictures: one panel, a curve per difficulty, with axes and a legend.

Beside each measured curve, optionally, the precision sampled where the AP samples it (KITTI: the 40 values
AP_R40 averages, at recall i/40), drawn as steps with a marker per sample: the area under the steps is the AP,
so that the picture agrees with the number even where few ground-truth boxes leave most samples at 0.

Pure function: arrays in, an RGB uint8 (H, W, 3) image out (writing is :func:`occdata.viz.text.write_png`).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from occdata.viz.colours import BACKGROUND_RGB, TEXT_RGB
from occdata.viz.text import SMALL, put_text, text_width

CURVE_RGB = ((90, 200, 120), (250, 190, 60), (240, 90, 80), (110, 160, 250))
"""Easy, moderate, hard (or the first curves of any set: nuScenes' four distance thresholds)."""
_GRID_RGB = (60, 60, 70)
_MARGIN = (56, 22, 46, 30)  # left, right, bottom, top, px
_LEGEND_LINE = 18  # px a legend line takes, under the axis
_INSET = 8  # px between the frame and recall 1 / precision 1, so that a curve along either stays in sight


def pr_curve_figure(
    recall: np.ndarray,
    precision: np.ndarray,
    labels: Sequence[str],
    title: str,
    size: tuple[int, int] = (420, 560),
    sample_recall: np.ndarray | None = None,
    sample_precision: np.ndarray | None = None,
) -> np.ndarray:
    """A precision-recall panel.

    Parameters
    ----------
    recall, precision : (C, N) float in [0, 1]: C curves of N points each (NaN points are left out), drawn as
        lines (a dot where all points fall in one pixel).
    labels : C legend texts, e.g. "moderate: AP_R40 71.2".
    title : the panel's title.
    size : (H, W) px.
    sample_recall : optional (S,) increasing recall positions in [0, 1] where the AP samples precision (KITTI
        AP_R40: i/40, i = 1..40).
    sample_precision : (C, S) the sampled precision of each curve, with ``sample_recall``: drawn as a step over
        (previous position, position] and a dot at each sample.

    Returns
    -------
    (H, W, 3) uint8 RGB.
    """
    h, w = size
    left, right, bottom, top = _MARGIN
    out = np.empty((h, w, 3), np.uint8)
    out[:] = BACKGROUND_RGB
    n_curves = len(np.atleast_2d(recall))
    bottom += _LEGEND_LINE * n_curves + 8  # the legend sits under the axis: it hides no curve
    x0, x1, y0, y1 = left, w - right, h - bottom, top

    def px(r: np.ndarray, p: np.ndarray) -> np.ndarray:
        return np.stack([x0 + r * (x1 - _INSET - x0), y0 - p * (y0 - y1 - _INSET)], axis=-1)

    for v in np.linspace(0, 1, 6):
        (gx, gy) = px(np.array(v), np.array(v))
        cv2.line(out, (int(round(gx)), y0), (int(round(gx)), y1), _GRID_RGB, 1)
        cv2.line(out, (x0, int(round(gy))), (x1, int(round(gy))), _GRID_RGB, 1)
        put_text(out, f"{v:.1f}", (int(gx) - 9, y0 + 16), TEXT_RGB, SMALL)
        put_text(out, f"{v:.1f}", (x0 - 30, int(gy) + 4), TEXT_RGB, SMALL)
    cv2.rectangle(out, (x0, y1), (x1, y0), TEXT_RGB, 1)
    put_text(out, "recall", ((x0 + x1) // 2 - text_width("recall", SMALL) // 2, y0 + 32), TEXT_RGB, SMALL)
    put_text(out, "precision", (4, y1 - 8), TEXT_RGB, SMALL)
    put_text(out, title, (x0, 16), TEXT_RGB, 0.5)
    recall = np.atleast_2d(np.asarray(recall, dtype=np.float64))
    precision = np.atleast_2d(np.asarray(precision, dtype=np.float64))
    samples = None
    if sample_recall is not None or sample_precision is not None:
        if sample_recall is None or sample_precision is None:
            raise ValueError("sample_recall and sample_precision are given together")
        sr = np.asarray(sample_recall, dtype=np.float64).reshape(-1)
        sp = np.atleast_2d(np.asarray(sample_precision, dtype=np.float64))
        if sp.shape != (len(recall), len(sr)):
            raise ValueError(f"sample_precision must be ({len(recall)}, {len(sr)}), got {sp.shape}")
        samples = (np.clip(sr, 0, 1), np.clip(sp, 0, 1))
    for c in range(len(recall)):
        colour = CURVE_RGB[c % len(CURVE_RGB)]
        ok = np.isfinite(recall[c]) & np.isfinite(precision[c])
        pts = px(np.clip(recall[c][ok], 0, 1), np.clip(precision[c][ok], 0, 1))
        if len(pts) > 1 and np.ptp(pts, axis=0).max() >= 1:
            cv2.polylines(out, [np.round(pts).astype(np.int32)], False, colour, 2, cv2.LINE_AA)
        elif len(pts):  # one point, or all in one pixel (equal scores: every threshold the same)
            cv2.circle(out, tuple(int(v) for v in np.round(pts[0])), 3, colour, -1, cv2.LINE_AA)
        if samples is not None:
            _draw_samples(out, px, samples[0], samples[1][c], colour)
    for c in range(len(recall)):
        ly = y0 + _MARGIN[2] + 8 + _LEGEND_LINE * c
        cv2.line(out, (x0, ly - 4), (x0 + 20, ly - 4), CURVE_RGB[c % len(CURVE_RGB)], 2, cv2.LINE_AA)
        put_text(out, labels[c] if c < len(labels) else "", (x0 + 26, ly), TEXT_RGB, SMALL)
    return out


def _draw_samples(out: np.ndarray, px, positions: np.ndarray, values: np.ndarray, colour) -> None:
    """Steps of the sampled precision (each sample over (previous position, its position]) and a dot each."""
    ok = np.isfinite(values)
    left = np.concatenate([[0.0], positions[:-1]])
    steps = []
    for r0, r1, v in zip(left[ok], positions[ok], values[ok], strict=True):
        steps.extend([(r0, v), (r1, v)])
    if steps:
        r, p = np.asarray(steps).T
        cv2.polylines(out, [np.round(px(r, p)).astype(np.int32)], False, colour, 1, cv2.LINE_AA)
    for x, y in np.round(px(positions[ok], values[ok])).astype(int):
        cv2.circle(out, (int(x), int(y)), 2, colour, -1, cv2.LINE_AA)
