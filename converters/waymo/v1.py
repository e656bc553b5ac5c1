"""Waymo v1: TFRecord files of serialised ``Frame`` protos -> :class:`~.model.WaymoFrame`.

A v1 split folder holds one ``segment-<name>_with_camera_labels.tfrecord`` per 20 s segment (~199 frames).
Everything here is TensorFlow-free: :mod:`.tfrecord` for the framing, :mod:`.schema` for the messages.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from types import MappingProxyType

import numpy as np
from google.protobuf.message import DecodeError

from occdata.formats import waymo_protos
from occdata.formats.tfrecord import iter_records_with_spans

from .model import (
    Boxes2D,
    Boxes3D,
    CameraCalibration,
    CameraImage,
    LaserCalibration,
    LaserScan,
    RangeImageReturn,
    Source,
    WaymoFrame,
)
from .range_image import check_scans, decode_matrix

__all__ = ["boxes3d_from_labels", "frame_from_proto", "parse_frame", "read_v1_frames", "transform_4x4"]


def transform_4x4(t, source: Source, what: str) -> np.ndarray:
    """A ``Transform`` (16 row-major doubles) -> (4, 4) float64; InputError if it is not 16 finite values."""
    a = np.asarray(t.transform, dtype=np.float64)
    if a.size != 16 or not np.all(np.isfinite(a)):
        raise source.error(f"{what}: a transform needs 16 finite values, got {a.size}")
    return a.reshape(4, 4)


def parse_frame(data: bytes, source: Source):
    """Parse one record as a v1 ``Frame`` message, refusing what is not one.

    A Frame must decode, and carry a segment name (``context.name``: printable text), a timestamp and a pose:
    protobuf alone accepts almost any bytes (unknown fields are kept), so these are what tell a Frame apart.
    """
    frame = waymo_protos.Frame()
    try:
        frame.ParseFromString(data)
    except DecodeError as e:
        raise source.error(f"the record is not a Waymo Frame (protobuf decode error: {e})") from None
    name = frame.context.name
    if not frame.HasField("context") or not name or not name.isprintable():
        raise source.error("the record is not a Waymo Frame: it has no printable context.name (segment name)")
    if not frame.HasField("timestamp_micros") or not frame.HasField("pose"):
        raise source.error("the record is not a Waymo Frame: it has no timestamp_micros or no pose")
    return frame


def _box7(b) -> list[float]:
    return [b.center_x, b.center_y, b.center_z, b.length, b.width, b.height, b.heading]


def boxes3d_from_labels(labels) -> Boxes3D:
    """Repeated ``Label`` (laser labels) -> :class:`Boxes3D` (vehicle frame)."""
    n = len(labels)
    boxes = np.zeros((n, 7))
    synced = np.full((n, 7), np.nan)
    speed = np.full((n, 3), np.nan)
    accel = np.full((n, 3), np.nan)
    for i, lab in enumerate(labels):
        boxes[i] = _box7(lab.box)
        if lab.HasField("camera_synced_box"):
            synced[i] = _box7(lab.camera_synced_box)
        if lab.HasField("metadata"):
            m = lab.metadata
            # speed_z / accel_z are optional in the data (v2's converter fills 0 when absent, as here).
            speed[i] = (m.speed_x, m.speed_y, m.speed_z)
            accel[i] = (m.accel_x, m.accel_y, m.accel_z)
    return Boxes3D(
        ids=tuple(lab.id for lab in labels),
        boxes=boxes,
        synced_boxes=synced,
        types=np.array([lab.type for lab in labels], dtype=np.int8),
        detection_difficulty=np.array([lab.detection_difficulty_level for lab in labels], dtype=np.int8),
        tracking_difficulty=np.array([lab.tracking_difficulty_level for lab in labels], dtype=np.int8),
        num_lidar_points=np.array([lab.num_lidar_points_in_box for lab in labels], dtype=np.int64),
        num_top_lidar_points=np.array([lab.num_top_lidar_points_in_box for lab in labels], dtype=np.int64),
        most_visible_camera=np.array(
            [waymo_protos.CameraName.get(lab.most_visible_camera_name, 0) for lab in labels], dtype=np.int8
        ),
        speed=speed,
        accel=accel,
    )


def _boxes2d(camera_labels, strip_camera_suffix: bool) -> dict[int, Boxes2D]:
    out = {}
    for cl in camera_labels:
        suffix = "_" + waymo_protos.CAMERA_NAME_OF.get(cl.name, "")
        ids, boxes, types = [], [], []
        for lab in cl.labels:
            b = lab.box
            boxes.append(
                [
                    b.center_x - b.length / 2,
                    b.center_y - b.width / 2,
                    b.center_x + b.length / 2,
                    b.center_y + b.width / 2,
                ]
            )
            ident = lab.id
            if strip_camera_suffix and ident.endswith(suffix):
                ident = ident[: -len(suffix)]
            ids.append(ident)
            types.append(lab.type)
        out[int(cl.name)] = Boxes2D(
            ids=tuple(ids),
            boxes=np.asarray(boxes, dtype=np.float64).reshape(-1, 4),
            types=np.asarray(types, dtype=np.int8),
        )
    return out


def _decode_return(ri, source: Source, what: str, camera_projections: bool = True) -> RangeImageReturn | None:
    if ri.range_image_compressed:
        image = decode_matrix(ri.range_image_compressed, "float", channels=4, source=source, what=what)
    elif ri.HasField("range_image") and len(ri.range_image.data):  # deprecated uncompressed form
        image = decode_matrix(ri.range_image.SerializeToString(), "float", False, 4, source, what)
    else:
        return None
    cp = None
    if camera_projections and ri.camera_projection_compressed:
        cp = decode_matrix(
            ri.camera_projection_compressed,
            "int32",
            channels=6,
            source=source,
            what=f"{what} camera projection",
        )
        if cp.shape[:2] != image.shape[:2]:
            raise source.error(
                f"{what}: camera projection of shape {list(cp.shape)} does not match the range image "
                f"{list(image.shape)}"
            )
    return RangeImageReturn(range_image=image, camera_projection=cp)


def frame_from_proto(
    frame,
    source: Source,
    decode_lidar: bool = True,
    camera_projections: bool = True,
    returns: tuple[int, ...] = (0, 1),
) -> WaymoFrame:
    """Normalise a parsed v1 ``Frame`` into a :class:`WaymoFrame`.

    Parameters
    ----------
    frame
        A ``waymo_protos.Frame`` message (see :func:`parse_frame`).
    source
        File and record, for error messages.
    decode_lidar
        Decompress the range images (the costly part); False leaves ``lasers`` empty.
    camera_projections
        Also decompress the LiDAR -> camera projections (about a third of the decoding time).
    returns
        The returns to decompress (0 first, 1 second); the others are left None in ``LaserScan.returns``
        (a converter storing the first return only skips inflating the second's).
    """
    ctx = frame.context
    cams = _camera_calibrations(ctx, source)
    lasers_cal = _laser_calibrations(ctx, source)
    images = _camera_images(frame, source)
    scans = _laser_scans(frame, source, returns, camera_projections) if decode_lidar else {}
    check_scans(scans, lasers_cal, source)
    stats = {}
    if ctx.HasField("stats"):
        for key in ("time_of_day", "location", "weather"):
            if ctx.stats.HasField(key):
                stats[key] = getattr(ctx.stats, key)
    return WaymoFrame(
        source=source,
        segment=ctx.name,
        timestamp_micros=int(frame.timestamp_micros),
        pose=transform_4x4(frame.pose, source, "frame pose"),
        camera_calibrations=MappingProxyType(cams),
        laser_calibrations=MappingProxyType(lasers_cal),
        images=MappingProxyType(images),
        lasers=MappingProxyType(scans),
        laser_labels=boxes3d_from_labels(frame.laser_labels),
        projected_lidar_labels=MappingProxyType(_boxes2d(frame.projected_lidar_labels, True)),
        camera_labels=MappingProxyType(_boxes2d(frame.camera_labels, False)),
        stats=MappingProxyType(stats),
    )


def _camera_calibrations(ctx, source: Source) -> dict[int, CameraCalibration]:
    """Camera name -> its calibration (intrinsic (9,), extrinsic (4, 4) camera -> vehicle, size, shutter)."""
    cams = {}
    for c in ctx.camera_calibrations:
        intr = np.asarray(c.intrinsic, dtype=np.float64)
        if intr.size != 9:
            raise source.error(f"camera {c.name}: {intr.size} intrinsic values, expected 9")
        cams[int(c.name)] = CameraCalibration(
            name=int(c.name),
            intrinsic=intr,
            extrinsic=transform_4x4(c.extrinsic, source, f"camera {c.name} extrinsic"),
            width=int(c.width),
            height=int(c.height),
            rolling_shutter_direction=int(c.rolling_shutter_direction),
        )
    return cams


def _laser_calibrations(ctx, source: Source) -> dict[int, LaserCalibration]:
    """LiDAR name -> its calibration (extrinsic (4, 4) LiDAR -> vehicle, beam inclinations, radians)."""
    lasers_cal = {}
    for c in ctx.laser_calibrations:
        incl = np.asarray(c.beam_inclinations, dtype=np.float64)
        lasers_cal[int(c.name)] = LaserCalibration(
            name=int(c.name),
            extrinsic=transform_4x4(c.extrinsic, source, f"LiDAR {c.name} extrinsic"),
            beam_inclinations=incl if incl.size else None,
            beam_inclination_min=float(c.beam_inclination_min),
            beam_inclination_max=float(c.beam_inclination_max),
        )
    return lasers_cal


def _camera_images(frame, source: Source) -> dict[int, CameraImage]:
    """Camera name -> its image (JPEG bytes, pose (4, 4) vehicle -> world, velocity, shutter timing, s)."""
    images = {}
    for im in frame.images:
        v = im.velocity
        images[int(im.name)] = CameraImage(
            name=int(im.name),
            jpeg=im.image,
            pose=transform_4x4(im.pose, source, f"camera {im.name} pose") if im.HasField("pose") else np.eye(4),
            velocity=np.array([v.v_x, v.v_y, v.v_z, v.w_x, v.w_y, v.w_z], dtype=np.float64),
            pose_timestamp=float(im.pose_timestamp),
            shutter=float(im.shutter),
            camera_trigger_time=float(im.camera_trigger_time),
            camera_readout_done_time=float(im.camera_readout_done_time),
        )
    return images


def _laser_scans(frame, source: Source, returns: tuple[int, ...], camera_projections: bool) -> dict[int, LaserScan]:
    """LiDAR name -> its decoded range images (the ``returns`` asked for) and per-pixel pose."""
    scans = {}
    for laser in frame.lasers:
        what = f"LiDAR {waymo_protos.LASER_NAME_OF.get(laser.name, laser.name)}"
        r1 = r2 = None
        if 0 in returns:
            r1 = _decode_return(laser.ri_return1, source, f"{what} return 1", camera_projections)
        if 1 in returns:
            r2 = _decode_return(laser.ri_return2, source, f"{what} return 2", camera_projections)
        if r1 is None and r2 is None:
            continue  # e.g. the real sample frames: Laser entries whose range images were stripped
        pose = None
        if laser.ri_return1.range_image_pose_compressed:
            pose = decode_matrix(
                laser.ri_return1.range_image_pose_compressed,
                "float",
                channels=6,
                source=source,
                what=f"{what} pixel pose",
            )
        scans[int(laser.name)] = LaserScan(name=int(laser.name), returns=(r1, r2), pixel_pose=pose)
    return scans


def read_v1_frames(
    path: str | os.PathLike, decode_lidar: bool = True, camera_projections: bool = True
) -> Iterator[WaymoFrame]:
    """Iterate over the frames of one v1 TFRecord file, lazily (one record in memory at a time).

    Raises
    ------
    InputError
        Truncated record, CRC mismatch, a record that is not a Frame, malformed range images: naming the file
        and the 1-based record number.
    """
    p = Path(path)
    for span, data in iter_records_with_spans(p):
        source = Source(str(p), span.number)
        yield frame_from_proto(parse_frame(data, source), source, decode_lidar, camera_projections)
