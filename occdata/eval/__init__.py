"""Evaluation of 3D detections on a store's ground truth, by the benchmarks' official definitions, on the CPU.

:class:`~occdata.eval.evaluator.Evaluator` binds a store's split to its metric: predictions in the sample frame
(``add``), or the files users already have (KITTI folders, Waymo ``metrics_pb2.Objects``). The metrics are pure
functions on numpy arrays: :mod:`occdata.eval.kitti` (the KITTI devkit's AP_R40 / AP_R11 and AOS) and
:mod:`occdata.eval.waymo` (Waymo's 3D detection AP / APH), :mod:`occdata.eval.let` (Waymo's camera-only
LET-3D-AP / APL / APH), both on one engine, :mod:`occdata.eval.waymo_matching` (per-frame Hungarian matching at
every score cutoff, the integration), and the inputs of :mod:`occdata.eval.waymo_inputs`;
:mod:`occdata.eval.rotated_iou` holds the exact rotated-box intersections of all three; :mod:`occdata.eval.kitti_files`
and :mod:`occdata.eval.waymo_files` the prediction files. :mod:`occdata.eval.nuscenes` holds nuScenes' detection
metrics (mAP, TP errors, NDS, as nuscenes-devkit's ``DetectionEval``) and :mod:`occdata.eval.nuscenes_files` its
results JSON; no store feeds them yet.
"""

from occdata.eval.evaluator import METRICS, Evaluator
from occdata.eval.kitti import format_kitti, kitti_evaluate
from occdata.eval.let import evaluate_let, format_let
from occdata.eval.waymo import evaluate_waymo, format_waymo

__all__ = [
    "METRICS",
    "Evaluator",
    "evaluate_let",
    "evaluate_waymo",
    "format_kitti",
    "format_let",
    "format_waymo",
    "kitti_evaluate",
]
