"""The class names each dataset's store holds, and the ones a detector of the field trains on.

One vocabulary for the converters (what they store), the dataset (what ``classes=`` may name) and the pictures.
"""

from __future__ import annotations

import difflib
from collections.abc import Sequence

KITTI_CLASSES = ("Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc", "DontCare")
"""Every object type a KITTI label_2 file may hold (DontCare: regions without labels, never an object)."""

WAYMO_CLASS_OF_TYPE = {1: "Vehicle", 2: "Pedestrian", 3: "Sign", 4: "Cyclist"}
"""Waymo ``Label.Type`` number -> the class name stored (Waymo's own names; type 0, unknown, is not stored)."""

KITTI_NAME_OF_WAYMO_CLASS = {"Vehicle": "Car", "Pedestrian": "Pedestrian", "Cyclist": "Cyclist"}
"""The Waymo classes a KITTI folder of a Waymo store holds, and their KITTI names (CaDDN's and DID-M3D's Waymo
protocol: Vehicle written ``Car``; Sign has no KITTI class)."""

WAYMO_CLASS_OF_KITTI_NAME = {kitti: waymo for waymo, kitti in KITTI_NAME_OF_WAYMO_CLASS.items()}
"""The inverse: the Waymo class of each KITTI name such a folder (or a prediction of it) may hold."""

NUSCENES_DETECTION_CLASSES = (
    "car", "truck", "bus", "trailer", "construction_vehicle", "pedestrian", "motorcycle", "bicycle",
    "traffic_cone", "barrier",
)  # fmt: skip
"""nuScenes' detection classes (the devkit's detection_cvpr_2019 configuration), the class names its stores hold."""

NUSCENES_DETECTION_OF_CATEGORY = {
    "movable_object.barrier": "barrier",
    "vehicle.bicycle": "bicycle",
    "vehicle.bus.bendy": "bus",
    "vehicle.bus.rigid": "bus",
    "vehicle.car": "car",
    "vehicle.construction": "construction_vehicle",
    "vehicle.motorcycle": "motorcycle",
    "human.pedestrian.adult": "pedestrian",
    "human.pedestrian.child": "pedestrian",
    "human.pedestrian.construction_worker": "pedestrian",
    "human.pedestrian.police_officer": "pedestrian",
    "movable_object.trafficcone": "traffic_cone",
    "vehicle.trailer": "trailer",
    "vehicle.truck": "truck",
}
"""The detection class of each nuScenes category (the devkit's ``category_to_detection_name``)."""

DATASET_CLASSES = {
    "kitti": tuple(c for c in KITTI_CLASSES if c != "DontCare"),
    "waymo": tuple(WAYMO_CLASS_OF_TYPE.values()),
    "nuscenes": NUSCENES_DETECTION_CLASSES,
}
"""The object classes of each dataset's stores."""

DEFAULT_CLASSES = {
    "kitti": ("Car", "Pedestrian", "Cyclist"),
    "waymo": ("Vehicle", "Pedestrian", "Cyclist"),
    "nuscenes": NUSCENES_DETECTION_CLASSES,
}
"""The classes a detector of the field trains on, per dataset (each dataset's own class names)."""


def check_classes(classes: Sequence[str], known: Sequence[str], where: str) -> tuple[str, ...]:
    """``classes`` as a tuple, or ValueError naming each unknown name, its likely spelling and the known ones.

    Parameters
    ----------
    classes : the names asked for; known : the names the store can hold; where : the store, for the message.
    """
    if isinstance(classes, str):
        raise ValueError(f"classes must be a sequence of class names, got the string {classes!r}")
    classes = tuple(classes)
    unknown = [c for c in classes if c not in known]
    if unknown:
        hints = []
        for c in unknown:
            lower = {k.lower(): k for k in known}
            close = [lower[str(c).lower()]] if str(c).lower() in lower else difflib.get_close_matches(str(c), known, 1)
            hints.append(f"{c!r} (did you mean {close[0]!r}?)" if close else repr(c))
        raise ValueError(f"{where}: unknown class {', '.join(hints)}; the store's classes are {', '.join(known)}")
    if len(set(classes)) != len(classes):
        raise ValueError(f"classes name a class twice: {classes}")
    return classes
