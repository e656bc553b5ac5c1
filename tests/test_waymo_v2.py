"""v2 Parquet components: the REAL vehicle_pose and camera_hkp files, and a simulated LiDAR segment."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from occdata.converters.waymo import layout
from occdata.converters.waymo import v2_parquet as v2
from occdata.converters.waymo.frame import lidar_points
from occdata.converters.waymo.model import Source
from occdata.converters.waymo.v1 import frame_from_proto, parse_frame
from occdata.errors import InputError
from occdata.synth import waymo as ws

SEGMENT = "10023947602400723454_1120_000_1140_000"


@pytest.fixture(scope="module")
def v2_root(shared_data):
    return shared_data / "waymo" / "v2"


def test_real_vehicle_pose(v2_root):
    t = v2.read_component(v2_root, "vehicle_pose", SEGMENT)
    assert t.column_names == [
        "key.segment_context_name",
        "key.frame_timestamp_micros",
        "[VehiclePoseComponent].world_from_vehicle.transform",
    ]
    assert t.num_rows == 199
    assert set(t["key.segment_context_name"].to_pylist()) == {SEGMENT}
    ts, poses = v2.read_vehicle_poses(v2_root, SEGMENT)
    assert ts.shape == (199,) and poses.shape == (199, 4, 4) and poses.dtype == np.float64
    assert len(np.unique(ts)) == 199
    dt = np.diff(ts)
    assert np.all((dt > 90_000) & (dt < 110_000))  # 10 Hz
    R = poses[:, :3, :3]
    # stored as float32 in this file: rigid to float32 precision
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-6)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-6)
    np.testing.assert_array_equal(poses[:, 3], np.broadcast_to([0, 0, 0, 1], (199, 4)))
    # the vehicle moves less than 40 m per 0.1 s
    assert np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).max() < 4.0


def test_real_camera_hkp(v2_root):
    path = layout.component_path(v2_root, "camera_hkp", SEGMENT)
    names = pq.read_schema(path).names
    assert names[:4] == [
        "key.segment_context_name",
        "key.frame_timestamp_micros",
        "key.camera_name",
        "key.camera_object_id",
    ]
    assert all(n.startswith("[CameraHumanKeypointsComponent].camera_keypoints[*].") for n in names[4:])
    assert "[CameraHumanKeypointsComponent].camera_keypoints[*].keypoint_2d.location_px.x" in names
    t = v2.read_component(v2_root, "camera_hkp", SEGMENT, columns=[])
    assert t.num_rows == 15844
    cams = v2._sensor_numbers(t["key.camera_name"], "camera")  # stored as enum NAMES in this real file
    assert set(cams.tolist()) == {1, 2, 3, 4, 5}
    ts, _ = v2.read_vehicle_poses(v2_root, SEGMENT)
    hkp_ts = np.unique(t["key.frame_timestamp_micros"].to_numpy())
    assert len(hkp_ts) == 199 and set(hkp_ts.tolist()) <= set(ts.tolist())


def test_detect_format(shared_data, tmp_path):
    assert layout.detect_format(shared_data / "waymo" / "v2") == "v2"
    assert layout.detect_format(shared_data / "waymo" / "v1") == "v1"
    assert layout.detect_format(shared_data / "waymo" / "v1" / "mmdet3d_val.tfrecord") == "v1"
    assert layout.list_segments(shared_data / "waymo" / "v2") == [SEGMENT]
    with pytest.raises(InputError, match="neither"):
        layout.detect_format(tmp_path)
    # a dataset root with split folders
    split = tmp_path / "ds" / "training" / "vehicle_pose"
    split.mkdir(parents=True)
    pq.write_table(pa.table({"key.segment_context_name": ["s"]}), split / "s.parquet")
    assert layout.detect_format(tmp_path / "ds") == "v2"
    assert layout.split_dirs(tmp_path / "ds") == [tmp_path / "ds" / "training"]
    (tmp_path / "ds" / "segment-s_with_camera_labels.tfrecord").write_bytes(b"")
    with pytest.raises(InputError, match="both"):
        layout.detect_format(tmp_path / "ds")


def test_official_column_names():
    C = v2.COLUMNS
    assert C["lidar"]["return1.values"] == "[LiDARComponent].range_image_return1.values"
    assert C["lidar"]["return2.shape"] == "[LiDARComponent].range_image_return2.shape"
    assert C["lidar_pose"]["return1.values"] == "[LiDARPoseComponent].range_image_return1.values"
    assert C["lidar_camera_projection"]["return1.shape"] == "[LiDARCameraProjectionComponent].range_image_return1.shape"
    assert C["camera_calibration"]["f_u"] == "[CameraCalibrationComponent].intrinsic.f_u"
    assert C["camera_calibration"]["extrinsic"] == "[CameraCalibrationComponent].extrinsic.transform"
    assert C["lidar_calibration"]["values"] == "[LiDARCalibrationComponent].beam_inclination.values"
    assert C["camera_image"]["image"] == "[CameraImageComponent].image"
    assert C["camera_image"]["shutter"] == "[CameraImageComponent].rolling_shutter_params.shutter"
    assert C["lidar_box"]["box.size.x"] == "[LiDARBoxComponent].box.size.x"
    assert C["lidar_box"]["detection"] == "[LiDARBoxComponent].difficulty_level.detection"
    assert C["lidar_camera_synced_box"]["box.heading"] == "[LiDARCameraSyncedBoxComponent].camera_synced_box.heading"
    assert C["projected_lidar_box"]["box.center.x"] == "[ProjectedLiDARBoxComponent].box.center.x"
    assert C["vehicle_pose"]["world_from_vehicle"] == "[VehiclePoseComponent].world_from_vehicle.transform"


@pytest.fixture(scope="module")
def sims():
    return [ws.simulate_frame(timestamp_micros=1_000_000 + 100_000 * i, top_width=120) for i in range(2)]


@pytest.mark.parametrize("names_as_strings", [False, True])
def test_simulated_segment_reads_like_v1(tmp_path, sims, names_as_strings):
    ws.write_v2(tmp_path, sims, camera_name_as_string=names_as_strings)
    t = pq.read_table(layout.component_path(tmp_path, "lidar", sims[0].frame.context.name))
    assert t.schema.field("[LiDARComponent].range_image_return1.shape").type == pa.list_(pa.int32(), 3)
    assert t.schema.field("key.laser_name").type == pa.int8()
    seg = v2.V2Segment(tmp_path, sims[0].frame.context.name)
    frames = list(seg.frames())
    assert [f.timestamp_micros for f in frames] == [s.frame.timestamp_micros for s in sims]
    for f, sim in zip(frames, sims, strict=True):
        src = Source("<sim>", 1)
        ref = frame_from_proto(parse_frame(sim.frame.SerializeToString(), src), src)
        a, b = lidar_points(f), lidar_points(ref)
        np.testing.assert_array_equal(a.xyz, b.xyz)
        np.testing.assert_array_equal(a.origin, b.origin)
        np.testing.assert_array_equal(a.camera_projection, b.camera_projection)
        np.testing.assert_array_equal(a.intensity, b.intensity)
        np.testing.assert_array_equal(f.pose, ref.pose)
        assert sorted(f.images) == sorted(ref.images) and f.images[1].jpeg == ref.images[1].jpeg
        for name, cal in ref.camera_calibrations.items():
            np.testing.assert_array_equal(f.camera_calibrations[name].intrinsic, cal.intrinsic)
            np.testing.assert_array_equal(f.camera_calibrations[name].extrinsic, cal.extrinsic)
        for name, cal in ref.laser_calibrations.items():
            got = f.laser_calibrations[name]
            assert (got.beam_inclinations is None) == (cal.beam_inclinations is None)
            np.testing.assert_array_equal(got.extrinsic, cal.extrinsic)
        assert f.laser_labels.ids == ref.laser_labels.ids
        np.testing.assert_array_equal(f.laser_labels.boxes, ref.laser_labels.boxes)
        np.testing.assert_array_equal(f.laser_labels.synced_boxes, ref.laser_labels.synced_boxes)
        np.testing.assert_array_equal(f.laser_labels.most_visible_camera, ref.laser_labels.most_visible_camera)
        np.testing.assert_array_equal(f.laser_labels.num_lidar_points, ref.laser_labels.num_lidar_points)
        np.testing.assert_array_equal(f.laser_labels.detection_difficulty, ref.laser_labels.detection_difficulty)
    assert [f.timestamp_micros for f in v2.read_v2_frames(tmp_path, decode_lidar=False)] == [
        s.frame.timestamp_micros for s in sims
    ]


def test_missing_column_names_the_file(tmp_path, sims):
    ws.write_v2(tmp_path, sims)
    seg = sims[0].frame.context.name
    path = layout.component_path(tmp_path, "lidar_calibration", seg)
    t = pq.read_table(path)
    pq.write_table(t.drop_columns(["[LiDARCalibrationComponent].extrinsic.transform"]), path)
    with pytest.raises(InputError, match="lacks the column") as e:
        v2.V2Segment(tmp_path, seg)
    assert e.value.path == str(path)


def test_values_not_filling_their_shape(tmp_path, sims):
    ws.write_v2(tmp_path, sims)
    seg = sims[0].frame.context.name
    path = layout.component_path(tmp_path, "lidar", seg)
    t = pq.read_table(path)
    col = "[LiDARComponent].range_image_return1.shape"
    shapes = t[col].to_pylist()
    shapes[3] = [shapes[3][0] + 1, shapes[3][1], 4]
    t = t.set_column(t.schema.get_field_index(col), col, pa.array(shapes, type=pa.list_(pa.int32(), 3)))
    pq.write_table(t, path)
    with pytest.raises(InputError, match="do not fill") as e:
        list(v2.V2Segment(tmp_path, seg).frames())
    assert e.value.path == str(path) and e.value.line == 4


def test_returns_not_asked_for_are_not_read(tmp_path, sims):
    """v2 and v1 readers skip the same returns; the first return is unchanged by skipping the second."""
    ws.write_v2(tmp_path, sims)
    seg = v2.V2Segment(tmp_path, sims[0].frame.context.name)
    src = Source("<sim>", 1)
    for (_k, _ts, both), (_k1, _ts1, first) in zip(
        seg.frame_builders(camera_projections=False),
        seg.frame_builders(camera_projections=False, returns=(0,)),
        strict=True,
    ):
        fb, ff = both(), first()
        ref = frame_from_proto(parse_frame(sims[0].frame.SerializeToString(), src), src, returns=(0,))
        for name, scan in ff.lasers.items():
            assert scan.returns[1] is None and ref.lasers[name].returns[1] is None
            assert fb.lasers[name].returns[1] is not None
            np.testing.assert_array_equal(scan.returns[0].range_image, fb.lasers[name].returns[0].range_image)
        np.testing.assert_array_equal(lidar_points(ff, returns=(0,)).xyz, lidar_points(fb, returns=(0,)).xyz)
