"""Text on pictures: captions with legends, and putting panels together (stacks, grids), and PNG files.

Pure functions on RGB uint8 (H, W, 3) arrays; the text is OpenCV's Hershey font, anti-aliased.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from occdata.viz.colours import BACKGROUND_RGB, DONTCARE_RGB, RGB, TEXT_RGB

FONT = cv2.FONT_HERSHEY_SIMPLEX
SCALE = 0.5
SMALL = 0.42
LINE_HEIGHT = 20  # px a caption line takes at SCALE
PAD = 6  # px around a caption's text

SYMBOLS = ("square", "outline", "line", "dashline", "bracket", "dashed", "hatch")


@dataclass(frozen=True)
class Key:
    """One legend entry: a small symbol in a colour, then its text.

    symbol : one of ``SYMBOLS``: "square" filled, "outline" a rectangle's outline, "line" a solid line,
        "dashline" a dashed line, "bracket" corner brackets, "dashed" a dashed grey box, "hatch" a hatched
        square.
    """

    symbol: str
    colour: RGB
    text: str


def text_width(text: str, scale: float = SCALE) -> int:
    """Width in px of ``text`` in the pictures' font."""
    return cv2.getTextSize(text, FONT, scale, 1)[0][0]


def put_text(image: np.ndarray, text: str, org: tuple[int, int], colour: RGB = TEXT_RGB, scale: float = SCALE) -> None:
    """Write ``text`` in place with its baseline's left end at ``org`` (x, y) px."""
    cv2.putText(image, text, (int(org[0]), int(org[1])), FONT, scale, colour, 1, cv2.LINE_AA)


def dashed_line(image: np.ndarray, p, q, colour: RGB, thickness: int = 1, dash: int = 6, gap: int = 4) -> None:
    """A dashed straight line from p to q (x, y px), in place."""
    p, q = np.asarray(p, np.float64), np.asarray(q, np.float64)
    length = float(np.hypot(*(q - p)))
    if length < 1e-9:
        return
    step = (q - p) / length
    t = 0.0
    while t < length:
        a = p + step * t
        b = p + step * min(t + dash, length)
        cv2.line(image, _pt(a), _pt(b), colour, thickness, cv2.LINE_AA)
        t += dash + gap


def dashed_rectangle(image: np.ndarray, p1, p2, colour: RGB, thickness: int = 1) -> None:
    """A dashed axis-aligned rectangle with corners p1, p2 (x, y px), in place."""
    (x1, y1), (x2, y2) = p1, p2
    for a, b in (((x1, y1), (x2, y1)), ((x2, y1), (x2, y2)), ((x2, y2), (x1, y2)), ((x1, y2), (x1, y1))):
        dashed_line(image, a, b, colour, thickness)


def hatch(image: np.ndarray, mask: np.ndarray, colour: RGB, spacing: int = 9, alpha: float = 0.8) -> None:
    """Diagonal hatching over the pixels of ``mask`` (H, W) bool, in place: lines at 45 degrees."""
    if not mask.any():
        return
    r, c = np.nonzero(mask)
    on = ((r + c) % spacing) < 2  # 2 px wide lines
    blend = image[r[on], c[on]].astype(np.float32) * (1 - alpha) + np.asarray(colour, np.float32) * alpha
    image[r[on], c[on]] = blend.astype(np.uint8)


def corner_brackets(image: np.ndarray, box, colour: RGB, thickness: int = 2) -> None:
    """A 2D box (x1, y1, x2, y2) px drawn as its four corners (L-shaped marks), in place."""
    x1, y1, x2, y2 = (float(v) for v in box)
    arm = max(4.0, min(20.0, 0.25 * (x2 - x1), 0.25 * (y2 - y1)))
    for cx, cy, sx, sy in ((x1, y1, 1, 1), (x2, y1, -1, 1), (x2, y2, -1, -1), (x1, y2, 1, -1)):
        corner = (cx, cy)
        cv2.line(image, _pt(corner), _pt((cx + sx * arm, cy)), colour, thickness, cv2.LINE_AA)
        cv2.line(image, _pt(corner), _pt((cx, cy + sy * arm)), colour, thickness, cv2.LINE_AA)


def _pt(p) -> tuple[int, int]:
    return (int(round(float(p[0]))), int(round(float(p[1]))))


def _draw_symbol(bar: np.ndarray, key: Key, x: int, baseline: int) -> None:
    """The legend symbol of ``key`` in a 16 x 12 px box whose lower left is (x, baseline)."""
    x0, y0, x1, y1 = x, baseline - 11, x + 16, baseline + 1
    if key.symbol == "square":
        cv2.rectangle(bar, (x0, y0), (x1, y1), key.colour, -1)
    elif key.symbol == "outline":
        cv2.rectangle(bar, (x0, y0), (x1, y1), key.colour, 2)
    elif key.symbol == "line":
        cv2.line(bar, (x0, (y0 + y1) // 2), (x1, (y0 + y1) // 2), key.colour, 2, cv2.LINE_AA)
    elif key.symbol == "dashline":
        dashed_line(bar, (x0, (y0 + y1) // 2), (x1, (y0 + y1) // 2), key.colour, 1, dash=5, gap=3)
    elif key.symbol == "bracket":
        corner_brackets(bar, (x0, y0, x1, y1), key.colour, 2)
    elif key.symbol == "dashed":
        sub = bar[y0 : y1 + 1, x0 : x1 + 1]
        sub[:] = (sub * 0.5 + np.asarray(DONTCARE_RGB) * 0.5).astype(np.uint8)
        dashed_rectangle(bar, (x0, y0), (x1, y1), key.colour, 1)
    elif key.symbol == "hatch":
        box = np.zeros(bar.shape[:2], bool)
        box[y0 : y1 + 1, x0 : x1 + 1] = True
        hatch(bar, box, key.colour, spacing=5, alpha=1.0)
    else:
        raise ValueError(f"unknown legend symbol {key.symbol!r}; choose from {', '.join(SYMBOLS)}")


def _wrap(text: str, width: int) -> list[str]:
    lines, line = [], ""
    for word in text.split(" "):
        trial = f"{line} {word}".strip()
        if line and text_width(trial) > width:
            lines.append(line)
            line = word
        else:
            line = trial
    lines.append(line)
    return lines


def caption(image: np.ndarray, text: str, legend: Sequence[Key] = ()) -> np.ndarray:
    """The image with a caption bar on top: ``text`` wrapped to the width, then the legend's entries.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB.
    text : the caption; wraps onto as many lines as the width needs.
    legend : entries laid out left to right after the text, wrapping likewise.

    Returns
    -------
    (H + bar height, W, 3) uint8 RGB.
    """
    width = image.shape[1] - 2 * PAD
    lines = _wrap(text, width) if text else []
    # legend rows: each entry is symbol (16 px) + 5 px + text, entries 16 px apart
    rows: list[list[tuple[Key, int]]] = [[]] if legend else []
    x = PAD
    for key in legend:
        w = 21 + text_width(key.text)
        if rows[-1] and x + w > PAD + width:
            rows.append([])
            x = PAD
        rows[-1].append((key, x))
        x += w + 16
    bar = np.empty((PAD + LINE_HEIGHT * (len(lines) + len(rows)) + 2, image.shape[1], 3), np.uint8)
    bar[:] = BACKGROUND_RGB
    baseline = PAD + 13
    for line in lines:
        put_text(bar, line, (PAD, baseline))
        baseline += LINE_HEIGHT
    for row in rows:
        for key, x in row:
            _draw_symbol(bar, key, x, baseline)
            put_text(bar, key.text, (x + 21, baseline))
        baseline += LINE_HEIGHT
    return np.concatenate([bar, image], axis=0)


def stack_vertical(images: Sequence[np.ndarray], gap: int = 0) -> np.ndarray:
    """RGB images top to bottom, narrower ones padded on the right with the background, ``gap`` px apart."""
    w = max(im.shape[1] for im in images)
    parts = []
    for k, im in enumerate(images):
        if k and gap:
            parts.append(np.full((gap, w, 3), BACKGROUND_RGB, np.uint8))
        pad = np.empty((im.shape[0], w - im.shape[1], 3), np.uint8)
        pad[:] = BACKGROUND_RGB
        parts.append(np.concatenate([im, pad], axis=1))
    return np.concatenate(parts, axis=0)


def grid(images: Sequence[np.ndarray], columns: int, gap: int = 12) -> np.ndarray:
    """RGB images in rows of ``columns``, left to right then top to bottom, ``gap`` px apart."""
    if not images:
        raise ValueError("no images to lay out")
    columns = max(1, min(int(columns), len(images)))
    h = max(im.shape[0] for im in images)
    w = max(im.shape[1] for im in images)
    rows, cols = -(-len(images) // columns), columns
    out = np.empty((rows * h + (rows - 1) * gap, cols * w + (cols - 1) * gap, 3), np.uint8)
    out[:] = (60, 60, 66)  # the gutters, lighter than a figure's background so figures stand apart
    for k, im in enumerate(images):
        r, c = divmod(k, columns)
        y, x = r * (h + gap), c * (w + gap)
        out[y : y + h, x : x + w] = BACKGROUND_RGB
        out[y : y + im.shape[0], x : x + im.shape[1]] = im
    for k in range(len(images), rows * cols):  # empty cells of the last row
        r, c = divmod(k, columns)
        out[r * (h + gap) : r * (h + gap) + h, c * (w + gap) : c * (w + gap) + w] = BACKGROUND_RGB
    return out


def write_png(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write an RGB uint8 (H, W, 3) image as a PNG file."""
    if not cv2.imwrite(os.fspath(path), np.ascontiguousarray(np.asarray(image)[..., ::-1])):
        raise OSError(f"could not write {os.fspath(path)}")
