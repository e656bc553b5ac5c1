"""Which rows of a store a split name or a list of cameras selects (what OccDataset, the evaluator and
``occdata info --ids`` read), without torch."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from occdata.errors import OccDataError
from occdata.store.reader import Store

SPLIT_UNIONS = {"trainval": ("train", "val", "trainval")}
"""Splits made of others: KITTI's trainval is every training frame, stored once under train or val."""


def split_rows(store: Store, split: str) -> np.ndarray:
    """(N,) int64: the store rows of a split, "trainval" being train and val (:data:`SPLIT_UNIONS`).

    Raises OccDataError naming the splits the store has if it has none of them.
    """
    have = set(np.unique(store.column("split")).tolist()) if len(store) else set()
    wanted = [s for s in SPLIT_UNIONS.get(split, (split,)) if s in have]
    if not wanted:
        raise OccDataError(f"{store.root}: the store has no split {split!r} (it has: {', '.join(sorted(have))})")
    return np.asarray(store.frame_indices(wanted), dtype=np.int64)


def held_cameras(store: Store) -> np.ndarray:
    """(F,) str: the camera of each row of the store; a store without a ``camera`` column (KITTI; Waymo stores
    converted before cameras were selectable) holds FRONT (Waymo) or the left colour camera (KITTI, ``image_2``)
    only."""
    if "camera" in store.frames.column_names:
        return np.asarray(store.column("camera")).astype(str)
    return np.full(len(store), "FRONT" if store.dataset == "waymo" else "image_2")


def camera_rows(store: Store, cameras: Sequence[str]) -> np.ndarray:
    """(F,) bool: the store's rows whose sample is the image of one of ``cameras``.

    A store without a ``camera`` column holds one camera (:func:`held_cameras`): ``("FRONT",)`` selects all of a
    Waymo store then. Raises OccDataError naming the cameras the store holds if one asked for is not among them.
    """
    held = held_cameras(store)
    have = sorted(set(held.tolist()))
    unknown = [c for c in cameras if c not in have]
    if unknown:
        raise OccDataError(
            f"{store.root}: no camera {', '.join(map(repr, unknown))} (the store holds {', '.join(have)})"
        )
    return np.isin(held, list(cameras))
