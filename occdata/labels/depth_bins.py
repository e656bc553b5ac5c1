"""Depth discretisation (CaDDN's UD, LID and SID), CONVENTIONS.md 'Depth bins'."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MODES = ("UD", "LID", "SID")


@dataclass(frozen=True)
class DepthBins:
    """``num_bins`` depth bins over ``[depth_min, depth_max)`` metres.

    Parameters
    ----------
    mode : "UD" (uniform), "LID" (linear-increasing, the paper's default) or "SID" (spacing-increasing, log).
    num_bins : D, a positive integer.
    depth_min, depth_max : metres, 0 <= depth_min < depth_max (SID needs depth_min > -1).
    """

    mode: str = "LID"
    num_bins: int = 80
    depth_min: float = 2.0
    depth_max: float = 46.8

    def __post_init__(self):
        mode = str(self.mode).upper()
        if mode not in MODES:
            raise ValueError(f"depth-bin mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        object.__setattr__(self, "mode", mode)
        if isinstance(self.num_bins, bool) or int(self.num_bins) != self.num_bins or self.num_bins < 1:
            raise ValueError(f"num_bins must be a positive integer, got {self.num_bins!r}")
        object.__setattr__(self, "num_bins", int(self.num_bins))
        lo, hi = float(self.depth_min), float(self.depth_max)
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"depth_min and depth_max must be finite, got {lo}, {hi}")
        if lo >= hi:
            raise ValueError(f"depth_min must be smaller than depth_max, got depth_min={lo} >= depth_max={hi}")
        if lo < 0:
            raise ValueError(f"depth_min must not be negative, got {lo}")
        object.__setattr__(self, "depth_min", lo)
        object.__setattr__(self, "depth_max", hi)

    def continuous_index(self, depth: np.ndarray) -> np.ndarray:
        """The real-valued bin coordinate of each depth (float64), before floor()."""
        d = np.asarray(depth, dtype=np.float64)
        lo, hi, n = self.depth_min, self.depth_max, self.num_bins
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            if self.mode == "UD":
                return (d - lo) / ((hi - lo) / n)
            if self.mode == "LID":
                bin_size = 2.0 * (hi - lo) / (n * (1 + n))
                return -0.5 + 0.5 * np.sqrt(1.0 + 8.0 * (d - lo) / bin_size)
            from occdata.geometry.fixed_order import log1p  # here: importing the store must not load numba

            return n * (log1p(d) - math.log1p(lo)) / (math.log1p(hi) - math.log1p(lo))

    def index(self, depth: np.ndarray) -> np.ndarray:
        """Bin index of each depth, int64 with the input's shape; -1 outside [depth_min, depth_max) or
        non-finite."""
        d = np.asarray(depth, dtype=np.float64)
        c = np.floor(self.continuous_index(d))
        # The range test is explicit, so that [depth_min, depth_max) holds to the last ulp; the clip only
        # absorbs the formula's rounding at the two ends (it never moves an interior depth).
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(d) & (d >= self.depth_min) & (d < self.depth_max)
        return np.where(valid, np.clip(np.nan_to_num(c), 0, self.num_bins - 1), -1).astype(np.int64)

    def edges(self) -> np.ndarray:
        """(D + 1,) bin edges in metres: bin k covers [edges[k], edges[k+1])."""
        k = np.arange(self.num_bins + 1, dtype=np.float64)
        lo, hi, n = self.depth_min, self.depth_max, self.num_bins
        if self.mode == "UD":
            e = lo + k * (hi - lo) / n
        elif self.mode == "LID":
            bin_size = 2.0 * (hi - lo) / (n * (1 + n))
            e = lo + bin_size * k * (k + 1) / 2
        else:
            from occdata.geometry.fixed_order import expm1  # here: importing the store must not load numba

            e = expm1(math.log1p(lo) + k * (math.log1p(hi) - math.log1p(lo)) / n)
        e[0], e[-1] = lo, hi  # exact ends, whatever the rounding of the formula
        # The bins are defined by index(), not by this formula: move each interior edge by ulps until it is
        # the smallest depth whose index is k, so that index(edges()[k]) == k exactly.
        inner = e[1:-1]
        k = np.arange(1, n, dtype=np.int64)
        for _ in range(64):
            low = np.floor(self.continuous_index(inner)) < k
            if not low.any():
                break
            inner = np.where(low, np.nextafter(inner, np.inf), inner)
        for _ in range(64):
            prev = np.nextafter(inner, -np.inf)
            high = np.floor(self.continuous_index(prev)) >= k
            if not high.any():
                break
            inner = np.where(high, prev, inner)
        e[1:-1] = inner
        return e

    def centers(self) -> np.ndarray:
        """(D,) bin centres in metres (midpoints of the edges)."""
        e = self.edges()
        return (e[:-1] + e[1:]) / 2

    def to_dict(self) -> dict:
        return {
            "mode": self.mode,
            "num_bins": self.num_bins,
            "depth_min": self.depth_min,
            "depth_max": self.depth_max,
        }
