"""Where a Waymo Open Dataset root keeps its files, and which version it holds.

- v1: TFRecord files of serialised ``Frame`` protos, ``segment-<name>_with_camera_labels.tfrecord``, in the
  folder given or one level below (``training/``, ``validation/``, ...);
- v2: Parquet components, ``{split}/{component}/{segment}.parquet``, one file per segment and component, the
  split folders in the folder given or the folder itself (component names: :data:`COMPONENTS`).

Shared by the conversion (:mod:`.convert`, which plans a root's segments) and the v2 reader
(:mod:`.v2_parquet`), so that a v1 root is never looked at through the v2 reader.
"""

from __future__ import annotations

import os
from pathlib import Path
from types import MappingProxyType

from occdata.errors import InputError

__all__ = ["COMPONENTS", "component_path", "detect_format", "list_segments", "split_dirs", "v1_files"]

COMPONENTS = MappingProxyType(
    {
        "camera_box": "CameraBoxComponent",
        "camera_calibration": "CameraCalibrationComponent",
        "camera_hkp": "CameraHumanKeypointsComponent",
        "camera_image": "CameraImageComponent",
        "camera_segmentation": "CameraSegmentationLabelComponent",
        "camera_to_lidar_box_association": "CameraToLiDARBoxAssociationComponent",
        "lidar_box": "LiDARBoxComponent",
        "lidar_calibration": "LiDARCalibrationComponent",
        "lidar_camera_projection": "LiDARCameraProjectionComponent",
        "lidar_camera_synced_box": "LiDARCameraSyncedBoxComponent",
        "lidar": "LiDARComponent",
        "lidar_hkp": "LiDARHumanKeypointsComponent",
        "lidar_pose": "LiDARPoseComponent",
        "lidar_segmentation": "LiDARSegmentationLabelComponent",
        "projected_lidar_box": "ProjectedLiDARBoxComponent",
        "stats": "StatsComponent",
        "vehicle_pose": "VehiclePoseComponent",
    }
)
"""Component folder name (the official ``TAG_BY_COMPONENT``) -> component class (the column prefix)."""


def _component_dirs(d: Path) -> list[Path]:
    try:
        return [p for p in d.iterdir() if p.is_dir() and p.name in COMPONENTS and any(p.glob("*.parquet"))]
    except OSError:
        return []


def split_dirs(root: str | os.PathLike) -> list[Path]:
    """The v2 split folders under ``root``: ``root`` itself if it holds component folders, else its children
    that do (``training/``, ``validation/``, ...)."""
    root = Path(root)
    if _component_dirs(root):
        return [root]
    return sorted(p for p in root.iterdir() if p.is_dir() and _component_dirs(p)) if root.is_dir() else []


def v1_files(root: str | os.PathLike) -> list[Path]:
    """The v1 TFRecord files under ``root`` (the file itself, ``root/*.tfrecord`` or ``root/*/*.tfrecord``).

    The official names are ``segment-<name>_with_camera_labels.tfrecord``; any ``*.tfrecord`` is accepted.
    """
    root = Path(root)
    if root.is_file():
        return [root] if root.suffix == ".tfrecord" else []
    if not root.is_dir():
        return []
    return sorted(root.glob("*.tfrecord")) or sorted(root.glob("*/*.tfrecord"))


def detect_format(root: str | os.PathLike) -> str:
    """'v1' (TFRecords of Frames) or 'v2' (component folders of Parquet) for a dataset folder or file.

    Raises
    ------
    InputError
        If ``root`` holds neither, or both (point at one version's folder).
    """
    has_v1 = bool(v1_files(root))
    has_v2 = bool(split_dirs(root))
    if has_v1 and has_v2:
        raise InputError(root, "holds both v1 TFRecord files and v2 Parquet components; point at one of them")
    if has_v1:
        return "v1"
    if has_v2:
        return "v2"
    raise InputError(
        root,
        "is neither a Waymo v1 folder (*.tfrecord files) nor a v2 folder (component folders such as "
        "vehicle_pose/, lidar/, camera_image/ holding <segment>.parquet files)",
    )


def component_path(split_dir: str | os.PathLike, component: str, segment: str) -> Path:
    """``split_dir/component/segment.parquet``."""
    return Path(split_dir) / component / f"{segment}.parquet"


def list_segments(split_dir: str | os.PathLike, component: str = "vehicle_pose") -> list[str]:
    """Segment names that have a file of ``component`` in ``split_dir``, sorted."""
    return sorted(p.stem for p in (Path(split_dir) / component).glob("*.parquet"))
