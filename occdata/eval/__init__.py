"""Evaluation of 3D detections on a store's ground truth, by the benchmarks' official definitions, on the CPU.

:mod:`occdata.eval.kitti` (the KITTI devkit's AP_R40 / AP_R11, AOS) and :mod:`occdata.eval.waymo` (Waymo's
3D detection mAP / mAPH) hold pure functions on numpy arrays; :mod:`occdata.eval.rotated_iou` the exact
rotated-box intersections both use.
"""
