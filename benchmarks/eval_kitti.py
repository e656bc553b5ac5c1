"""Time the KITTI evaluation (occdata.eval.kitti) on a KITTI-val-sized set, and print where the time goes.

Method: a synthetic but realistic set is drawn (seeded): 3,769 frames (KITTI val), about 6 labelled objects a
frame (Car 60 %, Pedestrian 12 %, Cyclist 5 %, Van 6 %, Truck 2 %, Person_sitting 1 %, DontCare 14 %), placed
4-75 m ahead (gamma-distributed, mean 24 m) in the camera's field of view with KITTI's sizes, their 2D boxes
the projections of the 3D boxes with KITTI's P2 (1242 x 375), truncation and occlusion drawn as label_2 writes
them; about 40 detections a frame: one to three noisy copies of each object (centre, size and yaw noise
growing with distance, a score that falls with the error) plus false positives anywhere in the field of view
with low scores, of all three classes. Arrays are float32 as the store and a network give them.

One untimed call compiles the numba kernels (or loads them from numba's cache); then --repeat timed calls of
``kitti_pr_curves`` + ``kitti_ap`` (all three default classes, bbox / BEV / 3D / AOS, both overlap sets), with
the process pinned to one core (--cores). Stages: pack (input checks, concatenation, widening of float32), iou
(every per-frame bbox / BEV / 3D overlap and the DontCare overlaps), statistics (the devkit's two matching
passes at every threshold, 54 class x difficulty x metric x overlap-set combinations), curves (ignore rules,
thresholds, precision / recall / AOS arrays) and ap (the sums). Asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from occdata.eval.kitti import format_kitti, kitti_ap, kitti_pr_curves, observation_angle, project_boxes_2d

K = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])
IMAGE_SIZE = (375, 1242)
# the sample frame of a KITTI-like camera: x forward = z_cam, y left = -x_cam, z up = -y_cam, camera 1.65 m up
CAM_TO_FRAME = np.array([[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 1.65], [0, 0, 0, 1.0]])

CLASSES = ["Car", "Pedestrian", "Cyclist", "Van", "Truck", "Person_sitting", "DontCare"]
CLASS_P = [0.60, 0.12, 0.05, 0.06, 0.02, 0.01, 0.14]
SIZES = {  # mean (l, w, h), metres
    "Car": (3.9, 1.6, 1.5),
    "Pedestrian": (0.8, 0.6, 1.75),
    "Cyclist": (1.75, 0.6, 1.7),
    "Van": (5.0, 1.9, 2.2),
    "Truck": (10.0, 2.6, 3.3),
    "Person_sitting": (0.8, 0.6, 1.3),
    "DontCare": (4.0, 2.0, 1.5),
}


def _boxes(rng: np.random.Generator, names: np.ndarray, dist: np.ndarray) -> np.ndarray:
    n = len(names)
    mean = np.array([SIZES[c] for c in names]).reshape(n, 3)
    lwh = mean * rng.normal(1.0, 0.08, size=(n, 3))
    az = rng.uniform(-0.55, 0.55, size=n)  # inside the ~80 degree field of view
    x = dist * np.cos(az)
    y = dist * np.sin(az)
    z = lwh[:, 2] / 2  # on the ground (z = 0 is the road, the camera 1.65 m above)
    yaw = rng.uniform(-np.pi, np.pi, size=n)
    return np.column_stack([x, y, z, lwh, yaw])


def make_set(n_frames: int, n_gt: float, n_pred: float, seed: int) -> tuple[list[dict], list[dict]]:
    """Ground truth and detections per frame, float32 (module docstring)."""
    rng = np.random.default_rng(seed)
    rect_to_frame = CAM_TO_FRAME
    gts, dts = [], []
    for _ in range(n_frames):
        g = max(1, rng.poisson(n_gt))
        names = rng.choice(CLASSES, size=g, p=CLASS_P)
        dist = np.clip(rng.gamma(3.0, 8.0, size=g), 4.0, 75.0)  # KITTI's objects: mostly 10-40 m
        b3 = _boxes(rng, names, dist)
        trunc = np.where(rng.random(g) < 0.8, 0.0, np.round(rng.uniform(0, 0.8, g), 2))
        occ = rng.choice(4, size=g, p=[0.5, 0.3, 0.15, 0.05])
        gts.append(
            {"names": names, "truncation": trunc.astype(np.float32), "occlusion": occ.astype(np.int8), "boxes_3d": b3}
        )
        # true detections: 1-3 noisy copies of each real object
        real = np.flatnonzero(names != "DontCare")
        copies = rng.integers(1, 4, size=len(real))
        src = np.repeat(real, copies)
        scale = 0.02 + dist[src] / 70.0 * 0.08
        noise = rng.normal(size=(len(src), 7)) * np.column_stack(
            [scale * 4, scale * 2, scale, scale, scale, scale, 0.1 + scale]
        )
        det = b3[src] + noise
        det[:, 3:6] = np.abs(det[:, 3:6])
        err = np.linalg.norm(noise[:, :2], axis=1)
        det_names = np.where(
            np.isin(names[src], ["Van", "Truck"]),
            "Car",
            np.where(names[src] == "Person_sitting", "Pedestrian", names[src]),
        )
        score = np.clip(np.exp(-err) * rng.uniform(0.5, 1.0, len(src)), 0.01, 0.99)
        # false positives fill up to about n_pred
        n_fp = max(0, rng.poisson(n_pred) - len(src))
        fp_names = rng.choice(["Car", "Pedestrian", "Cyclist"], size=n_fp, p=[0.6, 0.25, 0.15])
        fp = _boxes(rng, fp_names, np.clip(rng.gamma(3.0, 9.0, size=n_fp), 3.0, 80.0))
        fp_score = rng.uniform(0.01, 0.5, n_fp) ** 2
        b3d = np.concatenate([det, fp])
        dts.append(
            {
                "names": np.concatenate([det_names, fp_names]),
                "boxes_3d": b3d,
                "scores": np.concatenate([score, fp_score]).astype(np.float32),
            }
        )
    # projections and observation angles of every box at once (per frame, the set takes long to draw)
    for frames in (gts, dts):
        boxes = np.concatenate([f["boxes_3d"] for f in frames])
        b2 = np.split(
            project_boxes_2d(boxes, K, CAM_TO_FRAME, IMAGE_SIZE).astype(np.float32),
            np.cumsum([len(f["boxes_3d"]) for f in frames])[:-1],
        )
        alpha = np.split(
            observation_angle(boxes, rect_to_frame).astype(np.float32),
            np.cumsum([len(f["boxes_3d"]) for f in frames])[:-1],
        )
        for f, b, a in zip(frames, b2, alpha, strict=True):
            f["boxes_2d"], f["alpha"], f["boxes_3d"] = b, a, f["boxes_3d"].astype(np.float32)
    return gts, dts


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=3769)
    ap.add_argument("--gt", type=float, default=6.0, help="mean labelled objects a frame (with DontCare)")
    ap.add_argument("--pred", type=float, default=40.0, help="mean detections a frame")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cores", type=int, default=1, help="pin the process to this many cores (0: no pinning)")
    ap.add_argument("--print-result", action="store_true", help="print the devkit-style table")
    args = ap.parse_args(argv)
    if args.cores and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[: args.cores])

    t = time.perf_counter()
    gt, dt = make_set(args.frames, args.gt, args.pred, args.seed)
    make_s = time.perf_counter() - t
    n_gt = sum(len(g["names"]) for g in gt)
    n_dt = sum(len(d["names"]) for d in dt)
    print(
        f"set: {args.frames} frames, {n_gt} labelled objects ({n_gt / args.frames:.1f} a frame), "
        f"{n_dt} detections ({n_dt / args.frames:.1f} a frame); drawn in {make_s:.1f} s"
    )
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"cores available to the process: {cores}; load average {os.getloadavg()[0]:.2f}")

    t = time.perf_counter()
    kitti_ap(kitti_pr_curves(gt[:3], dt[:3]))
    print(f"first call (numba compile or cache load): {time.perf_counter() - t:.2f} s, not counted")

    rows = []
    for _ in range(args.repeat):
        timings: dict[str, float] = {}
        t = time.perf_counter()
        curves = kitti_pr_curves(gt, dt, timings=timings)
        t_ap = time.perf_counter()
        result = kitti_ap(curves)
        end = time.perf_counter()
        timings["ap"] = end - t_ap
        timings["total"] = end - t
        rows.append(timings)
    stages = ["pack", "iou", "statistics", "curves", "ap", "total"]
    print(f"\n{'stage':<12}" + "".join(f"{'run ' + str(i + 1):>10}" for i in range(len(rows))) + f"{'median':>10}")
    for s in stages:
        vals = [r[s] for r in rows]
        print(f"{s:<12}" + "".join(f"{v:>9.3f}s" for v in vals) + f"{statistics.median(vals):>9.3f}s")
    car = result["Car"]["strict"]
    print(
        f"\nCar 3D AP_R40 @0.7 (e/m/h): {', '.join(f'{v:.2f}' for v in car['3d']['AP_R40'])}; "
        f"bbox {', '.join(f'{v:.2f}' for v in car['bbox']['AP_R40'])}"
    )
    if args.print_result:
        print(format_kitti(result))


if __name__ == "__main__":
    main()
