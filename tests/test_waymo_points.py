"""The converter's fast point path (converters/waymo/points.py) against the reference and the label functions."""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from stage_calls import labels_of

from occdata.converters.waymo import frame as F
from occdata.converters.waymo import points as P
from occdata.converters.waymo import range_image as ri
from occdata.converters.waymo import records as R
from occdata.converters.waymo.model import Source
from occdata.converters.waymo.v1 import frame_from_proto, parse_frame
from occdata.formats import waymo_protos
from occdata.geometry import transform_points
from occdata.labels import LabelConfig
from occdata.labels.voxel_grid import VoxelGrid
from occdata.synth import waymo as ws


def _frame(**kw):
    sim = ws.simulate_frame(top_width=400, side_shape=(20, 60), **kw)
    src = Source("<sim>", 1)
    return frame_from_proto(parse_frame(sim.frame.SerializeToString(), src), src)


@pytest.fixture(scope="module")
def frame():
    return _frame()


@pytest.mark.parametrize("kw", [{}, {"top_uniform": True}, {"motion": None}])
@pytest.mark.parametrize("returns", [(0,), (0, 1)])
def test_frame_points_equal_the_reference_bit_for_bit(kw, returns):
    fr = _frame(**kw)
    pc = F.lidar_points(fr, returns=returns)
    row_of = {n: n - 1 for n in fr.laser_calibrations}
    xyzi, laser = P.frame_points(fr, returns, row_of)
    np.testing.assert_array_equal(xyzi[:, :3], pc.xyz)
    np.testing.assert_array_equal(xyzi[:, 3], pc.intensity)
    np.testing.assert_array_equal(laser, pc.laser - 1)
    q = np.float32(2.0**-8)
    rounded, _ = P.frame_points(fr, returns, row_of, float(q))
    np.testing.assert_array_equal(rounded[:, :3], np.round(pc.xyz / q) * q)


def test_per_pixel_poses_take_the_reference_path(frame):
    import dataclasses
    from types import MappingProxyType

    top = frame.lasers[1]
    pose = np.array(top.pixel_pose, copy=True)
    pose[1:, :, 5] += 0.01  # rows of a column no longer share one pose
    fr = dataclasses.replace(
        frame, lasers=MappingProxyType({**frame.lasers, 1: dataclasses.replace(top, pixel_pose=pose)})
    )
    pc = F.lidar_points(fr, returns=(0,))
    xyzi, _ = P.frame_points(fr, (0,), {n: n - 1 for n in fr.laser_calibrations})
    np.testing.assert_array_equal(xyzi[:, :3], pc.xyz)


def _geometry(fr, configs):
    cam = F.front_camera(fr)
    scaled, _ = R.scaled_camera(cam, 0.5)
    origins, row_of = R.lidar_origins(fr, cam.lidar_to_frame)
    g = P.SelectionGeometry.of(configs, cam.lidar_to_frame, origins, scaled.cam_to_frame, scaled.K, (640, 960))
    return cam, scaled, origins, row_of, g


def test_selection_keeps_every_point_that_changes_the_labels(frame):
    """The labels of the selected points equal those of all points, for each label set (two grids, one with
    rays from the camera); the selection really drops points; select_points = mask + transform_points."""
    configs = {
        "default": LabelConfig.paper_default("waymo"),
        "small": LabelConfig(
            grid=VoxelGrid((4.0, -5.0, -1.0), (20.0, 5.0, 1.0), (0.2, 0.2, 0.2)),
            bins=LabelConfig.paper_default("waymo").bins,
            ray_origin="camera",
        ),
    }
    cam, scaled, origins, row_of, g = _geometry(frame, configs)
    xyzi, laser = P.frame_points(frame, (0,), row_of, 2.0**-8)
    flags = P.point_flags(xyzi, laser, g)
    pf = transform_points(cam.lidar_to_frame, xyzi[:, :3])
    for selection in P.SELECTIONS:
        keep = P.selection_mask(flags, selection, len(configs))
        sel = P.select_points(xyzi, laser, flags, selection, g)
        np.testing.assert_array_equal(sel.points, xyzi[keep])
        np.testing.assert_array_equal(sel.laser, laser[keep])
        np.testing.assert_array_equal(sel.points_frame, transform_points(cam.lidar_to_frame, xyzi[keep, :3]))
        np.testing.assert_array_equal(sel.origins, origins[laser[keep]])
    keep = P.selection_mask(flags, "grid", len(configs))
    assert 0.2 * len(keep) < keep.sum() < len(keep)
    for s, (name, config) in enumerate(configs.items()):
        everything = labels_of(pf, origins[laser], scaled.K, (640, 960), scaled.cam_to_frame, config)
        kept = labels_of(pf[keep], origins[laser[keep]], scaled.K, (640, 960), scaled.cam_to_frame, config)
        fast = R.record_labels(pf[keep], origins[laser[keep]], flags[keep], s, scaled, (640, 960), config)
        for key in everything:
            np.testing.assert_array_equal(kept[key], everything[key], err_msg=f"{name} {key}")
            np.testing.assert_array_equal(fast[key], everything[key], err_msg=f"{name} {key}")
        assert (everything["voxel_occupancy"] == 0).sum() > 1000 and (everything["depth_index"] >= 0).sum() > 10
    # camera: the depth index of all the points, nothing outside the window
    cam_keep = P.selection_mask(flags, "camera", len(configs))
    assert cam_keep.sum() < keep.sum()
    for config in configs.values():
        a = labels_of(pf, origins[laser], scaled.K, (640, 960), scaled.cam_to_frame, config)["depth_index"]
        b = labels_of(pf[cam_keep], origins[laser[cam_keep]], scaled.K, (640, 960), scaled.cam_to_frame, config)
        np.testing.assert_array_equal(a, b["depth_index"])


def test_non_finite_points_are_never_kept(frame):
    _cam, _scaled, _origins, row_of, g = _geometry(frame, {"default": LabelConfig.paper_default("waymo")})
    xyzi, laser = P.frame_points(frame, (0,), row_of)
    xyzi[:3, 0] = [np.nan, np.inf, -np.inf]
    flags = P.point_flags(xyzi, laser, g)
    assert not flags[:3].any() and (flags[3:] & P.FINITE).all()
    assert not P.selection_mask(flags, "all", 1)[:3].any()


def test_matrix_fast_parse_and_its_fallbacks():
    a = np.arange(24, dtype=np.float32).reshape(2, 3, 4)
    blob = ri.encode_matrix(a)
    out = ri.decode_matrix(blob, channels=4)
    np.testing.assert_array_equal(out, a)
    assert not out.flags.writeable  # a view of the inflated bytes
    # shape before data, packed dims: other valid serialisations give the same array
    shape = waymo_protos.MatrixShape()
    shape.dims.extend([2, 3, 4])
    dims_packed = b"\x0a\x03\x02\x03\x04"
    data = a.tobytes()
    for raw in (
        b"\x12" + bytes([len(dims_packed)]) + dims_packed + b"\x0a\x60" + data,
        b"\x12" + bytes([len(shape.SerializeToString())]) + shape.SerializeToString() + b"\x0a\x60" + data,
    ):
        np.testing.assert_array_equal(ri.decode_matrix(zlib.compress(raw), channels=4), a)
    # a repeated data field (protobuf merges it): the fast path steps aside, protobuf decides
    msg = waymo_protos.MatrixFloat()
    msg.ParseFromString(zlib.decompress(blob) + b"\x0a\x04" + np.float32(7).tobytes())
    with pytest.raises(Exception, match="do not fill"):
        ri.decode_matrix(zlib.compress(zlib.decompress(blob) + b"\x0a\x04" + np.float32(7).tobytes()))
    assert len(msg.data) == 25


def test_round_mantissa():
    rng = np.random.default_rng(0)
    x = rng.lognormal(-2.5, 1.2, 10_000).astype(np.float32)
    rows = np.zeros((len(x), 4), np.float32)
    rows[:, 3] = x
    P.round_mantissa(rows[:, 3], 10)  # a strided column, in place
    assert np.abs(rows[:, 3] - x).max() <= 2.0**-11 * x.max()
    assert (np.abs(rows[:, 3] - x) / x).max() <= 2.0**-11
    assert np.mean(rows[:, 3] == x.astype(np.float16).astype(np.float32)) > 0.999  # float16's precision
    assert not rows[:, :3].any()
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1.0, -1.5], np.float32)
    out = P.round_mantissa(special.copy(), 3)
    np.testing.assert_array_equal(out, special)
    np.testing.assert_array_equal(P.round_mantissa(x.copy(), 23), x)
    with pytest.raises(ValueError):
        P.round_mantissa(x.astype(np.float64), 10)


def test_intensity_bits_option(frame):
    config = {"default": LabelConfig.paper_default("waymo")}
    exact = R.frame_record(frame, "val", 0, config, R.SegmentContext(R.RecordOptions(intensity_bits=0)))
    rounded = R.frame_record(frame, "val", 0, config, R.SegmentContext(R.RecordOptions(intensity_bits=10)))
    default = R.frame_record(frame, "val", 0, config, R.SegmentContext(R.RecordOptions()))  # 7 bits
    seven = P.round_mantissa(exact["arrays"]["points"][:, 3].copy(), 7)
    np.testing.assert_array_equal(default["arrays"]["points"][:, 3], seven)
    assert not np.array_equal(seven, exact["arrays"]["points"][:, 3])  # the simulated intensities need > 7 bits
    a, b = exact["arrays"]["points"], rounded["arrays"]["points"]
    np.testing.assert_array_equal(a[:, :3], b[:, :3])
    np.testing.assert_array_equal(b[:, 3], P.round_mantissa(a[:, 3].copy(), 10))
    for key in ("labels/default/depth_index", "labels/default/voxel_occupancy"):
        np.testing.assert_array_equal(exact["arrays"][key], rounded["arrays"][key])
    with pytest.raises(ValueError):
        R.RecordOptions(intensity_bits=23)


def test_camera_margin_zero_keeps_the_image_points(frame):
    """margin 0: the window is the image (+1 px), fewer points, and the depth index is still that of all."""
    config = LabelConfig.paper_default("waymo")
    cam = F.front_camera(frame)
    scaled, _ = R.scaled_camera(cam, 0.5)
    origins, row_of = R.lidar_origins(frame, cam.lidar_to_frame)
    xyzi, laser = P.frame_points(frame, (0,), row_of)
    pf = transform_points(cam.lidar_to_frame, xyzi[:, :3])
    args = ({"d": config}, cam.lidar_to_frame, origins, scaled.cam_to_frame, scaled.K, (640, 960))
    tight, wide = P.SelectionGeometry.of(*args, 0.0), P.SelectionGeometry.of(*args)
    np.testing.assert_array_equal(tight.window, [-1.5, 960.5, -1.5, 640.5])
    n_tight = P.selection_mask(P.point_flags(xyzi, laser, tight), "camera", 1)
    n_wide = P.selection_mask(P.point_flags(xyzi, laser, wide), "camera", 1)
    assert 0 < n_tight.sum() < n_wide.sum() and not (n_tight & ~n_wide).any()
    everything = labels_of(pf, origins[laser], scaled.K, (640, 960), scaled.cam_to_frame, config)["depth_index"]
    kept = labels_of(pf[n_tight], origins[laser[n_tight]], scaled.K, (640, 960), scaled.cam_to_frame, config)
    np.testing.assert_array_equal(kept["depth_index"], everything)
    with pytest.raises(ValueError):
        R.RecordOptions(camera_margin=-1)


def test_matrix_fast_parse_agrees_with_protobuf_on_mutated_bytes():
    """Whenever the fast parse accepts bytes, protobuf reads the same values and shape from them."""
    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 5, 4)).astype(np.float32)
    good = zlib.decompress(ri.encode_matrix(a))
    accepted = 0
    for _ in range(3000):
        raw = bytearray(good)
        for _ in range(int(rng.integers(1, 4))):
            kind = rng.integers(3)
            if kind == 0 and raw:
                raw[int(rng.integers(len(raw)))] = int(rng.integers(256))
            elif kind == 1:
                raw = raw[: int(rng.integers(len(raw) + 1))]
            else:
                pos = int(rng.integers(len(raw) + 1))
                raw[pos:pos] = bytes(rng.integers(0, 256, int(rng.integers(1, 4))).astype(np.uint8))
        raw = bytes(raw)
        fast = ri._parse_matrix(raw)
        if fast is None:
            continue
        accepted += 1
        msg = waymo_protos.MatrixFloat()
        msg.ParseFromString(raw)  # must not raise
        np.testing.assert_array_equal(fast[0], np.asarray(msg.data, dtype=np.float32))
        assert fast[1] == tuple(msg.shape.dims)
    assert accepted > 100
