"""The nuScenes detection evaluation (occdata.eval.nuscenes) on a val-sized input, one core, by stage.

    python benchmarks/eval_nuscenes.py [--samples 6019] [--pad-to 500] [--devkit-samples 0]

The scenes of ``benchmarks/eval_nuscenes_reference.py`` (``make_scenes``): ``--samples`` samples with ~40
ground-truth boxes each (bicycle racks in a third), predictions filled up to ``--pad-to`` a sample (the
detectors' fixed outputs; 500 is the limit), written as a results JSON. Timed: ``read`` (the JSON parsed and
checked into arrays, ``read_nuscenes_results``), then ``evaluate_nuscenes``'s stages ``filter``, ``match``
(greedy matching, 10 classes x 4 thresholds) and ``curves`` (errors, 101-point curves, AP, TP). The numba
kernels are compiled before timing. With ``--devkit-samples N``, the devkit (reference venv) evaluates the first
N samples' worth of the same kind of scenes (``eval_nuscenes_reference.py official``), and its seconds are
scaled to ``--samples`` (its cost is linear in the samples: each prediction scans its own sample's boxes).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from eval_nuscenes_reference import DEFAULT_REF_PYTHON, make_scenes, occdata_inputs, write_scenes  # noqa: E402

from occdata.eval.nuscenes import evaluate_nuscenes  # noqa: E402
from occdata.eval.nuscenes_files import read_nuscenes_results  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=6019)
    ap.add_argument("--pad-to", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--devkit-samples", type=int, default=0)
    ap.add_argument("--ref-python", default=DEFAULT_REF_PYTHON)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        small_scenes, small_results = make_scenes(5, seed=1)
        write_scenes(folder / "warm", small_scenes, small_results)
        gt, racks, ego, tokens = occdata_inputs(small_scenes)
        evaluate_nuscenes(gt, read_nuscenes_results(folder / "warm" / "results.json", tokens)[0], ego, racks)

        t0 = time.perf_counter()
        scenes, results = make_scenes(args.samples, args.seed, pad_to=args.pad_to)
        write_scenes(folder / "val", scenes, results)
        del results
        t_make = time.perf_counter() - t0
        gt, racks, ego, tokens = occdata_inputs(scenes)
        path = folder / "val" / "results.json"
        t0 = time.perf_counter()
        pred, meta = read_nuscenes_results(path, tokens)
        t_read = time.perf_counter() - t0
        timings: dict[str, float] = {}
        summary, _ = evaluate_nuscenes(gt, pred, ego, racks, meta=meta, timings=timings)
        print(f"input: {args.samples} samples, {len(gt)} ground-truth boxes ({len(gt) / args.samples:.1f} a sample), "
              f"{len(pred)} predictions ({len(pred) / args.samples:.0f} a sample), results file "
              f"{path.stat().st_size / 2**20:.0f} MiB (made in {t_make:.0f} s)")  # fmt: skip
        stages = {"read": t_read, **timings}
        total = sum(stages.values())
        print("occdata, one core: " + ", ".join(f"{k} {v:.2f} s" for k, v in stages.items()))
        print(f"occdata total {total:.2f} s (evaluation without the JSON: {total - t_read:.2f} s); "
              f"mAP {summary['mean_ap']:.4f}, NDS {summary['nd_score']:.4f}")  # fmt: skip
        if args.devkit_samples:
            small = folder / "devkit"
            write_scenes(small, *make_scenes(args.devkit_samples, args.seed, pad_to=args.pad_to))
            subprocess.run([args.ref_python, str(Path(__file__).parent / "eval_nuscenes_reference.py"), "official",
                            str(small)], check=True)  # fmt: skip
            sec = json.loads((small / "official.json").read_text())["seconds"]
            scale = args.samples / args.devkit_samples
            dev_total = sum(sec.values()) * scale
            print(f"devkit on {args.devkit_samples} samples: " + ", ".join(f"{k} {v:.2f} s" for k, v in sec.items()))
            print(f"devkit scaled to {args.samples} samples: {dev_total:.0f} s "
                  f"(without load_prediction {(sum(sec.values()) - sec['load_prediction']) * scale:.0f} s); "
                  f"occdata {dev_total / total:.0f}x faster")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
