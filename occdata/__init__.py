"""occdata: a dataset engine for monocular 3D object detection with occupancy learning.

``from occdata import OccDataset, EpochSampler`` and ``occdata.transforms``; the names below are imported on
first use, so that ``import occdata`` (every CLI command) does not pay for torch.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_LAZY = {
    "OccDataset": "occdata.dataset",
    "EpochSampler": "occdata.dataset",
    "frustum_occupancy_batch": "occdata.labels.frustum_torch",
    "unpack_voxel_occupancy": "occdata.labels.packing",
    "LabelConfig": "occdata.labels",
    "Store": "occdata.store",
}
_SUBMODULES = ("classes", "dataset", "geometry", "labels", "sample", "store", "transforms", "viz")

__all__ = [*_LAZY, *_SUBMODULES, "__version__"]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f"occdata.{name}")
    else:
        raise AttributeError(f"module 'occdata' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
