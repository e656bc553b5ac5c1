"""The compiled results-file scanner against the json module: it reads what json reads, to the bit, or declines.

Property: for any bytes, ``scan_results`` gives None or exactly the content ``json.loads`` gives (tokens, box
counts, every number's float64 bits, names); ``read_nuscenes_results`` then gives the same boxes whichever path
it takes.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from occdata.errors import InputError
from occdata.eval.nuscenes import ATTRIBUTE_NAMES, ATTRIBUTE_OF, DETECTION_NAMES, LABEL_OF
from occdata.eval.nuscenes_files import read_nuscenes_results
from occdata.eval.nuscenes_results_scan import NUMBER_SLOTS, scan_results

META = {"use_camera": True, "use_lidar": False, "use_radar": False, "use_map": False, "use_external": False}


def reference(data: bytes):
    """(tokens, counts, numbers, label, attribute) of a results file by the json module, as the scanner gives them."""
    top = json.loads(data)
    tokens = list(top["results"])
    boxes = [b for t in tokens for b in top["results"][t]]
    numbers = np.full((len(boxes), 14), -1.0)
    for i, b in enumerate(boxes):
        for key, (a, z) in NUMBER_SLOTS.items():
            if key in b:
                numbers[i, a:z] = b[key]  # ints through float(), as numpy converts them
    label = np.array([LABEL_OF[b["detection_name"]] for b in boxes], dtype=np.int64)
    attribute = np.array([ATTRIBUTE_OF[b["attribute_name"]] for b in boxes], dtype=np.int64)
    return tokens, np.array([len(top["results"][t]) for t in tokens]), numbers, label, attribute


def assert_same_as_json(data: bytes, scanned) -> None:
    tokens, counts, numbers, label, attribute = reference(data)
    assert scanned.tokens == tokens
    assert scanned.counts.tolist() == counts.tolist()
    for key, (a, z) in NUMBER_SLOTS.items():
        want = numbers[:, a:z] if z - a > 1 else numbers[:, a]
        got = scanned.fields[key]
        assert got.shape == want.shape and got.dtype == np.float64
        np.testing.assert_array_equal(got.view(np.uint64), want.view(np.uint64), err_msg=key)  # bits: -0.0, NaN
    assert scanned.label.tolist() == label.tolist() and scanned.attribute.tolist() == attribute.tolist()
    assert scanned.members == {k: v for k, v in json.loads(data).items() if k != "results"}


def scan(data: bytes, max_boxes: int = 500):
    return scan_results(data, LABEL_OF, ATTRIBUTE_OF, max_boxes)


def random_float(rng) -> float:
    kind = rng.integers(6)
    if kind == 0:
        return float(rng.normal() * 50)
    if kind == 1:
        return float(10.0 ** rng.uniform(-320, 308) * rng.choice([-1, 1]))  # subnormals to near the maximum
    if kind == 2:
        return float(np.float32(rng.normal()))  # a float32 written as float64 (many digits)
    if kind == 3:
        return round(float(rng.normal() * 10), int(rng.integers(0, 5)))
    if kind == 4:
        return float(rng.choice([0.0, -0.0, 5e-324, 1.7976931348623157e308, 1.0, 0.1]))
    return float(rng.integers(-(10**6), 10**6))


def random_boxes(rng, token: str, n: int) -> list[dict]:
    out = []
    for _ in range(n):
        box = {
            "sample_token": token,
            "translation": [random_float(rng) for _ in range(3)],
            "size": [abs(random_float(rng)) + 0.1 for _ in range(3)],
            "rotation": [random_float(rng) for _ in range(4)],
            "velocity": [random_float(rng) if rng.uniform() > 0.2 else math.nan for _ in range(2)],
            "detection_name": DETECTION_NAMES[rng.integers(len(DETECTION_NAMES))],
            "detection_score": float(rng.uniform()),
            "attribute_name": ([""] + list(ATTRIBUTE_NAMES))[rng.integers(len(ATTRIBUTE_NAMES) + 1)],
        }
        if rng.uniform() < 0.2:
            del box["detection_score"]
        if rng.uniform() < 0.2:
            box["num_pts"] = int(rng.integers(0, 100))
        keys = list(box)
        rng.shuffle(keys)  # any key order
        out.append({k: box[k] for k in keys})
    return out


def random_file(rng, n_samples: int = 6, max_per_sample: int = 8, **dumps) -> tuple[bytes, list[str]]:
    tokens = [f"{rng.integers(1 << 62):032x}" for _ in range(n_samples)]
    results = {t: random_boxes(rng, t, int(rng.integers(0, max_per_sample + 1))) for t in tokens}
    top = {"results": results, "meta": META} if rng.uniform() < 0.5 else {"meta": META, "results": results}
    return json.dumps(top, **dumps).encode(), tokens


@pytest.mark.parametrize(
    "dumps", [{}, {"indent": 2}, {"separators": (",", ":")}, {"indent": "\t", "separators": (" , ", " : ")}]
)
def test_the_scanner_reads_what_json_reads_to_the_bit(dumps):
    rng = np.random.default_rng(3)
    for _ in range(30):
        data, tokens = random_file(rng, **dumps)
        scanned = scan(data)
        assert scanned is not None, data[:200]
        assert_same_as_json(data, scanned)


ONE_BOX = (
    '{"meta": {}, "results": {"t": [{"sample_token": "t", "translation": [X, 1, 2], "size": [1, 1, 1], '
    '"rotation": [1, 0, 0, 0], "velocity": [X, 0], "detection_name": "car", "attribute_name": "", '
    '"detection_score": X}]}}'
)


def one_box_file(number: str, fields: int = 3) -> bytes:
    """A file of one box whose first translation, first velocity and score (the first ``fields``) are ``number``."""
    return ONE_BOX.replace("X", number, fields).replace("X", "0").encode()


def test_numbers_as_writers_other_than_python_spell_them():
    # integers (an integer -0 is json's int 0, so +0.0), exponents of every form, 18-digit integers, the literals,
    # overflow to infinity, underflow to (signed) zero and subnormals, a halfway case between two doubles
    numbers = ["0", "-0", "7", "-12", "123456789012345678", "1e5", "1E+5", "1e-5", "-2.5E-300", "1e400", "-1e400",
               "0.000", "-0.0", "1.0000000000000000000001", "4.9406564584124654e-324", "NaN", "Infinity",
               "-Infinity", "1e99999999999999999999", "-1e-99999", "9007199254740993", "2.4703282292062328e-324",
               "1.7976931348623159e308", "123456789012345678e-300"]  # fmt: skip
    for text in numbers:
        data = one_box_file(text)
        scanned = scan(data)
        assert scanned is not None, text
        assert_same_as_json(data, scanned)


def test_chunk_boundaries():
    rng = np.random.default_rng(5)
    tokens = [f"tok{k}" for k in range(60)]
    results = {t: random_boxes(rng, t, int(rng.integers(0, 9)) if k % 3 else 0) for k, t in enumerate(tokens)}
    data = json.dumps({"meta": META, "results": results}).encode()
    for chunk in (1, 7, 16, 1000):  # a chunk holds at least a whole sample (8 boxes at most here)
        scanned = scan_results(data, LABEL_OF, ATTRIBUTE_OF, 8, chunk_boxes=chunk)
        assert scanned is not None
        assert_same_as_json(data, scanned)


DECLINED = {
    "escaped token": b'{"meta": {}, "results": {"t\\u00e9": []}}',
    "an extra box key": b'{"meta": {}, "results": {"t": [{"sample_token": "t", "translation": [1, 2, 3], '
    b'"size": [1, 1, 1], "rotation": [1, 0, 0, 0], "velocity": [0, 0], "detection_name": "car", '
    b'"attribute_name": "", "tracking_id": 3}]}}',
    "a bool as a number": b'{"meta": {}, "results": {"t": [{"sample_token": "t", "translation": [true, 2, 3], '
    b'"size": [1, 1, 1], "rotation": [1, 0, 0, 0], "velocity": [0, 0], "detection_name": "car", '
    b'"attribute_name": ""}]}}',
    "a 19-digit integer": b'{"meta": {}, "results": {"t": [{"sample_token": "t", "translation": '
    b'[1234567890123456789, 2, 3], "size": [1, 1, 1], "rotation": [1, 0, 0, 0], "velocity": [0, 0], '
    b'"detection_name": "car", "attribute_name": ""}]}}',
    "a duplicate sample": b'{"meta": {}, "results": {"t": [], "t": []}}',
    "a byte order mark": b'\xef\xbb\xbf{"meta": {}, "results": {}}',
    "a string for a box": b'{"meta": {}, "results": {"t": ["x"]}}',
}


@pytest.mark.parametrize("name", list(DECLINED))
def test_valid_json_outside_the_common_shape_is_left_to_the_json_module(name):
    data = DECLINED[name]
    json.loads(data)  # valid JSON
    assert scan(data) is None


NOT_JSON = [
    b'{"meta": {}, "results": {"t": [],}}', b'{"meta": {}, "results": {"t": [{}]}', b'{"meta": {} "results": {}}',
    b'{"meta": {}, "results": {"t": []}} x', b'{"meta": {}, "results": {"t" []}}',
    b'{"meta": {}, "results": {"t\x01": []}}', b'{"meta": {,}, "results": {}}', b'{"meta": {}, "results": {"t": [',
]  # fmt: skip
NUMBER_TEXTS = ["01", "1.", ".5", "+1", "-", "1e", "1e+", "--1", "0x1", "1.5.2", "nan", "inf", "-NaN", "1_0", "\u0661"]


def test_what_json_refuses_the_scanner_refuses():
    for data in NOT_JSON + [one_box_file(t, 1) for t in NUMBER_TEXTS]:
        with pytest.raises(ValueError):
            json.loads(data)
        assert scan(data) is None, data


def test_byte_edits_of_a_valid_file_are_read_as_json_reads_them_or_declined():
    rng = np.random.default_rng(11)
    base, _ = random_file(rng, n_samples=3, max_per_sample=2)
    alphabet = np.frombuffer(b' \t\n{}[]":,.-+eE0123456789aNI\\tx', dtype=np.uint8)
    accepted = 0
    for _ in range(3000):
        data = bytearray(base)
        for _ in range(int(rng.integers(1, 3))):
            at = int(rng.integers(len(data)))
            edit = rng.integers(3)
            if edit == 0:
                del data[at]
            elif edit == 1:
                data.insert(at, int(rng.choice(alphabet)))
            else:
                data[at] = int(rng.choice(alphabet))
        data = bytes(data)
        scanned = scan(data)
        if scanned is None:
            continue
        accepted += 1
        assert_same_as_json(data, scanned)  # json.loads raises here if the scanner took what is not JSON
    assert accepted > 300  # edits inside numbers and whitespace stay in the common shape


def test_too_many_boxes_is_declined_and_then_named():
    rng = np.random.default_rng(2)
    data = json.dumps({"meta": META, "results": {"t": random_boxes(rng, "t", 6)}}).encode()
    assert scan(data, max_boxes=5) is None and scan(data, max_boxes=6) is not None


def test_both_paths_give_the_same_boxes(tmp_path):
    # one file read by the scanner, the same content with escaped (non-ASCII) tokens by the json module
    rng = np.random.default_rng(9)
    tokens = [f"tök{k}" for k in range(5)]
    results = {t: random_boxes(rng, t, 4) for t in tokens}
    fast = tmp_path / "fast.json"
    slow = tmp_path / "slow.json"
    fast.write_bytes(json.dumps({"meta": META, "results": results}, ensure_ascii=False).encode())
    slow.write_bytes(json.dumps({"meta": META, "results": results}, ensure_ascii=True).encode())
    assert scan(fast.read_bytes()) is not None and scan(slow.read_bytes()) is None
    a, meta_a = read_nuscenes_results(fast, tokens)
    b, meta_b = read_nuscenes_results(slow, tokens)
    assert meta_a == meta_b == META
    for f in ("sample", "translation", "size", "yaw", "velocity", "label", "attribute", "score", "num_pts"):
        np.testing.assert_array_equal(getattr(a, f).view(np.uint8), getattr(b, f).view(np.uint8), err_msg=f)


def test_a_bad_value_in_the_common_shape_is_named_by_the_json_path(tmp_path):
    rng = np.random.default_rng(4)
    boxes = random_boxes(rng, "t", 3)
    boxes[1]["size"] = [1.0, -2.0, 1.0]
    path = tmp_path / "r.json"
    path.write_bytes(json.dumps({"meta": META, "results": {"t": boxes}}).encode())
    assert scan(path.read_bytes()) is not None
    with pytest.raises(InputError, match="sample 't', box 1: field 'size'"):
        read_nuscenes_results(path, ["t"])


def test_a_first_read_in_a_fresh_process_with_nothing_compiled(tmp_path):
    # CI found it: numba's first compile keeps its array argument alive for a while, and closing the memory map
    # under it raised BufferError; a process with an empty numba cache reads a file and refuses a bad one
    import os
    import subprocess
    import sys

    good, bad = tmp_path / "good.json", tmp_path / "bad.json"
    rng = np.random.default_rng(1)
    good.write_text(json.dumps({"meta": META, "results": {"t": random_boxes(rng, "t", 3)}}))
    bad.write_text(json.dumps({"meta": META, "results": {"t": random_boxes(rng, "t", 501)}}))
    script = (
        "import sys\n"
        "from occdata.errors import InputError\n"
        "from occdata.eval.nuscenes_files import read_nuscenes_results\n"
        "print(len(read_nuscenes_results(sys.argv[1], ['t'])[0]))\n"
        "try:\n"
        "    read_nuscenes_results(sys.argv[2], ['t'])\n"
        "except InputError as e:\n"
        "    print(e)\n"
    )
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    done = subprocess.run([sys.executable, "-c", script, str(good), str(bad)], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0] == "3" and "501 boxes, at most 500" in lines[1]


def _smallest_boxes_file(n: int, name: str) -> bytes:
    box = (
        '{"sample_token":"","translation":[0,0,0],"size":[1,1,1],"rotation":[1,0,0,0],"velocity":[0,0],'
        f'"detection_name":"{name}","attribute_name":""}}'
    )
    return ('{"meta":' + json.dumps(META) + ',"results":{"":[' + ",".join([box] * n) + "]}}").encode()


def test_a_file_of_the_smallest_boxes_fits_the_arrays_sized_from_its_length():
    # the arrays are sized by the file's length over the smallest box a detection name allows: a file of nothing
    # but such boxes, without a byte of whitespace, is read whole by the scanner
    data = _smallest_boxes_file(3000, "bus")
    scanned = scan(data, max_boxes=3000)
    assert scanned is not None and scanned.counts.tolist() == [3000]
    assert_same_as_json(data, scanned)


def test_boxes_smaller_than_the_bound_are_declined_not_written_past_it():
    # a names table with a one-letter name makes boxes shorter than the bound assumes: past it the scanner
    # declines (the json path then reads the file) instead of writing beyond its arrays
    data = _smallest_boxes_file(3000, "a")
    assert scan_results(data, {"a": 0}, ATTRIBUTE_OF, 3000) is None
    few = _smallest_boxes_file(20, "a")
    scanned = scan_results(few, {"a": 0}, ATTRIBUTE_OF, 3000)
    assert scanned is not None and scanned.label.tolist() == [0] * 20
