"""A project-owned subset of the Waymo Open Dataset v1 ``Frame`` schema, built at import time.

The messages below carry the SAME package (``waymo.open_dataset``), message names, field names, field numbers,
types, labels (proto2 ``optional`` / ``repeated``) and ``packed`` options as the public ``dataset.proto`` and
``label.proto`` (checked against the descriptors of waymo-open-dataset 1.6.7), so that the bytes of a real
Frame parse into them field for field. Only what a converter needs is declared; everything else in a real
record (map features, keypoints, camera segmentation labels, ...) is kept by protobuf as *unknown fields*:
it survives a parse and a re-serialisation untouched, and never makes the parse fail.

Why descriptors built in Python rather than a ``.proto`` compiled by ``protoc``: no generated code to keep in
step with the protobuf runtime (generated ``_pb2`` modules are tied to the protoc version that made them,
and protobuf 4.21 -> 7.x changed that contract several times), no build step, one readable source of truth.
The messages live in a PRIVATE descriptor pool, so importing the official ``waymo_open_dataset`` package in
the same process (which registers the same full names in the default pool) does not conflict.

Also the submission format of ``metrics.proto``: :data:`Object` (a Label with a score, context name, frame
timestamp and camera) and :data:`Objects`.

Public names: :data:`Frame`, :data:`Label`, :data:`Objects`, :data:`MatrixFloat`, ... (message classes),
:data:`CameraName`, :data:`LaserName` (name <-> number maps), :func:`message_class`.
"""

from __future__ import annotations

from types import MappingProxyType

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

PACKAGE = "waymo.open_dataset"
FILE_NAME = "occdata/waymo_open_dataset_v1_subset.proto"

_F = descriptor_pb2.FieldDescriptorProto
_OPT, _REP = _F.LABEL_OPTIONAL, _F.LABEL_REPEATED
_SCALARS = {
    "double": _F.TYPE_DOUBLE,
    "float": _F.TYPE_FLOAT,
    "int64": _F.TYPE_INT64,
    "int32": _F.TYPE_INT32,
    "bool": _F.TYPE_BOOL,
    "string": _F.TYPE_STRING,
    "bytes": _F.TYPE_BYTES,
}

# Enums: (name, [(value name, number), ...]). Numbers as in the public schema.
_CAMERA_NAMES = [
    ("UNKNOWN", 0),
    ("FRONT", 1),
    ("FRONT_LEFT", 2),
    ("FRONT_RIGHT", 3),
    ("SIDE_LEFT", 4),
    ("SIDE_RIGHT", 5),
    ("REAR_LEFT", 6),
    ("REAR", 7),
    ("REAR_RIGHT", 8),
]
_LASER_NAMES = [("UNKNOWN", 0), ("TOP", 1), ("FRONT", 2), ("SIDE_LEFT", 3), ("SIDE_RIGHT", 4), ("REAR", 5)]
_LABEL_TYPES = [
    ("TYPE_UNKNOWN", 0),
    ("TYPE_VEHICLE", 1),
    ("TYPE_PEDESTRIAN", 2),
    ("TYPE_SIGN", 3),
    ("TYPE_CYCLIST", 4),
]
_DIFFICULTY = [("UNKNOWN", 0), ("LEVEL_1", 1), ("LEVEL_2", 2)]
_BOX_TYPES = [("TYPE_UNKNOWN", 0), ("TYPE_3D", 1), ("TYPE_2D", 2), ("TYPE_AA_2D", 3)]
_SHUTTER_DIRECTIONS = [
    ("UNKNOWN", 0),
    ("TOP_TO_BOTTOM", 1),
    ("LEFT_TO_RIGHT", 2),
    ("BOTTOM_TO_TOP", 3),
    ("RIGHT_TO_LEFT", 4),
    ("GLOBAL_SHUTTER", 5),
]


def _field(name: str, number: int, type_: str, repeated: bool = False, packed: bool = False) -> _F:
    """One field. ``type_`` is a scalar name or a fully qualified message/enum name prefixed by 'M:'/'E:'."""
    f = _F(name=name, number=number, label=_REP if repeated else _OPT)
    if type_ in _SCALARS:
        f.type = _SCALARS[type_]
    elif type_.startswith("M:"):
        f.type, f.type_name = _F.TYPE_MESSAGE, f".{PACKAGE}.{type_[2:]}"
    elif type_.startswith("E:"):
        f.type, f.type_name = _F.TYPE_ENUM, f".{PACKAGE}.{type_[2:]}"
    else:  # pragma: no cover - programming error in the tables below
        raise ValueError(f"unknown field type {type_!r}")
    if packed:
        f.options.packed = True
    return f


def _enum(name: str, values: list[tuple[str, int]]) -> descriptor_pb2.EnumDescriptorProto:
    e = descriptor_pb2.EnumDescriptorProto(name=name)
    for value_name, number in values:
        e.value.add(name=value_name, number=number)
    return e


def _message(name: str, fields: list[_F], nested=(), enums=()) -> descriptor_pb2.DescriptorProto:
    m = descriptor_pb2.DescriptorProto(name=name)
    m.field.extend(fields)
    m.nested_type.extend(nested)
    m.enum_type.extend(enums)
    return m


def _file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    """The subset, as one proto2 file (the public schema splits it over label.proto and dataset.proto)."""
    fd = descriptor_pb2.FileDescriptorProto(name=FILE_NAME, package=PACKAGE, syntax="proto2")

    # --- label.proto ---------------------------------------------------------------------------------------
    box = _message(
        "Box",
        [
            _field("center_x", 1, "double"),
            _field("center_y", 2, "double"),
            _field("center_z", 3, "double"),
            _field("length", 5, "double"),
            _field("width", 4, "double"),
            _field("height", 6, "double"),
            _field("heading", 7, "double"),
        ],
        enums=[_enum("Type", _BOX_TYPES)],
    )
    metadata = _message(
        "Metadata",
        [
            _field("speed_x", 1, "double"),
            _field("speed_y", 2, "double"),
            _field("speed_z", 5, "double"),
            _field("accel_x", 3, "double"),
            _field("accel_y", 4, "double"),
            _field("accel_z", 6, "double"),
        ],
    )
    association = _message("Association", [_field("laser_object_id", 1, "string")])
    # Not declared (kept as unknown fields): laser_keypoints = 8, camera_keypoints = 9 (oneof).
    label = _message(
        "Label",
        [
            _field("box", 1, "M:Label.Box"),
            _field("metadata", 2, "M:Label.Metadata"),
            _field("type", 3, "E:Label.Type"),
            _field("id", 4, "string"),
            _field("detection_difficulty_level", 5, "E:Label.DifficultyLevel"),
            _field("tracking_difficulty_level", 6, "E:Label.DifficultyLevel"),
            _field("num_lidar_points_in_box", 7, "int32"),
            _field("num_top_lidar_points_in_box", 13, "int32"),
            _field("association", 10, "M:Label.Association"),
            _field("most_visible_camera_name", 11, "string"),
            _field("camera_synced_box", 12, "M:Label.Box"),
        ],
        nested=[box, metadata, association],
        enums=[_enum("Type", _LABEL_TYPES), _enum("DifficultyLevel", _DIFFICULTY)],
    )
    polygon = _message(
        "Polygon2dProto",
        [
            _field("x", 1, "double", repeated=True),
            _field("y", 2, "double", repeated=True),
            _field("id", 3, "string"),
        ],
    )

    # --- dataset.proto -------------------------------------------------------------------------------------
    matrix_shape = _message("MatrixShape", [_field("dims", 1, "int32", repeated=True)])
    matrix_float = _message(
        "MatrixFloat",
        [_field("data", 1, "float", repeated=True, packed=True), _field("shape", 2, "M:MatrixShape")],
    )
    matrix_int32 = _message(
        "MatrixInt32",
        [_field("data", 1, "int32", repeated=True, packed=True), _field("shape", 2, "M:MatrixShape")],
    )
    camera_name = _message("CameraName", [], enums=[_enum("Name", _CAMERA_NAMES)])
    laser_name = _message("LaserName", [], enums=[_enum("Name", _LASER_NAMES)])
    transform = _message("Transform", [_field("transform", 1, "double", repeated=True)])
    velocity = _message(
        "Velocity",
        [
            _field("v_x", 1, "float"),
            _field("v_y", 2, "float"),
            _field("v_z", 3, "float"),
            _field("w_x", 4, "double"),
            _field("w_y", 5, "double"),
            _field("w_z", 6, "double"),
        ],
    )
    camera_calibration = _message(
        "CameraCalibration",
        [
            _field("name", 1, "E:CameraName.Name"),
            _field("intrinsic", 2, "double", repeated=True),
            _field("extrinsic", 3, "M:Transform"),
            _field("width", 4, "int32"),
            _field("height", 5, "int32"),
            _field("rolling_shutter_direction", 6, "E:CameraCalibration.RollingShutterReadOutDirection"),
        ],
        enums=[_enum("RollingShutterReadOutDirection", _SHUTTER_DIRECTIONS)],
    )
    laser_calibration = _message(
        "LaserCalibration",
        [
            _field("name", 1, "E:LaserName.Name"),
            _field("beam_inclinations", 2, "double", repeated=True),
            _field("beam_inclination_min", 3, "double"),
            _field("beam_inclination_max", 4, "double"),
            _field("extrinsic", 5, "M:Transform"),
        ],
    )
    object_count = _message("ObjectCount", [_field("type", 1, "E:Label.Type"), _field("count", 2, "int32")])
    stats = _message(
        "Stats",
        [
            _field("laser_object_counts", 1, "M:Context.Stats.ObjectCount", repeated=True),
            _field("camera_object_counts", 5, "M:Context.Stats.ObjectCount", repeated=True),
            _field("time_of_day", 2, "string"),
            _field("location", 3, "string"),
            _field("weather", 4, "string"),
        ],
        nested=[object_count],
    )
    context = _message(
        "Context",
        [
            _field("name", 1, "string"),
            _field("camera_calibrations", 2, "M:CameraCalibration", repeated=True),
            _field("laser_calibrations", 3, "M:LaserCalibration", repeated=True),
            _field("stats", 4, "M:Context.Stats"),
        ],
        nested=[stats],
    )
    # range_image = 1 (a deprecated uncompressed MatrixFloat) is declared too: old records may carry it.
    range_image = _message(
        "RangeImage",
        [
            _field("range_image_compressed", 2, "bytes"),
            _field("camera_projection_compressed", 3, "bytes"),
            _field("range_image_pose_compressed", 4, "bytes"),
            _field("range_image_flow_compressed", 5, "bytes"),
            _field("segmentation_label_compressed", 6, "bytes"),
            _field("range_image", 1, "M:MatrixFloat"),
        ],
    )
    # Not declared: camera_segmentation_label = 10 (CameraSegmentationLabel).
    camera_image = _message(
        "CameraImage",
        [
            _field("name", 1, "E:CameraName.Name"),
            _field("image", 2, "bytes"),
            _field("pose", 3, "M:Transform"),
            _field("velocity", 4, "M:Velocity"),
            _field("pose_timestamp", 5, "double"),
            _field("shutter", 6, "double"),
            _field("camera_trigger_time", 7, "double"),
            _field("camera_readout_done_time", 8, "double"),
        ],
    )
    camera_labels = _message(
        "CameraLabels",
        [_field("name", 1, "E:CameraName.Name"), _field("labels", 2, "M:Label", repeated=True)],
    )
    laser = _message(
        "Laser",
        [
            _field("name", 1, "E:LaserName.Name"),
            _field("ri_return1", 2, "M:RangeImage"),
            _field("ri_return2", 3, "M:RangeImage"),
        ],
    )
    # Not declared: map_features = 10 (MapFeature), map_pose_offset = 11 (Vector3d).
    frame = _message(
        "Frame",
        [
            _field("context", 1, "M:Context"),
            _field("timestamp_micros", 2, "int64"),
            _field("pose", 3, "M:Transform"),
            _field("images", 4, "M:CameraImage", repeated=True),
            _field("lasers", 5, "M:Laser", repeated=True),
            _field("laser_labels", 6, "M:Label", repeated=True),
            _field("projected_lidar_labels", 9, "M:CameraLabels", repeated=True),
            _field("camera_labels", 8, "M:CameraLabels", repeated=True),
            _field("no_label_zones", 7, "M:Polygon2dProto", repeated=True),
        ],
    )
    # metrics.proto's submission format (the same package): a prediction is a Label with a score
    score = _field("score", 2, "float")
    score.default_value = "1"  # metrics.proto: [default = 1.0]
    metrics_object = _message(
        "Object",
        [
            _field("object", 1, "M:Label"),
            score,
            _field("overlap_with_nlz", 3, "bool"),
            _field("context_name", 4, "string"),
            _field("frame_timestamp_micros", 5, "int64"),
            _field("camera_name", 6, "E:CameraName.Name"),
        ],
    )
    # Not declared: no_label_zone_objects = 2 (NoLabelZoneObject).
    metrics_objects = _message("Objects", [_field("objects", 1, "M:Object", repeated=True)])
    fd.message_type.extend(
        [
            label,
            polygon,
            matrix_shape,
            matrix_float,
            matrix_int32,
            camera_name,
            laser_name,
            transform,
            velocity,
            camera_calibration,
            laser_calibration,
            context,
            range_image,
            camera_image,
            camera_labels,
            laser,
            frame,
            metrics_object,
            metrics_objects,
        ]
    )
    return fd


POOL = descriptor_pool.DescriptorPool()
FILE_DESCRIPTOR = POOL.Add(_file_descriptor())


def message_class(name: str) -> type:
    """The message class of ``name`` (e.g. ``'Frame'``, ``'Label.Box'``) in the project's private pool."""
    return message_factory.GetMessageClass(POOL.FindMessageTypeByName(f"{PACKAGE}.{name}"))


Frame = message_class("Frame")
Context = message_class("Context")
CameraCalibration = message_class("CameraCalibration")
LaserCalibration = message_class("LaserCalibration")
CameraImage = message_class("CameraImage")
CameraLabels = message_class("CameraLabels")
Laser = message_class("Laser")
RangeImage = message_class("RangeImage")
MatrixFloat = message_class("MatrixFloat")
MatrixInt32 = message_class("MatrixInt32")
MatrixShape = message_class("MatrixShape")
Transform = message_class("Transform")
Velocity = message_class("Velocity")
Label = message_class("Label")
Object = message_class("Object")
Objects = message_class("Objects")
Polygon2dProto = message_class("Polygon2dProto")

CameraName = MappingProxyType(dict(_CAMERA_NAMES))
"""Camera name -> number (``CameraName.Name`` of dataset.proto), e.g. ``CameraName['FRONT'] == 1``."""
LaserName = MappingProxyType(dict(_LASER_NAMES))
"""LiDAR name -> number (``LaserName.Name``), e.g. ``LaserName['TOP'] == 1``."""
LabelType = MappingProxyType(dict(_LABEL_TYPES))
"""Label type name -> number (``Label.Type``)."""
CAMERA_NAME_OF = MappingProxyType({v: k for k, v in _CAMERA_NAMES})
"""Camera number -> name."""
LASER_NAME_OF = MappingProxyType({v: k for k, v in _LASER_NAMES})
"""LiDAR number -> name."""
LABEL_TYPE_OF = MappingProxyType({v: k for k, v in _LABEL_TYPES})
"""Label type number -> name."""
