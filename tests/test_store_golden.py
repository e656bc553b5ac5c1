"""The stores the converters and ``occdata labels`` write, compared with a record made before a refactor.

``tests/golden/store_digests.json`` holds the content digests (:mod:`store_hash`: every table row, every array
byte of every frame, the encoded chunk files' sha256, the stable manifest; the source folder's path left
out) of four stores:

- ``kitti``: the real KITTI frames of ../shared/data, converted with the defaults (PNG bytes kept);
- ``kitti+labels``: that store after ``occdata labels --voxel-size 0.2`` added a second label set;
- ``waymo-v1``: simulated v1 segments (two training, one validation) and the real v1 frame, ``--one-third``;
- ``waymo-v2``: the same simulated segments written as v2 Parquet.

The record was made with the write pipeline of commit f31949c (three publish paths, three conversion loops)
and the single write pipeline reproduced it exactly (commit 40d1606). Recorded again once, on purpose, when the
Waymo stores gained the rolling shutter (``capture_time``, ``camera_velocity``, ``camera_angular_velocity``):
the simulated frames have no readout timing, so every point and label digest stayed as it was and only those
arrays, the frames table and the manifest changed; and once more when the boxes were placed where the
rolling-shutter image shows them (only the real v1 frame has readout timing: only waymo-v1's objects table);
and when samples got their camera (``--cameras``: the frames table's ``camera`` column and the options in
the manifest; the ids of FRONT-only stores stay). And once when no stored value was left to depend on the
machine (:mod:`occdata.geometry.fixed_order`: transforms, inverses and boxes in fixed-order compiled loops
instead of OpenBLAS, whose kernels differ by processor and ``OPENBLAS_CORETYPE``; angles from the C library,
not numpy's SIMD loops; the simulator likewise): only the tables changed, in their last bits (every array,
points, labels and images, kept its digest), and the record holds under every setting of
tests/test_machine_settings.py (``pytest -m slow`` runs this test under each). And once when every chunk
gained its crc32c (zarr's codec at the end of the chunk chain) and stores their ``empty_views``: only the
encoded chunk files changed (each 4 bytes longer; every decoded array and every table kept its digest) and
waymo-v1's manifest (the real frame's empty range images: a sample with no LiDAR point in view). And once
when KITTI stores kept the calib files' ``Tr_imu_to_velo`` (a calibration column): only the calibration
table of ``kitti`` and ``kitti+labels`` changed (``--points all`` is not the default: the points, labels and
frames table of the default kept their digests). A deliberate
change of what a store holds (a new column, another codec) records the digests again: ``OCCDATA_RECORD_GOLDEN=1 pytest
tests/test_store_golden.py``, and the commit says why.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
from store_hash import diff_digests, store_digests

from occdata.cli.main import main
from occdata.synth import waymo as ws

GOLDEN = Path(__file__).parent / "golden" / "store_digests.json"
T0 = 1_553_735_853_462_203
SEGMENTS = {
    "training": [("3000000000000000001_000_000_020_000", 4), ("3000000000000000002_000_000_020_000", 3)],
    "validation": [("4000000000000000001_000_000_020_000", 2)],
}
REAL_SEGMENT = "1024360143612057520_3580_000_3600_000"


def _sims() -> dict[str, list[ws.SimFrame]]:
    return {
        seg: [
            ws.simulate_frame(top_width=240, side_shape=(12, 40), segment=seg, timestamp_micros=T0 + 100_000 * k)
            for k in range(n)
        ]
        for segs in SEGMENTS.values()
        for seg, n in segs
    }


@pytest.fixture(scope="module")
def stores(tmp_path_factory, shared_data) -> dict[str, dict[str, str]]:
    tmp = tmp_path_factory.mktemp("golden")
    sims = _sims()
    v1, v2 = tmp / "v1", tmp / "v2"
    for folder, segs in SEGMENTS.items():
        (v1 / folder).mkdir(parents=True)
        for seg, _n in segs:
            ws.write_v1(v1 / folder / f"segment-{seg}_with_camera_labels.tfrecord", sims[seg])
            ws.write_v2(v2 / folder, sims[seg])
    shutil.copy(
        shared_data / "waymo" / "v1" / "pvps_data_one_frame.tfrecord",
        v1 / "training" / f"segment-{REAL_SEGMENT}_with_camera_labels.tfrecord",
    )
    out = {}
    kitti = tmp / "kitti"
    assert main(["convert", "kitti", str(shared_data / "kitti"), str(kitti), "--no-progress"]) == 0
    out["kitti"] = store_digests(kitti, portable=True)
    assert main(["labels", str(kitti), "--voxel-size", "0.2", "--no-progress"]) == 0
    out["kitti+labels"] = store_digests(kitti, portable=True)
    for name, root in (("waymo-v1", v1), ("waymo-v2", v2)):
        store = tmp / name
        assert main(["convert", "waymo", str(root), str(store), "--one-third", "--no-progress"]) == 0
        out[name] = store_digests(store, portable=True)
    if os.environ.get("OCCDATA_RECORD_GOLDEN") == "1":
        GOLDEN.parent.mkdir(exist_ok=True)
        GOLDEN.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
    return out


@pytest.mark.parametrize("name", ["kitti", "kitti+labels", "waymo-v1", "waymo-v2"])
def test_store_equals_the_record(stores, name):
    recorded = json.loads(GOLDEN.read_text())[name]
    differ = diff_digests(recorded, stores[name])
    assert not differ, f"{name}: the store differs from the record in {differ}"


def test_the_record_tells_stores_apart(stores):
    # the record is of four different stores, each with arrays and rows: a digest that ignored content would
    # make them equal
    recorded = json.loads(GOLDEN.read_text())
    assert len({json.dumps(d, sort_keys=True) for d in recorded.values()}) == 4
    assert diff_digests(recorded["kitti"], recorded["kitti+labels"]) == [
        "array/labels/vox0.2/depth_index",
        "array/labels/vox0.2/voxel_occupancy",
        "chunk_files",
        "manifest",
    ]
    for d in recorded.values():
        assert int(d["frames"]) > 0 and any(k.startswith("array/labels/") for k in d)
