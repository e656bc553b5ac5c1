"""Stores written out in other datasets' layouts (:mod:`.kitti_folder`: KITTI's object folder)."""

from occdata.export.kitti_folder import ExportReport, export_kitti

__all__ = ["ExportReport", "export_kitti"]
