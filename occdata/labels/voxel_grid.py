"""The voxel grid of a label set, CONVENTIONS.md 'Voxel occupancy'."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_WHOLE_TOLERANCE = 1e-6  # relative: (max - min) / size may miss an integer by float rounding only


def _vec3(value, name: str) -> tuple[float, float, float]:
    a = np.asarray(value, dtype=np.float64).reshape(-1)
    if a.size == 1:
        a = np.repeat(a, 3)
    if a.shape != (3,):
        raise ValueError(f"{name} must have 3 values (x, y, z), got {np.asarray(value).tolist()!r}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass(frozen=True)
class VoxelGrid:
    """An axis-aligned grid in the sample frame.

    Parameters
    ----------
    range_min, range_max : 3 floats, metres, (x, y, z).
    voxel_size : 3 floats (or one for all axes), metres, positive; each range must be a whole number of
        voxels.

    The array of the grid is indexed [ix, iy, iz], shape (X, Y, Z) = round((max - min) / size); point p lies
    in voxel floor((p - range_min) / voxel_size).
    """

    range_min: tuple[float, float, float]
    range_max: tuple[float, float, float]
    voxel_size: tuple[float, float, float]

    def __post_init__(self):
        lo = _vec3(self.range_min, "range_min")
        hi = _vec3(self.range_max, "range_max")
        vs = _vec3(self.voxel_size, "voxel_size")
        object.__setattr__(self, "range_min", lo)
        object.__setattr__(self, "range_max", hi)
        object.__setattr__(self, "voxel_size", vs)
        for axis, a, b, s in zip("xyz", lo, hi, vs, strict=True):
            if s <= 0:
                raise ValueError(f"voxel_size must be positive, got {s} on the {axis} axis")
            if b <= a:
                raise ValueError(f"range_max must exceed range_min, got {a} .. {b} on the {axis} axis")
            n = (b - a) / s
            if round(n) < 1:
                raise ValueError(f"the {axis} range {a} .. {b} is smaller than one {s} m voxel")
            if abs(n - round(n)) > _WHOLE_TOLERANCE * max(1.0, n):
                raise ValueError(f"the {axis} range {a} .. {b} is not a whole number of {s} m voxels ({n:.6g} voxels)")

    @property
    def shape(self) -> tuple[int, int, int]:
        """(X, Y, Z) voxel counts."""
        return tuple(
            int(round((b - a) / s)) for a, b, s in zip(self.range_min, self.range_max, self.voxel_size, strict=True)
        )

    @property
    def origin(self) -> np.ndarray:
        """(3,) float64 range_min."""
        return np.asarray(self.range_min, dtype=np.float64)

    @property
    def size(self) -> np.ndarray:
        """(3,) float64 voxel size."""
        return np.asarray(self.voxel_size, dtype=np.float64)

    @property
    def upper(self) -> np.ndarray:
        """(3,) float64 far corner ``range_min + shape * voxel_size`` (equal to range_max up to rounding)."""
        return self.origin + np.asarray(self.shape) * self.size

    def voxel_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Voxel index (N, 3) int64 of each point and a (N,) mask of those inside the grid."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        with np.errstate(invalid="ignore"):
            f = np.floor((p - self.origin) / self.size)
        inside = np.all(np.isfinite(f), axis=1) & np.all((f >= 0) & (f < np.asarray(self.shape)), axis=1)
        idx = np.where(inside[:, None], f, 0).astype(np.int64)
        return idx, inside

    def centers(self) -> np.ndarray:
        """(X, Y, Z, 3) float64 voxel centres, metres."""
        axes = [self.origin[i] + (np.arange(n) + 0.5) * self.size[i] for i, n in enumerate(self.shape)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)

    def is_y_symmetric(self) -> bool:
        """True if the y range is symmetric about 0, so a flip is the reversal of the Y axis."""
        return abs(self.range_min[1] + self.range_max[1]) <= 1e-9 * max(1.0, abs(self.range_max[1]))

    def to_dict(self) -> dict:
        return {
            "range_min": list(self.range_min),
            "range_max": list(self.range_max),
            "voxel_size": list(self.voxel_size),
        }


KITTI_GRID = VoxelGrid((2.0, -30.08, -3.0), (46.8, 30.08, 1.0), (0.16, 0.16, 0.16))
"""The paper's KITTI grid, 280 x 376 x 25 voxels of 0.16 m."""

WAYMO_GRID = VoxelGrid((2.0, -25.6, -2.0), (59.6, 25.6, 2.0), (0.16, 0.16, 0.16))
"""The paper's Waymo grid, 360 x 320 x 25 voxels of 0.16 m."""

NUSCENES_GRID = VoxelGrid((2.0, -25.6, -1.0), (53.2, 25.6, 3.0), (0.16, 0.16, 0.16))
"""occdata's nuScenes grid (the paper has none), 320 x 320 x 25 voxels of 0.16 m in each camera sample's frame:
51.2 m of depth from 2 m covers the detection benchmark's class ranges (50 m for vehicles, 40 for pedestrians and
cycles, 30 for barriers and cones); +-25.6 m across as the paper's Waymo grid; 4 m of height from 1 m below the
ego origin, which nuScenes puts on the ground under the rear axle (the paper's grids: 4 m, 25 voxels)."""


def mirrored_occupancy(occupancy: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``occupancy[:, ::-1, :]`` as a C-contiguous copy: voxel iy moved to Y - 1 - iy (a flipped sample's grid).

    Parameters
    ----------
    occupancy : (X, Y, Z) array of 1-byte items (the int8 occupancy).
    out : (X, Y, Z) C-contiguous array of the same dtype to write into (default: a new one).

    Two ``cv2.flip`` passes: the (X Y, Z) rows reversed (X and Y reversed), then the X slabs reversed back in
    place. The same bytes as numpy's strided copy, which moves the grid one Z row at a time
    (benchmarks/README.md).
    """
    occupancy = np.asarray(occupancy)
    if occupancy.ndim != 3 or occupancy.itemsize != 1:
        raise ValueError(f"occupancy must be an (X, Y, Z) grid of bytes, got {occupancy.dtype} {occupancy.shape}")
    if out is None:
        out = np.empty(occupancy.shape, dtype=occupancy.dtype)
    elif out.shape != occupancy.shape or out.dtype != occupancy.dtype or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous {occupancy.dtype} {occupancy.shape} array")
    nx, ny, nz = occupancy.shape
    if occupancy.size == 0:
        return out
    import cv2  # here: the label configuration, which the store reads, must not load OpenCV

    rows = np.ascontiguousarray(occupancy).view(np.uint8).reshape(nx * ny, nz)
    cv2.flip(rows, 0, dst=out.view(np.uint8).reshape(nx * ny, nz))
    slabs = out.view(np.uint8).reshape(nx, ny * nz)
    cv2.flip(slabs, 0, dst=slabs)  # in place (OpenCV swaps the rows pairwise): no grid-sized scratch
    return out
