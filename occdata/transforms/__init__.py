"""Augmentations that transform every label of a sample exactly (torchvision transforms v2 style).

:mod:`occdata.transforms.transforms` holds the transforms (parameters sampled once per sample, applied to
every leaf); :mod:`occdata.transforms.functional` the pure per-leaf functions the dataset can reuse.
"""

from occdata.transforms.functional import (
    DEFAULT_MIN_VISIBLE,
    NON_OBJECT_KEYS,
    OBJECT_KEYS,
    affine_sample_leaves,
    check_affine,
    clip_boxes_2d,
    crop_scale_matrix,
    filter_objects,
    flip_sample_leaves,
    num_objects,
    object_keys,
    recompute_image_labels,
    recompute_voxel_occupancy,
    resize_matrix,
)
from occdata.transforms.transforms import (
    GUPNET_OUT_SIZE,
    Compose,
    RandomCropScale,
    RandomFlip,
    Resize,
    Transform,
)

__all__ = [
    "DEFAULT_MIN_VISIBLE",
    "GUPNET_OUT_SIZE",
    "NON_OBJECT_KEYS",
    "OBJECT_KEYS",
    "Compose",
    "RandomCropScale",
    "RandomFlip",
    "Resize",
    "Transform",
    "affine_sample_leaves",
    "check_affine",
    "clip_boxes_2d",
    "crop_scale_matrix",
    "filter_objects",
    "flip_sample_leaves",
    "num_objects",
    "object_keys",
    "recompute_image_labels",
    "recompute_voxel_occupancy",
    "resize_matrix",
]
