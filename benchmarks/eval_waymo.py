"""Benchmark of occdata's Waymo 3D detection metrics on a Waymo val-sized FRONT-camera set, beside the official op.

Run from the project venv::

    python benchmarks/eval_waymo.py [--frames 40000] [--seed 1] [--ref-python /work/waymo-ref/bin/python]

The scenes are those of ``benchmarks/eval_waymo_reference.py`` (random but realistic: about 20 ground truth
boxes and 50 predictions a frame, misses, duplicates, false positives near and far, reversed headings, points
and difficulty levels). occdata's numba compile (or cache load) is done on a small set first and printed
apart. Then one evaluation (OBJECT_TYPE and RANGE breakdowns, LEVEL_1 / LEVEL_2, the default 101 score
cutoffs) is timed, split into preparing the arrays, the IoUs of every same-frame pair of one type, the
Hungarian matching at every score cutoff with the counting, and the curves and integrations. If the reference
venv exists (see eval_waymo_reference.py), the official op evaluates the same input there, its time is printed
and the two results are compared (largest difference of any AP / APH).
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

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from eval_waymo_reference import DEFAULT_REF_PYTHON, evaluate_scenes, flatten_occdata, make_scenes  # noqa: E402

from occdata.eval.waymo import format_waymo  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=40000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--fp-mean", type=float, default=33.0, help="false positives a frame (sets predictions ~50)")
    ap.add_argument("--ref-python", default=DEFAULT_REF_PYTHON)
    ap.add_argument("--no-official", action="store_true", help="skip the official op even if its venv exists")
    args = ap.parse_args(argv)

    t = time.perf_counter()
    evaluate_scenes(make_scenes(5, seed=99), curves=False)
    print(f"numba compile / cache load: {time.perf_counter() - t:.2f} s")

    t = time.perf_counter()
    d = make_scenes(args.frames, seed=args.seed, fp_mean=args.fp_mean)
    n_frames = len(np.unique(np.concatenate([d["gt_frame"], d["pd_frame"]])))
    print(
        f"scenes: {n_frames} frames, {d['gt_box'].shape[0]} ground truth boxes ({d['gt_box'].shape[0] / n_frames:.1f}"
        f" a frame), {d['pd_box'].shape[0]} predictions ({d['pd_box'].shape[0] / n_frames:.1f} a frame); made in "
        f"{time.perf_counter() - t:.1f} s"
    )

    tm: dict[str, float] = {}
    t = time.perf_counter()
    res = evaluate_scenes(d, timings=tm)
    total = time.perf_counter() - t
    # total holds one extra IoU pass (the profiling one): the evaluation alone is total - iou.
    alone = total - tm["iou"]
    print(f"occdata: {alone:.2f} s on one core ({1e6 * alone / n_frames:.0f} us a frame)")
    print(f"  prepare (checks, frame sort)   {tm['prepare']:7.2f} s")
    print(f"  IoU ({tm['pairs'] / 1e6:.1f} M same-frame pairs) {tm['iou']:7.2f} s   (computed for same-type pairs)")
    print(f"  matching at 101 cutoffs, counts {tm['match']:7.2f} s")
    print(f"  curves and integration         {tm['curves']:7.2f} s")
    print(format_waymo(res))

    if args.no_official or not Path(args.ref_python).exists():
        why = "--no-official" if args.no_official else f"no reference venv at {args.ref_python}"
        print(f"official op: not run ({why})")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        npz = Path(tmp) / "scenes.npz"
        np.savez(npz, **d)
        out = Path(tmp) / "official.json"
        env = {"TF_CPP_MIN_LOG_LEVEL": "2", "PATH": os.environ.get("PATH", "/usr/bin:/bin")}
        ref = Path(__file__).resolve().parent / "eval_waymo_reference.py"
        subprocess.run([args.ref_python, str(ref), "official", str(npz), str(out)], check=True, env=env)
        off = json.loads(out.read_text())
    mine = flatten_occdata(res)
    worst = max(max(abs(o["AP"] - mine[k]["AP"]), abs(o["APH"] - mine[k]["APH"])) for k, o in off["metrics"].items())
    print(
        f"official op ({off['wheel']}, its own thread pool of 10 on {os.cpu_count()} cores): {off['seconds']:.1f} s "
        f"-> occdata {off['seconds'] / alone:.1f}x faster; largest |AP| or |APH| difference: {worst:.2e}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
