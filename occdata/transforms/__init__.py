"""Augmentations that move every leaf of a sample exactly (torchvision transforms v2 style).

:mod:`occdata.transforms.transforms` holds the transforms (parameters drawn once per sample, applied to every
leaf); :mod:`occdata.transforms.functional` the kernels, one per (transform, leaf type), and the pixel maps.
The labels are made after the transforms (:mod:`occdata.labels.stage`), never by them.
"""

from occdata.transforms.functional import (
    DEFAULT_MIN_VISIBLE,
    affine,
    check_affine,
    clip_boxes_2d,
    crop_scale_matrix,
    flip,
    register_kernel,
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
    "Compose",
    "RandomCropScale",
    "RandomFlip",
    "Resize",
    "Transform",
    "affine",
    "check_affine",
    "clip_boxes_2d",
    "crop_scale_matrix",
    "flip",
    "register_kernel",
    "resize_matrix",
]
