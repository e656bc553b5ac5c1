"""Checking a store end to end: manifest, schema version, tables against arrays, checksums.

Every problem is reported as a sentence naming the file or frame; an empty list means the store is sound.
manifest.json is checked against its own checksum (``manifest_sha256``) when the store is opened, as every
reader does, so any changed byte of it is reported naming it; every other file against the manifest's
checksums.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from occdata.errors import StoreError
from occdata.store.reader import Store


def _expected_shapes(store: Store, i: int) -> dict[str, tuple[int, ...]]:
    """What each array of frame i must look like, from the tables and the label-set configurations."""
    h, w = store.image_size(i)
    shapes: dict[str, tuple[int, ...]] = {"image": (h, w, 3)}
    n_points = int(store.column("num_points")[i]) if "num_points" in store.frames.column_names else None
    if n_points is not None:
        shapes["points"] = (n_points, 4)
        shapes["laser"] = (n_points,)
    for name, config in store.label_sets.items():
        s = config.stride
        shapes[f"labels/{name}/depth_index"] = (-(-h // s), -(-w // s))
        shapes[f"labels/{name}/voxel_occupancy"] = config.grid.shape
        if config.depth_dense:
            shapes[f"labels/{name}/depth_dense"] = (h, w)
    return shapes


def verify_store(root: str | Path, deep: bool = True, progress: Callable[[int], object] | None = None) -> list[str]:
    """Check a store; return the problems found (empty: all good).

    Parameters
    ----------
    root : the store.
    deep : also decode every array of every frame and check its shape and dtype against the tables (slow:
        reads the whole store); checksums alone already find any changed byte.
    progress : called with 1 after each frame (deep check only).
    """
    manifest = Path(root) / "manifest.json"
    try:
        store = Store(root)
    except StoreError as e:
        return [str(e)]
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as e:
        # a manifest that parses as JSON but is not what the store wrote (a flipped bit in a key, a dtype)
        return [f"{manifest}: malformed, the store cannot be opened from it ({type(e).__name__}: {e})"]
    try:
        problems = list(store.verify_files())
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        return [f"{manifest}: malformed, its file list cannot be checked ({type(e).__name__}: {e})"]
    m = store.manifest
    if len(store) != m.get("n_frames", len(store)):
        problems.append(f"{store.root}: the frames table has {len(store)} rows, the manifest says {m['n_frames']}")
    if "num_objects" in store.frames.column_names:
        expected = int(np.sum(store.column("num_objects")))
        if expected != store.objects.num_rows:
            problems.append(
                f"{store.root}: the objects table has {store.objects.num_rows} rows, the frames table counts {expected}"
            )
    if problems or not deep:
        return problems
    dtypes = {name: np.dtype(spec["dtype"]) for name, spec in m["arrays"].items()}
    for name, info in m["label_sets"].items():
        for key, spec in info["arrays"].items():
            dtypes[f"labels/{name}/{key}"] = np.dtype(spec["dtype"])
    for i in range(len(store)):
        expected = _expected_shapes(store, i)
        for name in store.arrays:
            where = f"{store.root}: frame {i} ({store.frame_id(i)}), array {name!r}"
            try:
                a = store.read(i, name)
            except Exception as e:  # a chunk that does not decode is exactly what verify must report
                problems.append(f"{where}: cannot be read ({type(e).__name__}: {e})")
                continue
            if name in dtypes and a.dtype != dtypes[name]:
                problems.append(f"{where}: dtype {a.dtype}, expected {dtypes[name]}")
            if name in expected and tuple(a.shape) != tuple(expected[name]):
                problems.append(f"{where}: shape {tuple(a.shape)}, expected {tuple(expected[name])}")
            if name.endswith("voxel_occupancy") and a.size and (a.min() < -1 or a.max() > 1):
                problems.append(f"{where}: values outside -1, 0, 1")
        if progress is not None:
            progress(1)
    return problems
