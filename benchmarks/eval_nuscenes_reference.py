"""occdata's nuScenes detection metrics against nuscenes-devkit's own functions, on the same random scenes.

The devkit (nuscenes-devkit 1.2.0) lives in its own venv, never a project dependency. That venv has neither
numba nor occdata's other dependencies, so the script runs from the project venv and runs the devkit's step in
the reference venv by itself (the same file, only numpy and the devkit imported there)::

    python benchmarks/eval_nuscenes_reference.py [--samples 300] [--seed 0] [--ref-python /work/venv-nusc/bin/python]

Steps, each also a sub-command: ``make DIR`` writes the scenes (``scenes.npz``: ground truth, ego poses, bicycle
racks, sample tokens; ``results.json``: the predictions as a nuScenes results file); ``official DIR`` (reference
venv) evaluates them with the devkit: ``load_prediction`` reads the results file, the ground truth becomes
``DetectionBox`` es, a stand-in for the ``NuScenes`` object (``get`` of the sample, sample_data, ego_pose and
sample_annotation records the loaders read) serves ``add_center_dist`` and ``filter_eval_boxes``, and
``DetectionEval.evaluate`` (``accumulate``, ``calc_ap``, ``calc_tp``, ``DetectionMetrics``) runs on them; it
writes ``official.json`` (``metrics_summary`` and ``metrics_details`` as the devkit serializes them, and its
seconds by stage). ``compare DIR`` evaluates the same files with occdata (``read_nuscenes_results``,
``evaluate_nuscenes``) and prints the largest difference of every kind of number (APs, TP errors, the summaries,
every 101-point curve), and how many are bit-identical. Exit status 1 if a difference exceeds ``--tol`` (1e-9).

The ground truth's velocities are given (the devkit's ``box_velocity`` of the annotations is the converter's
business, not the evaluation's).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_REF_PYTHON = "/work/venv-nusc/bin/python"

CLASSES = (
    "car", "truck", "bus", "trailer", "construction_vehicle", "pedestrian", "motorcycle", "bicycle",
    "traffic_cone", "barrier",
)  # fmt: skip
ATTRIBUTES = (
    "pedestrian.moving", "pedestrian.sitting_lying_down", "pedestrian.standing", "cycle.with_rider",
    "cycle.without_rider", "vehicle.moving", "vehicle.parked", "vehicle.stopped",
)  # fmt: skip
# the attributes a class's annotations carry (detection/utils.py), as indices into ATTRIBUTES
_CLASS_ATTRIBUTES = {0: (5, 6, 7), 1: (5, 6, 7), 2: (5, 6, 7), 3: (5, 6, 7), 4: (5, 6, 7), 5: (0, 1, 2), 6: (3, 4),
                     7: (3, 4), 8: (), 9: ()}  # fmt: skip
_CATEGORY = ("vehicle.car", "vehicle.truck", "vehicle.bus.rigid", "vehicle.trailer", "vehicle.construction",
             "human.pedestrian.adult", "vehicle.motorcycle", "vehicle.bicycle", "movable_object.trafficcone",
             "movable_object.barrier")  # fmt: skip
_CLASS_P = np.array([0.42, 0.08, 0.015, 0.025, 0.015, 0.2, 0.012, 0.013, 0.09, 0.11])
_SIZE_WLH = np.array([[1.95, 4.6, 1.7], [2.5, 6.9, 2.8], [2.9, 11.0, 3.5], [2.9, 12.3, 3.9], [2.8, 6.4, 3.2],
                      [0.67, 0.73, 1.77], [0.77, 2.1, 1.47], [0.6, 1.7, 1.28], [0.41, 0.41, 1.07],
                      [2.5, 0.5, 0.98]])  # fmt: skip
_SPEED = np.array([6.0, 5.0, 5.0, 2.0, 0.5, 1.2, 5.0, 3.0, 0.0, 0.0])


def _quaternion(yaw: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], axis=-1)


def make_scenes(n_samples: int, seed: int = 0, gt_mean: float = 40.0, fp_mean: float = 20.0, pad_to: int = 0):
    """Random nuScenes-like samples: ground truth, ego poses, bicycle racks, and a results file's predictions.

    Ground truth: Poisson(``gt_mean``) boxes a sample around the ego position (global frame, ego at random
    positions within 2 km, z 0), centres up to 70 m away in x-y (so that every class range cuts some), the
    classes in nuScenes' proportions with their typical sizes (15 % spread), any yaw, velocities by class (10 %
    unknown: NaN), attributes of the class (3 % none), LiDAR + radar point counts falling with range (8 % zero).
    A third of the samples have one or two bicycle racks with bicycles and motorcycles parked in them (and some
    next to them). Predictions: each box found with probability 0.85, its centre off by 0.05-3 m (every
    threshold's matches and misses), size, yaw (6 % reversed), velocity and attribute perturbed, 3 % of another
    class, 6 % duplicated; Poisson(``fp_mean``) false positives; scores from Beta distributions, 8 % rounded to
    0.1 (ties across samples); 20 % of the quaternions not of unit norm; a third of the samples' predictions
    shuffled. With ``pad_to``, each sample is filled up with low-score false positives to that many boxes
    (the detectors' fixed 300 / 500 outputs). The samples are listed in the results file in another order
    than the split.

    Returns
    -------
    scenes : dict of np.ndarray: ``tokens`` (S,) str, ``ego`` (S, 3), ground truth ``gt_sample`` (G,) int64,
        ``gt_translation`` (G, 3), ``gt_size`` (G, 3) wlh, ``gt_rotation`` (G, 4), ``gt_velocity`` (G, 2),
        ``gt_label`` (G,), ``gt_attribute`` (G,) (-1 none), ``gt_num_pts`` (G,); racks ``rack_sample``,
        ``rack_translation``, ``rack_size``, ``rack_rotation``.
    results : the results file's content (``meta`` and ``results``).
    """
    rng = np.random.default_rng(seed)
    tokens = np.array([f"{v:032x}" for v in rng.integers(0, 2**62, size=n_samples)])
    ego = np.zeros((n_samples, 3))
    ego[:, :2] = rng.uniform(-2000, 2000, size=(n_samples, 2))
    n_gt = rng.poisson(gt_mean, size=n_samples)
    sample = np.repeat(np.arange(n_samples), n_gt)
    g = len(sample)
    label = rng.choice(10, size=g, p=_CLASS_P / _CLASS_P.sum())
    r = 70 * np.sqrt(rng.uniform(0.0004, 1, size=g))
    phi = rng.uniform(-np.pi, np.pi, size=g)
    trans = ego[sample] + np.stack([r * np.cos(phi), r * np.sin(phi), rng.normal(1.0, 0.4, size=g)], axis=-1)
    size = _SIZE_WLH[label] * rng.uniform(0.85, 1.15, size=(g, 3))
    yaw = rng.uniform(-np.pi, np.pi, size=g)
    speed = _SPEED[label] * rng.exponential(1.0, size=g)
    vel = np.stack([speed * np.cos(yaw), speed * np.sin(yaw)], axis=-1)
    vel[rng.uniform(size=g) < 0.1] = np.nan
    attr = np.full(g, -1)
    for c, choices in _CLASS_ATTRIBUTES.items():
        idx = np.flatnonzero(label == c)
        if choices:
            attr[idx] = rng.choice(choices, size=len(idx))
    attr[rng.uniform(size=g) < 0.03] = -1
    pts = rng.poisson(np.maximum(400 * np.exp(-r / 15), 0.3))
    pts[rng.uniform(size=g) < 0.08] = 0

    # bicycle racks, with cycles parked inside (centres within the rack) and next to them
    rack_sample = np.flatnonzero(rng.uniform(size=n_samples) < 0.33)
    rack_sample = np.concatenate([rack_sample, rack_sample[rng.uniform(size=len(rack_sample)) < 0.4]])
    nr = len(rack_sample)
    rr = rng.uniform(3, 45, size=nr)
    rphi = rng.uniform(-np.pi, np.pi, size=nr)
    rack_trans = ego[rack_sample] + np.stack([rr * np.cos(rphi), rr * np.sin(rphi), np.full(nr, 0.6)], axis=-1)
    rack_size = np.stack([rng.uniform(1.5, 3, nr), rng.uniform(3, 9, nr), rng.uniform(0.9, 1.4, nr)], axis=-1)
    rack_yaw = rng.uniform(-np.pi, np.pi, size=nr)
    rack_rot = _quaternion(rack_yaw)
    parked = []
    for k in range(nr):
        for _ in range(rng.integers(1, 5)):
            # local (x along the rack's length, y across, z up); 25 % just outside
            outside = rng.uniform() < 0.25
            lx = rng.uniform(-0.5, 0.5) * rack_size[k, 1] * (1.6 if outside else 0.95)
            ly = rng.uniform(-0.5, 0.5) * rack_size[k, 0] * 0.9
            lz = rng.uniform(-0.4, 0.4) * rack_size[k, 2]
            c, s = math.cos(rack_yaw[k]), math.sin(rack_yaw[k])
            centre = rack_trans[k] + np.array([c * lx - s * ly, s * lx + c * ly, lz])
            parked.append((rack_sample[k], centre, 7 if rng.uniform() < 0.8 else 6))
    if parked:
        ps = np.array([p[0] for p in parked])
        sample = np.concatenate([sample, ps])
        label = np.concatenate([label, [p[2] for p in parked]])
        trans = np.concatenate([trans, [p[1] for p in parked]])
        size = np.concatenate([size, _SIZE_WLH[[p[2] for p in parked]]])
        yaw = np.concatenate([yaw, rng.uniform(-np.pi, np.pi, len(parked))])
        vel = np.concatenate([vel, np.zeros((len(parked), 2))])
        attr = np.concatenate([attr, np.full(len(parked), 4)])
        pts = np.concatenate([pts, rng.integers(1, 30, len(parked))])
    order = np.lexsort((rng.uniform(size=len(sample)), sample))  # by sample, random order inside
    sample, label, trans, size, yaw, vel, attr, pts = (
        a[order] for a in (sample, label, trans, size, yaw, vel, attr, pts)
    )
    g = len(sample)
    scenes = {
        "tokens": tokens, "ego": ego, "gt_sample": sample, "gt_translation": trans, "gt_size": size,
        "gt_rotation": _quaternion(yaw), "gt_velocity": vel, "gt_label": label, "gt_attribute": attr,
        "gt_num_pts": pts, "rack_sample": rack_sample, "rack_translation": rack_trans, "rack_size": rack_size,
        "rack_rotation": rack_rot,
    }  # fmt: skip

    # predictions
    found = rng.uniform(size=g) < 0.85
    dup = found & (rng.uniform(size=g) < 0.06)
    src = np.concatenate([np.flatnonzero(found), np.flatnonzero(dup)])
    p = len(src)
    dist = rng.choice([0.05, 0.3, 0.8, 1.5, 3.0], size=p, p=[0.2, 0.35, 0.25, 0.15, 0.05]) * rng.uniform(0, 1, p)
    ang = rng.uniform(-np.pi, np.pi, size=p)
    p_trans = trans[src] + np.stack([dist * np.cos(ang), dist * np.sin(ang), rng.normal(0, 0.2, p)], axis=-1)
    p_size = size[src] * rng.uniform(0.7, 1.3, size=(p, 3))
    p_yaw = yaw[src] + rng.normal(0, 0.15, p) + np.where(rng.uniform(size=p) < 0.06, np.pi, 0)
    p_vel = np.nan_to_num(vel[src]) + rng.normal(0, 0.8, size=(p, 2))
    p_label = label[src].copy()
    wrong = rng.uniform(size=p) < 0.03
    p_label[wrong] = rng.integers(0, 10, wrong.sum())
    p_attr = attr[src].copy()
    flip = rng.uniform(size=p) < 0.2
    for i in np.flatnonzero(flip | (p_attr < 0) | wrong):
        choices = _CLASS_ATTRIBUTES[p_label[i]]
        p_attr[i] = rng.choice(choices) if choices else -1
    p_score = rng.beta(5, 2, size=p)
    p_sample = sample[src]
    # false positives
    n_fp = rng.poisson(fp_mean, size=n_samples)
    f_sample = np.repeat(np.arange(n_samples), n_fp)
    f = len(f_sample)
    fr = 60 * np.sqrt(rng.uniform(0.001, 1, f))
    fphi = rng.uniform(-np.pi, np.pi, f)
    f_label = rng.choice(10, size=f, p=_CLASS_P / _CLASS_P.sum())
    f_trans = ego[f_sample] + np.stack([fr * np.cos(fphi), fr * np.sin(fphi), np.ones(f)], axis=-1)
    f_attr = np.array([rng.choice(_CLASS_ATTRIBUTES[c]) if _CLASS_ATTRIBUTES[c] else -1 for c in f_label], dtype=int)
    cat = {
        "sample": np.concatenate([p_sample, f_sample]),
        "translation": np.concatenate([p_trans, f_trans]),
        "size": np.concatenate([p_size, _SIZE_WLH[f_label] * rng.uniform(0.8, 1.2, (f, 3))]),
        "yaw": np.concatenate([p_yaw, rng.uniform(-np.pi, np.pi, f)]),
        "velocity": np.concatenate([p_vel, rng.normal(0, 2, (f, 2))]),
        "label": np.concatenate([p_label, f_label]),
        "attribute": np.concatenate([p_attr, f_attr]),
        "score": np.concatenate([p_score, rng.beta(2, 5, f)]),
    }
    if pad_to:
        counts = np.bincount(cat["sample"], minlength=n_samples)
        need = np.maximum(pad_to - counts, 0)
        e_sample = np.repeat(np.arange(n_samples), need)
        e = len(e_sample)
        er = 70 * np.sqrt(rng.uniform(0.001, 1, e))
        ephi = rng.uniform(-np.pi, np.pi, e)
        e_label = rng.choice(10, size=e, p=_CLASS_P / _CLASS_P.sum())
        extra = {
            "sample": e_sample,
            "translation": ego[e_sample] + np.stack([er * np.cos(ephi), er * np.sin(ephi), np.ones(e)], axis=-1),
            "size": _SIZE_WLH[e_label] * rng.uniform(0.8, 1.2, (e, 3)),
            "yaw": rng.uniform(-np.pi, np.pi, e),
            "velocity": rng.normal(0, 2, (e, 2)),
            "label": e_label,
            "attribute": np.array([_CLASS_ATTRIBUTES[c][0] if _CLASS_ATTRIBUTES[c] else -1 for c in e_label]),
            "score": rng.uniform(0, 0.1, e),
        }
        cat = {k: np.concatenate([cat[k], extra[k]]) for k in cat}
    ties = rng.uniform(size=len(cat["score"])) < 0.08
    cat["score"][ties] = np.round(cat["score"][ties], 1)
    rot = _quaternion(cat["yaw"])
    scaled = rng.uniform(size=len(rot)) < 0.2
    rot[scaled] *= rng.uniform(0.5, 2.0, size=(scaled.sum(), 1))

    per_sample: list[list[dict]] = [[] for _ in range(n_samples)]
    for i in range(len(cat["sample"])):
        s = int(cat["sample"][i])
        a = int(cat["attribute"][i])
        per_sample[s].append(
            {
                "sample_token": str(tokens[s]),
                "translation": cat["translation"][i].tolist(),
                "size": cat["size"][i].tolist(),
                "rotation": rot[i].tolist(),
                "velocity": cat["velocity"][i].tolist(),
                "detection_name": CLASSES[cat["label"][i]],
                "detection_score": float(cat["score"][i]),
                "attribute_name": ATTRIBUTES[a] if a >= 0 else "",
            }
        )
    for s in range(n_samples):
        if rng.uniform() < 0.33:
            rng.shuffle(per_sample[s])
        else:  # as detectors write them: by score
            per_sample[s].sort(key=lambda b: -b["detection_score"])
    listed = rng.permutation(n_samples)
    meta = {"use_camera": True, "use_lidar": False, "use_radar": False, "use_map": False, "use_external": False}
    results = {"meta": meta, "results": {str(tokens[s]): per_sample[s] for s in listed}}
    return scenes, results


def write_scenes(folder: Path, scenes: dict, results: dict) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    np.savez(folder / "scenes.npz", **scenes)
    (folder / "results.json").write_text(json.dumps(results))


# --------------------------------------------------------------------------------------------------------------
# The devkit's side (reference venv: numpy and nuscenes only)
# --------------------------------------------------------------------------------------------------------------


class _NuscStandIn:
    """What ``add_center_dist`` and ``filter_eval_boxes`` read of a ``NuScenes`` object: ``get(table, token)``."""

    def __init__(self, scenes):
        self.tables = {"sample": {}, "sample_data": {}, "ego_pose": {}, "sample_annotation": {}}
        anns: dict[int, list[str]] = {s: [] for s in range(len(scenes["tokens"]))}
        for i, s in enumerate(scenes["gt_sample"].tolist()):
            tok = f"ann{i}"
            anns[s].append(tok)
            self.tables["sample_annotation"][tok] = {"category_name": _CATEGORY[scenes["gt_label"][i]]}
        for k, s in enumerate(scenes["rack_sample"].tolist()):
            tok = f"rack{k}"
            anns[s].append(tok)
            self.tables["sample_annotation"][tok] = {
                "category_name": "static_object.bicycle_rack",
                "translation": scenes["rack_translation"][k].tolist(),
                "size": scenes["rack_size"][k].tolist(),
                "rotation": scenes["rack_rotation"][k].tolist(),
            }
        for s, token in enumerate(scenes["tokens"].tolist()):
            self.tables["sample"][token] = {"data": {"LIDAR_TOP": f"sd{s}"}, "anns": anns[s]}
            self.tables["sample_data"][f"sd{s}"] = {"ego_pose_token": f"ep{s}"}
            self.tables["ego_pose"][f"ep{s}"] = {"translation": scenes["ego"][s].tolist()}

    def get(self, table: str, token: str) -> dict:
        return self.tables[table][token]


def official(folder: Path) -> None:
    """Evaluate ``folder``'s scenes with the devkit; write ``official.json``."""
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.common.data_classes import EvalBoxes
    from nuscenes.eval.common.loaders import add_center_dist, filter_eval_boxes, load_prediction
    from nuscenes.eval.detection.data_classes import DetectionBox
    from nuscenes.eval.detection.evaluate import DetectionEval

    scenes = dict(np.load(folder / "scenes.npz"))
    cfg = config_factory("detection_cvpr_2019")
    t0 = time.perf_counter()
    pred, meta = load_prediction(str(folder / "results.json"), cfg.max_boxes_per_sample, DetectionBox)
    t_load = time.perf_counter()
    gt = EvalBoxes()
    tokens = scenes["tokens"].tolist()
    per: list[list] = [[] for _ in tokens]
    for i, s in enumerate(scenes["gt_sample"].tolist()):
        a = int(scenes["gt_attribute"][i])
        per[s].append(
            DetectionBox(
                sample_token=tokens[s],
                translation=tuple(scenes["gt_translation"][i].tolist()),
                size=tuple(scenes["gt_size"][i].tolist()),
                rotation=tuple(scenes["gt_rotation"][i].tolist()),
                velocity=tuple(scenes["gt_velocity"][i].tolist()),
                num_pts=int(scenes["gt_num_pts"][i]),
                detection_name=CLASSES[scenes["gt_label"][i]],
                detection_score=-1.0,
                attribute_name=ATTRIBUTES[a] if a >= 0 else "",
            )
        )
    for s, token in enumerate(tokens):
        gt.add_boxes(token, per[s])
    assert set(pred.sample_tokens) == set(gt.sample_tokens)
    nusc = _NuscStandIn(scenes)
    t1 = time.perf_counter()
    pred = filter_eval_boxes(nusc, add_center_dist(nusc, pred), cfg.class_range)
    gt = filter_eval_boxes(nusc, add_center_dist(nusc, gt), cfg.class_range)
    t_filter = time.perf_counter()
    ev = DetectionEval.__new__(DetectionEval)  # the evaluation of loaded boxes, without a dataroot
    ev.cfg, ev.gt_boxes, ev.pred_boxes, ev.verbose = cfg, gt, pred, False
    metrics, md_list = ev.evaluate()
    t_eval = time.perf_counter()
    summary = metrics.serialize()
    summary["meta"] = meta
    seconds = {"load_prediction": t_load - t0, "filter": t_filter - t1, "evaluate": t_eval - t_filter}
    out = {"summary": summary, "details": md_list.serialize(), "seconds": seconds}
    (folder / "official.json").write_text(json.dumps(out))


# --------------------------------------------------------------------------------------------------------------
# occdata's side (project venv)
# --------------------------------------------------------------------------------------------------------------


def occdata_inputs(scenes: dict):
    """The scenes as occdata's arrays: (ground truth, racks, ego translation, sample tokens)."""
    sys.path.insert(0, str(REPO))
    from occdata.eval.nuscenes import BikeRacks, NuscenesBoxes, quaternion_yaw

    gt = NuscenesBoxes(
        sample=scenes["gt_sample"],
        translation=scenes["gt_translation"],
        size=scenes["gt_size"],
        yaw=quaternion_yaw(scenes["gt_rotation"]),
        velocity=scenes["gt_velocity"],
        label=scenes["gt_label"],
        attribute=scenes["gt_attribute"],
        num_pts=scenes["gt_num_pts"],
    )
    racks = BikeRacks(scenes["rack_sample"], scenes["rack_translation"], scenes["rack_size"], scenes["rack_rotation"])
    return gt, racks, scenes["ego"], scenes["tokens"].tolist()


def ours(folder: Path, timings: dict | None = None):
    """occdata's summary and details of ``folder``'s scenes."""
    sys.path.insert(0, str(REPO))
    from occdata.eval.nuscenes import evaluate_nuscenes
    from occdata.eval.nuscenes_files import read_nuscenes_results

    scenes = dict(np.load(folder / "scenes.npz"))
    gt, racks, ego, tokens = occdata_inputs(scenes)
    t0 = time.perf_counter()
    pred, meta = read_nuscenes_results(folder / "results.json", tokens)
    if timings is not None:
        timings["read"] = time.perf_counter() - t0
    return evaluate_nuscenes(gt, pred, ego, racks, meta=meta, timings=timings)


def _diff(a, b) -> tuple[float, bool]:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    both_nan = np.isnan(a) & np.isnan(b)
    if (np.isnan(a) != np.isnan(b)).any():
        return math.inf, False
    d = np.where(both_nan, 0.0, np.abs(a - b))
    return float(d.max()) if d.size else 0.0, bool(((a == b) | both_nan).all())


def compare(folder: Path, tol: float) -> int:
    """Print the largest difference of every kind of number; 1 if one exceeds ``tol``."""
    sys.path.insert(0, str(REPO))
    from occdata.eval.nuscenes import details_json, format_nuscenes

    ref = json.loads((folder / "official.json").read_text())
    t = {}
    summary, details = ours(folder, t)
    ours_json = json.loads(json.dumps({"summary": summary, "details": details_json(details)}))
    rs, os_ = ref["summary"], ours_json["summary"]
    rows = []

    def row(name, pairs):
        worst, same, n = 0.0, 0, 0
        for a, b in pairs:
            d, eq = _diff(a, b)
            worst, same, n = max(worst, d), same + eq, n + 1
        rows.append((name, n, same, worst))

    row(
        "label_aps",
        [(rs["label_aps"][c][k], os_["label_aps"][c][k]) for c in rs["label_aps"] for k in rs["label_aps"][c]],
    )
    tpe = "label_tp_errors"
    row(tpe, [(rs[tpe][c][m], os_[tpe][c][m]) for c in rs[tpe] for m in rs[tpe][c]])
    row("mean_dist_aps", [(rs["mean_dist_aps"][c], os_["mean_dist_aps"][c]) for c in rs["mean_dist_aps"]])
    row("mean_ap, nd_score", [(rs["mean_ap"], os_["mean_ap"]), (rs["nd_score"], os_["nd_score"])])
    row("tp_errors, tp_scores", [(rs[k][m], os_[k][m]) for k in ("tp_errors", "tp_scores") for m in rs[k]])
    for field in ("precision", "confidence", "trans_err", "vel_err", "scale_err", "orient_err", "attr_err"):
        row(f"curves: {field}", [(ref["details"][k][field], ours_json["details"][k][field]) for k in ref["details"]])
    keys_ok = list(rs) == [k for k in os_ if k in rs] and set(rs) == set(os_) and rs["cfg"] == os_["cfg"]
    print(format_nuscenes(summary))
    print(f"{'quantity':<24}{'numbers':>9}{'identical':>11}{'largest difference':>20}")
    for name, n, same, worst in rows:
        print(f"{name:<24}{n:>9}{same:>11}{worst:>20.3g}")
    print(f"summary keys and cfg as the devkit's: {keys_ok}")
    print("seconds: devkit " + ", ".join(f"{k} {v:.2f}" for k, v in ref["seconds"].items()))
    print("seconds: occdata " + ", ".join(f"{k} {v:.2f}" for k, v in t.items()))
    return 0 if keys_ok and all(r[3] <= tol for r in rows) else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("step", nargs="?", choices=("all", "make", "official", "compare"), default="all")
    ap.add_argument("folder", nargs="?", type=Path)
    ap.add_argument("--samples", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pad-to", type=int, default=0, help="fill every sample up to this many predictions")
    ap.add_argument("--ref-python", default=DEFAULT_REF_PYTHON)
    ap.add_argument("--tol", type=float, default=1e-9)
    args = ap.parse_args(argv)
    if args.step == "make":
        write_scenes(args.folder, *make_scenes(args.samples, args.seed, pad_to=args.pad_to))
        return 0
    if args.step == "official":
        official(args.folder)
        return 0
    if args.step == "compare":
        return compare(args.folder, args.tol)
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.folder or Path(tmp)
        write_scenes(folder, *make_scenes(args.samples, args.seed, pad_to=args.pad_to))
        subprocess.run([args.ref_python, __file__, "official", str(folder)], check=True)
        return compare(folder, args.tol)


if __name__ == "__main__":
    sys.exit(main())
