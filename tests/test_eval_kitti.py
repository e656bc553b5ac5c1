"""The KITTI evaluation (occdata.eval.kitti): the devkit's numbers, its ignore rules, hand-derived cases.

Hand derivations below use the devkit's get_thresholds (41 sample points): walking the true-positive scores
from the highest, the i-th (0-based) becomes a threshold when the midpoint of recalls (i+1)/N and (i+2)/N
reaches the next sample k/40 (the last score always does); slot k of the precision array is the k-th
threshold. With N = 41 ground-truth boxes every one of 41 true positives becomes a threshold (slot k holds
recall (k+1)/41), so perfect detections fill all 41 slots.
AP_R40 = sum(precision[1:41]) / 40 * 100; AP_R11 = sum(precision[0:41:4]) / 11 * 100.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from tolerance import assert_close, tolerance

from occdata.eval.kitti import (
    DIFFICULTIES,
    MIN_OVERLAPS,
    format_kitti,
    highest_ap,
    image_box_overlap,
    kitti_ap,
    kitti_evaluate,
    kitti_pr_curves,
    observation_angle,
    project_boxes_2d,
)
from occdata.eval.rotated_iou import bev_iou, box3d_iou
from occdata.geometry import KittiCalibration, box_corners, kitti_frame, kitti_to_boxes, project

# A KITTI calibration whose rectified camera is the velodyne's axes permuted, no offsets: rect_to_frame maps
# the camera (x right, y down, z forward) to the sample frame (x = z_cam, y = -x_cam, z = -y_cam).
_P = np.hstack([np.eye(3), np.zeros((3, 1))])
_CALIB = KittiCalibration(
    P0=_P,
    P1=_P,
    P2=_P,
    P3=_P,
    R0_rect=np.eye(3),
    Tr_velo_to_cam=np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0]]),
)
RECT_TO_FRAME = kitti_frame(_CALIB).rect_to_frame


def _camera_boxes(location, dims_lhw, rotation_y):
    """mmdetection3d's annos (location = bottom centre, dimensions (l, h, w), rotation_y) -> sample frame."""
    dims = np.asarray(dims_lhw, dtype=np.float64)
    return kitti_to_boxes(np.asarray(location), dims[:, [1, 2, 0]], np.asarray(rotation_y), RECT_TO_FRAME)


# --- the mmdetection3d vector --------------------------------------------------------------------------------
# Inputs and expected values from mmdetection3d, tests/test_evaluation/test_functional/test_kitti_eval.py
# (test_do_eval, test_kitti_eval, test_eval_class): one frame, classes [Pedestrian, Cyclist, Car], overlap
# sets strict (0.5, 0.5, 0.7) / loose (0.5, 0.25, 0.25 ...) per (bbox, bev, 3d), as ours.

MM_GT = dict(
    names=np.array(["Pedestrian", "Cyclist", "Car", "Car", "Car", "DontCare", "DontCare"]),
    truncation=np.array([0.0, 0.0, 0.0, -1.0, -1.0, -1.0, -1.0]),
    occlusion=np.array([0, 0, 3, -1, -1, -1, -1]),
    alpha=np.array([-1.57, 1.85, -1.65, -10.0, -10.0, -10.0, -10.0]),
    boxes_2d=np.array(
        [
            [674.9179, 165.48549, 693.23694, 193.42134],
            [676.21954, 165.70988, 691.63745, 193.83748],
            [389.4093, 182.48041, 421.49072, 202.13422],
            [232.0577, 186.16724, 301.94623, 217.4024],
            [758.6537, 172.98509, 816.32434, 212.76743],
            [532.37, 176.35, 542.68, 185.27],
            [559.62, 175.83, 575.4, 183.15],
        ]
    ),
    boxes_3d=_camera_boxes(
        [[0.47, 1.49, 69.44], [-16.53, 2.39, 58.49], [4.59, 1.32, 45.84]] + [[-1000.0] * 3] * 4,
        [[12.34, 2.85, 2.63], [3.69, 1.67, 1.87], [2.02, 1.86, 0.6]] + [[-1.0] * 3] * 4,
        [-1.56, 1.57, -1.55, -10.0, -10.0, -10.0, -10.0],
    ),
)
MM_DT = dict(
    names=np.array(["Pedestrian", "Cyclist", "Car", "Car", "Car"]),
    alpha=np.array([1.0744612, 1.2775835, 1.82563, 2.1145396, -1.7676563]),
    boxes_2d=MM_GT["boxes_2d"][:5].copy(),
    boxes_3d=_camera_boxes(
        [
            [4.6671643, 1.285098, 45.836895],
            [4.658241, 1.3088846, 45.85148],
            [-16.598526, 2.298814, 58.618088],
            [-18.629122, 2.2990575, 39.305355],
            [7.0964046, 1.5178275, 29.32426],
        ],
        [
            [1.4441837, 1.7450154, 0.53160036],
            [1.6501029, 1.7540325, 0.5162356],
            [3.9313498, 1.4899347, 1.5655756],
            [4.0111866, 1.5350999, 1.585221],
            [3.7337692, 1.5117968, 1.5515774],
        ],
        [1.174933, 1.3778262, 1.550529, 1.6742425, -1.5330327],
    ),
    scores=np.array([0.18151495, 0.57920843, 0.27795696, 0.23100418, 0.21541929]),
)
# expected [class (Pedestrian, Cyclist, Car), difficulty, overlap set] (test_do_eval)
_R11 = [[0.0, 0.0], [9.09090909, 9.09090909], [9.09090909, 9.09090909]]
MM_EXPECTED = {
    ("bbox", "AP_R11"): [_R11, _R11, _R11],
    ("bbox", "AP_R40"): [[[0.0, 0.0]] * 3, [[0.0, 0.0]] * 3, [[0.0, 0.0], [2.5, 2.5], [2.5, 2.5]]],
    ("aos", "AP_R11"): [
        [[0.0, 0.0], [0.55020816] * 2, [0.55020816] * 2],
        [[0.0, 0.0], [8.36633862] * 2, [8.36633862] * 2],
        [[0.0, 0.0], [8.63476893] * 2, [8.63476893] * 2],
    ],
    ("aos", "AP_R40"): [[[0.0, 0.0]] * 3, [[0.0, 0.0]] * 3, [[0.0, 0.0], [1.58140643] * 2, [1.58140643] * 2]],
    **{(m, ap): [[[0.0, 0.0]] * 3] * 3 for m in ("bev", "3d") for ap in ("AP_R11", "AP_R40")},
}
MM_CLASSES = ("Pedestrian", "Cyclist", "Car")


def test_mmdetection3d_vector():
    curves = kitti_pr_curves([MM_GT], [MM_DT], MM_CLASSES)
    # test_eval_class: eval_class(metric=0 (bbox), compute_aos=True) summed over every axis
    # sums of 738 ratios: at most one rounding of the sum (16) per addend, whatever the summation order
    for curve in (curves.recall["bbox"], curves.precision["bbox"]):
        assert curve.sum() == pytest.approx(16.0, abs=tolerance(16.0, ulps=curve.size))
    assert curves.orientation.sum() == pytest.approx(10.252829201850309, rel=1e-12)
    result = kitti_ap(curves)
    for (metric, ap), expected in MM_EXPECTED.items():
        got = [[[result[c][s][metric][ap][d] for s in ("strict", "loose")] for d in range(3)] for c in MM_CLASSES]
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-7, err_msg=f"{metric} {ap}")
    # test_kitti_eval: "Overall" is the mean over the three classes, strict set
    overall = {
        ap: np.mean([result[c]["strict"]["bbox"][ap] for c in MM_CLASSES], axis=0) for ap in ("AP_R11", "AP_R40")
    }
    np.testing.assert_allclose(overall["AP_R11"][1:], [9.090909090909092] * 2, rtol=1e-12)
    np.testing.assert_allclose(overall["AP_R40"][1:], [0.8333333333333334] * 2, rtol=1e-12)
    # JSON-ready, with exactly the keys
    assert json.loads(json.dumps(result)) == result
    assert set(result) == set(MM_CLASSES)
    for c in MM_CLASSES:
        assert set(result[c]) == {"num_gt", "strict", "loose"}
        assert set(result[c]["strict"]) == {"bbox", "bev", "3d", "aos"}
        assert set(result[c]["strict"]["3d"]) == {"AP_R40", "AP_R11"}


def test_overlaps_equal_the_devkit_camera_formulas():
    """BEV and 3D IoU of sample-frame boxes (kitti_to_boxes) equal the port's camera-frame ones: its x-z
    rectangle (heading (cos ry, -sin ry)) and the vertical overlap of [y - h, y] (y down, bottom at y)."""
    from test_rotated_iou import ref_intersection

    rng = np.random.default_rng(11)
    n = 12
    loc = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(1.0, 2.0, n), rng.uniform(15, 20, n)])
    lhw = np.column_stack([rng.uniform(3, 5, n), rng.uniform(1.3, 2.0, n), rng.uniform(1.5, 2.0, n)])
    ry = rng.uniform(-np.pi, np.pi, n)
    boxes = _camera_boxes(loc, lhw, ry)
    bev = bev_iou(boxes[:, [0, 1, 3, 4, 6]], boxes[:, [0, 1, 3, 4, 6]])
    iou3 = box3d_iou(boxes, boxes)
    assert np.count_nonzero(bev > 0) > 2 * n  # pairs that overlap, not only the diagonal
    for i in range(n):
        for j in range(n):
            # the port's BEV rectangle in (x, z), mirrored to (x, -z) to be counter-clockwise (rotated_iou doc)
            inter = float(
                ref_intersection(
                    (loc[i, 0], -loc[i, 2], lhw[i, 0], lhw[i, 2], ry[i]),
                    (loc[j, 0], -loc[j, 2], lhw[j, 0], lhw[j, 2], ry[j]),
                )
            )
            area_i, area_j = lhw[i, 0] * lhw[i, 2], lhw[j, 0] * lhw[j, 2]
            assert bev[i, j] == pytest.approx(inter / (area_i + area_j - inter) if inter else 0.0, abs=1e-12)
            iw = min(loc[i, 1], loc[j, 1]) - max(loc[i, 1] - lhw[i, 1], loc[j, 1] - lhw[j, 1])
            inc = inter * max(iw, 0.0)
            vol_i, vol_j = area_i * lhw[i, 1], area_j * lhw[j, 1]
            assert iou3[i, j] == pytest.approx(inc / (vol_i + vol_j - inc) if inc else 0.0, abs=1e-12)


def test_format_like_the_devkit():
    text = format_kitti(kitti_evaluate([MM_GT], [MM_DT], MM_CLASSES))
    lines = text.splitlines()
    i = lines.index("Car AP_R40@0.70, 0.70, 0.70:")
    assert lines[i + 1 : i + 5] == [
        "bbox AP:0.0000, 2.5000, 2.5000",
        "bev  AP:0.0000, 0.0000, 0.0000",
        "3d   AP:0.0000, 0.0000, 0.0000",
        "aos  AP:0.00, 1.58, 1.58",
    ]
    assert "Car AP_R11@0.70, 0.50, 0.50:" in lines and "Pedestrian AP_R40@0.50, 0.25, 0.25:" in lines
    assert lines[lines.index("Cyclist AP_R11@0.50, 0.50, 0.50:") + 1] == "bbox AP:0.0000, 9.0909, 9.0909"


# --- a scene of N well-separated objects -----------------------------------------------------------------

SIZES = {
    "Car": (4.0, 1.8, 1.5),
    "Van": (4.0, 1.8, 1.5),
    "Truck": (4.0, 1.8, 1.5),
    "Pedestrian": (0.8, 0.6, 1.7),
    "Person_sitting": (0.8, 0.6, 1.7),
    "Cyclist": (1.8, 0.6, 1.7),
}


def _empty_gt():
    return {"names": [], "boxes_2d": [], "truncation": [], "occlusion": [], "boxes_3d": [], "alpha": []}


def _empty_dt():
    return {"names": [], "boxes_2d": [], "boxes_3d": [], "alpha": [], "scores": []}


def _add(frame, **row):
    for k, v in row.items():
        frame[k].append(v)


def _arrays(frames):
    return [
        {
            k: np.array(v, dtype=None if k == "names" else np.float64).reshape(
                (len(v),) + {"boxes_2d": (4,), "boxes_3d": (7,), "ignore_boxes_2d": (4,)}.get(k, ())
            )
            for k, v in f.items()
        }
        for f in frames
    ]


def scene(n: int, cls: str = "Car", per_frame: int = 9):
    """n objects of one class, 9 a frame on a 3 x 3 BEV grid 7 m x 5 m apart, 2D boxes 100 x 60 px side by side;
    easy for every difficulty. Returns (gt frames, perfect detections with scores 100 - index) as lists."""
    gts, dts = [], []
    l, w, h = SIZES[cls]
    for k in range(n):
        m = k % per_frame
        if m == 0:
            gts.append(_empty_gt())
            dts.append(_empty_dt())
        box3 = [8.0 + 7.0 * (m % 3), -8.0 + 5.0 * (m // 3), h / 2, l, w, h, 0.3 * m]
        box2 = [30.0 + 130.0 * m, 150.0, 130.0 + 130.0 * m, 210.0]
        alpha = -1.0 + 0.2 * m
        _add(gts[-1], names=cls, boxes_2d=box2, truncation=0.0, occlusion=0, boxes_3d=box3, alpha=alpha)
        _add(dts[-1], names=cls, boxes_2d=list(box2), boxes_3d=list(box3), alpha=alpha, scores=100.0 - k)
    return gts, dts


def _ap(result, cls="Car", s="strict", metric="3d"):
    return result[cls][s][metric]["AP_R40"], result[cls][s][metric]["AP_R11"]


def _all_metrics_equal(result, cls, r40, r11, sets=("strict", "loose"), metrics=("bbox", "bev", "3d", "aos")):
    for s in sets:
        for m in metrics:
            got40, got11 = _ap(result, cls, s, m)
            np.testing.assert_allclose(got40, [r40] * 3, rtol=1e-12, err_msg=f"{cls} {s} {m} R40")
            np.testing.assert_allclose(got11, [r11] * 3, rtol=1e-12, err_msg=f"{cls} {s} {m} R11")


def test_ground_truth_as_detections_scores_100():
    """Every labelled object of every class given back as a detection of its class, score 100: AP 100 for each
    class with ground truth (at least 41 boxes of it: see the next test), 0 for a class without any."""
    gts, dts = [], []
    for cls, n in (("Car", 50), ("Pedestrian", 45), ("Cyclist", 41)):
        g, d = scene(n, cls)
        gts += g
        dts += d
    # neighbours and DontCare rows also given back (as their own class): they change nothing
    _add(
        gts[0],
        names="Van",
        boxes_2d=[30.0, 250.0, 130.0, 310.0],
        truncation=0.0,
        occlusion=0,
        boxes_3d=[40.0, 0.0, 0.75, 4.0, 1.8, 1.5, 0.0],
        alpha=0.0,
    )
    _add(
        dts[0],
        names="Van",
        boxes_2d=[30.0, 250.0, 130.0, 310.0],
        boxes_3d=[40.0, 0.0, 0.75, 4.0, 1.8, 1.5, 0.0],
        alpha=0.0,
        scores=100.0,
    )
    for d in dts:
        d["scores"] = [100.0] * len(d["scores"])
    result = kitti_evaluate(_arrays(gts), _arrays(dts), ("Car", "Pedestrian", "Cyclist", "Van", "Truck"))
    for cls in ("Car", "Pedestrian", "Cyclist"):
        _all_metrics_equal(result, cls, 100.0, 100.0)
    # Van: one box only, found: the devkit's slot 0 only (see below); Truck: no ground truth, AP 0
    _all_metrics_equal(result, "Van", 0.0, 100.0 / 11)
    _all_metrics_equal(result, "Truck", 0.0, 0.0)


def test_few_ground_truth_boxes_cannot_reach_100():
    # The devkit's slots are thresholds, not recall positions: 2 boxes found perfectly fill slots 0 and 1 only
    # (slot 1 = recall 1.0), so AP_R40 = 1 / 40 = 2.5 and AP_R11 = slot 0 / 11 = 9.09 (the mmdetection3d
    # vector's Car numbers). 40 boxes: slots 0..39 (the i-th score at recall (i+1)/40 always passes the next
    # sample), slot 40 empty: AP_R40 = 39/40 = 97.5, AP_R11 = 10/11.
    for n, r40, r11 in ((2, 2.5, 100.0 / 11), (40, 97.5, 1000.0 / 11), (41, 100.0, 100.0)):
        g, d = scene(n)
        result = kitti_evaluate(_arrays(g), _arrays(d), ("Car",))
        _all_metrics_equal(result, "Car", r40, r11)
        assert result["Car"]["num_gt"] == [n, n, n]
        assert highest_ap(n) == pytest.approx((r40, r11), rel=1e-12)
        note = [line for line in format_kitti(result).splitlines() if line.startswith(("note:", "  "))]
        if n < 41:
            assert note[0].startswith("note: Car has fewer than 41 valid ground-truth boxes here")
            assert note[1:] == [
                f"  {d}: {n} boxes, AP_R40 at most {r40:.2f}, AP_R11 at most {r11:.2f}" for d in DIFFICULTIES
            ]
        else:
            assert note == []


def test_highest_ap_is_the_devkit_rule_in_closed_form():
    # get_thresholds keeps one threshold per true positive while recall moves by more than 1/40 a box: n < 41
    # boxes fill slots 0 .. n-1; from 41 on, all 41 slots
    for n in range(0, 120):
        slots = min(n, 41)
        r40, r11 = highest_ap(n)
        assert r40 == pytest.approx(max(slots - 1, 0) / 40 * 100, rel=1e-12, abs=1e-12), n
        assert r11 == pytest.approx(-(-slots // 4) / 11 * 100, rel=1e-12, abs=1e-12), n
    with pytest.raises(ValueError, match="num_gt"):
        highest_ap(-1)


# --- hand-derived cases on 41 cars ---------------------------------------------------------------------------


def _eval(g, d, classes=("Car",)):
    return kitti_evaluate(_arrays(g), _arrays(d), classes)


def test_one_miss():
    # 40 true positives of 41: thresholds at each of them (slots 0..39, precision 1), slot 40 empty:
    # AP_R40 = 39 / 40 * 100 = 97.5; AP_R11 = slots 0, 4, ..., 36 (10 of 11) = 90.909...
    for drop in (0, 17, 40):  # the best, a middle and the worst-scored detection
        g, d = scene(41)
        f, m = divmod(drop, 9)
        for key in d[f]:
            del d[f][key][m]
        _all_metrics_equal(_eval(g, d), "Car", 97.5, 1000.0 / 11)


def test_one_false_positive():
    # A car detection on no object. Above every true positive (score 101): at slot k (threshold 100 - k),
    # tp = k + 1, fp = 1, precision (k + 1) / (k + 2), increasing, so the maximum to the right is 41 / 42 in
    # every slot: AP_R40 = AP_R11 = 41 / 42 * 100 = 97.619...
    # Below every true positive (score 0.5): never above a threshold, AP 100.
    for score, expected in ((101.0, 4100.0 / 42), (0.5, 100.0)):
        g, d = scene(41)
        _add(
            d[0],
            names="Car",
            boxes_2d=[30.0, 300.0, 130.0, 360.0],
            boxes_3d=[60.0, 20.0, 0.75, 4.0, 1.8, 1.5, 0.0],
            alpha=0.0,
            scores=score,
        )
        _all_metrics_equal(_eval(g, d), "Car", expected, expected)


def test_one_duplicate():
    # A second detection of car 0 (shifted 0.2 m and 4 px: IoU with car 0 below the original's 1), score 79.5:
    # the first pass matches the original (higher score), so the thresholds are the 41 true positives, slot
    # k at score 100 - k. The duplicate counts as a false positive from slot 21 (threshold 79) on:
    # precision 1 in slots 0..20, (k + 1) / (k + 2) after, whose maximum to the right is 41 / 42.
    # AP_R40 = (20 * 1 + 20 * 41/42) / 40 * 100 = 98.8095...; AP_R11 = (6 * 1 + 5 * 41/42) / 11 * 100 = 99.567...
    g, d = scene(41)
    box3 = list(d[0]["boxes_3d"][0])
    box3[0] += 0.2
    box2 = list(d[0]["boxes_2d"][0])
    box2[0] += 4.0
    box2[2] += 4.0
    _add(d[0], names="Car", boxes_2d=box2, boxes_3d=box3, alpha=d[0]["alpha"][0], scores=79.5)
    r40 = (20 + 20 * 41 / 42) / 40 * 100
    r11 = (6 + 5 * 41 / 42) / 11 * 100
    _all_metrics_equal(_eval(g, d), "Car", r40, r11)


def test_one_shifted_detection():
    # Car 5's detection (score 95) moved 1 m along its heading: BEV and 3D IoU (4 - 1) / (4 + 1) = 0.6, below the
    # strict 0.7 and above the loose 0.5; its 2D box is unchanged.
    # Strict BEV / 3D: 40 true positives of 41 give slots 0..39 (scores 100, 99, 98, 97, 96, 94, ..., 60), slot
    # 40 empty; the shifted detection is a false positive from slot 5 (threshold 94) on: precision 1 in slots
    # 0..4, (k + 1) / (k + 2) in 5..39, maximum to the right 40 / 41.
    # AP_R40 = (4 + 35 * 40/41) / 40 * 100 = 95.3658...; AP_R11 = (2 + 8 * 40/41) / 11 * 100 = 89.1352...
    # Loose BEV / 3D and bbox: all 41 found, 100.
    g, d = scene(41)
    box = d[0]["boxes_3d"][5]
    box[0] += math.cos(box[6])
    box[1] += math.sin(box[6])
    assert bev_iou(np.array([box])[:, [0, 1, 3, 4, 6]], np.array(g[0]["boxes_3d"][5:6])[:, [0, 1, 3, 4, 6]])[
        0, 0
    ] == pytest.approx(0.6)
    result = _eval(g, d)
    for m in ("bev", "3d"):
        r40, r11 = _ap(result, "Car", "strict", m)
        np.testing.assert_allclose(r40, [(4 + 35 * 40 / 41) / 40 * 100] * 3, rtol=1e-12)
        np.testing.assert_allclose(r11, [(2 + 8 * 40 / 41) / 11 * 100] * 3, rtol=1e-12)
    _all_metrics_equal(result, "Car", 100.0, 100.0, sets=("loose",), metrics=("bev", "3d"))
    _all_metrics_equal(result, "Car", 100.0, 100.0, metrics=("bbox", "aos"))


def test_aos_weights_true_positives_by_orientation():
    # every detection's alpha off by pi/2: each true positive weighs (1 + cos(pi/2)) / 2 = 0.5, AOS = 50
    g, d = scene(41)
    for f in d:
        f["alpha"] = [a + math.pi / 2 for a in f["alpha"]]
    result = _eval(g, d)
    _all_metrics_equal(result, "Car", 50.0, 50.0, metrics=("aos",))
    _all_metrics_equal(result, "Car", 100.0, 100.0, metrics=("bbox", "bev", "3d"))
    # alpha -10 everywhere (KITTI result files of detectors without orientation): no AOS, reported as None
    for f in d:
        f["alpha"] = [-10.0] * len(f["alpha"])
    assert _eval(g, d)["Car"]["strict"]["aos"] == {"AP_R40": [None] * 3, "AP_R11": [None] * 3}
    # without alpha: the same; a frame without detections needs none, a frame with detections does
    for f in d:
        del f["alpha"]
    result = _eval(g, d)
    assert result["Car"]["strict"]["aos"] == {"AP_R40": [None] * 3, "AP_R11": [None] * 3}
    assert "aos" not in format_kitti(result)
    g2, d2 = scene(41)
    g2.append(_empty_gt())
    d2.append({k: v for k, v in _empty_dt().items() if k != "alpha"})
    _all_metrics_equal(_eval(g2, d2), "Car", 100.0, 100.0)
    del d2[0]["alpha"]
    with pytest.raises(ValueError, match=r"'alpha' is given in some frames but not in frames \[0\]"):
        _eval(g2, d2)


# --- ignore rules --------------------------------------------------------------------------------------------

_FP_AT_TOP = 4100.0 / 42  # one counted false positive above every threshold (test_one_false_positive)


def _with_extra(gt_row=None, dt_row=None, n=41, cls="Car", ignore_boxes=None):
    g, d = scene(n, cls)
    if gt_row:
        _add(g[0], **gt_row)
    if dt_row:
        _add(d[0], **dt_row)
    if ignore_boxes is not None:
        g[0]["ignore_boxes_2d"] = ignore_boxes
    return g, d


_FAR_2D = [30.0, 300.0, 130.0, 360.0]
_FAR_3D = [60.0, 20.0, 0.75, 4.0, 1.8, 1.5, 0.0]


def _gt_row(name, box2=_FAR_2D, box3=_FAR_3D, truncation=0.0, occlusion=0):
    return dict(names=name, boxes_2d=box2, truncation=truncation, occlusion=occlusion, boxes_3d=box3, alpha=0.0)


def _dt_row(name="Car", box2=_FAR_2D, box3=_FAR_3D, score=101.0):
    return dict(names=name, boxes_2d=box2, boxes_3d=box3, alpha=0.0, scores=score)


def test_equal_scores_go_to_the_first_detection():
    # Car 0's detection replaced by two with its score (100) and its 3D box: A, listed first, 30 px high
    # (2D IoU with car 0: 0.5), then B with car 0's 2D box.
    # Easy BEV / 3D: A is ignored (< 40 px); the first pass takes the first of the highest scores, A, so car 0
    # gives no threshold: 40 thresholds (slots 0..39), then the second pass (largest overlap, valid detections
    # first) finds car 0 with B: precision 1 in slots 0..39, 0 in slot 40: 97.5 / 90.909 (100 if ties went
    # to the last detection). Easy bbox: A overlaps nothing enough, B is found: 100.
    # Moderate / hard: A counts; in BEV / 3D it is the true positive (first of equal overlaps) and B a false
    # positive at the top: 41/42 in every slot; in bbox A is the false positive: 41/42 as well.
    g, d = scene(41)
    for key in d[0]:
        del d[0][key][0]
    box3, box2 = g[0]["boxes_3d"][0], g[0]["boxes_2d"][0]
    _add(d[0], **_dt_row("Car", box2=[30.0, 180.0, 130.0, 210.0], box3=list(box3), score=100.0))
    _add(d[0], **_dt_row("Car", box2=list(box2), box3=list(box3), score=100.0))
    d[0]["alpha"][-2:] = [g[0]["alpha"][0]] * 2
    r = _eval(g, d)
    for s in ("strict", "loose"):
        for m in ("bev", "3d"):
            np.testing.assert_allclose(_ap(r, "Car", s, m)[0], [97.5, _FP_AT_TOP, _FP_AT_TOP], rtol=1e-12)
            np.testing.assert_allclose(_ap(r, "Car", s, m)[1], [1000 / 11, _FP_AT_TOP, _FP_AT_TOP], rtol=1e-12)
        for i in (0, 1):
            np.testing.assert_allclose(_ap(r, "Car", s, "bbox")[i], [100.0, _FP_AT_TOP, _FP_AT_TOP], rtol=1e-12)


def test_neighbour_classes_are_ignored_not_counted():
    # A Car detection (top score) on a Van: the Van is ignored ground truth for Car, so the detection is
    # neither a true nor a false positive, and the Van is not a miss: AP stays 100.
    _all_metrics_equal(_eval(*_with_extra(_gt_row("Van"), _dt_row())), "Car", 100.0, 100.0)
    # An undetected Van is no miss either.
    _all_metrics_equal(_eval(*_with_extra(_gt_row("Van"))), "Car", 100.0, 100.0)
    # Truck has no neighbour rule: the same detection on a Truck is a false positive.
    _all_metrics_equal(_eval(*_with_extra(_gt_row("Truck"), _dt_row())), "Car", _FP_AT_TOP, _FP_AT_TOP)
    # Person_sitting for Pedestrian (Pedestrian thresholds: the far box is a pedestrian-sized one)
    ped_3d = [60.0, 20.0, 0.85, 0.8, 0.6, 1.7, 0.0]
    ped = _with_extra(_gt_row("Person_sitting", box3=ped_3d), _dt_row("Pedestrian", box3=ped_3d), cls="Pedestrian")
    _all_metrics_equal(_eval(*ped, classes=("Pedestrian",)), "Pedestrian", 100.0, 100.0)
    # ... while the Person_sitting class itself counts it, and a Pedestrian detection does not find it: AP 0
    _all_metrics_equal(_eval(*ped, classes=("Person_sitting",)), "Person_sitting", 0.0, 0.0)


def test_dontcare_regions_discount_false_positives_in_bbox_only():
    # A Car detection (top score) whose 2D box lies inside a DontCare region: not a false positive in the
    # bbox metric (and AOS, which uses its matching); the devkit applies DontCare to bbox only, so in BEV and
    # 3D it still is one.
    dc = _gt_row("DontCare", box2=[20.0, 290.0, 140.0, 370.0], box3=[-1000.0] * 3 + [-1.0] * 3 + [-10.0])
    dc["truncation"], dc["occlusion"], dc["alpha"] = -1.0, -1, -10.0
    for g, d in (_with_extra(dc, _dt_row()), _with_extra(None, _dt_row(), ignore_boxes=[[20.0, 290.0, 140.0, 370.0]])):
        result = _eval(g, d)
        _all_metrics_equal(result, "Car", 100.0, 100.0, metrics=("bbox", "aos"))
        _all_metrics_equal(result, "Car", _FP_AT_TOP, _FP_AT_TOP, metrics=("bev", "3d"))
    # 60 % of the detection's box inside the region (not above Car's 0.7): a false positive
    g, d = _with_extra(dc, _dt_row(box2=[80.0, 300.0, 180.0, 360.0]))
    _all_metrics_equal(_eval(g, d), "Car", _FP_AT_TOP, _FP_AT_TOP, metrics=("bbox",))


def test_difficulty_rules():
    big3 = [60.0, 20.0, 0.75, 4.0, 1.8, 1.5, 0.0]
    # A car with occlusion 1, found with the top score: ignored in easy, where its detection is absorbed (not a
    # false positive: 100); counted in moderate and hard, 42 of 42 found (41 thresholds, precision 1: 100).
    r = _eval(*_with_extra(_gt_row("Car", box3=big3, occlusion=1), _dt_row(box3=big3)))
    _all_metrics_equal(r, "Car", 100.0, 100.0)
    c = kitti_pr_curves(*(_arrays(x) for x in _with_extra(_gt_row("Car", box3=big3, occlusion=1))), ("Car",))
    assert c.num_valid_gt.tolist() == [[41, 42, 42]]
    # A car detection 30 px high on no object: below easy's 40 px it is ignored; in moderate / hard a false
    # positive at the top.
    r = _eval(*_with_extra(None, _dt_row(box2=[30.0, 300.0, 130.0, 330.0])))
    for s in ("strict", "loose"):
        for m in ("bbox", "bev", "3d"):
            r40, r11 = _ap(r, "Car", s, m)
            np.testing.assert_allclose(r40, [100.0, _FP_AT_TOP, _FP_AT_TOP], rtol=1e-12)
            np.testing.assert_allclose(r11, [100.0, _FP_AT_TOP, _FP_AT_TOP], rtol=1e-12)
    # The devkit's quirk: a detection below the minimum height is "ignored" whatever its class, and absorbs a
    # car it overlaps (neither a true positive nor a miss). Car 0's detection replaced by a 20-px Pedestrian
    # detection with car 0's 3D box, scored above every threshold: in BEV / 3D car 0 is absorbed (recall
    # reaches 40/40 = 1 at slot 39); in bbox the 2D IoU is 20/60 < 0.7, so car 0 is a miss (40/41). AP is one
    # miss's in both (97.5 / 90.91): the thresholds count the valid boxes, absorbed or not.
    g, d = scene(41)
    for key in d[0]:
        del d[0][key][0]
    _add(d[0], **_dt_row("Pedestrian", box2=[30.0, 190.0, 130.0, 210.0], box3=g[0]["boxes_3d"][0], score=100.5))
    c = kitti_pr_curves(_arrays(g), _arrays(d), ("Car",))
    for m in ("bev", "3d"):
        np.testing.assert_array_equal(c.measured_recall[m][0, :, :, 39], 1.0)
    np.testing.assert_allclose(c.measured_recall["bbox"][0, :, :, 39], 40 / 41, rtol=1e-15)
    _all_metrics_equal(kitti_ap(c), "Car", 97.5, 1000.0 / 11)


def test_boundaries_decided_as_the_devkit_parses_label_text():
    # label_2 text "0.15" truncation and a box from y 100.30 to 140.30 (40.000000000000014 px in float64): the
    # devkit keeps both in easy (truncation not above 0.15, height above 40). The store holds float32, whose
    # naive widening gives 0.15000000596 (above) and exactly 40.0 (not above): the evaluation widens through
    # the shortest decimal, so float32 and float64 inputs decide alike.
    assert np.float64(np.float32(0.15)) > 0.15  # what a naive widening would see
    assert np.float64(np.float32(140.3)) - np.float64(np.float32(100.3)) <= 40 < 140.3 - 100.3
    g, d = scene(41)
    g[0]["truncation"][1] = 0.15
    g[0]["boxes_2d"][2] = [290.0, 100.3, 390.0, 140.3]
    d[0]["boxes_2d"][2] = [290.0, 100.3, 390.0, 140.3]
    ga, da = _arrays(g), _arrays(d)
    g32 = [{k: (v.astype(np.float32) if v.dtype == np.float64 else v) for k, v in f.items()} for f in ga]
    d32 = [{k: (v.astype(np.float32) if v.dtype == np.float64 else v) for k, v in f.items()} for f in da]
    c64 = kitti_pr_curves(ga, da, ("Car",))
    c32 = kitti_pr_curves(g32, d32, ("Car",))
    assert c64.num_valid_gt.tolist() == [[41, 41, 41]] == c32.num_valid_gt.tolist()
    for m in ("bbox", "bev", "3d"):
        np.testing.assert_array_equal(c32.precision[m], c64.precision[m])
        np.testing.assert_array_equal(c32.recall[m], c64.recall[m])


# --- against a plain reference of the devkit's definitions, and order independence --------------------------

_MIN_H, _MAX_OCC, _MAX_TR = (40, 25, 25), (0, 1, 2), (0.15, 0.3, 0.5)


def _ref_image_overlap(a, b, own_area=False):
    out = np.zeros((len(a), len(b)))
    for n in range(len(a)):
        for k in range(len(b)):
            iw = min(a[n, 2], b[k, 2]) - max(a[n, 0], b[k, 0])
            ih = min(a[n, 3], b[k, 3]) - max(a[n, 1], b[k, 1])
            if iw > 0 and ih > 0:
                area_a = (a[n, 2] - a[n, 0]) * (a[n, 3] - a[n, 1])
                area_b = (b[k, 2] - b[k, 0]) * (b[k, 3] - b[k, 1])
                out[n, k] = iw * ih / (area_a if own_area else area_a + area_b - iw * ih)
    return out


def ref_curves(gts, dts, cls, metric, min_ov, diff):
    """The devkit's eval_class for one class / difficulty / overlap, written plainly: (precision, recall, aos)."""
    cls = cls.lower()
    neighbour = {"car": "van", "pedestrian": "person_sitting"}.get(cls)
    frames, n_valid = [], 0
    for g, d in zip(gts, dts, strict=True):
        ig = []
        for name, b, tr, oc in zip(g["names"], g["boxes_2d"], g["truncation"], g["occlusion"], strict=True):
            kind = 1 if name.lower() == cls else 0 if name.lower() == neighbour else -1
            hard = oc > _MAX_OCC[diff] or tr > _MAX_TR[diff] or b[3] - b[1] <= _MIN_H[diff]
            ig.append(0 if kind == 1 and not hard else 1 if kind == 0 or kind == 1 else -1)
            n_valid += ig[-1] == 0
        idt = [
            1 if abs(b[3] - b[1]) < _MIN_H[diff] else 0 if name.lower() == cls else -1
            for name, b in zip(d["names"], d["boxes_2d"], strict=True)
        ]
        if metric == "bbox":
            ov = _ref_image_overlap(d["boxes_2d"], g["boxes_2d"])
        elif metric == "bev":
            ov = bev_iou(d["boxes_3d"][:, [0, 1, 3, 4, 6]], g["boxes_3d"][:, [0, 1, 3, 4, 6]])
        else:
            ov = box3d_iou(d["boxes_3d"], g["boxes_3d"])
        dc = g["boxes_2d"][g["names"] == "DontCare"]
        dcov = _ref_image_overlap(d["boxes_2d"], dc, own_area=True)
        frames.append((ig, idt, ov, dcov, d["scores"], g["alpha"], d["alpha"]))
    # first pass: true positives matched by the highest score
    tp_scores = []
    for ig, idt, ov, _, sc, _, _ in frames:
        taken = [False] * len(idt)
        for i, gi in enumerate(ig):
            if gi == -1:
                continue
            cands = [j for j in range(len(idt)) if idt[j] != -1 and not taken[j] and ov[j, i] > min_ov]
            if not cands:
                continue
            best = max(cands, key=lambda j: (sc[j], -j))  # the first of the highest scores
            taken[best] = True
            if gi == 0 and idt[best] == 0:
                tp_scores.append(sc[best])
    # thresholds: the score where recall passes each of 0, 1/40, ..., 1 (the last score always)
    ts, cur = [], 0.0
    s = sorted(tp_scores, reverse=True)
    for i, v in enumerate(s):
        lo, hi = (i + 1) / n_valid, ((i + 2) / n_valid if i < len(s) - 1 else (i + 1) / n_valid)
        if i == len(s) - 1 or not (hi - cur < cur - lo):
            ts.append(v)
            cur += 1 / 40.0
    prec, rec, aos = np.zeros(41), np.zeros(41), np.zeros(41)
    for t_i, t in enumerate(ts):
        tp = fp = fn = 0
        sim = 0.0
        for ig, idt, ov, dcov, sc, ga, da in frames:
            taken = [False] * len(idt)
            live = [sc[j] >= t for j in range(len(idt))]
            for i, gi in enumerate(ig):
                if gi == -1:
                    continue
                best, best_ov, best_ignored = None, 0.0, False
                for j in range(len(idt)):
                    if idt[j] == -1 or taken[j] or not live[j] or ov[j, i] <= min_ov:
                        continue
                    if idt[j] == 0 and (ov[j, i] > best_ov or best_ignored):
                        best, best_ov, best_ignored = j, ov[j, i], False
                    elif idt[j] == 1 and best is None:
                        best, best_ignored = j, True
                if best is None:
                    fn += gi == 0
                elif gi == 1 or idt[best] == 1:
                    taken[best] = True
                else:
                    tp += 1
                    sim += (1 + math.cos(ga[i] - da[best])) / 2
                    taken[best] = True
            free = [j for j in range(len(idt)) if idt[j] == 0 and live[j] and not taken[j]]
            fp += len(free)
            if metric == "bbox":
                fp -= sum(1 for j in free if dcov.shape[1] and dcov[j].max() > min_ov)
        rec[t_i], prec[t_i], aos[t_i] = tp / (tp + fn), tp / (tp + fp), sim / (tp + fp)
    n = len(ts)
    for arr in (prec, rec, aos):
        for i in range(n):
            arr[i] = arr[i:].max()
    return prec, rec, aos


def random_set(seed: int, n_frames: int = 12):
    """Frames with every kind of row: classes and neighbours, DontCare, small boxes, boundary truncation and
    occlusion, noisy and duplicate detections, confused classes, equal scores."""
    rng = np.random.default_rng(seed)
    gts, dts = [], []
    names = ["Car", "Car", "Car", "Van", "Pedestrian", "Pedestrian", "Person_sitting", "Cyclist", "Truck", "DontCare"]
    for _ in range(n_frames):
        g, d = _empty_gt(), _empty_dt()
        for _ in range(rng.integers(2, 8)):
            name = str(rng.choice(names))
            l, w, h = SIZES.get(name, (4.0, 1.8, 1.5))
            box3 = [rng.uniform(5, 40), rng.uniform(-10, 10), h / 2, l, w, h, rng.uniform(-np.pi, np.pi)]
            x1, y1 = rng.uniform(0, 1100), rng.uniform(100, 250)
            box2 = [x1, y1, x1 + rng.uniform(10, 120), y1 + float(rng.choice([20.0, 25.0, 30.0, 40.0, 45.0, 70.0]))]
            _add(
                g,
                names=name,
                boxes_2d=box2,
                truncation=float(rng.choice([0.0, 0.15, 0.2, 0.3, 0.45, 0.6])),
                occlusion=int(rng.integers(0, 4)),
                boxes_3d=box3,
                alpha=rng.uniform(-np.pi, np.pi),
            )
            if name == "DontCare":
                continue
            for _ in range(rng.integers(0, 3)):  # noisy copies, some with another class
                det_name = name if rng.random() < 0.8 else str(rng.choice(["Car", "Pedestrian", "Cyclist"]))
                b3 = np.array(box3) + rng.normal(0, 1, 7) * [0.3, 0.2, 0.1, 0.2, 0.1, 0.1, 0.2]
                b3[3:6] = np.abs(b3[3:6])
                b2 = np.array(box2) + rng.normal(0, 6, 4)
                _add(
                    d,
                    names=det_name,
                    boxes_2d=b2.tolist(),
                    boxes_3d=b3.tolist(),
                    alpha=rng.uniform(-np.pi, np.pi),
                    scores=float(np.round(rng.uniform(0, 1), 1)),
                )  # rounded: ties
        for _ in range(rng.integers(0, 4)):  # false positives
            x1, y1 = rng.uniform(0, 1100), rng.uniform(100, 250)
            _add(
                d,
                names=str(rng.choice(["Car", "Pedestrian", "Cyclist"])),
                boxes_2d=[x1, y1, x1 + 60, y1 + float(rng.choice([20.0, 30.0, 50.0]))],
                boxes_3d=[rng.uniform(5, 40), rng.uniform(-10, 10), 0.8, 4.0, 1.8, 1.5, 0.0],
                alpha=0.0,
                scores=float(np.round(rng.uniform(0, 1), 1)),
            )
        gts.append(g)
        dts.append(d)
    return _arrays(gts), _arrays(dts)


def test_equal_to_a_plain_reference_of_the_devkit():
    gts, dts = random_set(0)
    classes = ("Car", "Pedestrian", "Cyclist")
    curves = kitti_pr_curves(gts, dts, classes)
    assert curves.num_valid_gt.sum() > 10
    checked = 0
    for c, cls in enumerate(classes):
        for m_i, m in enumerate(("bbox", "bev", "3d")):
            for k in range(2):
                for diff in range(3):
                    prec, rec, aos = ref_curves(gts, dts, cls, m, MIN_OVERLAPS[cls][k][m_i], diff)
                    np.testing.assert_array_equal(curves.precision[m][c, diff, k], prec, err_msg=f"{cls} {m} {k}")
                    np.testing.assert_array_equal(curves.recall[m][c, diff, k], rec)
                    if m == "bbox":
                        # means of (1 + cos) / 2 <= 1 over the matches, summed in another order: ULPs of 1
                        assert_close(curves.orientation[c, diff, k], aos, ulps=1024, scale=1.0)
                    checked += prec.any()
    assert checked > 20  # most combinations have true positives


def test_independent_of_frame_order():
    gts, dts = random_set(1, n_frames=30)
    base = kitti_pr_curves(gts, dts)
    rng = np.random.default_rng(5)
    for _ in range(2):
        order = rng.permutation(len(gts))
        other = kitti_pr_curves([gts[i] for i in order], [dts[i] for i in order])
        for m in ("bbox", "bev", "3d"):
            np.testing.assert_array_equal(other.precision[m], base.precision[m])
            np.testing.assert_array_equal(other.recall[m], base.recall[m])
            np.testing.assert_array_equal(other.thresholds[m], base.thresholds[m])
        np.testing.assert_array_equal(other.orientation, base.orientation)
        assert kitti_ap(other) == kitti_ap(base)
    # empty frames anywhere change nothing
    empty_gt = {k: v[:0] for k, v in gts[0].items()}
    empty_dt = {k: v[:0] for k, v in dts[0].items()}
    padded = kitti_pr_curves([empty_gt, *gts, empty_gt], [empty_dt, *dts, empty_dt])
    assert kitti_ap(padded) == kitti_ap(base)


def test_curves_for_plots():
    g, d = scene(41)
    curves = kitti_pr_curves(_arrays(g), _arrays(d), ("Car",))
    c = curves.curve("Car", "strict", "3d")
    np.testing.assert_allclose(c["recall_positions"], np.arange(41) / 40)
    assert c["precision"].shape == c["recall"].shape == c["thresholds"].shape == (3, 41)
    np.testing.assert_allclose(c["recall"][1], (np.arange(41) + 1) / 41)  # slot k: recall (k + 1) / 41
    np.testing.assert_array_equal(c["precision"][1], 1.0)
    np.testing.assert_array_equal(c["thresholds"][1], 100.0 - np.arange(41))
    assert c["min_overlap"] == 0.7
    assert curves.curve("Car", "loose", "aos")["precision"].shape == (3, 41)


# --- inputs and helpers -----------------------------------------------------------------------------------


def test_input_errors():
    g, d = _arrays(scene(3)[0]), _arrays(scene(3)[1])
    no_2d = [{k: v for k, v in f.items() if k != "boxes_2d"} for f in d]
    with pytest.raises(ValueError, match=r"detections of frame 0: missing key 'boxes_2d'.*project_boxes_2d"):
        kitti_evaluate(g, no_2d)
    with pytest.raises(ValueError, match="same frames"):
        kitti_evaluate(g, d + d)
    with pytest.raises(ValueError, match="unknown KITTI class 'Bus'"):
        kitti_evaluate(g, d, ("Bus",))
    bad = [dict(f) for f in d]
    bad[0]["scores"] = bad[0]["scores"][:1]
    with pytest.raises(ValueError, match=r"detections of frame 0: 'scores' must have shape \(3\)"):
        kitti_evaluate(g, bad)
    nan = [dict(f) for f in g]
    nan[0]["boxes_3d"] = nan[0]["boxes_3d"].copy()
    nan[0]["boxes_3d"][2, 0] = np.nan
    with pytest.raises(ValueError, match="ground truth of frame 0: 'boxes_3d' has non-finite"):
        kitti_evaluate(nan, d)
    # another class with its own thresholds
    renamed = [dict(f, names=np.array(["Bus"] * len(f["names"]))) for f in g]
    renamed_d = [dict(f, names=np.array(["Bus"] * len(f["names"]))) for f in d]
    r = kitti_evaluate(renamed, renamed_d, ("Bus",), min_overlaps={"Bus": ((0.7, 0.7, 0.7), (0.5, 0.5, 0.5))})
    # 3 boxes found: slots 0..2 (R40 counts 1 and 2, R11 counts 0)
    assert r["Bus"]["strict"]["3d"] == {"AP_R40": [5.0] * 3, "AP_R11": [100.0 / 11] * 3}


def test_image_box_overlap_criteria():
    a = np.array([[0.0, 0.0, 10.0, 10.0]])
    b = np.array([[5.0, 0.0, 25.0, 10.0], [10.0, 0.0, 20.0, 10.0]])
    np.testing.assert_allclose(image_box_overlap(a, b), [[50 / 250, 0.0]])
    np.testing.assert_allclose(image_box_overlap(a, b, 0), [[0.5, 0.0]])
    np.testing.assert_allclose(image_box_overlap(a, b, 1), [[0.25, 0.0]])
    np.testing.assert_allclose(image_box_overlap(a, b, 2), [[50.0, 0.0]])


def test_project_boxes_2d():
    K = np.array([[720.0, 0.0, 610.0], [0.0, 720.0, 175.0], [0.0, 0.0, 1.0]])
    cam_to_frame = kitti_frame(_CALIB).cam_to_frame
    boxes = np.array(
        [
            [20.0, 1.0, -0.8, 4.0, 1.8, 1.5, 0.3],  # in front
            [1.0, 0.0, 0.0, 4.0, 1.8, 1.5, 0.0],  # through the camera plane
            [-10.0, 0.0, 0.0, 4.0, 1.8, 1.5, 0.0],
        ]
    )  # behind
    out = project_boxes_2d(boxes, K, cam_to_frame, (375, 1242))
    corners = box_corners(boxes[:1])[0]
    uv, _ = project(np.linalg.solve(cam_to_frame, np.c_[corners, np.ones(8)].T).T[:, :3], K)
    np.testing.assert_allclose(out[0], [uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])
    assert 0 <= out[1, 0] < out[1, 2] <= 1241 and 0 <= out[1, 1] < out[1, 3] <= 374  # cut at the near plane
    np.testing.assert_array_equal(out[2], 0.0)


def test_observation_angle_matches_label_2():
    # KITTI training/label_2/000006.txt (the demo sample): alpha, location, rotation_y of its four cars; the
    # labels round to 0.01 (alpha, rotation_y) and 0.01 m, so they agree to about 0.015 rad
    rows = [
        (-1.55, (-2.72, 0.82, 48.22), -1.62),
        (-1.21, (-2.61, 1.13, 31.73), -1.30),
        (0.15, (-12.54, 1.64, 19.72), -0.42),
        (2.05, (-12.66, 1.13, 38.44), 1.73),
    ]
    loc = np.array([r[1] for r in rows])
    boxes = kitti_to_boxes(loc, np.tile([1.5, 1.6, 3.9], (4, 1)), np.array([r[2] for r in rows]), RECT_TO_FRAME)
    np.testing.assert_allclose(observation_angle(boxes, RECT_TO_FRAME), [r[0] for r in rows], atol=0.02)
