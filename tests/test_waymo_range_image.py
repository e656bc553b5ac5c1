"""Range images -> points on simulated frames whose scene is known (no real Waymo range image exists here)."""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from occdata.converters.waymo import range_image as ri
from occdata.converters.waymo.frame import lidar_points
from occdata.converters.waymo.model import LaserCalibration, Source
from occdata.converters.waymo.v1 import frame_from_proto, parse_frame, read_v1_frames
from occdata.errors import InputError
from occdata.formats import waymo_protos
from occdata.formats.tfrecord import write_tfrecord
from occdata.synth import waymo as ws

TOL = 1e-4  # metres


def _normalise(sim: ws.SimFrame, record: int = 1):
    src = Source("<sim>", record)
    return frame_from_proto(parse_frame(sim.frame.SerializeToString(), src), src)


@pytest.fixture(scope="module")
def sim_explicit():
    return ws.simulate_frame(top_uniform=False)


@pytest.fixture(scope="module")
def sim_uniform():
    return ws.simulate_frame(top_uniform=True, top_width=300, top_height=48)


@pytest.fixture(scope="module")
def sim_static():
    return ws.simulate_frame(motion=None, top_width=200)


def _check_recovery(sim: ws.SimFrame):
    wf = _normalise(sim)
    truth = ws.truth_points(sim)
    n_checked = 0
    for (name, k), (pts, org, surf, rows, cols) in truth.items():
        scan = wf.lasers[name]
        pose = scan.pixel_pose
        p, o, r, c = ri.range_image_to_points(
            scan.returns[k].range_image,
            wf.laser_calibrations[name],
            pose,
            wf.pose if pose is not None else None,
        )
        np.testing.assert_array_equal(r, rows)
        np.testing.assert_array_equal(c, cols)
        assert np.abs(p - pts).max(initial=0) < TOL
        assert np.abs(o - org).max(initial=0) < TOL
        assert ws.distance_to_surface(sim.scene, p, surf).max(initial=0) < TOL
        n_checked += len(p)
    assert n_checked > 5000
    return wf


def test_recovers_scene_explicit_inclinations_with_pixel_poses(sim_explicit):
    wf = _check_recovery(sim_explicit)
    assert wf.laser_calibrations[1].beam_inclinations is not None
    assert wf.lasers[1].pixel_pose is not None
    # every surface is seen, including the boxes, by the first returns
    surfaces = np.concatenate([las.surface[0].ravel() for las in sim_explicit.lasers.values()])
    assert set(np.unique(surfaces)) >= {0, 1, 2, 3, 4}


def test_recovers_scene_uniform_inclinations(sim_uniform):
    wf = _check_recovery(sim_uniform)
    assert wf.laser_calibrations[1].beam_inclinations is None


def test_recovers_scene_without_pixel_poses(sim_static):
    wf = _check_recovery(sim_static)
    assert all(s.pixel_pose is None for s in wf.lasers.values())
    pc = lidar_points(wf)
    for name, cal in wf.laser_calibrations.items():
        np.testing.assert_allclose(
            pc.origin[pc.laser == name],
            np.broadcast_to(cal.extrinsic[:3, 3], (np.sum(pc.laser == name), 3)),
            atol=1e-6,
        )


def test_pixel_poses_matter(sim_explicit):
    """Ignoring the TOP LiDAR pixel poses misplaces points by about the ego motion (~0.5 m at 10 m/s)."""
    wf = _normalise(sim_explicit)
    top = wf.lasers[1]
    pts, *_ = ws.truth_points(sim_explicit, returns=(0,))[(1, 0)]
    p, *_ = ri.range_image_to_points(top.returns[0].range_image, wf.laser_calibrations[1])
    err = np.linalg.norm(p - pts, axis=1)
    assert err.max() > 0.2


def test_point_attributes_and_returns(sim_explicit):
    wf = _normalise(sim_explicit)
    pc = lidar_points(wf)
    truth = ws.truth_points(sim_explicit)
    n = sum(len(v[0]) for v in truth.values())
    assert len(pc) == n and pc.xyz.dtype == np.float32 and pc.origin.shape == (n, 3)
    assert set(np.unique(pc.laser)) == {1, 2, 3, 4, 5} and set(np.unique(pc.return_index)) == {0, 1}
    # order: lasers by name, then returns; per (laser, return) row-major pixels
    i = 0
    for name in (1, 2, 3, 4, 5):
        for k in (0, 1):
            pts, org, surf, rows, cols = truth[(name, k)]
            sl = slice(i, i + len(pts))
            assert np.all(pc.laser[sl] == name) and np.all(pc.return_index[sl] == k)
            np.testing.assert_allclose(pc.xyz[sl], pts, atol=1e-4)  # float32 storage
            np.testing.assert_allclose(pc.origin[sl], org, atol=1e-4)
            np.testing.assert_allclose(pc.intensity[sl], 0.1 * (surf + 1), rtol=1e-6)
            np.testing.assert_allclose(pc.elongation[sl], 0.01 * (rows % 5), atol=1e-7)
            W = sim_explicit.lasers[name].range_images[0].shape[1]
            np.testing.assert_array_equal(pc.in_no_label_zone[sl], cols < W // 8)
            np.testing.assert_array_equal(pc.row[sl], rows)
            np.testing.assert_array_equal(pc.col[sl], cols)
            np.testing.assert_array_equal(
                pc.camera_projection[sl], sim_explicit.lasers[name].camera_projections[k][rows, cols]
            )
            i += len(pts)
    # the second returns are the ground behind boxes
    assert np.all(np.abs(pc.xyz[pc.return_index == 1, 2]) < 1e-4)


def test_pixel_mapping_agrees_with_the_official_inverse(sim_static):
    """Points -> pixels with the formula of the official build_range_image_from_point_cloud (written out
    here): the inverse of what range_image_to_points does, derived independently."""
    wf = _normalise(sim_static)
    for name, cal in wf.laser_calibrations.items():
        image = wf.lasers[name].returns[0].range_image
        H, W = image.shape[:2]
        p, _, rows, cols = ri.range_image_to_points(image, cal)
        E = cal.extrinsic
        local = (p - E[:3, 3]) @ E[:3, :3]  # vehicle -> LiDAR frame
        incl_point = np.arctan2(local[:, 2], np.hypot(local[:, 0], local[:, 1]))
        if cal.beam_inclinations is not None:
            incl = cal.beam_inclinations[::-1]
        else:
            lo, hi = cal.beam_inclination_min, cal.beam_inclination_max
            incl = (lo + (np.arange(H) + 0.5) / H * (hi - lo))[::-1]
        row = np.argmin(np.abs(incl_point[:, None] - incl[None, :]), axis=1)
        az = np.arctan2(local[:, 1], local[:, 0]) + np.arctan2(E[1, 0], E[0, 0])
        az = np.where(az > np.pi, az - 2 * np.pi, np.where(az < -np.pi, az + 2 * np.pi, az))
        col = np.round(W - 1.0 + 0.5 - (az + np.pi) / (2.0 * np.pi) * W).astype(int)
        np.testing.assert_array_equal(row, rows)
        np.testing.assert_array_equal(col, cols)


def test_inclinations_and_azimuths_conventions():
    cal = LaserCalibration(1, np.eye(4), None, -0.3, 0.1)
    incl = ri.beam_inclinations(cal, 4)
    np.testing.assert_allclose(incl, [0.05, -0.05, -0.15, -0.25])  # row 0 highest, cell centres
    cal2 = LaserCalibration(1, np.eye(4), np.array([-0.3, -0.1, 0.2]), -0.3, 0.2)
    np.testing.assert_allclose(ri.beam_inclinations(cal2, 3), [0.2, -0.1, -0.3])
    az = ri.column_azimuths(np.eye(4), 4)
    np.testing.assert_allclose(az, [0.75 * np.pi, 0.25 * np.pi, -0.25 * np.pi, -0.75 * np.pi])  # clockwise
    yawed = np.eye(4)
    yawed[:2, :2] = [[0.0, -1.0], [1.0, 0.0]]  # LiDAR yawed +90 degrees: same vehicle-frame columns
    np.testing.assert_allclose(ri.column_azimuths(yawed, 4), az - np.pi / 2)


def test_rpy_round_trip():
    rng = np.random.default_rng(1)
    rpy = rng.uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi], (100, 3))
    R = ri.rotation_from_rpy(*rpy.T)
    for (r, p, y), Rm in zip(rpy, R, strict=True):
        np.testing.assert_allclose(Rm, ws.pose_matrix(r, p, y, (0, 0, 0))[:3, :3], atol=1e-12)
    np.testing.assert_allclose(ri.rpy_from_rotation(R), rpy, atol=1e-12)


def test_matrix_codec():
    a = np.arange(2 * 3 * 4, dtype=np.float32).reshape(2, 3, 4) - 7.5
    np.testing.assert_array_equal(ri.decode_matrix(ri.encode_matrix(a), "float", channels=4), a)
    b = (np.arange(2 * 3 * 6, dtype=np.int32).reshape(2, 3, 6) - 20) * 1000
    np.testing.assert_array_equal(ri.decode_matrix(ri.encode_matrix(b), "int32", channels=6), b)
    # the bytes are those of the format: a MatrixFloat message, zlib-compressed
    m = waymo_protos.MatrixFloat.FromString(zlib.decompress(ri.encode_matrix(a)))
    assert list(m.shape.dims) == [2, 3, 4] and len(m.data) == 24
    with pytest.raises(InputError, match="channels"):
        ri.decode_matrix(ri.encode_matrix(a), "float", channels=6, source=Source("f.tfrecord", 3))
    with pytest.raises(InputError, match="not zlib"):
        ri.decode_matrix(b"garbage", "float")
    bad = waymo_protos.MatrixFloat()
    bad.shape.dims[:] = [2, 2, 4]
    bad.data[:] = [1.0] * 15
    with pytest.raises(InputError, match="do not fill"):
        ri.decode_matrix(zlib.compress(bad.SerializeToString()))


def test_point_camera_projection_channels():
    cp = np.array([[1, 10, 20, 2, 30, 40], [2, 11, 21, 1, 31, 41], [3, 1, 1, 0, 0, 0]], dtype=np.int32)
    np.testing.assert_array_equal(ri.point_camera_projection(cp, 1), [[10, 20], [31, 41], [np.nan, np.nan]])
    np.testing.assert_array_equal(ri.point_camera_projection(cp, 2)[:2], [[30, 40], [11, 21]])


def _write_bad(tmp_path, sim: ws.SimFrame, mutate) -> str:
    good = sim.frame.SerializeToString()
    bad = waymo_protos.Frame.FromString(good)
    mutate(bad)
    path = tmp_path / "bad.tfrecord"
    write_tfrecord(path, [good, bad.SerializeToString()])
    return str(path)


def test_beam_count_disagreeing_with_calibration(tmp_path, sim_static):
    def drop_one_beam(f):
        top = next(c for c in f.context.laser_calibrations if c.name == 1)
        top.beam_inclinations[:] = list(top.beam_inclinations)[:-1]

    path = _write_bad(tmp_path, sim_static, drop_one_beam)
    frames = read_v1_frames(path)
    next(frames)
    with pytest.raises(InputError, match="64 rows but the calibration lists 63") as e:
        next(frames)
    assert e.value.path == path and e.value.line == 2


def test_pixel_pose_of_the_wrong_size(tmp_path, sim_explicit):
    def shrink_pose(f):
        top = next(las for las in f.lasers if las.name == 1)
        pose = ri.decode_matrix(top.ri_return1.range_image_pose_compressed, channels=6)
        top.ri_return1.range_image_pose_compressed = ri.encode_matrix(np.ascontiguousarray(pose[:, :-1]))

    path = _write_bad(tmp_path, sim_explicit, shrink_pose)
    frames = read_v1_frames(path)
    next(frames)
    with pytest.raises(InputError, match="pixel pose") as e:
        next(frames)
    assert e.value.path == path and e.value.line == 2


def test_range_image_with_wrong_channels(tmp_path, sim_static):
    def three_channels(f):
        las = next(las for las in f.lasers if las.name == 2)
        img = ri.decode_matrix(las.ri_return1.range_image_compressed)
        las.ri_return1.range_image_compressed = ri.encode_matrix(np.ascontiguousarray(img[..., :3]))

    path = _write_bad(tmp_path, sim_static, three_channels)
    with pytest.raises(InputError, match="3 channels, expected 4") as e:
        list(read_v1_frames(path))
    assert e.value.line == 2


def test_matrix_decode_with_and_without_isal(monkeypatch):
    """ISA-L's inflate (used when the isal package is installed, as the 'waymo' extra does) gives zlib's bytes
    and errors: the same arrays, the same refusal of a corrupt blob."""
    rng = np.random.default_rng(3)
    a = rng.normal(0, 30, (64, 300, 4)).astype(np.float32)
    blob = ri.encode_matrix(a)
    decoders = {"as installed": ri._zlib, "stdlib zlib": zlib}
    for name, module in decoders.items():
        monkeypatch.setattr(ri, "_zlib", module)
        np.testing.assert_array_equal(ri.decode_matrix(blob, "float", channels=4), a, err_msg=name)
        with pytest.raises(InputError, match="not zlib"):
            ri.decode_matrix(blob[:2] + b"\xff" * 8 + blob[10:], "float")
