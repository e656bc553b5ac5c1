"""occdata's camera-only LET metrics (LET-3D-AP / APL / APH) against the official op, on random realistic scenes.

The official op (``waymo_open_dataset.metrics.ops.py_metrics_ops.detection_metrics``) lives in a separate venv,
never a project dependency (see ``benchmarks/eval_waymo_reference.py``). Run from the project venv::

    python benchmarks/eval_let_reference.py [--frames 2000] [--seed 0] [--ref-python /work/waymo-ref/bin/python]

Steps, each also a sub-command: ``make OUT.npz`` writes the scenes (numpy only); ``official IN.npz OUT.json``
(in the reference venv) evaluates them with the op under the camera-only challenge's config
(``compute_detection_let_metrics_main.cc``: Hungarian, TYPE_3D, LET-IoU 0.5 / 0.3 / 0.3 / 0.3, score cutoffs
0:0.01:1, ``let_metric_config`` enabled with the sensor at (1.43, 0, 2.18), 10% / 0.5 m, TYPE_RANGE_ALIGNED),
with OBJECT_TYPE and RANGE breakdowns at LEVEL_1 and LEVEL_2 (the tool itself reports LEVEL_2 only);
``compare IN.npz OUT.json`` evaluates them with occdata and prints for every breakdown LET-AP, LET-APL and
LET-APH of both, their differences, the largest difference of the three precision curves and recall, and of
the TP / FP / FN counts; then the largest difference per metric. Exit status 1 if one exceeds ``--tol``.

The scenes are those a monocular detector makes: ground truth as in ``eval_waymo_reference.py`` (types, sizes,
ranges out to 80 m, point counts and levels), predictions with a depth error along the camera's line of sight
growing with range (about 4% of the range, heavy-tailed: many within the 10% tolerance, some beyond), a smaller
lateral error, size and heading noise, reversed headings, misses growing with range, duplicates, false
positives near ground truth and anywhere, scores correlated with the depth error, some on the score cutoffs.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_waymo_reference import _SIZE, _TYPE_P, REPO, WHEEL, reference_main  # noqa: E402

CAMERA = np.array([1.43, 0.0, 2.18])

_TYPE_NAME = {1: "VEHICLE", 2: "PEDESTRIAN", 3: "SIGN", 4: "CYCLIST"}
_RANGE_NAME = ("0-30", "30-50", "50+")
_METRICS = ("LET-AP", "LET-APL", "LET-APH")
_CURVES = ("precision", "precision_la", "precision_ha", "recall")
_COUNTS = ("tp", "fp", "fn")


def make_scenes(n_frames: int, seed: int = 0, gt_mean: float = 20.0, fp_mean: float = 24.0) -> dict[str, np.ndarray]:
    """Random camera-only scenes: ground truth and predictions as flat arrays (vehicle frame, metres, radians).

    Returns
    -------
    dict of np.ndarray
        gt_frame (G,) int64, gt_box (G, 7) float32 (x, y, z centre, l, w, h, heading), gt_type (G,) uint8,
        gt_difficulty (G,) uint8 (0/1/2), gt_num_points (G,) int32, pd_frame (P,) int64, pd_box (P, 7) float32,
        pd_type (P,) uint8, pd_score (P,) float32, pd_nlz (P,) bool.
    """
    rng = np.random.default_rng(seed)
    ids = rng.choice(np.int64(1) << 40, size=n_frames, replace=False).astype(np.int64) + 1_500_000_000_000
    out: dict[str, list] = {
        k: []
        for k in (
            "gt_frame",
            "gt_box",
            "gt_type",
            "gt_difficulty",
            "gt_num_points",
            "pd_frame",
            "pd_box",
            "pd_type",
            "pd_score",
            "pd_nlz",
        )
    }
    for fid in ids:
        n = rng.poisson(gt_mean)
        types = rng.choice([1, 2, 3, 4], size=n, p=_TYPE_P)
        x = rng.uniform(1.0, 80.0, n)
        y = rng.uniform(-1, 1, n) * (0.8 * x + 2.0)
        size = np.array([_SIZE[int(t)] for t in types]).reshape(n, 3) * rng.uniform(0.9, 1.1, (n, 3))
        z = size[:, 2] / 2 + rng.normal(0.0, 0.2, n) + np.where(types == 3, 1.5, 0.0)
        box = np.column_stack([x, y, z, size, rng.uniform(-np.pi, np.pi, n)])
        dist = np.hypot(x, y)
        pts = rng.poisson(np.maximum(3e4 / (dist + 3.0) ** 2 * size[:, 0] * size[:, 2], 0.3))
        out["gt_frame"].append(np.full(n, fid))
        out["gt_box"].append(box)
        out["gt_type"].append(types)
        out["gt_difficulty"].append(rng.choice([0, 2, 1], size=n, p=[0.85, 0.10, 0.05]))
        out["gt_num_points"].append(pts)

        found = rng.random(n) < np.clip(0.95 - 0.006 * dist, 0.35, 1.0)
        k = int(found.sum())
        pb = box[found].copy()
        # Depth error along the line of sight from the camera: ~4% of the range, Student-t tails.
        ray = pb[:, 0:3] - CAMERA
        r = np.linalg.norm(ray, axis=1)
        depth_err = 0.04 * r * rng.standard_t(4, k) + rng.normal(0.0, 0.1, k)
        pb[:, 0:3] += ray / r[:, None] * depth_err[:, None]
        lateral = rng.normal(0.0, 1.0, (k, 2)) * (0.03 + 0.002 * r)[:, None]
        pb[:, 0:2] += lateral
        pb[:, 2] += rng.normal(0.0, 0.05, k)
        pb[:, 3:6] *= rng.normal(1.0, 0.06, (k, 3))
        pb[:, 6] += rng.normal(0.0, 0.1, k) + np.where(rng.random(k) < 0.06, np.pi, 0.0)
        pt = types[found].copy()
        swap = rng.random(k) < 0.03
        pt[swap] = rng.choice([1, 2, 3, 4], size=int(swap.sum()))
        ps = np.clip(rng.beta(5, 2, k) - 0.5 * np.abs(depth_err) / np.maximum(0.1 * r, 0.5) * 0.3, 0.0, 1.0)
        dup = rng.random(k) < 0.06
        db = pb[dup].copy()
        db[:, 0:3] += (ray[dup] / r[dup, None]) * rng.normal(0.0, 1.0, (int(dup.sum()), 1))
        dt = pt[dup]
        ds = ps[dup] * rng.uniform(0.3, 1.0, int(dup.sum()))
        m = rng.poisson(fp_mean)
        ft = rng.choice([1, 2, 3, 4], size=m, p=_TYPE_P)
        fx = rng.uniform(1.0, 90.0, m)
        fsz = np.array([_SIZE[int(t)] for t in ft]).reshape(m, 3) * rng.uniform(0.8, 1.2, (m, 3))
        fb = np.column_stack(
            [fx, rng.uniform(-1, 1, m) * (0.8 * fx + 2), fsz[:, 2] / 2, fsz, rng.uniform(-np.pi, np.pi, m)]
        )
        near = rng.random(m) < 0.3  # near ground truth, off in depth by up to ~25%: inside or beyond the tolerance
        if n and near.any():
            src = rng.integers(0, n, int(near.sum()))
            fb[near] = box[src]
            fray = fb[near, 0:3] - CAMERA
            fr = np.linalg.norm(fray, axis=1)
            fb[near, 0:3] += fray / fr[:, None] * (fr * rng.uniform(-0.25, 0.25, int(near.sum())))[:, None]
            fb[near, 0:2] += rng.normal(0.0, 0.3, (int(near.sum()), 2))
            ft[near] = types[src]
        fs = rng.beta(1.5, 5, m)
        b = np.concatenate([pb, db, fb])
        t = np.concatenate([pt, dt, ft])
        s = np.concatenate([ps, ds, fs])
        u = rng.random(s.size)
        s = np.where(u < 0.04, np.round(s, 2), s)
        s = np.where(u > 0.995, 1.0, s)
        s = np.where((u > 0.99) & (u <= 0.995), 0.0, s)
        perm = rng.permutation(s.size)
        out["pd_frame"].append(np.full(s.size, fid))
        out["pd_box"].append(b[perm])
        out["pd_type"].append(t[perm])
        out["pd_score"].append(np.clip(s[perm], 0.0, 1.0))
        out["pd_nlz"].append(rng.random(s.size) < 0.02)
    dtypes = {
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
    res = {k: np.concatenate(v).astype(dtypes[k]) for k, v in out.items()}
    res["pd_box"][:, 6] = np.arctan2(np.sin(res["pd_box"][:, 6]), np.cos(res["pd_box"][:, 6]))
    res["pd_box"][:, 3:6] = np.maximum(res["pd_box"][:, 3:6], 0.05)
    return res


# --------------------------------------------------------------------------------------------------------------
# The official op (reference venv)
# --------------------------------------------------------------------------------------------------------------


def let_config(levels: tuple[int, ...] = (1, 2)):
    """The camera-only challenge's metrics config (compute_detection_let_metrics_main.cc), OBJECT_TYPE and RANGE."""
    from waymo_open_dataset import label_pb2
    from waymo_open_dataset.protos import breakdown_pb2, metrics_pb2

    config = metrics_pb2.Config()
    for gen in (breakdown_pb2.Breakdown.OBJECT_TYPE, breakdown_pb2.Breakdown.RANGE):
        config.breakdown_generator_ids.append(gen)
        diff = config.difficulties.add()
        for lvl in levels:
            diff.levels.append(lvl)
    config.matcher_type = metrics_pb2.MatcherProto.TYPE_HUNGARIAN
    for t in (0.0, 0.5, 0.3, 0.3, 0.3):
        config.iou_thresholds.append(t)
    config.box_type = label_pb2.Label.Box.TYPE_3D
    for i in range(100):
        config.score_cutoffs.append(i * 0.01)
    config.score_cutoffs.append(1.0)
    let = config.let_metric_config
    let.enabled = True
    let.align_type = metrics_pb2.Config.LongitudinalErrorTolerantConfig.TYPE_RANGE_ALIGNED
    let.longitudinal_tolerance_percentage = 0.1
    let.min_longitudinal_tolerance_meter = 0.5
    let.sensor_location.x, let.sensor_location.y, let.sensor_location.z = 1.43, 0.0, 2.18
    return config


def official_metrics(d: dict[str, np.ndarray]) -> tuple[dict, float]:
    """Runs the op on scenes as ``make_scenes`` gives them; returns metrics keyed LEVEL_n/TYPE[/range] and seconds."""
    import tensorflow as tf
    from waymo_open_dataset.metrics.ops import py_metrics_ops
    from waymo_open_dataset.protos import breakdown_pb2

    # compute_detection_let_metrics_main.cc: drop boxes with no (top LiDAR) point; level from points if unlabelled.
    keep = d["gt_num_points"] > 0
    level = np.where(d["gt_difficulty"] == 0, np.where(d["gt_num_points"] <= 5, 2, 1), d["gt_difficulty"])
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
        config=let_config().SerializeToString(),
    )
    ap = np.asarray(out.average_precision)
    apl = np.asarray(out.average_precision_longitudinal_affinity_weighted)
    aph = np.asarray(out.average_precision_ha_weighted)
    pr = np.asarray(out.precision_recall)
    pr_la = np.asarray(out.precision_recall_longitudinal_affinity_weighted)
    pr_ha = np.asarray(out.precision_recall_ha_weighted)
    bd = np.asarray(out.breakdown)
    seconds = time.perf_counter() - t0
    metrics: dict[str, dict] = {}
    for i in range(bd.shape[0]):
        gen, shard, lvl = (int(v) for v in bd[i])
        if gen == breakdown_pb2.Breakdown.OBJECT_TYPE:
            key = f"LEVEL_{lvl}/{_TYPE_NAME[shard + 1]}"
        elif gen == breakdown_pb2.Breakdown.RANGE:
            key = f"LEVEL_{lvl}/{_TYPE_NAME[shard // 3 + 1]}/{_RANGE_NAME[shard % 3]}"
        else:
            continue
        metrics[key] = {
            "LET-AP": float(ap[i]),
            "LET-APL": float(apl[i]),
            "LET-APH": float(aph[i]),
            "precision": pr[i, :, 0].tolist(),
            "recall": pr[i, :, 1].tolist(),
            "precision_la": pr_la[i, :, 0].tolist(),
            "precision_ha": pr_ha[i, :, 0].tolist(),
            # 1.6.x: (precision, recall, TP, FP, FN) per cutoff
            **({k: pr[i, :, 2 + j].tolist() for j, k in enumerate(_COUNTS)} if pr.shape[2] >= 5 else {}),
        }
    return metrics, seconds


def run_official(npz: Path, out_json: Path) -> None:
    """Evaluates the scenes of ``npz`` with the official op; writes LET-AP / APL / APH and curves to JSON."""
    d = dict(np.load(npz))
    metrics, seconds = official_metrics(d)
    Path(out_json).write_text(json.dumps({"seconds": seconds, "wheel": WHEEL, "metrics": metrics}))
    n = len(np.unique(np.concatenate([d["gt_frame"], d["pd_frame"]])))
    print(f"official op: {seconds:.2f} s for {n} frames")


# --------------------------------------------------------------------------------------------------------------
# occdata, and the comparison (project venv)
# --------------------------------------------------------------------------------------------------------------


def run_occdata(d: dict[str, np.ndarray]) -> tuple[dict[str, dict], float, dict[str, float]]:
    """Evaluates the scenes with occdata (all four types, ranges, curves); flat result, seconds and timings."""
    sys.path.insert(0, str(REPO))
    from occdata.eval.let import evaluate_let_arrays

    kw = {
        "gt_num_points": d["gt_num_points"],
        "pred_overlap_nlz": d["pd_nlz"],
        "types": ("VEHICLE", "PEDESTRIAN", "CYCLIST", "SIGN"),
        "ranges": True,
        "curves": True,
    }
    base = (d["gt_frame"], d["gt_box"], d["gt_type"], d["gt_difficulty"])
    pred = (d["pd_frame"], d["pd_box"], d["pd_type"], d["pd_score"])
    evaluate_let_arrays(*(a[:50] for a in base), *(a[:100] for a in pred))  # numba compile / cache load
    timings: dict[str, float] = {}
    evaluate_let_arrays(*base, *pred, timings=timings, **kw)
    t0 = time.perf_counter()
    res = evaluate_let_arrays(*base, *pred, **kw)
    secs = time.perf_counter() - t0
    flat = {}
    for level in ("LEVEL_1", "LEVEL_2"):
        for name, m in res[level].items():
            c = res["pr"][level][name]
            flat[f"{level}/{name}"] = {**{k: m[k] for k in _METRICS}, **{k: c[k] for k in _CURVES + _COUNTS}}
            for r in _RANGE_NAME:
                rc = c["range"][r]
                flat[f"{level}/{name}/{r}"] = {
                    **{k: m["range"][r][k] for k in _METRICS},
                    **{k: rc[k] for k in _CURVES + _COUNTS},
                }
    return flat, secs, timings


def compare(npz: Path, official_json: Path, tol: float) -> int:
    d = dict(np.load(npz))
    off = json.loads(Path(official_json).read_text())
    mine, secs, tm = run_occdata(d)
    n_frames = len(np.unique(np.concatenate([d["gt_frame"], d["pd_frame"]])))
    print(
        f"{n_frames} frames, {d['gt_box'].shape[0]} ground truth boxes ({int((d['gt_num_points'] > 0).sum())} with "
        f"points), {d['pd_box'].shape[0]} predictions; official op {off['seconds']:.2f} s ({off['wheel']}), "
        f"occdata {secs:.2f} s (pairs {tm['pairs']:.2f} s for {int(tm['n_pairs'])}, match {tm['match']:.2f} s, "
        f"curves {tm['curves']:.2f} s)"
    )
    worst = dict.fromkeys((*_METRICS, "curves"), 0.0)
    worst_count = 0
    head = f"{'breakdown':<28}" + "".join(f" {k + ' occ':>12} {k + ' op':>12} {'|d|':>8}" for k in _METRICS)
    print(head + f" {'|dPR|':>8} {'|dN|':>5}")
    for key in sorted(off["metrics"]):
        o, m = off["metrics"][key], mine[key]
        line = f"{key:<28}"
        for k in _METRICS:
            dk = abs(o[k] - m[k])
            worst[k] = max(worst[k], dk)
            line += f" {m[k]:>12.7f} {o[k]:>12.7f} {dk:>8.1e}"
        dpr = max(float(np.max(np.abs(np.asarray(o[k], np.float64) - np.asarray(m[k], np.float64)))) for k in _CURVES)
        worst["curves"] = max(worst["curves"], dpr)
        dn = max(
            (int(np.max(np.abs(np.asarray(o[k], np.int64) - np.asarray(m[k], np.int64)))) for k in _COUNTS if k in o),
            default=0,
        )
        worst_count = max(worst_count, dn)
        print(line + f" {dpr:>8.1e} {dn:>5d}")
    print("largest absolute difference: " + ", ".join(f"{k} {v:.3e}" for k, v in worst.items()), end="")
    print(f"; TP / FP / FN counts {worst_count} (tol {tol:g})")
    return 0 if max(worst.values()) <= tol and worst_count == 0 else 1


def main(argv: list[str] | None = None) -> int:
    return reference_main(argv, __file__, __doc__, make_scenes, run_official, compare)


if __name__ == "__main__":
    sys.exit(main())
