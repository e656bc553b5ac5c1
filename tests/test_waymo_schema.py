"""The project's v1 Frame schema subset on the REAL frames, and records that are not Frames."""

from __future__ import annotations

import numpy as np
import pytest
from google.protobuf import unknown_fields

from occdata.converters.waymo.frame import decode_jpeg
from occdata.converters.waymo.model import Source
from occdata.converters.waymo.v1 import parse_frame, read_v1_frames
from occdata.errors import InputError
from occdata.formats import tfrecord, waymo_protos


@pytest.fixture(scope="module")
def pvps(shared_data):
    return shared_data / "waymo" / "v1" / "pvps_data_one_frame.tfrecord"


@pytest.fixture(scope="module")
def mmdet(shared_data):
    return shared_data / "waymo" / "v1" / "mmdet3d_val.tfrecord"


def test_real_pvps_frame(pvps):
    (data,) = list(tfrecord.iter_records(pvps))
    f = parse_frame(data, Source(str(pvps), 1))
    assert f.context.name == "1024360143612057520_3580_000_3600_000"
    assert f.timestamp_micros == 1553735853462203
    assert len(f.laser_labels) == 75
    assert sorted(im.name for im in f.images) == [1, 2, 3, 4, 5]
    assert sorted(c.name for c in f.context.camera_calibrations) == [1, 2, 3, 4, 5]
    assert sorted(c.name for c in f.context.laser_calibrations) == [1, 2, 3, 4, 5]
    top = next(c for c in f.context.laser_calibrations if c.name == waymo_protos.LaserName["TOP"])
    assert len(top.beam_inclinations) == 64  # explicit list; the 4 others are uniform min/max
    assert all(len(c.beam_inclinations) == 0 for c in f.context.laser_calibrations if c.name != 1)
    assert {c.name: len(c.labels) for c in f.camera_labels} == {1: 13, 2: 29, 3: 9, 4: 3, 5: 12}
    assert {c.name: len(c.labels) for c in f.projected_lidar_labels} == {1: 12, 2: 18, 3: 12, 4: 6, 5: 14}
    # The real range images are empty: Laser entries without data.
    assert all(not las.ri_return1.range_image_compressed for las in f.lasers)
    front = next(im for im in f.images if im.name == waymo_protos.CameraName["FRONT"])
    cal = next(c for c in f.context.camera_calibrations if c.name == 1)
    assert (cal.width, cal.height) == (1920, 1280) and len(cal.intrinsic) == 9
    img = decode_jpeg(front.image)
    assert img.shape == (1280, 1920, 3) and img.dtype == np.uint8
    assert 0.0 < front.shutter < 0.01 and front.camera_readout_done_time > front.camera_trigger_time
    types = {t: sum(lab.type == t for lab in f.laser_labels) for t in (1, 2, 3, 4)}
    assert types == {1: 37, 2: 12, 3: 25, 4: 1}  # as the frame's own context.stats counts them
    assert {(c.type, c.count) for c in f.context.stats.laser_object_counts} == {
        (1, 37),
        (2, 12),
        (3, 25),
        (4, 1),
    }


def test_real_stripped_frame(mmdet):
    (frame,) = list(read_v1_frames(mmdet))
    assert frame.segment == "1071392229495085036_1844_790_1864_790"
    assert len(frame.laser_labels) == 18 and not frame.images and not frame.lasers
    assert sorted(frame.camera_calibrations) == [1, 2, 3, 4, 5]
    assert sorted(frame.laser_calibrations) == [1, 2, 3, 4, 5]
    assert frame.laser_labels.boxes.shape == (18, 7)
    assert np.isnan(frame.laser_labels.synced_boxes).all()  # these frames predate camera_synced_box


@pytest.mark.parametrize("name", ["pvps_data_one_frame.tfrecord", "mmdet3d_val.tfrecord"])
def test_unknown_fields_survive(shared_data, name):
    """Fields the subset does not declare stay as unknown fields and re-serialise to the same bytes."""
    (data,) = list(tfrecord.iter_records(shared_data / "waymo" / "v1" / name))
    f = waymo_protos.Frame.FromString(data)
    assert f.SerializeToString() == data
    if f.images:
        # camera_segmentation_label (field 10 of CameraImage) is not in the subset: kept, not dropped.
        assert [u.field_number for u in unknown_fields.UnknownFieldSet(f.images[0])] == [10]


def test_subset_matches_public_field_numbers():
    """Spot-check the numbers that differ from declaration order in the public waymo_protos."""
    box = waymo_protos.Label.Box.DESCRIPTOR.fields_by_name
    assert (box["length"].number, box["width"].number, box["height"].number) == (5, 4, 6)
    label = waymo_protos.Label.DESCRIPTOR.fields_by_name
    assert label["num_top_lidar_points_in_box"].number == 13 and label["camera_synced_box"].number == 12
    frame = waymo_protos.Frame.DESCRIPTOR.fields_by_name
    assert (frame["camera_labels"].number, frame["projected_lidar_labels"].number) == (8, 9)
    assert waymo_protos.MatrixFloat.DESCRIPTOR.fields_by_name["data"].is_packed
    assert not waymo_protos.Transform.DESCRIPTOR.fields_by_name["transform"].is_packed
    assert dict(waymo_protos.CameraName)["FRONT"] == 1 and dict(waymo_protos.LaserName)["TOP"] == 1


def _example_like_record() -> bytes:
    """Bytes shaped like a tf.train.Example (Features map of a bytes feature): valid protobuf, not a Frame."""
    value = b"\x0a\x03abc"  # BytesList{value: "abc"}
    feature = b"\x0a" + bytes([len(value)]) + value  # Feature{bytes_list}
    entry = b"\x0a\x05image" + b"\x12" + bytes([len(feature)]) + feature
    features = b"\x0a" + bytes([len(entry)]) + entry
    return b"\x0a" + bytes([len(features)]) + features


@pytest.mark.parametrize(
    "payload", [_example_like_record(), b"\xff\xff\xff\xff\xff", b"not a protobuf at all \x00\x01\x02", b""]
)
def test_record_that_is_not_a_frame(tmp_path, shared_data, payload):
    (good,) = list(tfrecord.iter_records(shared_data / "waymo" / "v1" / "mmdet3d_val.tfrecord"))
    path = tmp_path / "mixed.tfrecord"
    tfrecord.write_tfrecord(path, [good, payload])
    frames = read_v1_frames(path)
    assert next(frames).segment == "1071392229495085036_1844_790_1864_790"
    with pytest.raises(InputError, match="not a Waymo Frame") as e:
        next(frames)
    assert e.value.line == 2 and e.value.path == str(path)
