"""nuScenes detection metrics (occdata.eval.nuscenes) and results files (occdata.eval.nuscenes_files).

Hand-made cases whose AP, TP errors and NDS follow from the devkit's definitions; the agreement with the devkit
itself on random scenes is benchmarks/eval_nuscenes_reference.py's (the devkit is no dependency).
"""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from occdata.errors import InputError, OccDataError
from occdata.eval.nuscenes import (
    DETECTION_NAMES,
    TP_METRICS,
    BikeRacks,
    NuscenesBoxes,
    evaluate_nuscenes,
    filter_boxes,
    format_nuscenes,
    quaternion_yaw,
)
from occdata.eval.nuscenes_files import read_nuscenes_results, write_nuscenes_results

CAR = DETECTION_NAMES.index("car")
BICYCLE = DETECTION_NAMES.index("bicycle")
CONE = DETECTION_NAMES.index("traffic_cone")
BARRIER = DETECTION_NAMES.index("barrier")
# a relevant attribute per class (index into ATTRIBUTE_NAMES; -1: the class has none)
ATTR = {0: 6, 1: 6, 2: 5, 3: 6, 4: 7, 5: 2, 6: 3, 7: 4, 8: -1, 9: -1}


def boxes(rows, score=None, num_pts=None) -> NuscenesBoxes:
    """Boxes from (sample, label, x, y) rows: 2 x 4 x 1.5 m, yaw 0.3, velocity (1, 0), the class's attribute."""
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, 4)
    n = len(rows)
    label = rows[:, 1].astype(int)
    return NuscenesBoxes(
        sample=rows[:, 0].astype(int),
        translation=np.column_stack([rows[:, 2], rows[:, 3], np.ones(n)]),
        size=np.tile([2.0, 4.0, 1.5], (n, 1)),
        yaw=np.full(n, 0.3),
        velocity=np.tile([1.0, 0.0], (n, 1)),
        label=label,
        attribute=[ATTR[c] for c in label],
        score=score,
        num_pts=np.full(n, 10) if num_pts is None else num_pts,
    )


def evaluate(gt, pred, n_samples=1, racks=None):
    return evaluate_nuscenes(gt, pred, np.zeros((n_samples, 3)), racks)


def test_perfect_predictions_score_one():
    # every class once per sample, predicted exactly: AP 1, the errors the devkit gives exact boxes (0), NDS 1
    rows = [(s, c, 5.0 + 2 * c, -3.0 + s) for s in range(3) for c in range(10)]
    summary, details = evaluate(boxes(rows), boxes(rows, score=np.linspace(0.9, 0.2, 30)), n_samples=3)
    for name in DETECTION_NAMES:
        assert all(ap == pytest.approx(1.0, rel=1e-12) for ap in summary["label_aps"][name].values())
    assert summary["mean_ap"] == pytest.approx(1.0, rel=1e-12)
    assert summary["tp_errors"] == {m: 0.0 for m in TP_METRICS}
    assert summary["nd_score"] == pytest.approx(1.0, rel=1e-12)
    # undefined errors are NaN, as the devkit: cones have no orientation, velocity, attribute; barriers no vel/attr
    cone, barrier = summary["label_tp_errors"]["traffic_cone"], summary["label_tp_errors"]["barrier"]
    assert [math.isnan(cone[m]) for m in TP_METRICS] == [False, False, True, True, True]
    assert [math.isnan(barrier[m]) for m in TP_METRICS] == [False, False, False, True, True]
    assert details["car:2.0"]["precision"].tolist() == [1.0] * 101


def test_a_shift_of_1_5_m_counts_at_2_and_4_m_only():
    gt = boxes([(0, CAR, 10.0, 0.0)])
    pred = boxes([(0, CAR, 11.5, 0.0)], score=[0.7])
    summary, _ = evaluate(gt, pred)
    aps = summary["label_aps"]["car"]
    assert aps[0.5] == 0.0 and aps[1.0] == 0.0
    assert aps[2.0] == pytest.approx(1.0, rel=1e-12) and aps[4.0] == pytest.approx(1.0, rel=1e-12)
    assert summary["mean_dist_aps"]["car"] == pytest.approx(0.5, rel=1e-12)
    assert summary["label_tp_errors"]["car"]["trans_err"] == pytest.approx(1.5, rel=1e-12)
    # every other class has no ground truth: AP 0 and TP errors 1 (the devkit's no_predictions, not NaN)
    assert summary["label_aps"]["truck"] == {0.5: 0.0, 1.0: 0.0, 2.0: 0.0, 4.0: 0.0}
    assert summary["label_tp_errors"]["truck"] == {m: 1.0 for m in TP_METRICS}
    assert summary["mean_ap"] == pytest.approx(0.05, rel=1e-12)
    # NDS: 5 x 0.05 plus the TP scores (class means over the ten classes, NaN left out)
    tp = summary["tp_errors"]
    assert tp["trans_err"] == pytest.approx((1.5 + 9) / 10, rel=1e-12)
    assert tp["attr_err"] == pytest.approx(7 / 8, rel=1e-12)  # car 0, seven classes 1, cone and barrier NaN
    expected = (5 * 0.05 + sum(max(0.0, 1 - v) for v in tp.values())) / 10
    assert summary["nd_score"] == pytest.approx(expected, rel=1e-12)


def test_the_higher_score_matches_first():
    # one ground truth, two predictions: the higher score takes it although the lower is nearer
    gt = boxes([(0, CAR, 10.0, 0.0)])
    pred = boxes([(0, CAR, 10.1, 0.0), (0, CAR, 10.3, 0.0)], score=[0.4, 0.8])
    summary, details = evaluate(gt, pred)
    assert summary["label_tp_errors"]["car"]["trans_err"] == pytest.approx(0.3, rel=1e-9)
    # tp [1, 0]: precision 1 up to recall 1 (np.interp of the repeated recall 1 gives its last value there)
    assert details["car:2.0"]["precision"][:100].tolist() == [1.0] * 100
    # equal scores: the later prediction in the file first (the devkit sorts (score, index) and reverses)
    tie = boxes([(0, CAR, 10.1, 0.0), (0, CAR, 10.3, 0.0)], score=[0.5, 0.5])
    assert evaluate(gt, tie)[0]["label_tp_errors"]["car"]["trans_err"] == pytest.approx(0.3, rel=1e-9)
    swapped = boxes([(0, CAR, 10.3, 0.0), (0, CAR, 10.1, 0.0)], score=[0.5, 0.5])
    assert evaluate(gt, swapped)[0]["label_tp_errors"]["car"]["trans_err"] == pytest.approx(0.1, rel=1e-9)


def test_predictions_of_a_class_without_ground_truth_score_zero_and_leave_the_others_alone():
    # cars in the ground truth only; the predictions add trucks, which no ground truth holds (the devkit's
    # accumulate gives no_predictions for them, and matches each class apart)
    gt = boxes([(0, CAR, 10.0, 0.0), (1, CAR, 20.0, 5.0)])
    cars = [(0, CAR, 10.4, 0.0), (1, CAR, 21.5, 5.0), (1, CAR, 30.0, 5.0)]
    trucks = [(0, 1, 10.0, 0.2), (1, 1, 20.0, 5.0)]
    with_trucks, _ = evaluate(gt, boxes(cars + trucks, score=[0.9, 0.6, 0.5, 0.8, 0.7]), n_samples=2)
    cars_only, _ = evaluate(gt, boxes(cars, score=[0.9, 0.6, 0.5]), n_samples=2)
    assert with_trucks["label_aps"]["truck"] == {0.5: 0.0, 1.0: 0.0, 2.0: 0.0, 4.0: 0.0}
    assert with_trucks["label_tp_errors"]["truck"] == {m: 1.0 for m in TP_METRICS}
    assert with_trucks["label_aps"]["car"] == cars_only["label_aps"]["car"]
    car = with_trucks["label_aps"]["car"]
    assert 0 < car[0.5] < car[2.0]  # the 1.5 m miss is a match at 2 m only
    assert with_trucks["mean_ap"] == cars_only["mean_ap"]


def test_barrier_orientation_is_pi_periodic_and_cars_are_not():
    rows = [(0, CAR, 10.0, 0.0), (0, BARRIER, 5.0, 5.0)]
    gt = boxes(rows)
    pred = boxes(rows, score=[0.9, 0.8])
    pred = NuscenesBoxes(**{**pred.__dict__, "yaw": pred.yaw + np.pi - 0.1})
    tp = evaluate(gt, pred)[0]["label_tp_errors"]
    assert tp["car"]["orient_err"] == pytest.approx(np.pi - 0.1, rel=1e-9)
    assert tp["barrier"]["orient_err"] == pytest.approx(0.1, rel=1e-9)


def test_unknown_velocity_and_missing_attribute_count_as_zero_until_a_known_one():
    # the devkit's cummean: NaN left out of the running mean, which is 0 before the first known value
    gt = boxes([(0, CAR, 10.0, 0.0), (0, CAR, 20.0, 0.0)])
    gt = NuscenesBoxes(**{**gt.__dict__, "velocity": [[np.nan, np.nan], [1.0, 0.0]], "attribute": [-1, 6]})
    pred = boxes([(0, CAR, 10.0, 0.0), (0, CAR, 20.0, 0.0)], score=[0.9, 0.8])
    pred = NuscenesBoxes(**{**pred.__dict__, "velocity": [[5.0, 0.0], [1.0, 3.0]], "attribute": [5, 5]})
    summary, details = evaluate(gt, pred)
    # curve: 0 up to recall 0.5 (the first match, NaN), then linear to the second's error at recall 1
    # (confidence 0.9 -> 0.8): e (r - 0.5) / 0.5; calc_tp's mean over recall 0.11 ... 1: e x 25.5 / 90
    tp = summary["label_tp_errors"]["car"]
    assert tp["vel_err"] == pytest.approx(3.0 * 25.5 / 90, rel=1e-12)
    assert tp["attr_err"] == pytest.approx(1.0 * 25.5 / 90, rel=1e-12)
    assert details["car:2.0"]["vel_err"][:51].tolist() == [0.0] * 51


def test_filter_range_points_and_bike_racks():
    ego = np.array([[100.0, 200.0, 0.0]])
    rows = [
        (0, CAR, 100 + 49.9, 200.0),  # kept: 49.9 m < 50
        (0, CAR, 100.0, 200 - 50.0),  # dropped: 50 m is not below the range
        (0, CONE, 100 + 29.0, 200 + 8.0),  # dropped: 30.08 m > 30
        (0, CAR, 110.0, 200.0),  # dropped below: no points
        (0, BICYCLE, 120.0, 210.0),  # dropped: inside the rack
        (0, BICYCLE, 120.0, 213.0),  # kept: beside the rack
        (0, CAR, 120.0, 210.0),  # kept: only cycles are dropped in racks
    ]
    pts = np.array([5, 5, 5, 0, 5, 5, 5])
    b = boxes(rows, num_pts=pts)
    b = NuscenesBoxes(**{**b.__dict__, "translation": np.column_stack([b.translation[:, :2], np.full(7, 0.5)])})
    # a rack 6 m long along y turned by 90 degrees: x in [119, 121], y in [207, 213) m, z in [0, 1] m
    q = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]
    racks = BikeRacks(np.array([0]), np.array([[120.0, 210.0, 0.5]]), np.array([[2.0, 5.9, 1.0]]), np.array([q]))
    keep = filter_boxes(b, ego, racks)
    assert keep.tolist() == [True, False, False, False, False, True, True]
    # predictions have num_pts -1 (unknown) by default and are kept by the point filter
    assert filter_boxes(boxes(rows, score=np.ones(7), num_pts=np.full(7, -1)), ego)[3]


def test_more_than_500_predictions_in_a_sample_are_refused(tmp_path):
    gt = boxes([(0, CAR, 10.0, 0.0)])
    pred = boxes([(0, CAR, 10.0 + i * 0.01, 0.0) for i in range(501)], score=np.linspace(1, 0, 501))
    with pytest.raises(OccDataError, match="501 boxes, at most 500"):
        evaluate(gt, pred)
    path = tmp_path / "results.json"
    write_nuscenes_results(path, ["tok0"], pred)
    with pytest.raises(InputError, match="sample 'tok0': 501 boxes, at most 500"):
        read_nuscenes_results(path, ["tok0"])


def test_quaternion_yaw():
    yaw = np.array([-3.0, -0.5, 0.0, 1.0, 3.1])
    q = np.column_stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)])
    np.testing.assert_allclose(quaternion_yaw(q), yaw, rtol=0, atol=1e-14)
    np.testing.assert_allclose(quaternion_yaw(q * 3.0), yaw, rtol=0, atol=1e-14)  # normalised first
    assert quaternion_yaw(np.zeros((1, 4))).tolist() == [0.0]  # pyquaternion leaves a zero quaternion


# --------------------------------------------------------------------------------------------------------------
# Results files
# --------------------------------------------------------------------------------------------------------------

TOKENS = ["a" * 32, "b" * 32, "c" * 32]


def valid_results() -> dict:
    box = {
        "sample_token": TOKENS[0], "translation": [10.0, 0.0, 1.0], "size": [2.0, 4.0, 1.5],
        "rotation": [1.0, 0.0, 0.0, 0.0], "velocity": [1.0, 0.0], "detection_name": "car",
        "detection_score": 0.5, "attribute_name": "vehicle.parked",
    }  # fmt: skip
    second = {**box, "sample_token": TOKENS[2], "detection_name": "barrier", "attribute_name": ""}
    meta = {"use_camera": True, "use_lidar": False, "use_radar": False, "use_map": False, "use_external": False}
    return {"meta": meta, "results": {TOKENS[2]: [second], TOKENS[0]: [box], TOKENS[1]: []}}


def write(tmp_path, data, name="results.json"):
    path = tmp_path / name
    path.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return path


def test_results_file_round_trip(tmp_path):
    pred, meta = read_nuscenes_results(write(tmp_path, valid_results()), TOKENS)
    assert pred.sample.tolist() == [2, 0]  # the file's order, indices into the split's tokens
    assert pred.label.tolist() == [DETECTION_NAMES.index("barrier"), CAR]
    assert pred.attribute.tolist() == [-1, 6]
    assert meta["use_camera"] is True
    out = tmp_path / "written.json"
    write_nuscenes_results(out, TOKENS, pred, meta)
    again, _ = read_nuscenes_results(out, TOKENS)
    by_sample = np.argsort(pred.sample, kind="stable")  # the writer lists the samples in the split's order
    for f in ("sample", "translation", "size", "velocity", "label", "attribute", "score"):
        np.testing.assert_array_equal(getattr(again, f), getattr(pred, f)[by_sample])
    np.testing.assert_allclose(again.yaw, pred.yaw[by_sample], rtol=0, atol=1e-15)


def _mutate(data: dict, where: str, value) -> dict:
    data = copy.deepcopy(data)
    box = data["results"][TOKENS[0]][0]
    if value is _DELETE:
        del box[where]
    else:
        box[where] = value
    return data


_DELETE = object()

REFUSED_BOXES = [
    ("translation", [1.0, 2.0], "field 'translation'"),
    ("translation", [1.0, float("nan"), 2.0], "'translation'.*NaN"),
    ("size", [2.0, 0.0, 1.0], "every size must be > 0"),
    ("size", "big", "field 'size'"),
    ("rotation", [1.0, 0.0, 0.0], "field 'rotation'"),
    ("velocity", [1.0, 0.0, 0.0], "field 'velocity'"),
    ("detection_name", "Car", "field 'detection_name' is \"Car\""),
    ("attribute_name", "moving", "field 'attribute_name'"),
    ("detection_score", float("nan"), "field 'detection_score'"),
    ("detection_score", "0.5", "field 'detection_score'"),
    ("sample_token", TOKENS[1], "listed under"),
    ("attribute_name", _DELETE, "has no field 'attribute_name'"),
    ("velocity", _DELETE, "has no field 'velocity'"),
]


@pytest.mark.parametrize(("field", "value", "message"), REFUSED_BOXES)
def test_results_file_box_refused_by_name(tmp_path, field, value, message):
    path = write(tmp_path, _mutate(valid_results(), field, value))
    with pytest.raises(InputError, match=message) as err:
        read_nuscenes_results(path, TOKENS)
    assert str(err.value).startswith(f"{path}: sample '{TOKENS[0]}', box 0: ")


def test_results_file_structure_refused_by_name(tmp_path):
    data = valid_results()
    cases = [
        ("{not json", "is not JSON"),
        ({"results": data["results"]}, "has no field 'meta'"),
        ({"meta": data["meta"]}, "has no field 'results'"),
        ({**data, "meta": {**data["meta"], "use_map": None}}, "meta field 'use_map'"),
        ({**data, "results": {k: v for k, v in data["results"].items() if k != TOKENS[1]}}, "1 sample.*" + TOKENS[1]),
        ({**data, "results": {**data["results"], "d" * 32: []}}, "not of the split, the first '" + "d" * 32),
        ({**data, "results": {**data["results"], TOKENS[1]: {}}}, f"sample '{TOKENS[1]}': is a dict"),
        ([1, 2], "is not a JSON object"),
    ]
    for k, (content, message) in enumerate(cases):
        path = write(tmp_path, content, f"r{k}.json")
        with pytest.raises(InputError, match=message) as err:
            read_nuscenes_results(path, TOKENS)
        assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)


def test_results_file_fuzz(tmp_path):
    # random edits of a valid file: each evaluates, or is refused in one line naming the file
    rng = np.random.default_rng(7)
    junk = [None, True, "", "x", -1, 0, 1e309, float("nan"), [], {}, [1.0], [1.0, 2.0, 3.0, 4.0, 5.0], "car"]
    gt = boxes([(0, CAR, 10.0, 0.0), (2, BARRIER, 10.0, 0.0)])
    outcomes = {"evaluated": 0, "refused": 0}
    for k in range(150):
        data = valid_results()
        for _ in range(rng.integers(1, 3)):
            token = TOKENS[[0, 2][rng.integers(2)]]
            box = data["results"][token][0]
            key = list(box)[rng.integers(len(box))]
            if rng.uniform() < 0.3 and isinstance(box[key], list) and box[key]:
                box[key][rng.integers(len(box[key]))] = junk[rng.integers(len(junk))]
            elif rng.uniform() < 0.1:
                del box[key]
            else:
                box[key] = junk[rng.integers(len(junk))]
        path = write(tmp_path, data, f"fuzz{k}.json")
        try:
            pred, meta = read_nuscenes_results(path, TOKENS)
        except InputError as e:
            assert str(e).startswith(str(path)) and "\n" not in str(e)
            outcomes["refused"] += 1
            continue
        summary, _ = evaluate_nuscenes(gt, pred, np.zeros((3, 3)), meta=meta)
        assert 0.0 <= summary["nd_score"] <= 1.0
        outcomes["evaluated"] += 1
    assert outcomes["refused"] > 0 and outcomes["evaluated"] > 0


def test_format_nuscenes_is_the_devkit_table():
    summary, _ = evaluate(boxes([(0, CAR, 10.0, 0.0)]), boxes([(0, CAR, 10.0, 0.0)], score=[0.9]))
    text = format_nuscenes(summary)
    lines = text.splitlines()
    assert lines[0] == "mAP: 0.1000" and lines[6] == f"NDS: {summary['nd_score']:.4f}"
    assert "Object Class        \tAP    \tATE   \tASE   \tAOE   \tAVE   \tAAE   " in lines
    assert "car                 \t1.000 \t0.000 \t0.000 \t0.000 \t0.000 \t0.000 " in lines
    assert "traffic_cone        \t0.000 \t1.000 \t1.000 \tnan   \tnan   \tnan   " in lines
    # the summary's keys and order are the devkit's metrics_summary.json
    assert list(summary) == ["label_aps", "mean_dist_aps", "mean_ap", "label_tp_errors", "tp_errors", "tp_scores",
                             "nd_score", "eval_time", "cfg", "meta"]  # fmt: skip
    assert list(json.loads(json.dumps(summary))["label_aps"]["car"]) == ["0.5", "1.0", "2.0", "4.0"]
