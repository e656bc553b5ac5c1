"""Samples with no LiDAR point in view: their depth index has no cell >= 0, or their voxel grid is all unknown.

Such a sample converts (its image and boxes are good), but it teaches a depth or occupancy head nothing and
often means a broken input (a scan of the wrong frame, points behind the camera only, a sensor missing). The
conversion loop finds them in each record it makes (:func:`empty_view`), a part records them in its
``part.json`` and the commit gathers them into the manifest's ``empty_views``, as skipped frames are
gathered into ``skipped``; ``occdata convert`` and ``occdata info`` name them.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from occdata.store.specs import label_array_name

EMPTY_LABELS = {"depth_index": "depth index all -1", "voxel_occupancy": "voxel grid all unknown"}
"""A label array that is empty when no LiDAR point is in view -> how it reads then."""


def empty_view(record: Mapping) -> dict | None:
    """The manifest's entry of a frame record whose labels hold no LiDAR point, or None.

    Parameters
    ----------
    record : a FrameRecord (``{"frame": row, ..., "arrays": name -> array}``); its label arrays are
        ``labels/<set>/depth_index`` (Hf, Wf) int16, -1 where no point, and ``labels/<set>/voxel_occupancy``
        (X, Y, Z) int8, -1 unknown.

    Returns
    -------
    ``{"split", "frame_id", "label_set", "empty": [array names]}`` (the first label set found empty: a
    conversion makes one), or None when every label set has a point in view.
    """
    for name in record.get("arrays", {}):
        label = label_array_name(name)
        if label is None or label[1] != "depth_index":
            continue
        label_set = label[0]
        empty = [
            what
            for what in EMPTY_LABELS
            if (a := record["arrays"].get(f"labels/{label_set}/{what}")) is not None and not np.any(np.asarray(a) >= 0)
        ]
        if empty:
            frame = record["frame"]
            return {
                "split": str(frame.get("split", "")),
                "frame_id": str(frame.get("frame_id", "")),
                "label_set": label_set,
                "empty": empty,
            }
    return None
