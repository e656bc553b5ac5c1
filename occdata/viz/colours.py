"""The pictures' colours: one table by class name, the voxel states, the depth bins.

Every picture of the project (``occdata show``, ``occdata demo``, :func:`occdata.viz.draw`) takes its class
colours from :data:`CLASS_COLOURS`, so a class looks the same in the image, in the bird's-eye view and in the
legend, whichever dataset it comes from. All colours are RGB tuples of ints in 0..255.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from functools import lru_cache

import cv2
import numpy as np

RGB = tuple[int, int, int]

CLASS_COLOURS: dict[str, RGB] = {
    # vehicles: warm colours; the two datasets' names of the same thing share one
    "Car": (255, 72, 72),
    "Vehicle": (255, 72, 72),
    "Van": (255, 150, 30),
    "Truck": (200, 110, 255),
    "Tram": (255, 90, 205),
    # people: cool colours
    "Pedestrian": (50, 160, 255),
    "Person_sitting": (0, 225, 235),
    "Cyclist": (255, 225, 0),
    # the rest
    "Misc": (215, 175, 130),
    "Sign": (120, 255, 110),
}
"""Colour of each class, by the dataset's own class name (KITTI and Waymo)."""

DONTCARE_RGB: RGB = (150, 150, 150)
"""DontCare / ignore regions (2D only): grey."""

# Unlisted classes get one of these, chosen by a hash of the name (stable across runs and processes).
_FALLBACK = ((140, 255, 200), (255, 160, 160), (160, 190, 255), (230, 255, 120), (255, 200, 140), (200, 160, 200))

OCCUPIED_RGB: RGB = (245, 245, 245)
FREE_RGB: RGB = (44, 128, 76)
UNKNOWN_RGB: RGB = (46, 48, 66)
"""Bird's-eye view of the voxel states: occupied white, free green, unknown slate (distinct from the
background, so the grid's extent is visible)."""

BACKGROUND_RGB: RGB = (18, 18, 22)
"""Canvas outside any data (margins, caption bars, the area around the grid)."""

TEXT_RGB: RGB = (235, 235, 235)
MUTED_RGB: RGB = (150, 150, 160)
EGO_RGB: RGB = (255, 255, 255)
CAMERA_FOV_RGB: RGB = (230, 230, 150)


def class_colour(name: str) -> RGB:
    """The colour of a class name: :data:`CLASS_COLOURS`, or a stable fallback for unlisted names."""
    name = str(name)
    if name in CLASS_COLOURS:
        return CLASS_COLOURS[name]
    if name == "DontCare":
        return DONTCARE_RGB
    return _FALLBACK[zlib.crc32(name.encode()) % len(_FALLBACK)]


def class_names(classes: Sequence[str] | None, labels: np.ndarray) -> list[str]:
    """The names that class indices refer to: ``classes`` itself, or "class k" when no names are known."""
    if classes is not None:
        return [str(c) for c in classes]
    top = int(np.max(labels)) + 1 if len(labels) else 0
    return [f"class {k}" for k in range(top)]


def label_colours(labels: np.ndarray, classes: Sequence[str]) -> list[RGB]:
    """(M,) class indices into ``classes`` -> their colours (an index outside the tuple: the fallback)."""
    out = []
    for k in np.asarray(labels, dtype=np.int64).reshape(-1):
        out.append(class_colour(classes[k]) if 0 <= k < len(classes) else class_colour(f"class {k}"))
    return out


@lru_cache(maxsize=16)
def depth_bin_colours(num_bins: int) -> np.ndarray:
    """(D, 3) uint8 RGB colour of each depth bin: turbo, near (bin 0) red to far (bin D - 1) blue."""
    n = max(1, int(num_bins))
    ramp = np.round(255 - np.arange(n) * 255 / max(1, n - 1)).astype(np.uint8)
    rgb = cv2.applyColorMap(ramp.reshape(-1, 1), cv2.COLORMAP_TURBO)[:, 0, ::-1]
    rgb = np.ascontiguousarray(rgb)
    rgb.setflags(write=False)
    return rgb


def text_colour_on(rgb: RGB) -> RGB:
    """Black or white, whichever reads better on ``rgb``."""
    luminance = 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2]
    return (0, 0, 0) if luminance > 140 else (255, 255, 255)
