"""``occdata eval STORE RESULTS.json --metric nuscenes`` against nuscenes-devkit's ``DetectionEval`` on the same
dataroot: the store's ground truth (converted by ``occdata convert nuscenes``) against the devkit's own loading of
the same tables (``load_gt``: categories, attributes, ``box_velocity``, point counts; ``add_center_dist`` from the
LiDAR key frame's ego pose; ``filter_eval_boxes`` with the bicycle racks), scored on the same results file.

The devkit lives in its own venv (never a project dependency); the script runs from the project venv and runs the
devkit's step there itself::

    python benchmarks/nuscenes_store_reference.py [--scenes 4] [--samples 6] [--ref-python /work/venv-nusc/bin/python]

Steps (each also a sub-command): ``make DIR`` writes a simulated set in the official layout (``occdata synth
nuscenes``), converts it, and writes ``results.json``: the mini_val ground truth as the store gives it, moved by
seeded noise (centres, sizes, yaws, velocities), some boxes dropped, false positives added, scores shuffled;
``official DIR`` (reference venv) runs ``DetectionEval(..., eval_set="mini_val").main()`` and keeps its
``metrics_summary.json``; ``compare DIR`` scores the same file with occdata and prints the largest difference of
every number of the summary. Exit status 1 if one exceeds ``--tol``.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

DEFAULT_REF_PYTHON = "/work/venv-nusc/bin/python"


def make(folder: Path, scenes: int, samples: int, seed: int) -> None:
    from occdata.cli.main import main as occdata
    from occdata.eval.nuscenes import NuscenesBoxes
    from occdata.eval.nuscenes_files import write_nuscenes_results
    from occdata.eval.nuscenes_store import ground_truth
    from occdata.store import Store

    root, store = folder / "root", folder / "store"
    args = ["synth", "nuscenes", str(root), "--scenes", str(scenes), "--samples", str(samples), "--no-progress"]
    assert occdata(args) == 0
    assert occdata(["convert", "nuscenes", str(root), str(store), "--version", "v1.0-mini", "--no-progress"]) == 0
    truth = ground_truth(Store(store), "mini_val")
    gt, rng = truth.boxes, np.random.default_rng(seed)
    keep = rng.random(len(gt)) > 0.15
    n = int(keep.sum())
    moved = NuscenesBoxes(
        sample=gt.sample[keep],
        translation=gt.translation[keep] + rng.normal(0, 0.6, (n, 3)),
        size=gt.size[keep] * rng.uniform(0.8, 1.2, (n, 3)),
        yaw=gt.yaw[keep] + rng.normal(0, 0.3, n),
        velocity=np.nan_to_num(gt.velocity[keep]) + rng.normal(0, 0.5, (n, 2)),
        label=gt.label[keep],
        attribute=gt.attribute[keep],
        score=rng.random(n),
    )
    m = max(1, len(gt) // 4)  # false positives near the ego, of any class
    ego = truth.ego_translation[rng.integers(0, len(truth.sample_tokens), m)]
    false = NuscenesBoxes(
        sample=rng.integers(0, len(truth.sample_tokens), m),
        translation=ego + rng.uniform(-30, 30, (m, 3)) * [1, 1, 0.05],
        size=rng.uniform(0.5, 5, (m, 3)),
        yaw=rng.uniform(-math.pi, math.pi, m),
        velocity=rng.normal(0, 1, (m, 2)),
        label=rng.integers(0, 10, m),
        attribute=np.full(m, -1),
        score=rng.random(m) * 0.5,
    )
    pred = NuscenesBoxes(
        **{f: np.concatenate([getattr(moved, f), getattr(false, f)]) for f in ("sample", "translation", "size", "yaw",
                                                                             "velocity", "label", "attribute", "score")}
    )  # fmt: skip
    # a false positive's attribute must suit its class for the devkit's checks: none is always allowed
    write_nuscenes_results(folder / "results.json", truth.sample_tokens, pred)
    print(f"{len(truth.sample_tokens)} mini_val samples, {len(gt)} ground-truth boxes, {len(pred)} predictions")


def official(folder: Path) -> None:  # runs in the reference venv: numpy and the devkit only
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.detection.evaluate import DetectionEval
    from nuscenes.nuscenes import NuScenes

    nusc = NuScenes(version="v1.0-mini", dataroot=str(folder / "root"), verbose=False)
    out = folder / "official"
    ev = DetectionEval(
        nusc, config_factory("detection_cvpr_2019"), str(folder / "results.json"), "mini_val", str(out), verbose=False
    )
    ev.main(render_curves=False)


def _flatten(prefix: str, value, out: dict) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        out[prefix] = float(value)


def compare(folder: Path, tol: float) -> int:
    from occdata.eval.nuscenes import evaluate_nuscenes
    from occdata.eval.nuscenes_files import read_nuscenes_results
    from occdata.eval.nuscenes_store import ground_truth
    from occdata.store import Store

    truth = ground_truth(Store(folder / "store"), "mini_val")
    pred, meta = read_nuscenes_results(folder / "results.json", truth.sample_tokens)
    ours, _ = evaluate_nuscenes(truth.boxes, pred, truth.ego_translation, truth.racks, meta=meta)
    theirs = json.loads((folder / "official" / "metrics_summary.json").read_text())
    a, b = {}, {}
    for key in ("mean_ap", "nd_score", "label_aps", "label_tp_errors", "tp_errors", "mean_dist_aps", "tp_scores"):
        _flatten(key, json.loads(json.dumps(ours[key])), a)
        _flatten(key, theirs[key], b)
    worst, identical, keys = 0.0, 0, sorted(set(a) | set(b))
    for k in keys:
        x, y = a.get(k, math.nan), b.get(k, math.nan)
        if math.isnan(x) and math.isnan(y):
            identical += 1
            continue
        d = abs(x - y)
        identical += d == 0
        worst = max(worst, d if not math.isnan(d) else math.inf)
        if d > tol or math.isnan(d):
            print(f"  {k}: occdata {x!r}, devkit {y!r}")
    print(f"mAP {ours['mean_ap']:.6f} (devkit {theirs['mean_ap']:.6f}), NDS {ours['nd_score']:.6f} "
          f"(devkit {theirs['nd_score']:.6f}); {identical} of {len(keys)} numbers identical, largest difference "
          f"{worst:.3g}")  # fmt: skip
    return int(worst > tol)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("step", nargs="?", choices=("make", "official", "compare"), default=None)
    ap.add_argument("folder", nargs="?", type=Path, default=None)
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--samples", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tol", type=float, default=1e-9)
    ap.add_argument("--ref-python", default=DEFAULT_REF_PYTHON)
    args = ap.parse_args(argv)
    if args.step == "official":
        official(args.folder)
        return 0
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    if args.step == "make":
        make(args.folder, args.scenes, args.samples, args.seed)
        return 0
    if args.step == "compare":
        return compare(args.folder, args.tol)
    with tempfile.TemporaryDirectory(prefix="occdata-nuscenes-ref-") as tmp:
        folder = Path(tmp)
        make(folder, args.scenes, args.samples, args.seed)
        subprocess.run([args.ref_python, __file__, "official", str(folder)], check=True)
        return compare(folder, args.tol)


if __name__ == "__main__":
    sys.exit(main())
