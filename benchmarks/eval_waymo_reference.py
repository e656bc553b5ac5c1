"""occdata's Waymo 3D detection metrics against the official op, on the same random but realistic scenes.

The official op (``waymo_open_dataset.metrics.ops.py_metrics_ops.detection_metrics``) lives in a separate venv,
never a project dependency::

    python3 -m venv /work/waymo-ref && /work/waymo-ref/bin/pip install waymo-open-dataset-tf-2-12-0==1.6.7

Run from the project venv (it runs the op in the reference venv by itself)::

    python benchmarks/eval_waymo_reference.py [--frames 2000] [--seed 0] [--ref-python /work/waymo-ref/bin/python]

Steps, each also a sub-command: ``make OUT.npz`` writes the scenes (numpy only); ``official IN.npz OUT.json``
(in the reference venv) evaluates them with the op under the default 3D config (OBJECT_TYPE and RANGE
breakdowns, LEVEL_1 / LEVEL_2, IoU 0.7 / 0.5 / 0.5 / 0.5, score cutoffs 0:0.01:1, Hungarian, TYPE_3D);
``compare IN.npz OUT.json`` evaluates them with occdata and prints, for every metric (AP, APH, by type and by
range, both levels), the largest absolute difference, and the largest difference of the precision / recall
curves. Exit status 1 if a difference exceeds ``--tol`` (1e-6).

Ground truth reaches the op as the official command-line tool prepares it (compute_detection_metrics_main.cc):
boxes with no LiDAR point dropped, unlabelled boxes LEVEL_2 when they hold <= 5 points; occdata is given the raw
labels and point counts and applies that rule itself.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_REF_PYTHON = "/work/waymo-ref/bin/python"
WHEEL = "waymo-open-dataset-tf-2-12-0==1.6.7"

# Waymo label types: 1 VEHICLE, 2 PEDESTRIAN, 3 SIGN, 4 CYCLIST.
_SIZE = {1: (4.6, 2.0, 1.7), 2: (0.9, 0.9, 1.75), 3: (0.3, 0.8, 0.8), 4: (1.8, 0.7, 1.7)}
_TYPE_P = (0.58, 0.3, 0.05, 0.07)


def make_scenes(n_frames: int, seed: int = 0, gt_mean: float = 20.0, fp_mean: float = 26.0) -> dict[str, np.ndarray]:
    """Random scenes in the FRONT camera's view: ground truth and predictions as flat arrays.

    Ground truth: Poisson(``gt_mean``) boxes a frame, x in [1, 80] m, |y| < 0.8 x + 2, z near the ground,
    type sizes with 10% spread, any heading, point counts falling with range (some 0, some <= 5), 10% labelled
    LEVEL_2, 5% labelled LEVEL_1, the rest unlabelled (0). Predictions: each box found with a probability
    falling with range, its centre, size and heading jittered (the error growing with range), 6% with the
    heading reversed, 3% of another type, 6% duplicated; plus Poisson(``fp_mean``) false positives, some of
    them near ground truth; scores from Beta distributions (true higher), 4% rounded to 0.01 and a few 1.0 or
    0.0, so that predictions sit on the cutoffs; 2% in no-label zones. Frame ids are distinct random int64 and
    the frames are shuffled.

    Returns
    -------
    dict of np.ndarray
        gt_frame (G,) int64, gt_box (G, 7) float32, gt_type (G,) uint8, gt_difficulty (G,) uint8 (0/1/2),
        gt_num_points (G,) int32, pd_frame (P,) int64, pd_box (P, 7) float32, pd_type (P,) uint8,
        pd_score (P,) float32, pd_nlz (P,) bool.
    """
    rng = np.random.default_rng(seed)
    ids = rng.choice(np.int64(1) << 40, size=n_frames, replace=False).astype(np.int64) + 1_500_000_000_000
    gts: dict[str, list] = {k: [] for k in ("gt_frame", "gt_box", "gt_type", "gt_difficulty", "gt_num_points")}
    pds: dict[str, list] = {k: [] for k in ("pd_frame", "pd_box", "pd_type", "pd_score", "pd_nlz")}
    for fid in ids:
        n = rng.poisson(gt_mean)
        types = rng.choice([1, 2, 3, 4], size=n, p=_TYPE_P)
        x = rng.uniform(1.0, 80.0, n)
        y = rng.uniform(-1, 1, n) * (0.8 * x + 2.0)
        size = np.array([_SIZE[int(t)] for t in types]).reshape(n, 3) * rng.uniform(0.9, 1.1, (n, 3))
        z = size[:, 2] / 2 + rng.normal(0.0, 0.2, n) + np.where(types == 3, 1.5, 0.0)
        heading = rng.uniform(-np.pi, np.pi, n)
        box = np.column_stack([x, y, z, size, heading])
        dist = np.hypot(x, y)
        pts = rng.poisson(np.maximum(3e4 / (dist + 3.0) ** 2 * size[:, 0] * size[:, 2], 0.3))
        diff = rng.choice([0, 2, 1], size=n, p=[0.85, 0.10, 0.05])
        gts["gt_frame"].append(np.full(n, fid))
        gts["gt_box"].append(box)
        gts["gt_type"].append(types)
        gts["gt_difficulty"].append(diff)
        gts["gt_num_points"].append(pts)

        found = rng.random(n) < np.clip(0.92 - 0.006 * dist, 0.3, 1.0)
        k = int(found.sum())
        sigma = (0.03 + 0.004 * dist[found])[:, None]
        pb = box[found].copy()
        pb[:, 0:3] += rng.normal(0.0, 1.0, (k, 3)) * sigma
        pb[:, 3:6] *= rng.normal(1.0, 0.05, (k, 3))
        pb[:, 6] += rng.normal(0.0, 0.08, k) + np.where(rng.random(k) < 0.06, np.pi, 0.0)
        pt = types[found].copy()
        swap = rng.random(k) < 0.03
        pt[swap] = rng.choice([1, 2, 3, 4], size=int(swap.sum()))
        ps = rng.beta(5, 2, k)
        dup = rng.random(k) < 0.06
        db = pb[dup].copy()
        db[:, 0:2] += rng.normal(0.0, 0.15, (int(dup.sum()), 2))
        dt = pt[dup]
        ds = ps[dup] * rng.uniform(0.3, 1.0, int(dup.sum()))
        m = rng.poisson(fp_mean)
        ft = rng.choice([1, 2, 3, 4], size=m, p=_TYPE_P)
        fx = rng.uniform(1.0, 90.0, m)
        fsz = np.array([_SIZE[int(t)] for t in ft]).reshape(m, 3) * rng.uniform(0.8, 1.2, (m, 3))
        fb = np.column_stack(
            [fx, rng.uniform(-1, 1, m) * (0.8 * fx + 2), fsz[:, 2] / 2, fsz, rng.uniform(-np.pi, np.pi, m)]
        )
        near = rng.random(m) < 0.25  # false positives near ground truth: poorly placed, partial overlaps
        if n and near.any():
            src = rng.integers(0, n, int(near.sum()))
            fb[near] = box[src]
            fb[near, 0:2] += rng.normal(0.0, 1.0, (int(near.sum()), 2))
            ft[near] = types[src]
        fs = rng.beta(1.5, 5, m)
        b = np.concatenate([pb, db, fb])
        t = np.concatenate([pt, dt, ft])
        s = np.concatenate([ps, ds, fs])
        r = rng.random(s.size)
        s = np.where(r < 0.04, np.round(s, 2), s)
        s = np.where(r > 0.995, 1.0, s)
        s = np.where((r > 0.99) & (r <= 0.995), 0.0, s)
        perm = rng.permutation(s.size)
        pds["pd_frame"].append(np.full(s.size, fid))
        pds["pd_box"].append(b[perm])
        pds["pd_type"].append(t[perm])
        pds["pd_score"].append(np.clip(s[perm], 0.0, 1.0))
        pds["pd_nlz"].append(rng.random(s.size) < 0.02)
    dt_ = {
        "gt_frame": np.int64,
        "gt_box": np.float32,
        "gt_type": np.uint8,
        "gt_difficulty": np.uint8,
        "gt_num_points": np.int32,
        "pd_frame": np.int64,
        "pd_box": np.float32,
        "pd_type": np.uint8,
        "pd_score": np.float32,
        "pd_nlz": bool,
    }
    out = {k: np.concatenate(v).astype(dt_[k]) for k, v in {**gts, **pds}.items()}
    out["pd_box"][:, 6] = np.arctan2(np.sin(out["pd_box"][:, 6]), np.cos(out["pd_box"][:, 6]))
    return out


# --------------------------------------------------------------------------------------------------------------
# The official op (reference venv)
# --------------------------------------------------------------------------------------------------------------

_TYPE_NAME = {1: "VEHICLE", 2: "PEDESTRIAN", 3: "SIGN", 4: "CYCLIST"}
_RANGE_NAME = ("0-30", "30-50", "50+")
_CURVE_KEYS = ("precision", "recall", "precision_ha", "tp", "fp", "fn")


def run_official(npz: Path, out_json: Path) -> None:
    """Evaluates the scenes of ``npz`` with the official op; writes AP / APH / curves by breakdown to JSON."""
    import tensorflow as tf
    from waymo_open_dataset import label_pb2
    from waymo_open_dataset.metrics.ops import py_metrics_ops
    from waymo_open_dataset.protos import breakdown_pb2, metrics_pb2

    d = dict(np.load(npz))
    # compute_detection_metrics_main.cc: drop boxes with no point; level from points when unlabelled.
    keep = d["gt_num_points"] > 0
    level = np.where(d["gt_difficulty"] == 0, np.where(d["gt_num_points"] <= 5, 2, 1), d["gt_difficulty"])

    config = metrics_pb2.Config()
    for gen in (breakdown_pb2.Breakdown.OBJECT_TYPE, breakdown_pb2.Breakdown.RANGE):
        config.breakdown_generator_ids.append(gen)
        diff = config.difficulties.add()
        diff.levels.append(label_pb2.Label.LEVEL_1)
        diff.levels.append(label_pb2.Label.LEVEL_2)
    config.matcher_type = metrics_pb2.MatcherProto.TYPE_HUNGARIAN
    for t in (0.0, 0.7, 0.5, 0.5, 0.5):
        config.iou_thresholds.append(t)
    config.box_type = label_pb2.Label.Box.TYPE_3D
    for i in range(100):
        config.score_cutoffs.append(i * 0.01)
    config.score_cutoffs.append(1.0)

    t0 = time.perf_counter()
    out = py_metrics_ops.detection_metrics(
        prediction_bbox=tf.constant(d["pd_box"], tf.float32),
        prediction_type=tf.constant(d["pd_type"], tf.uint8),
        prediction_score=tf.constant(d["pd_score"], tf.float32),
        prediction_frame_id=tf.constant(d["pd_frame"], tf.int64),
        prediction_overlap_nlz=tf.constant(d["pd_nlz"], tf.bool),
        ground_truth_bbox=tf.constant(d["gt_box"][keep], tf.float32),
        ground_truth_type=tf.constant(d["gt_type"][keep], tf.uint8),
        ground_truth_frame_id=tf.constant(d["gt_frame"][keep], tf.int64),
        ground_truth_difficulty=tf.constant(level[keep].astype(np.uint8), tf.uint8),
        config=config.SerializeToString(),
    )
    ap, aph = np.asarray(out.average_precision), np.asarray(out.average_precision_ha_weighted)
    pr, pr_ha, bd = (
        np.asarray(out.precision_recall),
        np.asarray(out.precision_recall_ha_weighted),
        np.asarray(out.breakdown),
    )
    seconds = time.perf_counter() - t0
    result: dict = {"seconds": seconds, "wheel": WHEEL, "metrics": {}}
    for i in range(bd.shape[0]):
        gen, shard, lvl = (int(v) for v in bd[i])
        if gen == breakdown_pb2.Breakdown.OBJECT_TYPE:
            key = f"LEVEL_{lvl}/{_TYPE_NAME[shard + 1]}"
        elif gen == breakdown_pb2.Breakdown.RANGE:
            key = f"LEVEL_{lvl}/{_TYPE_NAME[shard // 3 + 1]}/{_RANGE_NAME[shard % 3]}"
        else:
            continue
        result["metrics"][key] = {
            "AP": float(ap[i]),
            "APH": float(aph[i]),
            "precision": pr[i, :, 0].tolist(),
            "recall": pr[i, :, 1].tolist(),
            "precision_ha": pr_ha[i, :, 0].tolist(),
            # 1.6.x: (precision, recall, TP, FP, FN) per cutoff
            **(
                {"tp": pr[i, :, 2].tolist(), "fp": pr[i, :, 3].tolist(), "fn": pr[i, :, 4].tolist()}
                if pr.shape[2] >= 5
                else {}
            ),
        }
    Path(out_json).write_text(json.dumps(result))
    print(f"official op: {seconds:.2f} s for {len(np.unique(np.concatenate([d['gt_frame'], d['pd_frame']])))} frames")


# --------------------------------------------------------------------------------------------------------------
# occdata, and the comparison (project venv)
# --------------------------------------------------------------------------------------------------------------


def evaluate_scenes(d: dict[str, np.ndarray], curves: bool = True, timings: dict | None = None) -> dict:
    """occdata's result on the scenes (all four types), with curves by default."""
    sys.path.insert(0, str(REPO))
    from occdata.eval.waymo import evaluate_waymo_arrays

    return evaluate_waymo_arrays(
        d["gt_frame"],
        d["gt_box"],
        d["gt_type"],
        d["gt_difficulty"],
        d["pd_frame"],
        d["pd_box"],
        d["pd_type"],
        d["pd_score"],
        gt_num_points=d["gt_num_points"],
        pred_overlap_nlz=d["pd_nlz"],
        types=("VEHICLE", "PEDESTRIAN", "CYCLIST", "SIGN"),
        curves=curves,
        timings=timings,
    )


def run_occdata(d: dict[str, np.ndarray]) -> tuple[dict, float]:
    """Evaluates the scenes with occdata; returns the result with curves and its seconds."""
    t0 = time.perf_counter()
    res = evaluate_scenes(d)
    return res, time.perf_counter() - t0


def flatten_occdata(res: dict) -> dict[str, dict]:
    """occdata's result keyed as :func:`run_official` keys the op's: LEVEL_n/TYPE[/range]."""
    flat = {}
    for level in ("LEVEL_1", "LEVEL_2"):
        for name, m in res[level].items():
            c = res["pr"][level][name]
            flat[f"{level}/{name}"] = {
                "AP": m["AP"],
                "APH": m["APH"],
                **{k: c[k] for k in _CURVE_KEYS},
            }
            for r in _RANGE_NAME:
                rc = c["range"][r]
                flat[f"{level}/{name}/{r}"] = {
                    "AP": m["range"][r]["AP"],
                    "APH": m["range"][r]["APH"],
                    **{k: rc[k] for k in _CURVE_KEYS},
                }
    return flat


def compare(npz: Path, official_json: Path, tol: float) -> int:
    d = dict(np.load(npz))
    off = json.loads(Path(official_json).read_text())
    res, secs = run_occdata(d)
    mine = flatten_occdata(res)
    n_frames = len(np.unique(np.concatenate([d["gt_frame"], d["pd_frame"]])))
    print(
        f"{n_frames} frames, {d['gt_box'].shape[0]} ground truth boxes ({int((d['gt_num_points'] > 0).sum())} with "
        f"points), {d['pd_box'].shape[0]} predictions; official op {off['seconds']:.2f} s ({off['wheel']}), "
        f"occdata {secs:.2f} s"
    )
    worst = 0.0
    worst_count = 0
    print(
        f"{'breakdown':<30} {'AP occdata':>11} {'AP op':>11} {'|dAP|':>9} {'APH occdata':>12} {'APH op':>11} "
        f"{'|dAPH|':>9} {'|dPR|':>9} {'|dCount|':>8}"
    )
    for key in sorted(off["metrics"]):
        o, m = off["metrics"][key], mine[key]
        dap = abs(o["AP"] - m["AP"])
        daph = abs(o["APH"] - m["APH"])
        dpr = max(
            float(np.max(np.abs(np.asarray(o[k], np.float64) - np.asarray(m[k], np.float64))))
            for k in ("precision", "recall", "precision_ha")
        )
        dcount = max(
            (
                int(np.max(np.abs(np.asarray(o[k], np.int64) - np.asarray(m[k], np.int64))))
                for k in ("tp", "fp", "fn")
                if k in o
            ),
            default=0,
        )
        worst_count = max(worst_count, dcount)
        worst = max(worst, dap, daph, dpr)
        print(
            f"{key:<30} {m['AP']:>11.7f} {o['AP']:>11.7f} {dap:>9.2e} {m['APH']:>12.7f} {o['APH']:>11.7f} "
            f"{daph:>9.2e} {dpr:>9.2e} {dcount:>8d}"
        )
    print(
        f"largest absolute difference over every AP, APH and precision/recall point: {worst:.3e} (tol {tol:g}); "
        f"largest difference of a TP / FP / FN count: {worst_count}"
    )
    return 0 if worst <= tol and worst_count == 0 else 1


def reference_main(argv: list[str] | None, script: str, doc: str, make_scenes, run_official, compare) -> int:
    """The command line of a reference script: ``make``, ``official`` (in the reference venv), ``compare``, or,
    without a command, all three (the official op run by the reference venv's Python on this ``script``)."""
    ap = argparse.ArgumentParser(description=doc.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd")
    mk = sub.add_parser("make")
    mk.add_argument("out")
    mk.add_argument("--frames", type=int, default=2000)
    mk.add_argument("--seed", type=int, default=0)
    of = sub.add_parser("official")
    of.add_argument("npz")
    of.add_argument("out")
    cp = sub.add_parser("compare")
    cp.add_argument("npz")
    cp.add_argument("official")
    cp.add_argument("--tol", type=float, default=1e-6)
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tol", type=float, default=1e-6)
    ap.add_argument("--ref-python", default=DEFAULT_REF_PYTHON)
    args = ap.parse_args(argv)
    if args.cmd == "make":
        np.savez(args.out, **make_scenes(args.frames, args.seed))
        return 0
    if args.cmd == "official":
        run_official(Path(args.npz), Path(args.out))
        return 0
    if args.cmd == "compare":
        return compare(Path(args.npz), Path(args.official), args.tol)
    if not Path(args.ref_python).exists():
        print(
            f"no reference venv at {args.ref_python}: python3 -m venv /work/waymo-ref && "
            f"/work/waymo-ref/bin/pip install {WHEEL}",
            file=sys.stderr,
        )
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        npz = Path(tmp) / "scenes.npz"
        np.savez(npz, **make_scenes(args.frames, args.seed))
        subprocess.run(
            [args.ref_python, script, "official", str(npz), str(Path(tmp) / "official.json")],
            check=True,
            env={"TF_CPP_MIN_LOG_LEVEL": "2", "PATH": "/usr/bin:/bin"},
        )
        return compare(npz, Path(tmp) / "official.json", args.tol)


def main(argv: list[str] | None = None) -> int:
    return reference_main(argv, __file__, __doc__, make_scenes, run_official, compare)


if __name__ == "__main__":
    sys.exit(main())
