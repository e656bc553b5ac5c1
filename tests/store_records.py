"""What the store tests write: KITTI-shaped records, label configurations, and small stores built from them."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from occdata.labels import LabelConfig
from occdata.labels.depth_bins import DepthBins
from occdata.store import StoreWriter

REPO = Path(__file__).resolve().parents[1]
CFG = LabelConfig.paper_default("kitti")
CFG_FINE = LabelConfig(grid=CFG.grid, bins=DepthBins("UD", 40, 2.0, 46.8), stride=8)


def record(k: int, split: str = "train", objects: int | None = None, small: bool = True) -> dict:
    """A KITTI-shaped record of frame k: image sizes vary, object counts 0..2, every matrix column."""
    rng = np.random.default_rng(k)
    h, w = (37 + k % 3, 122 + 2 * (k % 3)) if small else (370 + k % 3, 1224 + 7 * (k % 3))
    m = k % 3 if objects is None else objects
    n_points = 50 + 7 * k
    lidar_to_frame = np.arange(16, dtype=np.float64).reshape(4, 4) + k
    return {
        "frame": {
            "frame_id": f"{k:06d}",
            "split": split,
            "sequence": "",
            "timestamp": np.int64(-1),
            "image_height": np.int32(h),
            "image_width": np.int32(w),
            "K": np.array([[700.0 + k, 0, w / 2], [0, 700.0, h / 2], [0, 0, 1]]),
            "lidar_to_frame": lidar_to_frame,
            "cam_to_frame": np.eye(4) * (k + 1),
            "lidar_origins": np.array([[0.0, 0.0, 1.73 + k]]),
            "num_points": np.int64(n_points),
            "num_objects": np.int32(m),
            "num_points_raw": n_points + 3,  # a Python int: stored as int64
            "source_image": f"{k:06d}.png",
            "source_velodyne": f"{k:06d}.bin",
            "source_calib": f"{k:06d}.txt",
            "source_label": f"{k:06d}.txt",
        },
        "calibration": {
            "frame_id": f"{k:06d}",
            **{f"P{c}": np.full((3, 4), 10.0 * c + k) for c in range(4)},
            "R0_rect": np.eye(3) + k,
            "Tr_velo_to_cam": np.full((3, 4), -float(k)),
        },
        "objects": {
            "frame_id": np.full(m, f"{k:06d}", dtype=object),
            "class_name": np.array(["Car", "Pedestrian", "DontCare"][:m], dtype=object),
            "box_3d": np.arange(m * 7, dtype=np.float64).reshape(m, 7) + 100 * k,
            "box_2d": np.ones((m, 4)) * k,
            "truncation": np.full(m, 0.5, dtype=np.float32),
            "occlusion": np.arange(m, dtype=np.int8),
            "alpha": np.zeros(m),
            "rotation_y": np.full(m, 0.1 * k),
            "dimensions_hwl": np.ones((m, 3)),
            "location": np.ones((m, 3)) * k,
            "difficulty": np.zeros(m, dtype=np.int8),
            "num_lidar_points": np.arange(m, dtype=np.int32),
            "ignore": np.array([False, False, True][:m]),
        },
        "arrays": {
            "image": rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
            "points": rng.normal(size=(n_points, 4)).astype(np.float32),
            "laser": (np.arange(n_points) % 2).astype(np.uint8),
            "labels/default/depth_index": rng.integers(-1, 80, (-(-h // 4), -(-w // 4))).astype(np.int16),
            "labels/default/voxel_occupancy": rng.integers(-1, 2, (12, 10, 5)).astype(np.int8),
        },
    }


def build(root: Path, parts: dict[str, list[int]], dataset: str = "kitti", commit: bool = True, **kw) -> None:
    """A store at ``root`` of the records of ``parts`` (part name -> frame numbers; the split is the name's
    first word), committed with label set "default" unless ``commit`` is False."""
    with StoreWriter(root, dataset=dataset, durable=False, **kw) as w:
        for name, frames in parts.items():
            w.write_part(name, [record(k, split=name.split("-")[0]) for k in frames])
        if commit:
            w.commit({"default": CFG}, "default")


def build_store(tmp_path: Path) -> Path:
    """The store of the ``store_root`` fixture: train-0000 of frames 0-4, val-0000 of frames 5-7."""
    root = tmp_path / "store"
    build(root, {"train-0000": [0, 1, 2, 3, 4], "val-0000": [5, 6, 7]})
    return root
