"""Waymo camera-only LET metrics (occdata.eval.let): hand-computed cases and numbers of the official op."""

from __future__ import annotations

import math

import numpy as np
import pytest

from occdata.eval.let import (
    CAMERA_LOCATION,
    LET_IOU,
    evaluate_let,
    evaluate_let_arrays,
    format_let,
    let_pair_matrices,
)
from occdata.eval.waymo import FrameBoxes, evaluate_waymo

V, P, S, C = 1, 2, 3, 4  # Waymo label types: VEHICLE, PEDESTRIAN, SIGN, CYCLIST
CAM = np.array(CAMERA_LOCATION)
REPORTED = ("VEHICLE", "PEDESTRIAN", "CYCLIST")


def along_ray(box, metres):
    """The box moved by ``metres`` along the camera's line of sight to its centre (positive: further)."""
    b = np.asarray(box, dtype=np.float64).copy()
    ray = b[:3] - CAM
    b[:3] = CAM + ray * (1.0 + metres / np.linalg.norm(ray))
    return b


def one(gt, gt_types, preds, pred_types, scores, difficulty=None, **kwargs):
    """LET metrics of a single frame."""
    gt = np.asarray(gt, dtype=np.float64).reshape(-1, 7)
    preds = np.asarray(preds, dtype=np.float64).reshape(-1, 7)
    diff = np.ones(len(gt), dtype=np.int64) if difficulty is None else np.asarray(difficulty)
    return evaluate_let_arrays(
        np.zeros(len(gt), np.int64), gt, gt_types, diff, np.zeros(len(preds), np.int64), preds, pred_types, scores,
        **kwargs,
    )  # fmt: skip


# A vehicle 20 m straight ahead of the camera: tolerance max(0.1 x 20, 0.5) = 2 m.
G20 = np.array([CAM[0] + 20.0, 0.0, CAM[2], 4.0, 2.0, 1.5, 0.0])


# ---------------------------------------------------------------------------------------------------------------
# Pairs
# ---------------------------------------------------------------------------------------------------------------


def test_affinity_and_aligned_iou_by_hand():
    preds = np.array([along_ray(G20, d) for d in (0.0, 1.0, -1.5, 1.99, 2.0, 2.5)])
    iou, la = let_pair_matrices(preds, G20[None])
    # Along the line of sight the aligned box is the ground truth: LET-IoU 1 whatever the depth error.
    np.testing.assert_allclose(iou[:, 0], 1.0, atol=1e-6)
    np.testing.assert_allclose(la[:, 0], [1.0, 0.5, 0.25, 0.005, 0.0, 0.0], atol=2e-6)
    # Near the camera the tolerance is the 0.5 m minimum: 0.25 m off at 3 m is half of it.
    g3 = np.array([CAM[0] + 3.0, 0.0, CAM[2], 0.8, 0.8, 1.8, 0.0])
    _, la3 = let_pair_matrices(along_ray(g3, 0.25)[None], g3[None])
    assert la3[0, 0] == pytest.approx(0.5, abs=1e-6)
    # Off the line of sight: the longitudinal error is |P| cos(theta) - |G| (projection on the GT's ray); the
    # LET-IoU is that of the prediction slid along its own ray to the point nearest the GT centre.
    g = np.array([30.0, 12.0, 1.0, 4.5, 2.0, 1.6, 0.3])
    p = np.array([33.0, 12.4, 1.1, 4.4, 1.9, 1.6, 0.35])
    iou, la = let_pair_matrices(p[None], g[None])
    pv, gv = p[:3] - CAM, g[:3] - CAM
    cos = pv @ gv / np.linalg.norm(pv) / np.linalg.norm(gv)
    err = np.linalg.norm(pv) * cos - np.linalg.norm(gv)
    assert la[0, 0] == pytest.approx(1.0 - abs(err) / (0.1 * np.linalg.norm(gv)), abs=1e-6)
    aligned = p.copy()
    aligned[:3] = CAM + pv * (pv @ gv) / (pv @ pv)
    from occdata.eval.waymo import box3d_iou

    assert iou[0, 0] == pytest.approx(box3d_iou(aligned[None], g[None])[0, 0], abs=1e-6)
    assert iou[0, 0] > box3d_iou(p[None], g[None])[0, 0]


# Boxes (vehicle frame, z the centre) and, for each same-type pair, (prediction, ground truth, LET-IoU,
# affinity) as the official op's match kernel (py_metrics_ops.match, waymo-open-dataset-tf-2-12-0 1.6.7, the
# LET config of the camera-only challenge) returned them, bit for bit (None: not matchable, IoU or affinity 0).
# The kernel reads bottom z: it was given z - h / 2, exact in float32 for these boxes.
FIXED_GT = [  # frame, type, x, y, z, l, w, h, heading, level
    (10, V, 20.0, 3.0, 1.0, 4.5, 2.0, 1.5, 0.1, 1),
    (10, V, 35.0, -6.0, 1.0, 4.2, 1.9, 1.6, 1.6, 2),
    (10, P, 12.0, 4.0, 0.9, 0.8, 0.8, 1.8, -0.5, 1),
    (10, C, 25.0, -3.0, 0.9, 1.8, 0.7, 1.7, 3.0, 1),
    (11, V, 8.0, -1.0, 1.0, 4.6, 2.0, 1.7, 0.0, 1),
    (11, V, 50.0, 2.0, 1.2, 4.8, 2.1, 1.8, -0.2, 2),
    (11, P, 30.0, 8.0, 0.9, 0.9, 0.9, 1.7, 1.0, 2),
]
FIXED_PD = [  # frame, type, x, y, z, l, w, h, heading, score
    (10, V, 21.5, 3.2, 1.05, 4.4, 2.0, 1.5, 0.15, 0.9),  # 1.5 m too far at ~21 m
    (10, V, 33.0, -5.7, 1.0, 4.3, 1.9, 1.6, 1.5, 0.8),  # 2 m too close at ~34 m
    (10, V, 60.0, 10.0, 1.0, 4.5, 2.0, 1.5, 0.0, 0.7),  # nothing there
    (10, P, 12.5, 4.15, 0.9, 0.8, 0.8, 1.8, 2.6, 0.6),  # heading reversed
    (10, C, 28.5, -3.4, 0.9, 1.8, 0.7, 1.7, 3.0, 0.5),  # 3.5 m off: beyond the 2.4 m tolerance
    (10, P, 12.2, 4.05, 0.9, 0.7, 0.7, 1.7, -0.4, 0.3),  # the same pedestrian, better placed, lower score
    (11, V, 8.3, -1.05, 1.0, 4.5, 2.0, 1.7, 0.05, 0.95),
    (11, V, 46.0, 1.9, 1.2, 4.8, 2.1, 1.8, -0.2, 0.4),  # 4 m too close at ~48 m
    (11, P, 31.5, 8.5, 0.9, 0.9, 0.9, 1.7, 1.0, 0.55),
    (11, V, 50.4, 2.0, 1.2, 4.8, 2.1, 1.8, -0.2, 0.2),  # the same vehicle, better placed, lower score
]
OFFICIAL_PAIRS = [
    (0, 0, 0.7752033472061157, 0.2006469964981079),
    (1, 0, None, None),
    (2, 0, None, None),
    (0, 1, None, None),
    (1, 1, 0.7971453070640564, 0.4079035520553589),
    (2, 1, None, None),
    (3, 2, 0.8372567296028137, 0.5450795888900757),
    (5, 2, 0.722996711730957, 0.8211240172386169),
    (4, 3, None, None),
    (6, 4, 0.8749513030052185, 0.5563825964927673),
    (7, 4, None, None),
    (9, 4, None, None),
    (6, 5, None, None),
    (7, 5, 0.8464248180389404, 0.1773284375667572),
    (9, 5, 0.9747853875160217, 0.9178171157836914),
    (8, 6, 0.7461233735084534, 0.4686938524246216),
]
# detection_metrics of the same op on FIXED_GT / FIXED_PD (benchmarks/eval_let_reference.py's let_config and
# official_metrics: OBJECT_TYPE breakdown, LEVEL_1 and LEVEL_2): average_precision,
# average_precision_longitudinal_affinity_weighted, average_precision_ha_weighted.
OFFICIAL_METRICS = {
    "LEVEL_1": {
        "VEHICLE": (1.0000001192092896, 0.47654858231544495, 0.9840844869613647),
        "PEDESTRIAN": (1.0000001192092896, 0.5450795888900757, 0.65605628490448),
        "CYCLIST": (0.0, 0.0, 0.0),
    },
    "LEVEL_2": {
        "VEHICLE": (0.9550000429153442, 0.4252638816833496, 0.9384744167327881),
        "PEDESTRIAN": (1.0000001192092896, 0.5269380211830139, 0.6560563445091248),
        "CYCLIST": (0.0, 0.0, 0.0),
    },
}


def fixed_arrays():
    g = np.array(FIXED_GT, dtype=np.float64)
    p = np.array(FIXED_PD, dtype=np.float64)
    return (
        g[:, 0].astype(np.int64), g[:, 2:9], g[:, 1].astype(np.int64), g[:, 9].astype(np.int64),
        p[:, 0].astype(np.int64), p[:, 2:9], p[:, 1].astype(np.int64), p[:, 9],
    )  # fmt: skip


def test_pairs_bit_identical_to_the_official_match_kernel():
    _, gb, _, _, _, pb, _, _ = fixed_arrays()
    iou, la = let_pair_matrices(pb, gb)
    for pi, gi, o_iou, o_la in OFFICIAL_PAIRS:
        if o_iou is None:  # not matchable: the official kernel needs both above 0
            assert iou[pi, gi] == 0.0 or la[pi, gi] == 0.0
        else:
            assert float(iou[pi, gi]) == o_iou and float(la[pi, gi]) == o_la


def test_official_metrics_of_a_fixed_input():
    res = evaluate_let_arrays(*fixed_arrays())
    for level, by_type in OFFICIAL_METRICS.items():
        for name, values in by_type.items():
            got = [res[level][name][k] for k in ("LET-AP", "LET-APL", "LET-APH")]
            # occdata caps a float32 area at 1 where the op's sum ends a rounding above (1.0000001).
            assert got == [min(v, 1.0) for v in values], (level, name, got, values)


# ---------------------------------------------------------------------------------------------------------------
# Metrics on hand-made cases
# ---------------------------------------------------------------------------------------------------------------


def test_ground_truth_as_predictions_scores_one():
    gt = np.array(
        [
            [10.0, 2.0, 1.0, 4.5, 2.0, 1.6, 0.2],
            [45.0, -8.0, 1.0, 4.0, 1.9, 1.5, -1.0],
            [70.0, 15.0, 1.2, 4.8, 2.1, 1.8, 2.9],
            [15.0, 3.0, 0.9, 0.8, 0.8, 1.8, 0.0],
            [38.0, -5.0, 0.9, 0.9, 0.7, 1.7, 1.2],
            [22.0, 6.0, 0.9, 1.8, 0.7, 1.7, -2.0],
        ]
    )
    types = [V, V, V, P, P, C]
    res = evaluate_let_arrays(
        np.zeros(6, np.int64), gt, types, [1, 2, 1, 1, 2, 1], np.zeros(6, np.int64), gt, types, np.full(6, 0.8),
        ranges=True,
    )  # fmt: skip
    for level in ("LEVEL_1", "LEVEL_2"):
        for name in REPORTED:
            m = res[level][name]
            assert m["LET-AP"] == m["LET-APL"] == m["LET-APH"] == pytest.approx(1.0, abs=1e-6)
    assert res["LEVEL_2"]["VEHICLE"]["range"]["50+"]["LET-APL"] == pytest.approx(1.0, abs=1e-6)
    assert set(res) == {"LEVEL_2", "LEVEL_1", "iou"}
    assert res["iou"] == {"VEHICLE": 0.5, "PEDESTRIAN": 0.3, "CYCLIST": 0.3}


def test_depth_error_within_tolerance_matches_and_lowers_apl_only():
    pred = along_ray(G20, 1.0)  # half the 2 m tolerance: affinity 0.5
    res = one(G20, [V], pred, [V], [0.9])
    m = res["LEVEL_2"]["VEHICLE"]
    assert m["LET-AP"] == pytest.approx(1.0, abs=1e-6)
    assert m["LET-APH"] == pytest.approx(1.0, abs=1e-6)
    # One true positive of affinity 0.5 and no false positive: precision_L 0.5 at every recall up to 1.
    assert m["LET-APL"] == pytest.approx(0.5, abs=1e-6)
    # The plain 3D metric misses it: 1 m along a 4 m box is IoU 3/5 < 0.7 (and < 0.5 at 1.5 m).
    frame = FrameBoxes(0, G20[None], [V], np.array([1]), pred[None], [V], np.array([0.9]))
    assert evaluate_waymo([frame])["LEVEL_2"]["VEHICLE"]["AP"] == 0.0
    # The same error in front of the object, and a smaller one.
    assert one(G20, [V], along_ray(G20, -0.5), [V], [0.9])["LEVEL_2"]["VEHICLE"]["LET-APL"] == pytest.approx(
        0.75, abs=1e-6
    )


def test_depth_error_beyond_tolerance_is_a_miss():
    for d in (2.0, 2.5, -3.0):  # at or beyond the 2 m tolerance: affinity 0, never matched
        res = one(G20, [V], along_ray(G20, d), [V], [0.9], curves=True)
        m = res["LEVEL_2"]["VEHICLE"]
        assert m["LET-AP"] == m["LET-APL"] == m["LET-APH"] == 0.0
        pr = res["pr"]["LEVEL_2"]["VEHICLE"]
        assert pr["tp"][0] == 0 and pr["fp"][0] == 1 and pr["fn"][0] == 1


def test_matching_maximises_let_iou_times_affinity():
    # One vehicle, two predictions of the same score: A on the line of sight 0.8 m too far (LET-IoU 1, affinity
    # 0.6: weight 0.6); B at the right range, displaced sideways (affinity ~1, LET-IoU below or above 0.6).
    a = along_ray(G20, 0.8)
    for dy, b_wins in ((0.45, True), (0.55, False)):  # LET-IoU of B: 0.630 / 0.566 (the official kernel's)
        b = G20.copy()
        b[1] += dy
        for order in ((a, b), (b, a)):
            res = one(G20, [V], np.array(order), [V, V], [0.7, 0.7])
            # TP 1, FP 1: AP 0.5; APL = affinity of the matched one / 2.
            m = res["LEVEL_2"]["VEHICLE"]
            assert m["LET-AP"] == pytest.approx(0.5, abs=1e-6)
            assert m["LET-APL"] == pytest.approx(0.5 if b_wins else 0.3, abs=1e-5)


def test_heading_and_levels():
    # A reversed heading leaves LET-AP and LET-APL whole and zeroes its APH weight (pi rounded to float32).
    flipped = G20.copy()
    flipped[6] = math.pi
    m = one(G20, [V], flipped, [V], [0.9])["LEVEL_2"]["VEHICLE"]
    assert m["LET-AP"] == pytest.approx(1.0, abs=1e-6) and m["LET-APL"] == pytest.approx(1.0, abs=1e-6)
    assert m["LET-APH"] == pytest.approx(0.0, abs=1e-6)
    # A LEVEL_2 ground truth missed counts at LEVEL_2 only.
    g2 = np.array([G20, G20 + np.array([0, 8.0, 0, 0, 0, 0, 0])])
    res = one(g2, [V, V], G20, [V], [0.9], difficulty=[1, 2])
    assert res["LEVEL_1"]["VEHICLE"]["LET-AP"] == pytest.approx(1.0, abs=1e-6)
    assert res["LEVEL_2"]["VEHICLE"]["LET-AP"] == pytest.approx(0.5, abs=1e-6)


def test_frames_api_thresholds_and_format():
    ga = fixed_arrays()
    frames = []
    for fid in (11, 10):  # order does not matter
        gi, pi = ga[0] == fid, ga[4] == fid
        frames.append(FrameBoxes(fid, ga[1][gi], ga[2][gi], ga[3][gi], ga[5][pi], ga[6][pi], ga[7][pi]))
    assert evaluate_let(frames) == evaluate_let_arrays(*ga)
    # A stricter LET-IoU threshold drops the pedestrian pairs (LET-IoU 0.72 - 0.84).
    strict = evaluate_let(frames, iou_thresholds={"PEDESTRIAN": 0.9})
    assert strict["LEVEL_2"]["PEDESTRIAN"]["LET-AP"] == 0.0 and strict["iou"]["PEDESTRIAN"] == 0.9
    assert LET_IOU["VEHICLE"] == 0.5
    text = format_let(evaluate_let(frames, ranges=True))
    assert "LET-APL" in text and "LEVEL_2  VEHICLE" in text and "LET-AP 50+" in text
    with pytest.raises(ValueError, match="sensor_location"):
        evaluate_let(frames, sensor_location=(0.0, 1.0))
