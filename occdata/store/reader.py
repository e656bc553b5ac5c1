"""Reading a store: :class:`Store`, what the PyTorch dataset, verify and every later step read through.

The read side never writes: a store changes only through its :class:`~occdata.store.writer.StoreWriter`.

A Store reads ``manifest.json`` once, at opening, and afterwards only what that manifest names: a store
committed (or given a label set) meanwhile is not seen until :meth:`Store.refresh`. The three tables are
loaded at opening (memory-mapped Parquet) and their columns turned into numpy arrays on first use, so a frame
costs no Python objects. Arrays are read through per-process handles opened on first use and re-opened after
``fork`` (DataLoader workers): one ``pread`` and one decode per chunk, the shard index being read once per
process.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa

from occdata.errors import StoreError
from occdata.labels.config import LabelConfig
from occdata.store import manifest as mf
from occdata.store.arrays import FixedReader, RaggedReader, open_reader
from occdata.store.atomic import sha256_file
from occdata.store.schema import check_arrays, check_table
from occdata.store.shards import chunks_checksummed
from occdata.store.tables import numpy_column, read_table

SPLIT_UNIONS = {"trainval": ("train", "val", "trainval")}
"""Split names made of others: KITTI's trainval is every training frame, stored once under train or val."""


class Store:
    """A committed store, read-only.

    Parameters
    ----------
    root : the store folder.
    manifest : a manifest to open the store at (used when unpickling); default: read ``manifest.json``.

    Raises
    ------
    StoreError
        No store there, a missing manifest, an unknown or newer schema version, a wrong layout, tables that do
        not match the manifest or the schema.

    Examples
    --------
    >>> s = Store("kitti_store")  # doctest: +SKIP
    >>> s.read(0, "image").shape, s.matrix("lidar_to_frame", 0).shape  # doctest: +SKIP
    ((375, 1242, 3), (4, 4))
    """

    def __init__(self, root: str | Path, manifest: dict | None = None):
        self.root = Path(root)
        m = mf.read_manifest(self.root) if manifest is None else manifest
        if manifest is not None:
            mf.check_version(m.get("schema_version"), self.root / mf.MANIFEST_NAME)
        mf.check_layout(self.root, m)
        self._load(m)

    # ------------------------------------------------------------------ opening

    def _load(self, m: dict) -> None:
        self._manifest = m
        self.dataset: str = m["dataset"]
        parts = m["parts"]
        self._part_names = [p["name"] for p in parts]
        self._part_dirs = [self.root / p["path"] / mf.ZARR_DIR for p in parts]
        counts = np.array([p["n_frames"] for p in parts], dtype=np.int64)
        starts = np.array([p["frame_start"] for p in parts], dtype=np.int64)
        n = int(m["n_frames"])
        if counts.sum() != n or np.any(starts != np.concatenate([[0], np.cumsum(counts)[:-1]])):
            raise StoreError(f"{self.root}: the manifest's parts do not add up to its {n} frames")
        self._n = n
        self._frame_part = np.repeat(np.arange(len(parts), dtype=np.int32), counts)
        self._frame_local = (np.arange(n, dtype=np.int64) - starts[self._frame_part]).astype(np.int32)
        self._set_labels(m)
        check_arrays(m["arrays"], str(self.root))
        tables = {}
        for name in mf.TABLE_FILES:
            info = m["tables"][name]
            try:
                _check_present(self.root / info["path"], info.get("bytes"))
            except StoreError as e:
                raise StoreError(f"{e}; `occdata verify {self.root}` lists every problem") from None
            t = read_table(self.root / info["path"])
            if t.num_rows != info["rows"]:
                raise StoreError(f"{self.root / info['path']}: {t.num_rows} rows, the manifest says {info['rows']}")
            check_table(t, name, self.dataset, str(self.root / info["path"]))
            tables[name] = t
        if tables["frames"].num_rows != n:
            raise StoreError(f"{self.root}: the frames table has {tables['frames'].num_rows} rows for {n} frames")
        self._tables = tables
        self._columns: dict[str, dict[str, np.ndarray]] = {name: {} for name in tables}
        fi = self.column("frame_index", "objects")
        if len(fi) and np.any(np.diff(fi) < 0):
            raise StoreError(f"{self.root}: the objects table is not in frame order")
        self._object_offsets = np.searchsorted(fi, np.arange(n + 1)).astype(np.int64)
        self._readers: dict[tuple[int, str], FixedReader | RaggedReader] = {}
        self._parts_present: set[int] = set()
        self._pid = os.getpid()

    def _set_labels(self, m: dict) -> None:
        self._label_sets = {name: LabelConfig.from_dict(v["config"]) for name, v in m["label_sets"].items()}
        names = set(m["arrays"])
        for set_name, v in m["label_sets"].items():
            check_arrays({f"labels/{set_name}/{a}": d for a, d in v["arrays"].items()}, str(self.root))
            names.update(f"labels/{set_name}/{a}" for a in v["arrays"])
        self._array_names = frozenset(names)
        self._manifest = m

    def refresh(self) -> Store:
        """Re-read the manifest: see what was committed since this Store was opened. Returns self."""
        self._load(mf.read_manifest(self.root))
        return self

    # ------------------------------------------------------------------ description

    def __len__(self) -> int:
        return self._n

    def __repr__(self) -> str:
        return (
            f"Store({str(self.root)!r}: {self.dataset}, {self._n} frames, {len(self._part_names)} parts, "
            f"label sets {sorted(self._label_sets)})"
        )

    @property
    def manifest(self) -> dict:
        """The manifest this Store was opened at (do not modify)."""
        return self._manifest

    @property
    def frames(self) -> pa.Table:
        """The frames table: one row per frame, in frame order."""
        return self._tables["frames"]

    @property
    def calibration(self) -> pa.Table:
        """The calibration table: one row per frame, in frame order."""
        return self._tables["calibration"]

    @property
    def objects(self) -> pa.Table:
        """The objects table: one row per object, grouped by frame in frame order."""
        return self._tables["objects"]

    @property
    def label_sets(self) -> dict[str, LabelConfig]:
        """Label set name -> its configuration."""
        return dict(self._label_sets)

    @property
    def default_label_set(self) -> str:
        """The label set used unless another is asked for."""
        return self._manifest["default_label_set"]

    @property
    def arrays(self) -> list[str]:
        """Names of the arrays :meth:`read` serves, label arrays as ``labels/<set>/<name>``."""
        return sorted(self._array_names)

    @property
    def parts(self) -> list[str]:
        """Part names, in frame order."""
        return list(self._part_names)

    @property
    def skipped(self) -> list[dict]:
        """Frames the conversion left out, with reasons."""
        return list(self._manifest.get("skipped", []))

    @property
    def empty_views(self) -> list[dict]:
        """Frames converted with no LiDAR point in view (``split``, ``frame_id``, ``label_set``, ``empty``: the
        label arrays that hold no point; :mod:`occdata.pipeline.empty_views`)."""
        return list(self._manifest.get("empty_views", []))

    @property
    def chunk_checksums(self) -> bool:
        """Whether the arrays' chunks carry their crc32c (every store written since the chunk checksums; an
        older store's chunks are read unchecked, and ``occdata verify`` checks its files' sha256). Read from
        the first array's ``zarr.json`` of the first part."""
        if not self._part_dirs:
            return True
        reader = self._reader(0, sorted(self._manifest["arrays"])[0])
        array = reader.array if isinstance(reader, FixedReader) else reader.values
        return chunks_checksummed(array.dir)

    def frame_indices(self, split: str | Iterable[str] | None = None) -> np.ndarray:
        """(N,) int64, ascending: the rows of a split name, of a list of splits, or of every frame (None).

        A split name may stand for several (:data:`SPLIT_UNIONS`: ``"trainval"`` is KITTI's train and val, or a
        ``trainval`` split stored as such): the rows of those the store holds. Each split of a list must be
        held.

        Raises
        ------
        StoreError
            A split the store does not hold (a name none of whose splits it holds), naming those it has.
        """
        if split is None:
            return np.arange(self._n, dtype=np.int64)
        have = self._manifest.get("splits", {})
        if isinstance(split, str):
            wanted = [s for s in SPLIT_UNIONS.get(split, (split,)) if s in have]
            unknown = [] if wanted else [split]
        else:
            wanted = list(split)
            unknown = [s for s in wanted if s not in have]
        if unknown:
            raise StoreError(
                f"{self.root}: the store has no split {', '.join(map(repr, unknown))} "
                f"(it has: {', '.join(sorted(have)) or 'none'})"
            )
        return np.flatnonzero(np.isin(self.column("split"), wanted)).astype(np.int64)

    @property
    def cameras(self) -> np.ndarray:
        """(F,) str: the camera of each row. A store without a ``camera`` column (KITTI; Waymo stores converted
        before cameras were selectable) holds FRONT (Waymo) or the left colour camera (KITTI, ``image_2``) only."""
        if "camera" in self.frames.column_names:
            return np.asarray(self.column("camera")).astype(str)
        return np.full(self._n, "FRONT" if self.dataset == "waymo" else "image_2")

    def camera_rows(self, cameras: Sequence[str]) -> np.ndarray:
        """(F,) bool: the rows whose sample is the image of one of ``cameras``.

        Raises StoreError naming the cameras the store holds if one asked for is not among them.
        """
        held = self.cameras
        have = sorted(set(held.tolist()))
        unknown = [c for c in cameras if c not in have]
        if unknown:
            raise StoreError(
                f"{self.root}: no camera {', '.join(map(repr, unknown))} (the store holds {', '.join(have)})"
            )
        return np.isin(held, list(cameras))

    # ------------------------------------------------------------------ tables as numpy

    def column(self, name: str, table: str = "frames") -> np.ndarray:
        """A whole table column as numpy (matrices as (rows, *shape), strings as numpy unicode); cached.

        Raises
        ------
        KeyError
            No such table or column.
        """
        cache = self._columns[table]
        col = cache.get(name)
        if col is None:
            col = cache[name] = numpy_column(self._tables[table], name)
        return col

    def matrix(self, column: str, i: int | None = None, table: str = "frames") -> np.ndarray:
        """A matrix column (stored flattened) with its shape back: (4, 4) for frame i, or (F, 4, 4) for all.

        Examples
        --------
        >>> s.matrix("lidar_to_frame", 3)      # (4, 4) float64  # doctest: +SKIP
        >>> s.matrix("K")                      # (F, 3, 3)       # doctest: +SKIP
        >>> s.matrix("P2", 3, "calibration")   # (3, 4)          # doctest: +SKIP
        """
        col = self.column(column, table)
        if col.ndim < 2 and col.dtype != object:
            raise KeyError(f"column {table}.{column} is not a matrix column (type {col.dtype})")
        return col if i is None else col[self._index(i)]

    def frame(self, i: int) -> dict[str, np.ndarray]:
        """The frames-table row of frame i, as numpy values (scalars, matrices with their shape)."""
        i = self._index(i)
        return {name: self.column(name)[i] for name in self.frames.column_names}

    def calibration_of(self, i: int) -> dict[str, np.ndarray]:
        """The calibration row of frame i, as numpy values."""
        i = self._index(i)
        return {name: self.column(name, "calibration")[i] for name in self.calibration.column_names}

    def objects_of(self, i: int) -> dict[str, np.ndarray]:
        """The objects of frame i: column -> numpy array of its M rows (views; M may be 0)."""
        i = self._index(i)
        a, b = self._object_offsets[i], self._object_offsets[i + 1]
        cols = self._columns["objects"]
        if len(cols) < self.objects.num_columns:
            for name in self.objects.column_names:
                self.column(name, "objects")
        return {name: col[a:b] for name, col in cols.items()}

    # ------------------------------------------------------------------ arrays

    def _index(self, i) -> int:
        j = int(i)
        if not 0 <= j < self._n:
            raise IndexError(f"frame index {i} out of range for a store of {self._n} frames")
        return j

    def _reader(self, part: int, name: str) -> FixedReader | RaggedReader:
        if name not in self._array_names:
            raise KeyError(f"{self.root} has no array {name!r} (arrays: {', '.join(sorted(self._array_names))})")
        if part not in self._parts_present:
            self._check_part_present(part)
        r = open_reader(self._part_dirs[part].joinpath(*name.split("/")))
        self._readers[(part, name)] = r
        return r

    def _check_part_present(self, part: int) -> None:
        """Every file the manifest lists for the part is there at its size (one ``stat`` a file, once a part and
        process): a store copied with a file missing or cut short is refused by name on the part's first read,
        never served as fill values. Contents are checked chunk by chunk on read (crc32c) and file by file by
        :meth:`verify_files`."""
        entry = self._manifest["parts"][part]
        base = self.root / entry["path"]
        for rel, d in entry["files"].items():
            _check_present(base / rel, d.get("bytes"))
        self._parts_present.add(part)

    def read(self, i: int, name: str, crop: bool = True) -> np.ndarray:
        """One frame's array.

        Parameters
        ----------
        i : frame index.
        name : "image", "points", "laser", "image_bytes", "labels/<set>/depth_index", ... (:attr:`arrays`).
        crop : fixed arrays are stored padded to their part's largest frame; crop (default) returns the
            frame's true shape, ``crop=False`` the padded array.

        Returns
        -------
        A new, writable numpy array (fixed: the frame's array; ragged: its rows).
        """
        if os.getpid() != self._pid:  # forked (DataLoader worker): handles of the parent are not ours
            self._readers = {}
            self._pid = os.getpid()
        j = self._index(i)
        part = int(self._frame_part[j])
        r = self._readers.get((part, name))
        try:
            if r is None:
                r = self._reader(part, name)
            return r.read(int(self._frame_local[j]), crop)
        except StoreError as e:
            raise StoreError(
                f"{e} [reading {name!r} of frame {self.frame_id(j)!r} (store row {j}, part "
                f"{self._part_names[part]}); `occdata verify {self.root}` lists every problem]"
            ) from None

    def shape(self, i: int, name: str) -> tuple[int, ...]:
        """The true shape of a frame's array (what :meth:`read` returns), without reading it."""
        if os.getpid() != self._pid:
            self._readers = {}
            self._pid = os.getpid()
        j = self._index(i)
        part = int(self._frame_part[j])
        r = self._readers.get((part, name)) or self._reader(part, name)
        return r.shape(int(self._frame_local[j]))

    def label(self, i: int, name: str, label_set: str | None = None) -> np.ndarray:
        """A label array of frame i, e.g. ``label(i, "voxel_occupancy")``, of the default set unless named."""
        return self.read(i, f"labels/{label_set or self.default_label_set}/{name}")

    # ------------------------------------------------------------------ conveniences for the dataset

    def frame_id(self, i: int) -> str:
        """The source's id of frame i (unique within a split, not across splits: KITTI has two 000000)."""
        return str(self.column("frame_id")[self._index(i)])

    def image_size(self, i: int) -> tuple[int, int]:
        """(H, W) of frame i's image, pixels (the true size; stored arrays may be padded)."""
        j = self._index(i)
        return int(self.column("image_height")[j]), int(self.column("image_width")[j])

    def image(self, i: int) -> np.ndarray:
        """Frame i's image, (H, W, 3) uint8 RGB: the ``image`` array, or ``image_bytes`` decoded.

        Raises
        ------
        KeyError
            The store holds neither array.
        """
        if "image" in self._array_names:
            return self.read(i, "image")
        if "image_bytes" in self._array_names:
            import cv2

            data = self.read(i, "image_bytes")
            bgr = cv2.imdecode(data, cv2.IMREAD_COLOR)
            if bgr is None:
                raise StoreError(f"{self.root}: frame {i}'s image_bytes do not decode as an image")
            return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        raise KeyError(f"{self.root} holds no image (neither 'image' nor 'image_bytes')")

    def lidar_origins(self, i: int, points: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """The sample-frame origins of frame i's LiDARs, and which LiDAR measured each point.

        Parameters
        ----------
        i : frame index.
        points : the frame's ``points`` if read already (only their count is used, checked against ``laser``).

        Returns
        -------
        ``(origin, None)``, origin (3,) float64, when the frame has one LiDAR (KITTI); else ``(origins, laser)``:
        (L, 3) float64 and the (N,) ``laser`` array (each point's row of ``origins``).
        """
        origins = np.asarray(self.matrix("lidar_origins", i), dtype=np.float64).reshape(-1, 3)
        if len(origins) == 1:
            return origins[0].copy(), None
        if "laser" not in self._array_names:
            raise KeyError(f"{self.root}: frame {i} has {len(origins)} LiDARs but the store has no 'laser' array")
        laser = self.read(i, "laser")
        if points is not None and len(points) != len(laser):
            raise ValueError(f"frame {i}: {len(points)} points but {len(laser)} laser indices")
        if len(laser) and int(laser.max()) >= len(origins):
            raise StoreError(f"{self.root}: frame {i} names LiDAR {int(laser.max())} of {len(origins)}")
        return origins, laser

    def point_origins(self, i: int, points: np.ndarray | None = None) -> np.ndarray:
        """The sample-frame origin of the LiDAR that measured each point of frame i: (3,) when the frame has one
        LiDAR (KITTI); (N, 3) from the ``laser`` array otherwise (:meth:`lidar_origins`)."""
        origins, laser = self.lidar_origins(i, points)
        return origins if laser is None else origins[laser.astype(np.intp)]

    # ------------------------------------------------------------------ maintenance

    def verify_files(self) -> list[str]:
        """Check the sha256 of every file the manifest names; return the problems (empty: all good)."""
        problems = []
        for part in self._manifest["parts"]:
            base = self.root / part["path"]
            for rel, d in part["files"].items():
                p = base / rel
                if not p.is_file():
                    problems.append(f"{p}: missing")
                elif sha256_file(p) != d["sha256"]:
                    problems.append(f"{p}: sha256 differs from the manifest's")
        for info in self._manifest["tables"].values():
            p = self.root / info["path"]
            if not p.is_file():
                problems.append(f"{p}: missing")
            elif sha256_file(p) != info["sha256"]:
                problems.append(f"{p}: sha256 differs from the manifest's")
        return problems

    # ------------------------------------------------------------------ pickling (spawned workers)

    def __getstate__(self) -> dict:
        return {"root": str(self.root), "manifest": self._manifest}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["root"], manifest=state["manifest"])


def _check_present(path: Path, size: int | None) -> None:
    """Refuse a file the manifest lists that is absent or of another size than the manifest's."""
    try:
        got = path.stat().st_size
    except FileNotFoundError:
        raise StoreError(
            f"{path}: missing; the manifest lists it (the store is incomplete: copied in part, or a file lost)"
        ) from None
    if size is not None and got != size:
        raise StoreError(f"{path}: {got} bytes, the manifest says {size} (cut short or replaced)")
