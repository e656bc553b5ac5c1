"""``occdata eval STORE PREDICTIONS``: score predictions against a store's ground truth."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from occdata.errors import OccDataError
from occdata.store.atomic import atomic_write_bytes


def add_parser(sub) -> None:
    p = sub.add_parser(
        "eval",
        help="score predictions against a store's ground truth (KITTI AP_R40 / AP_R11, AOS; Waymo AP / APH)",
        description="Score 3D detections of one split against the ground truth stored by `occdata convert`, "
        "by the benchmark's official definition, on the CPU. KITTI: PREDICTIONS is a folder of <frame_id>.txt "
        "in label_2's columns with the score as the 16th (what the KITTI server and mono3D codebases write); "
        "the result is the devkit's AP_R40 and AP_R11 of bbox, BEV and 3D, and AOS, Easy / Moderate / Hard, "
        "at the strict (Car 0.7, Pedestrian and Cyclist 0.5) and loose overlaps, in percent; a class and difficulty "
        "with fewer than 41 valid ground-truth boxes is noted with the highest AP it can reach (the devkit's 41 "
        "sampled thresholds), and the JSON holds num_gt per class. Prediction files "
        "whose frame id is not in the split are counted and named, never scored; frames without a file are "
        "scored as frames without detections, and counted. Waymo: PREDICTIONS is a serialized metrics_pb2.Objects "
        "(the official submission format: boxes in the vehicle frame, context_name, frame_timestamp_micros), read "
        "without TensorFlow; the result is the official 3D detection AP and APH at LEVEL_1 and LEVEL_2, by type "
        "and by range (0-30, 30-50, 50+ m), at IoU 0.7 Vehicle / 0.5 Pedestrian and Cyclist (--iou to change); "
        "--metric waymo-let gives the camera-only LET-3D-AP, LET-3D-APL and LET-3D-APH (longitudinal tolerance "
        "max(0.1 x range, 0.5 m) from the camera at (1.43, 0, 2.18), LET-IoU 0.5 / 0.3 / 0.3). "
        "A store exported by `occdata export kitti STORE OUT`: PREDICTIONS is a folder of NNNNNN.txt in label_2's "
        "columns with the score as the 16th, and --frame-ids OUT/frame_ids.txt maps each NNNNNN to its store "
        "frame; a Waymo store's predictions (Car, Pedestrian, Cyclist) are then scored on the Waymo metrics, "
        "their boxes moved back to the vehicle frame as the export defines them.",
    )
    p.add_argument("store", metavar="STORE")
    p.add_argument(
        "predictions",
        metavar="PREDICTIONS",
        help="KITTI: a folder of <frame_id>.txt; Waymo: an Objects file; with --frame-ids: a folder of NNNNNN.txt",
    )
    p.add_argument(
        "--frame-ids",
        metavar="FILE",
        default=None,
        help="the frame_ids.txt of an `occdata export kitti` folder (lines 'NNNNNN <store frame id>'): "
        "PREDICTIONS is a folder of NNNNNN.txt, each scored as the store frame the mapping gives NNNNNN (a Waymo "
        "store: Car as Vehicle, Pedestrian, Cyclist; boxes back to the vehicle frame); a malformed or duplicate "
        "line or a frame the store does not hold is refused, files the mapping does not name are counted and named",
    )
    p.add_argument("--split", default="val", help="the split to score (default: val)")
    p.add_argument(
        "--metric",
        default=None,
        choices=("kitti", "waymo", "waymo-let", "nuscenes"),
        help="default: the store's dataset's (waymo for Waymo stores; kitti needs a KITTI store: Waymo's objects "
        "have no KITTI difficulty)",
    )
    p.add_argument(
        "--iou",
        action="append",
        default=[],
        metavar="[TYPE=]V",
        help="Waymo IoU thresholds: 0.5 for every type (the papers' second column), or VEHICLE=0.5; repeatable",
    )
    p.add_argument(
        "--drop-unknown-classes",
        action="store_true",
        help="leave out (and count) prediction lines of a class the metric does not know, instead of refusing "
        "the file: KITTI names other than Car, Pedestrian, Cyclist, Van, Truck, Person_sitting, Tram, Misc, "
        "DontCare (e.g. Vehicle, car); Waymo objects of TYPE_UNKNOWN or a number outside Label.Type; a Waymo store's "
        "KITTI-format lines (--frame-ids) other than Car, Pedestrian, Cyclist",
    )
    p.add_argument(
        "--cameras",
        nargs="+",
        default=None,
        metavar="CAM",
        help="nuScenes: score only what these cameras show: the ground truth and the predictions that the devkit's "
        "BoxVisibility.ANY rule keeps in one of them (a prediction's box upright at its yaw)",
    )
    p.add_argument(
        "--json",
        metavar="OUT.json",
        default=None,
        help="also write the result as JSON (nuScenes: the devkit's metrics_summary.json layout)",
    )
    p.add_argument(
        "--plots", metavar="DIR", default=None, help="write precision-recall curves, one PNG per class and metric"
    )


def run(args: argparse.Namespace) -> int:
    if args.metric == "nuscenes" or _dataset(args.store) == "nuscenes":
        return run_nuscenes(args)
    from occdata.eval.evaluator import Evaluator
    from occdata.eval.kitti import format_kitti
    from occdata.eval.let import format_let
    from occdata.eval.waymo import format_waymo

    ev = Evaluator(args.store, split=args.split, metric=args.metric, iou=_iou(args.iou))
    waymo = ev.metric in ("waymo", "waymo-let")
    if args.frame_ids is not None or (waymo and Path(args.predictions).is_dir()):
        # an exported folder of NNNNNN.txt (a Waymo store's folder is refused without its mapping)
        ev.add_kitti_folder(args.predictions, args.drop_unknown_classes, frame_ids=args.frame_ids)
    else:
        (ev.add_waymo_objects if waymo else ev.add_kitti_folder)(args.predictions, args.drop_unknown_classes)
    print(ev.report())
    if not ev.predictions:
        raise OccDataError(f"{args.predictions}: no prediction names a frame of split {args.split!r}")
    if waymo:
        result = ev.waymo_curves()
        curves = result.pop("pr")
        table = (format_let if ev.metric == "waymo-let" else format_waymo)(result)
    else:
        curves = ev.curves()
        result = ev.compute(curves)
        table = format_kitti(result)
    print(table.rstrip("\n"))
    if args.json:
        atomic_write_bytes(args.json, (json.dumps(result, indent=2) + "\n").encode())
        print(f"wrote {args.json}")
    if args.plots:
        write = write_waymo_plots if waymo else write_kitti_plots
        written = write(curves, result, Path(args.plots))
        print(f"wrote {written} precision-recall curves into {args.plots}")
    return 0


def _dataset(store: str) -> str:
    from occdata.store import Store

    return Store(store).dataset


def run_nuscenes(args: argparse.Namespace) -> int:
    """``--metric nuscenes``: RESULTS.json (the devkit's results format) against the store's split."""
    from occdata.eval.nuscenes import evaluate_nuscenes, format_nuscenes
    from occdata.eval.nuscenes_files import read_nuscenes_results
    from occdata.eval.nuscenes_store import ground_truth, shown_in_cameras
    from occdata.store import Store

    store = Store(args.store)
    truth = ground_truth(store, args.split, args.cameras)
    pred, meta = read_nuscenes_results(args.predictions, truth.sample_tokens)
    if args.cameras:
        pred = pred.select(shown_in_cameras(store, truth, pred))
    summary, details = evaluate_nuscenes(truth.boxes, pred, truth.ego_translation, truth.racks, meta=meta)
    where = f", cameras {', '.join(args.cameras)}" if args.cameras else ""
    print(f"{len(truth.sample_tokens)} samples of split {args.split!r}{where}: {len(truth.boxes)} ground-truth boxes, "
          f"{len(pred)} predictions")  # fmt: skip
    print(format_nuscenes(summary).rstrip("\n"))
    if args.json:
        atomic_write_bytes(args.json, (json.dumps(summary, indent=2) + "\n").encode())
        print(f"wrote {args.json}")
    if args.plots:
        written = write_nuscenes_plots(details, summary, Path(args.plots))
        print(f"wrote {written} precision-recall curves into {args.plots}")
    return 0


def write_nuscenes_plots(details: dict, summary: dict, folder: Path) -> int:
    """One PNG per class: its four distance thresholds' 101-point precision-recall curves (the devkit's
    ``accumulate``), each labelled with its AP; the region AP integrates (recall and precision above 0.1) is
    the one that counts."""
    import numpy as np

    from occdata.viz.pr_curves import pr_curve_figure
    from occdata.viz.text import write_png

    folder.mkdir(parents=True, exist_ok=True)
    n = 0
    for cls, aps in summary["label_aps"].items():
        keys = [f"{cls}:{th}" for th in aps]
        recall = np.stack([np.asarray(details[k]["recall"], dtype=np.float64) for k in keys])
        precision = np.stack([np.asarray(details[k]["precision"], dtype=np.float64) for k in keys])
        labels = [f"within {th} m: AP {ap:.3f}" for th, ap in aps.items()]
        title = f"{cls}, by centre distance (AP: recall and precision > 0.1)"
        write_png(folder / f"{cls}.png", pr_curve_figure(recall, precision, labels, title))
        n += 1
    return n


def _iou(values: list[str]) -> dict[str, float]:
    from occdata.eval.waymo import TYPE_IDS

    out: dict[str, float] = {}
    for v in values:
        kind, _, number = v.rpartition("=")
        try:
            threshold = float(number)
        except ValueError:
            raise OccDataError(f"--iou {v!r}: give a number, or TYPE=number (e.g. VEHICLE=0.5)") from None
        if not 0.0 < threshold <= 1.0:
            raise OccDataError(f"--iou {v!r}: an IoU threshold lies in (0, 1]")
        for t in [kind.upper()] if kind else list(TYPE_IDS):
            if t not in TYPE_IDS:
                raise OccDataError(f"--iou {v!r}: unknown type {kind!r} ({', '.join(TYPE_IDS)})")
            out[t] = threshold
    return out


def write_waymo_plots(curves: dict, result: dict, folder: Path) -> int:
    """One PNG per level and type: precision and its weighted forms (heading; LET: longitudinal affinity)
    against recall."""
    import numpy as np

    from occdata.viz.pr_curves import pr_curve_figure
    from occdata.viz.text import write_png

    folder.mkdir(parents=True, exist_ok=True)
    n = 0
    for level, types in curves.items():
        for kind, c in types.items():
            r = result[level][kind]
            if "LET-AP" in r:
                keys = (("precision", "LET-AP"), ("precision_la", "LET-APL"), ("precision_ha", "LET-APH"))
            else:
                keys = (("precision", "AP"), ("precision_ha", "APH"))
            recall = np.asarray([c["recall"]] * len(keys), dtype=np.float64)
            precision = np.asarray([c[k] for k, _ in keys], dtype=np.float64)
            labels = [f"{name} {r[name]:.4f}" for _, name in keys]
            title = f"{kind} {level} @ IoU {result['iou'][kind]:.2f}"
            write_png(folder / f"{kind}_{level}.png", pr_curve_figure(recall, precision, labels, title))
            n += 1
    return n


def write_kitti_plots(curves, result: dict, folder: Path) -> int:
    """One PNG per class, overlap set and metric: the three difficulties' measured curves, and the 40 sampled
    precisions AP_R40 averages as steps and dots (at recall i/40), with each difficulty's number of valid
    ground-truth boxes and, under 41, the highest AP_R40 it can reach."""
    import numpy as np

    from occdata.eval.kitti import DIFFICULTIES, N_SAMPLE_PTS, OVERLAP_SETS, highest_ap
    from occdata.viz.pr_curves import pr_curve_figure
    from occdata.viz.text import write_png

    folder.mkdir(parents=True, exist_ok=True)
    sample_recall = np.arange(1, N_SAMPLE_PTS) / (N_SAMPLE_PTS - 1.0)  # slots 1..40: what AP_R40 averages
    n = 0
    for c_index, cls in enumerate(curves.classes):
        num_gt = result[cls]["num_gt"]
        for k, overlap_set in enumerate(OVERLAP_SETS):
            for metric in ("bbox", "bev", "3d", "aos"):
                if metric == "aos" and curves.orientation is None:
                    continue
                c = curves.curve(cls, overlap_set, metric)
                ap = result[cls][overlap_set][metric]["AP_R40"]
                labels = [
                    f"{d}: AP_R40 {v:.2f} ({g} GT" + (f", max {highest_ap(g)[0]:.2f})" if g < N_SAMPLE_PTS else ")")
                    for d, v, g in zip(DIFFICULTIES, ap, num_gt, strict=True)
                ]
                m = 0 if metric == "aos" else ("bbox", "bev", "3d").index(metric)  # AOS matches as bbox does
                iou = float(curves.min_overlaps[k, m, c_index])
                title = f"{cls} {metric} @ {iou:.2f} ({overlap_set}); dots: the 40 samples of AP_R40"
                # only the slots that hold a threshold: the rest are the devkit's zero padding
                valid = np.arange(c["recall"].shape[1])[None, :] < c["num_slots"][:, None]
                recall = np.where(valid, c["recall"], np.nan)
                picture = pr_curve_figure(
                    recall,
                    np.where(valid, c["precision"], np.nan),
                    labels,
                    title,
                    sample_recall=sample_recall,
                    sample_precision=c["precision"][:, 1:],
                )
                write_png(folder / f"{cls}_{overlap_set}_{metric}.png", picture)
                n += 1
    return n
