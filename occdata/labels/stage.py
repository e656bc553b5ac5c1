"""The label stage: every label of a sample, made once, from its final camera and points.

The one place labels are made: the converters store what it makes for the raw frame, ``occdata labels`` makes
a new label set with it, and the dataset calls it after the transforms. The transforms move the camera
(:class:`~occdata.sample.Camera`), the pose (:class:`~occdata.sample.LidarPose`) and the points; the stage
reads what they left:

- the **image labels** (depth index, frustum occupancy, valid pixels and cells) come from the points as the
  image shows them, with the sample's K, image size and source extent. A stored depth index is used only
  while the camera and the pose are still those it was made with (every value equal); otherwise it is made
  again: a warped or mirrored label map is not exact (a flip moves the cell boundaries whenever W is not a
  multiple of the stride, a resize moves them always);
- the **dense depth map**: a label set made with ``depth_dense`` stores each frame's, which the transforms
  carry like the image (:class:`~occdata.sample.DenseDepth`: a flip mirrors it, a crop or resize takes each
  pixel from the source pixel nearest to its preimage), and the stage keeps it in the valid pixels; else it is
  the completion of the final sparse map, made here;
- the **voxel grid**: the stored one while the pose is the stored pose; after a mirror (the pose is
  ``MIRROR_Y`` times the stored one) the stored grid reversed along Y where that is exact (a y-symmetric grid:
  voxel iy covers [ymin + iy s, ymin + (iy + 1) s), its mirror voxel Y - 1 - iy, and the ray origins mirror
  with the points), else made again from the mirrored points and their origins.

Pure functions of the leaves (:mod:`occdata.sample`); a label is one entry of :data:`LABELS`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from occdata.geometry.rigid import invert, mirrored_transform
from occdata.labels.config import LabelConfig
from occdata.labels.depth_completion import complete_depth
from occdata.labels.depth_index import depth_index_map, depth_map, frustum_occupancy
from occdata.labels.image_content import valid_cells, valid_pixels
from occdata.labels.packing import pack_voxel_occupancy
from occdata.labels.voxel_grid import mirrored_occupancy
from occdata.labels.voxel_labels import voxel_occupancy
from occdata.sample import Camera, DenseDepth, LidarPose, Points, StoredLabels, find_leaf, sample_camera


@dataclass
class LabelInputs:
    """What the labels of one sample are made from (the sample's leaves), and the labels made so far."""

    config: LabelConfig
    camera: Camera
    points: Points | None = None
    pose: LidarPose | None = None
    stored: StoredLabels | None = None
    recompute_voxels: bool = False
    dense: DenseDepth | None = None
    made: dict[str, np.ndarray] = field(default_factory=dict)

    def need_points(self, label: str) -> Points:
        if self.points is None:
            raise ValueError(f"{label} must be made from the sample's points, and the sample holds none")
        return self.points

    def image_points(self, label: str) -> tuple[np.ndarray, np.ndarray]:
        """(N', 3) the points as the image shows them, in the sample frame, and (4, 4) the transform to the
        image camera's frame, which the image labels' kernels apply to each point on the way."""
        return np.asarray(self.need_points(label).in_image)[:, :3], invert(self.camera.cam_to_frame)

    def label(self, name: str) -> np.ndarray:
        """Label ``name``, made once (a label may need another: the frustum needs the depth index)."""
        if name not in self.made:
            self.made[name] = LABELS[name](self)
        return self.made[name]


def ray_origins(config: LabelConfig, point_origins: np.ndarray, cam_to_frame: np.ndarray) -> np.ndarray:
    """The ray origin(s) of a label set: the points' own sensors, or the camera centre. (3,) or (N, 3)."""
    if config.ray_origin == "camera":
        return np.asarray(cam_to_frame, dtype=np.float64)[:3, 3].copy()
    return np.asarray(point_origins, dtype=np.float64)


def _pose(inputs: LabelInputs) -> np.ndarray:
    """The sample's LiDAR pose (4, 4): its LidarPose's, else the stored one (a sample that holds none)."""
    if inputs.pose is not None:
        return inputs.pose.lidar_to_frame
    return inputs.stored.lidar_to_frame


def _depth_index(inputs: LabelInputs) -> np.ndarray:
    """(ceil(H/s), ceil(W/s)) int16, CONVENTIONS 'Depth-index map'."""
    camera, stored = inputs.camera, inputs.stored
    if (
        stored is not None
        and stored.depth_index is not None
        and camera.same_as(stored.camera)
        and np.array_equal(_pose(inputs), stored.lidar_to_frame)  # the points where they were
    ):
        return stored.depth_index
    points, to_camera = inputs.image_points("depth_index")
    config = inputs.config
    return depth_index_map(
        points, camera.K, camera.image_size, config.stride, config.bins, camera.source_extent, to_camera
    )


def _depth_map(inputs: LabelInputs) -> np.ndarray:
    """(H, W) float32 metres, 0 where no point: the sparse depth map (:func:`~.depth_index.depth_map`), made
    from the points as the image shows them (a rolling-shutter image: each at its capture), never stored."""
    camera = inputs.camera
    points, to_camera = inputs.image_points("depth_map")
    return depth_map(points, camera.K, camera.image_size, camera.source_extent, to_camera)


def _depth_dense(inputs: LabelInputs) -> np.ndarray:
    """(H, W) float32 metres, 0 where none: the stored map the transforms carried, in the valid pixels; else
    IP-Basic's fast completion of the final sparse map in the valid pixels (:mod:`.depth_completion`)."""
    if inputs.dense is not None:
        valid = inputs.label("image_valid")
        if inputs.dense.size != valid.shape:
            raise ValueError(f"the dense depth map is {inputs.dense.size}, the image {valid.shape} (H, W)")
        depth = np.asarray(inputs.dense.depth, dtype=np.float32)
        return depth if valid.all() else np.where(valid, depth, np.float32(0))  # no copy when nothing is padding
    return complete_depth(inputs.label("depth_map"), inputs.label("image_valid"))


def _frustum_occupancy(inputs: LabelInputs) -> np.ndarray:
    """(D, Hf, Wf) int8, CONVENTIONS 'Depth-index map and frustum occupancy'."""
    return frustum_occupancy(inputs.label("depth_index"), inputs.config.bins.num_bins)


def _image_valid(inputs: LabelInputs) -> np.ndarray:
    """(H, W) bool: the pixels that show the source image (:mod:`occdata.labels.image_content`)."""
    return valid_pixels(inputs.camera.source_extent, inputs.camera.image_size)


def _valid_cells(inputs: LabelInputs) -> np.ndarray:
    """(Hf, Wf) bool: the feature cells holding at least one valid pixel."""
    return valid_cells(inputs.camera.source_extent, inputs.camera.image_size, inputs.config.stride)


def _stored_voxels(inputs: LabelInputs) -> tuple[np.ndarray, bool] | None:
    """(the stored grid, whether to reverse it along Y) when it gives the sample's grid exactly, else None."""
    stored, grid = inputs.stored, inputs.config.grid
    if stored is None or stored.voxel_occupancy is None:
        return None
    if stored.voxel_occupancy.shape != grid.shape:
        raise ValueError(f"the stored voxel grid is {stored.voxel_occupancy.shape}, the label set's {grid.shape}")
    pose = _pose(inputs)
    if np.array_equal(pose, stored.lidar_to_frame):
        return stored.voxel_occupancy, False
    mirrored = np.array_equal(pose, mirrored_transform(stored.lidar_to_frame))
    if mirrored and grid.is_y_symmetric() and not inputs.recompute_voxels:
        return stored.voxel_occupancy, True
    return None


def _voxel_occupancy(inputs: LabelInputs) -> np.ndarray:
    """(X, Y, Z) int8, CONVENTIONS 'Voxel occupancy': stored, mirrored or made again (module docstring)."""
    stored = _stored_voxels(inputs)
    if stored is not None:
        grid, mirrored = stored
        return mirrored_occupancy(grid) if mirrored else grid
    points = inputs.need_points("voxel_occupancy")
    if not points.complete:
        raise ValueError(
            "voxel_occupancy must be made again, but the sample's points are only those of the camera window "
            "(a Waymo or nuScenes store converted with --points camera, their default): its voxel grid was made "
            "from rays it does not hold; convert with --points grid (Waymo) or --points all to make voxel grids "
            "again (or flip y-symmetric grids without recompute_voxels)"
        )
    origins = ray_origins(inputs.config, points.point_origins, inputs.camera.cam_to_frame)
    return voxel_occupancy(np.asarray(points.xyz, dtype=np.float64)[:, :3], origins, inputs.config.grid)


def _voxel_occupancy_packed(inputs: LabelInputs) -> np.ndarray:
    """(ceil(X Y Z / 4),) uint8: the voxel grid at 2 bits a voxel (:mod:`occdata.labels.packing`); a stored grid
    is packed straight from the store's, mirrored in the same pass."""
    stored = None if "voxel_occupancy" in inputs.made else _stored_voxels(inputs)
    if stored is not None:
        return pack_voxel_occupancy(*stored)
    return pack_voxel_occupancy(inputs.label("voxel_occupancy"))


LABELS: dict[str, Callable[[LabelInputs], np.ndarray]] = {
    "depth_index": _depth_index,
    "depth_map": _depth_map,
    "depth_dense": _depth_dense,
    "frustum_occupancy": _frustum_occupancy,
    "image_valid": _image_valid,
    "valid_cells": _valid_cells,
    "voxel_occupancy": _voxel_occupancy,
    "voxel_occupancy_packed": _voxel_occupancy_packed,
}
"""Every label the stage makes, by name: a new label is one entry (a function of :class:`LabelInputs`)."""

STORED_LABELS = ("depth_index", "voxel_occupancy")
"""The labels every label set of a store keeps (the others follow from them and the camera)."""

CARRIED_LABELS = ("depth_dense",)
"""Labels a label set may store besides (``LabelConfig.depth_dense``), which the transforms carry: never made
again from the points once stored."""

_MADE_FROM = {
    "depth_index": "depth_index",
    "frustum_occupancy": "depth_index",
    "voxel_occupancy": "voxel_occupancy",
    "voxel_occupancy_packed": "voxel_occupancy",
    "depth_dense": "depth_dense",
}


POINT_LABELS = ("depth_map", "depth_dense")
"""Labels made from the sample's points whenever the label set does not store them."""


def stored_labels(config: LabelConfig) -> tuple[str, ...]:
    """The labels a label set of ``config`` stores: :data:`STORED_LABELS`, and ``depth_dense`` if it asks."""
    return STORED_LABELS + (CARRIED_LABELS if config.depth_dense else ())


def made_from(wanted: Iterable[str], stored: Iterable[str] = STORED_LABELS) -> tuple[str, ...]:
    """The labels of ``stored`` (what the label set keeps, :func:`stored_labels`) the ``wanted`` labels are made
    from while the sample's camera and pose are the stored ones (a carried label: always); the
    :data:`POINT_LABELS` not among them need the points, and the labels in neither (valid pixels and cells)
    only the camera."""
    needed = {_MADE_FROM[w] for w in wanted if w in _MADE_FROM}
    return tuple(name for name in stored if name in needed)


def make_labels(
    wanted: Iterable[str],
    config: LabelConfig,
    camera: Camera,
    points: Points | None = None,
    pose: LidarPose | None = None,
    stored: StoredLabels | None = None,
    recompute_voxels: bool = False,
    dense: DenseDepth | None = None,
) -> dict[str, np.ndarray]:
    """The labels ``wanted`` (names of :data:`LABELS`) of one sample.

    Parameters
    ----------
    wanted : label names, e.g. ``STORED_LABELS``.
    config : the label set (grid, depth bins, stride, ray origin).
    camera : the sample's final camera (after any transform).
    points : the sample's final points; needed for every label not taken from ``stored``.
    pose : the sample's final LiDAR pose (tells a mirrored sample; default: the stored pose).
    stored : the store's labels of the frame and the camera and pose they were made with, if any.
    recompute_voxels : make a mirrored voxel grid again from the points even where reversing it is exact
        (the two could differ only where a point or a ray's crossing lies within an ulp of a voxel plane,
        never seen on real scans; the price is one ray traversal of the scan, benchmarks/README.md).
    dense : the stored dense depth map as the transforms left it, if the label set stores one.

    Returns
    -------
    {name: array} for each wanted label. Raises ValueError for an unknown name, or when a label must be made
    from points the sample does not hold.
    """
    wanted = tuple(wanted)
    unknown = [w for w in wanted if w not in LABELS]
    if unknown:
        raise ValueError(f"unknown labels {unknown}; the stage makes {', '.join(LABELS)}")
    inputs = LabelInputs(config, camera, points, pose, stored, recompute_voxels, dense)
    return {name: inputs.label(name) for name in wanted}


def sample_labels(
    sample: Mapping[str, Any], wanted: Iterable[str], config: LabelConfig, recompute_voxels: bool = False
) -> dict[str, np.ndarray]:
    """:func:`make_labels` of a typed sample (:mod:`occdata.sample`): its Camera, and its Points, LidarPose,
    StoredLabels and DenseDepth if it holds them, each found by its type (:func:`~occdata.sample.find_leaf`)."""
    return make_labels(
        wanted,
        config,
        sample_camera(sample),
        find_leaf(sample, Points),
        find_leaf(sample, LidarPose),
        find_leaf(sample, StoredLabels),
        recompute_voxels,
        find_leaf(sample, DenseDepth),
    )
