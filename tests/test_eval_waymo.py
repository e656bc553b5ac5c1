"""Waymo 3D detection metrics (occdata.eval.waymo): hand-computed cases and numbers of the official op."""

from __future__ import annotations

import math

import numpy as np
import pytest

from occdata.eval.waymo import (
    WAYMO_IOU,
    FrameBoxes,
    box3d_iou,
    detection_levels,
    evaluate_waymo,
    evaluate_waymo_arrays,
    format_waymo,
    heading_accuracy,
    match_hungarian,
    mean_average_precision,
    score_cutoffs,
)

V, P, S, C = 1, 2, 3, 4  # Waymo label types: VEHICLE, PEDESTRIAN, SIGN, CYCLIST


def veh(x, y=0.0, heading=0.0, z=1.0, l=4.0, w=2.0, h=1.5):
    return [x, y, z, l, w, h, heading]


def frame(fid, gt, gt_types, preds, pred_types, scores, difficulty=None, points=None):
    gt = np.asarray(gt, dtype=np.float64).reshape(-1, 7)
    preds = np.asarray(preds, dtype=np.float64).reshape(-1, 7)
    diff = np.ones(len(gt), dtype=np.int64) if difficulty is None else np.asarray(difficulty)
    pts = None if points is None else np.asarray(points)
    return FrameBoxes(fid, gt, gt_types, diff, preds, pred_types, np.asarray(scores, float), gt_num_points=pts)


# ---------------------------------------------------------------------------------------------------------------
# IoU, heading accuracy, the integration
# ---------------------------------------------------------------------------------------------------------------


def test_iou_exact_cases():
    a = np.array([veh(10.0)])
    # Shifted by half the length along the heading: intersection 2 x 2 x 1.5 of two 4 x 2 x 1.5 boxes -> 1/3.
    assert box3d_iou(a, np.array([veh(12.0)]))[0, 0] == pytest.approx(1 / 3, abs=1e-12)
    # The same box turned by pi: the same box.
    assert box3d_iou(a, np.array([veh(10.0, heading=math.pi)]))[0, 0] == pytest.approx(1.0, abs=1e-12)
    # A 2 x 2 square and itself turned 45 deg: the octagon of area 8 (sqrt 2 - 1); IoU 1 / sqrt 2.
    sq = np.array([veh(0.0, l=2.0, w=2.0)])
    assert box3d_iou(sq, np.array([veh(0.0, l=2.0, w=2.0, heading=math.pi / 4)]))[0, 0] == pytest.approx(
        1 / math.sqrt(2), abs=1e-12
    )
    # Half the height overlapping: 1/3 again; touching faces and disjoint heights: 0.
    assert box3d_iou(a, np.array([veh(10.0, z=1.75)]))[0, 0] == pytest.approx(1 / 3, abs=1e-12)
    assert box3d_iou(a, np.array([veh(14.0)]))[0, 0] == 0.0
    assert box3d_iou(a, np.array([veh(10.0, z=3.0)]))[0, 0] == 0.0
    # Tiny boxes (a side <= 1 cm) have IoU 0, as in iou.cc.
    assert box3d_iou(np.array([veh(0.0, w=0.005)]), np.array([veh(0.0, w=0.005)]))[0, 0] == 0.0


def test_iou_against_a_grid_count():
    # Rotated boxes of different sizes: the exact area against counting a fine grid of points.
    rng = np.random.default_rng(3)
    n = 1200
    xs = (np.arange(n) + 0.5) / n * 8.0 - 4.0
    gx, gy = np.meshgrid(xs, xs)
    cell = (8.0 / n) ** 2

    def inside(b):
        c, s = math.cos(b[6]), math.sin(b[6])
        u = (gx - b[0]) * c + (gy - b[1]) * s
        v = -(gx - b[0]) * s + (gy - b[1]) * c
        return (np.abs(u) <= b[3] / 2) & (np.abs(v) <= b[4] / 2)

    for _ in range(5):
        b1 = [*rng.uniform(-0.5, 0.5, 2), 0.0, *rng.uniform(1.0, 4.0, 2), 1.0, rng.uniform(-3, 3)]
        b2 = [*rng.uniform(-0.5, 0.5, 2), 0.0, *rng.uniform(1.0, 4.0, 2), 1.0, rng.uniform(-3, 3)]
        inter = (inside(b1) & inside(b2)).sum() * cell
        expect = inter / (b1[3] * b1[4] + b2[3] * b2[4] - inter)
        assert box3d_iou(np.array([b1]), np.array([b2]))[0, 0] == pytest.approx(expect, abs=3e-3)


def test_heading_accuracy():
    ha = heading_accuracy(
        np.array([0.0, math.pi / 2, math.pi, 3.1, 0.3]), np.array([0.0, 0.0, 0.0, -3.1, 0.3 + 4 * math.pi])
    )
    assert ha.dtype == np.float32
    np.testing.assert_allclose(ha, [1.0, 0.5, 0.0, 1 - (2 * math.pi - 6.2) / math.pi, 1.0], atol=1e-6)


def test_mean_average_precision_by_hand():
    # One point at recall 1 with precision 0.5: the curve is filled every 0.05 with precision 0.5, the point at
    # recall 0 takes its neighbour's 0.5: area 0.5.
    assert mean_average_precision([0.5], [1.0]) == pytest.approx(0.5, abs=1e-6)
    # Precision is made monotone from the right: (p 2/3, r 1), (p 0.5, r 0.5), (p 1, r 0.5) -> at recall 0.5
    # the best is 1; from 1 down to 0.55 precision 2/3, the step 0.55 -> 0.5 a trapezoid (2/3 + 1) / 2, then 1:
    # 0.45 * 2/3 + 0.05 * 5/6 + 0.5 = 101/120.
    assert mean_average_precision([2 / 3, 0.5, 1.0, 1.0], [1.0, 0.5, 0.5, 0.0]) == pytest.approx(101 / 120, abs=1e-6)
    # No recall above 0: nothing to integrate.
    assert mean_average_precision([1.0, 1.0], [0.0, 0.0]) == 0.0
    # No point above the highest recall reached: a curve with precision 1 up to recall 0.6 has area 0.6.
    assert mean_average_precision([1.0, 1.0], [0.6, 0.3]) == pytest.approx(0.6, abs=1e-6)


def test_score_cutoffs_are_the_default_config():
    c = score_cutoffs()
    assert c.dtype == np.float32 and c.size == 101
    assert c[0] == 0.0 and c[-1] == 1.0 and c[37] == np.float32(0.37)


# ---------------------------------------------------------------------------------------------------------------
# Whole evaluations on small scenes
# ---------------------------------------------------------------------------------------------------------------


def _scene():
    gt = [
        veh(10.0, 2.0, 0.3),
        veh(40.0, -5.0, 1.0),
        veh(70.0, 8.0, -2.0),
        [20.0, 3.0, 1.0, 0.8, 0.8, 1.8, 0.0],
        [35.0, -4.0, 1.0, 1.8, 0.7, 1.7, 2.0],
        [15.0, 6.0, 2.5, 0.3, 0.8, 0.8, 1.0],
    ]
    types = [V, V, V, P, C, S]
    return gt, types


def test_ground_truth_as_predictions_scores_one():
    gt, types = _scene()
    res = evaluate_waymo(
        [frame(0, gt, types, gt, types, [1.0] * len(gt), difficulty=[1, 2, 1, 1, 2, 1])],
        types=("VEHICLE", "PEDESTRIAN", "CYCLIST", "SIGN"),
    )
    for level in ("LEVEL_1", "LEVEL_2"):
        for name in ("VEHICLE", "PEDESTRIAN", "CYCLIST", "SIGN"):
            assert res[level][name]["AP"] == 1.0 and res[level][name]["APH"] == 1.0
        # The vehicles are at 10, 40 and 70 m: one in each range bin.
        for r in ("0-30", "30-50", "50+"):
            assert res[level]["VEHICLE"]["range"][r] == {"AP": 1.0, "APH": 1.0}
        assert res[level]["PEDESTRIAN"]["range"]["30-50"] == {"AP": 0.0, "APH": 0.0}  # no box there
    assert res["iou"] == {"VEHICLE": 0.7, "PEDESTRIAN": 0.5, "CYCLIST": 0.5, "SIGN": 0.5}
    text = format_waymo(res)
    assert "LEVEL_2  VEHICLE" in text and "100.00" in text


def test_heading_reversed_gives_ap_one_aph_zero():
    gt, types = _scene()
    flipped = np.array(gt)
    flipped[:, 6] += math.pi
    res = evaluate_waymo([frame(0, gt, types, flipped, types, [1.0] * len(gt))])
    for name in ("VEHICLE", "PEDESTRIAN", "CYCLIST"):
        assert res["LEVEL_1"][name]["AP"] == 1.0
        # 0 up to float32 rounding: heading + pi, wrapped, is pi from the original within a float32 ulp.
        assert res["LEVEL_1"][name]["APH"] == pytest.approx(0.0, abs=1e-6)
    # A quarter turn: heading accuracy 0.5 -> APH 0.5 (a square footprint keeps the IoU at 1).
    sq = [[10.0, 0.0, 1.0, 2.0, 2.0, 1.5, 0.0]]
    turned = [[10.0, 0.0, 1.0, 2.0, 2.0, 1.5, math.pi / 2]]
    res = evaluate_waymo([frame(0, sq, [V], turned, [V], [0.9])])
    assert res["LEVEL_1"]["VEHICLE"]["AP"] == 1.0
    assert res["LEVEL_1"]["VEHICLE"]["APH"] == pytest.approx(0.5, abs=1e-6)


def test_one_miss():
    # 4 vehicles, 3 found exactly with scores 0.9, 0.8, 0.7. Precision is 1 at every cutoff; recall 0.75 up to
    # cutoff 0.7, 0.5 to 0.8, 0.25 to 0.9, then 0 (precision set to 1). The curve stops at recall 0.75, with
    # precision 1 all the way: AP = APH = 0.75 (the unreached recall adds nothing).
    gt = [veh(10.0), veh(20.0), veh(30.0, 5.0), veh(45.0, -5.0)]
    res = evaluate_waymo([frame(0, gt, [V] * 4, gt[:3], [V] * 3, [0.9, 0.8, 0.7])], curves=True)
    m = res["LEVEL_1"]["VEHICLE"]
    assert m["AP"] == pytest.approx(0.75, abs=1e-6) and m["APH"] == pytest.approx(0.75, abs=1e-6)
    pr = res["pr"]["LEVEL_1"]["VEHICLE"]
    assert pr["recall"][70] == 0.75 and pr["recall"][71] == 0.5 and pr["recall"][90] == 0.25
    assert pr["recall"][91] == 0.0 and pr["precision"][91] == 1.0
    # The missed one is at 45 m: the 30-50 bin has one of two found (the one at 30.4 m), the 0-30 bin all.
    assert m["range"]["0-30"]["AP"] == 1.0
    assert m["range"]["30-50"]["AP"] == pytest.approx(0.5, abs=1e-6)


def test_one_false_positive():
    # Two vehicles found exactly (scores 0.9 and 0.8) and one box on nothing at 0.85. Cutoffs <= 0.8: TP 2,
    # FP 1 -> (p 2/3, r 1); to 0.85: TP 1, FP 1 -> (0.5, 0.5); to 0.9: (1, 0.5); above: r 0.
    # Monotone from the right and filled every 0.05: 0.45 * 2/3 + 0.05 * (2/3 + 1) / 2 + 0.5 = 101/120.
    gt = [veh(10.0), veh(20.0)]
    preds = [veh(10.0), veh(20.0), veh(30.0, 10.0)]
    res = evaluate_waymo([frame(0, gt, [V, V], preds, [V, V, V], [0.9, 0.8, 0.85])])
    assert res["LEVEL_1"]["VEHICLE"]["AP"] == pytest.approx(101 / 120, abs=1e-6)
    # Without it: AP 1.
    res = evaluate_waymo([frame(0, gt, [V, V], preds[:2], [V, V], [0.9, 0.8])])
    assert res["LEVEL_1"]["VEHICLE"]["AP"] == 1.0


def test_one_duplicate():
    # A duplicate of a found vehicle (shifted 0.2 m, IoU 0.9 > 0.7) at 0.7, between the two true detections at
    # 0.9 and 0.5: the matcher keeps the exact box, the duplicate is a false positive. Cutoffs <= 0.5: TP 2, FP 1
    # (p 2/3, r 1); to 0.7: TP 1, FP 1 (0.5, 0.5); to 0.9: (1, 0.5) -> 101/120 as for a false positive.
    gt = [veh(10.0), veh(20.0)]
    preds = [veh(10.0), veh(20.0), veh(10.2)]
    assert box3d_iou(np.array([veh(10.0)]), np.array([veh(10.2)]))[0, 0] > 0.7
    res = evaluate_waymo([frame(0, gt, [V, V], preds, [V, V, V], [0.9, 0.5, 0.7])])
    assert res["LEVEL_1"]["VEHICLE"]["AP"] == pytest.approx(101 / 120, abs=1e-6)
    # A duplicate scored below both true detections costs nothing: precision 1 is reached at recall 1.
    res = evaluate_waymo([frame(0, gt, [V, V], preds, [V, V, V], [0.9, 0.8, 0.3])])
    assert res["LEVEL_1"]["VEHICLE"]["AP"] == 1.0


def test_shifted_prediction_below_threshold_is_a_miss_and_a_false_positive():
    # Shifted 1 m along its length: IoU 3/5 = 0.6 < 0.7 for a vehicle, >= 0.5 with the 0.5 thresholds.
    gt = [veh(10.0), veh(20.0)]
    preds = [veh(11.0), veh(20.0)]
    res = evaluate_waymo([frame(0, gt, [V, V], preds, [V, V], [0.9, 0.8])])
    # Cutoffs <= 0.8: TP 1, FP 1 (0.5, 0.5); to 0.9: TP 0 (r 0). Filled from 0.5 down with 0.5, the point at 0
    # takes 0.5: AP = 0.25.
    assert res["LEVEL_1"]["VEHICLE"]["AP"] == pytest.approx(0.25, abs=1e-6)
    res = evaluate_waymo([frame(0, gt, [V, V], preds, [V, V], [0.9, 0.8])], iou_thresholds={"VEHICLE": 0.5})
    assert res["LEVEL_1"]["VEHICLE"]["AP"] == 1.0 and res["iou"]["VEHICLE"] == 0.5


def test_hungarian_beats_greedy():
    # Boxes along x (length 4): g0 [0, 4], g1 [2, 6], p0 [0.8, 4.8], p1 [-1.2, 2.8]. IoU(p0, g0) = 3.2/4.8 = 2/3
    # is the largest, so highest-IoU-first takes it and leaves p1 only g1 at 0.8/7.2 = 0.11 < 0.3: one match,
    # total 0.667. The optimum pairs p0-g1 (2.8/5.2) and p1-g0 (2.8/5.2): two matches, total 1.077.
    g = np.array([veh(2.0), veh(4.0)])
    p = np.array([veh(2.8), veh(0.8)])
    iou = box3d_iou(p, g)
    np.testing.assert_allclose(iou, [[2 / 3, 2.8 / 5.2], [2.8 / 5.2, 0.8 / 7.2]], atol=1e-12)
    pm, gm = match_hungarian(iou, 0.3)
    assert pm.tolist() == [1, 0] and gm.tolist() == [1, 0]
    res = evaluate_waymo([frame(0, g, [V, V], p, [V, V], [1.0, 1.0])], iou_thresholds={"VEHICLE": 0.3})
    assert res["LEVEL_1"]["VEHICLE"]["AP"] == 1.0  # greedy matching would give 0.5


def test_hungarian_leaves_pairs_under_threshold_unmatched():
    pm, gm = match_hungarian(np.array([[0.2, 0.0], [0.0, 0.9], [0.0, 0.95]]), 0.5)
    assert pm.tolist() == [-1, -1, 1] and gm.tolist() == [-1, 2]


def test_hungarian_without_predictions_or_without_ground_truth():
    pm, gm = match_hungarian(np.zeros((0, 3)), 0.5)
    assert pm.shape == (0,) and gm.tolist() == [-1, -1, -1]
    pm, gm = match_hungarian(np.zeros((2, 0)), 0.5)
    assert pm.tolist() == [-1, -1] and gm.shape == (0,)


def test_level_2_contains_level_1():
    # A LEVEL_2 vehicle missed: not a false negative at LEVEL_1, one at LEVEL_2; a matched LEVEL_2 box is a true
    # positive at both levels (the official rule).
    gt = [veh(10.0), veh(20.0), veh(30.0, 8.0)]
    res = evaluate_waymo([frame(0, gt, [V] * 3, gt[:2], [V, V], [0.9, 0.8], difficulty=[1, 2, 2])], curves=True)
    assert res["LEVEL_1"]["VEHICLE"]["AP"] == 1.0
    assert res["LEVEL_2"]["VEHICLE"]["AP"] == pytest.approx(2 / 3, abs=1e-6)
    l1, l2 = res["pr"]["LEVEL_1"]["VEHICLE"], res["pr"]["LEVEL_2"]["VEHICLE"]
    assert l1["tp"] == l2["tp"] and l1["fp"] == l2["fp"]
    assert all(a + b <= c + d for a, b, c, d in zip(l1["tp"], l1["fn"], l2["tp"], l2["fn"], strict=True))
    assert l1["tp"][0] + l1["fn"][0] == 2 and l2["tp"][0] + l2["fn"][0] == 3


def test_difficulty_from_points():
    keep, level = detection_levels(np.array([0, 0, 0, 2, 1, 0]), np.array([0, 3, 5, 100, 2, 6]))
    assert keep.tolist() == [False, True, True, True, True, True]
    assert level.tolist()[1:] == [2, 2, 2, 1, 1]
    # A box with no LiDAR point is dropped: a prediction on it is a false positive.
    gt = [veh(10.0), veh(20.0)]
    res = evaluate_waymo([frame(0, gt, [V, V], gt, [V, V], [0.9, 0.8], difficulty=[0, 0], points=[50, 0])])
    # Cutoffs <= 0.8: TP 1, FP 1 (0.5, 1); to 0.9: (1, 1): AP 1 -- the box at 20 m is scored 0.8, below.
    assert res["LEVEL_1"]["VEHICLE"]["AP"] == 1.0
    res = evaluate_waymo([frame(0, gt, [V, V], gt, [V, V], [0.8, 0.9], difficulty=[0, 0], points=[50, 0])])
    assert res["LEVEL_1"]["VEHICLE"]["AP"] == pytest.approx(0.5, abs=1e-6)
    # 3 points, unlabelled: LEVEL_2 only; missing it lowers LEVEL_2 only.
    res = evaluate_waymo([frame(0, gt, [V, V], gt[:1], [V], [0.9], difficulty=[0, 0], points=[50, 3])])
    assert res["LEVEL_1"]["VEHICLE"]["AP"] == 1.0 and res["LEVEL_2"]["VEHICLE"]["AP"] == pytest.approx(0.5, abs=1e-6)


def test_range_bins_use_the_3d_centre_distance():
    # Centres at 29.9 m in x-y: in [0, 30) by x-y, but 3 m up puts the 3D distance at 30.05 m -> [30, 50).
    gt = [veh(29.9, z=3.0), veh(10.0), veh(49.0), veh(80.0)]
    found = [veh(29.9, z=3.0), veh(49.0)]
    res = evaluate_waymo([frame(0, gt, [V] * 4, found, [V, V], [0.9, 0.9])])
    r = res["LEVEL_1"]["VEHICLE"]["range"]
    assert r["0-30"]["AP"] == 0.0  # only the box at 10 m, missed
    assert r["30-50"]["AP"] == 1.0  # 30.05 m and 49 m, both found
    assert r["50+"]["AP"] == 0.0
    assert res["LEVEL_1"]["VEHICLE"]["AP"] == pytest.approx(0.5, abs=1e-6)
    # Predictions are binned by their own centre: one at 30.1 m for a box at 29.8 m matches in OBJECT_TYPE but
    # is a false positive of [30, 50) and leaves a miss in [0, 30).
    res = evaluate_waymo([frame(0, [veh(29.8)], [V], [veh(30.1)], [V], [0.9])])
    assert res["LEVEL_1"]["VEHICLE"]["AP"] == 1.0
    assert res["LEVEL_1"]["VEHICLE"]["range"]["0-30"]["AP"] == 0.0
    assert res["LEVEL_1"]["VEHICLE"]["range"]["30-50"]["AP"] == 0.0


def _lcg_scenes(n_frames: int = 12):
    """A fixed small scene set from an integer LCG (the same on every platform): ground truth of the four types,
    found boxes jittered (some reversed, some duplicated), false positives, scores on and off the cutoffs."""
    state = [12345]

    def u() -> float:
        state[0] = (state[0] * 6364136223846793005 + 1442695040888963407) % (1 << 64)
        return (state[0] >> 11) / float(1 << 53)

    sizes = {V: (4.6, 2.0, 1.7), P: (0.9, 0.9, 1.75), S: (0.3, 0.8, 0.8), C: (1.8, 0.7, 1.7)}
    frames = []
    for f in range(n_frames):
        gt, gtt, diff, pts, pd, pdt, sc = [], [], [], [], [], [], []
        for _ in range(6 + int(u() * 10)):
            t = (V, V, V, P, P, C, S)[int(u() * 7)]
            x = 2.0 + u() * 75.0
            y = (u() * 2 - 1) * (0.7 * x + 2)
            ln, w, h = (s * (0.9 + 0.2 * u()) for s in sizes[t])
            hd = (u() * 2 - 1) * math.pi
            box = [x, y, h / 2 + 0.2 * u(), ln, w, h, hd]
            gt.append(box)
            gtt.append(t)
            diff.append((0, 0, 0, 0, 2, 1)[int(u() * 6)])
            pts.append(int(u() * 40) if u() < 0.5 else int(u() * 6))
            if u() < 0.8:
                e = 0.02 + 0.004 * x
                b = [
                    box[0] + e * (u() - 0.5),
                    box[1] + e * (u() - 0.5),
                    box[2] + 0.1 * (u() - 0.5),
                    ln * (0.95 + 0.1 * u()),
                    w * (0.95 + 0.1 * u()),
                    h * (0.95 + 0.1 * u()),
                    hd + 0.3 * (u() - 0.5) + (math.pi if u() < 0.1 else 0),
                ]
                pd.append(b)
                pdt.append(t)
                sc.append(round(0.3 + 0.7 * u(), 2) if u() < 0.3 else 0.3 + 0.7 * u())
                if u() < 0.15:
                    pd.append([b[0] + 0.3 * (u() - 0.5), b[1] + 0.3 * (u() - 0.5), *b[2:]])
                    pdt.append(t)
                    sc.append(0.6 * u())
        for _ in range(int(u() * 12)):
            t = (V, V, P, C, S)[int(u() * 5)]
            x = 2.0 + u() * 80.0
            ln, w, h = sizes[t]
            if gt and u() < 0.3:
                g = gt[int(u() * len(gt))]
                pd.append([g[0] + 2 * (u() - 0.5), g[1] + 2 * (u() - 0.5), g[2], ln, w, h, (u() * 2 - 1) * math.pi])
            else:
                pd.append([x, (u() * 2 - 1) * 0.7 * x, h / 2, ln, w, h, (u() * 2 - 1) * math.pi])
            pdt.append(t)
            sc.append(0.5 * u())
        frames.append(frame(1000 + 7 * f, gt, gtt, pd, pdt, sc, difficulty=diff, points=pts))
    return frames


# The official op's results on _lcg_scenes(): benchmarks/eval_waymo_reference.py's `official` step (the default
# 3D config: OBJECT_TYPE and RANGE, LEVEL_1 / LEVEL_2, IoU 0.7 / 0.5 / 0.5 / 0.5, cutoffs 0:0.01:1, Hungarian)
# run with waymo-open-dataset-tf-2-12-0==1.6.7 (TensorFlow 2.13, CPU) on these scenes written to an .npz (the
# arrays of the frames concatenated, as `make` writes them; no prediction in a no-label zone), values printed to
# 7 decimals. The op reports 1.0000001 for PEDESTRIAN 30-50 (a float32 sum), occdata caps it at 1.
OFFICIAL_LCG: dict[str, tuple[float, float]] = {
    "LEVEL_1/CYCLIST": (0.7886572, 0.7758871),
    "LEVEL_1/CYCLIST/0-30": (0.8723215, 0.8625896),
    "LEVEL_1/CYCLIST/30-50": (0.7500002, 0.7222162),
    "LEVEL_1/CYCLIST/50+": (0.7500001, 0.7381612),
    "LEVEL_1/PEDESTRIAN": (0.8460035, 0.7818944),
    "LEVEL_1/PEDESTRIAN/0-30": (0.8091894, 0.7733433),
    "LEVEL_1/PEDESTRIAN/30-50": (1.0000001, 0.9637055),
    "LEVEL_1/PEDESTRIAN/50+": (0.8437064, 0.7758846),
    "LEVEL_1/SIGN": (0.4134790, 0.3478791),
    "LEVEL_1/SIGN/0-30": (0.6795919, 0.6632371),
    "LEVEL_1/SIGN/30-50": (0.5333334, 0.5201819),
    "LEVEL_1/SIGN/50+": (0.3333333, 0.2216544),
    "LEVEL_1/VEHICLE": (0.8374276, 0.7945358),
    "LEVEL_1/VEHICLE/0-30": (0.8747224, 0.8361315),
    "LEVEL_1/VEHICLE/30-50": (0.9866668, 0.9565956),
    "LEVEL_1/VEHICLE/50+": (0.7740748, 0.7178975),
    "LEVEL_2/CYCLIST": (0.6069056, 0.5960826),
    "LEVEL_2/CYCLIST/0-30": (0.6775000, 0.6697762),
    "LEVEL_2/CYCLIST/30-50": (0.7098216, 0.6530512),
    "LEVEL_2/CYCLIST/50+": (0.5000000, 0.4921075),
    "LEVEL_2/PEDESTRIAN": (0.8029770, 0.7283202),
    "LEVEL_2/PEDESTRIAN/0-30": (0.7371129, 0.6928914),
    "LEVEL_2/PEDESTRIAN/30-50": (1.0000001, 0.7424436),
    "LEVEL_2/PEDESTRIAN/50+": (0.8344730, 0.7631846),
    "LEVEL_2/SIGN": (0.3721234, 0.3159718),
    "LEVEL_2/SIGN/0-30": (0.6795920, 0.6632370),
    "LEVEL_2/SIGN/30-50": (0.5333334, 0.5201819),
    "LEVEL_2/SIGN/50+": (0.2727273, 0.1813536),
    "LEVEL_2/VEHICLE": (0.7178953, 0.6707310),
    "LEVEL_2/VEHICLE/0-30": (0.6807532, 0.6434211),
    "LEVEL_2/VEHICLE/30-50": (0.7883334, 0.7595600),
    "LEVEL_2/VEHICLE/50+": (0.7609091, 0.6987373),
}


def test_lcg_scenes_match_the_official_op():
    frames = _lcg_scenes()
    res = evaluate_waymo(frames, types=("VEHICLE", "PEDESTRIAN", "CYCLIST", "SIGN"))
    assert OFFICIAL_LCG, "expected numbers missing"
    for key, (ap, aph) in OFFICIAL_LCG.items():
        parts = key.split("/")
        m = res[parts[0]][parts[1]]
        if len(parts) == 3:
            m = m["range"][parts[2]]
        assert m["AP"] == pytest.approx(ap, abs=1e-6), key
        assert m["APH"] == pytest.approx(aph, abs=1e-6), key


def test_results_do_not_depend_on_frame_order():
    frames = _lcg_scenes()
    a = evaluate_waymo(frames, curves=True)
    b = evaluate_waymo(frames[::-1], curves=True)
    rng = np.random.default_rng(0)
    c = evaluate_waymo([frames[i] for i in rng.permutation(len(frames))], curves=True)
    assert a == b == c


def test_arrays_api_and_errors():
    gt, types = _scene()
    g = np.array(gt)
    res = evaluate_waymo_arrays(
        np.zeros(len(g), np.int64),
        g,
        types,
        np.ones(len(g)),
        np.zeros(len(g), np.int64),
        g,
        ["vehicle", "VEHICLE", "TYPE_VEHICLE", "PEDESTRIAN", "CYCLIST", "SIGN"],
        np.ones(len(g)),
    )
    assert res["LEVEL_1"]["PEDESTRIAN"]["AP"] == 1.0 and set(res) == {"LEVEL_1", "LEVEL_2", "iou"}
    assert res["iou"] == {k: WAYMO_IOU[k] for k in ("VEHICLE", "PEDESTRIAN", "CYCLIST")}
    with pytest.raises(ValueError, match="unknown type"):
        evaluate_waymo([frame(0, gt, types, gt, ["TRUCK"] * 6, [1.0] * 6)])
    with pytest.raises(ValueError, match="repeat"):
        evaluate_waymo([frame(0, gt, types, gt, types, [1.0] * 6)] * 2)
    with pytest.raises(ValueError, match=r"\(N, 7\)"):
        evaluate_waymo_arrays([0], np.zeros((1, 5)), [V], [1], [], np.zeros((0, 7)), [], [])
    # No frames at all: every AP is 0.
    empty = evaluate_waymo([])
    assert empty["LEVEL_2"]["VEHICLE"]["AP"] == 0.0
