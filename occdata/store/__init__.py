"""The store: one folder per converted dataset, written in atomically published parts, read by the rest.

Parquet tables (frames, calibration, objects), zarr v3 sharded arrays (one frame per chunk, one file per array
per part), label sets cached by configuration, a manifest replaced atomically on each commit, a writer lock.
The layout, every column and array, the codecs and the version policy: schemas/README.md.

Reading: :class:`Store` (read-only). Writing: parts built anywhere with :class:`PartBuilder`, published and
committed by the one :class:`StoreWriter`. Making a store from a dataset, or a label set from a store, is the
conversion loop's (:mod:`occdata.pipeline`).

>>> from occdata.store import StoreWriter, Store, SCHEMA_VERSION, ArraySpec  # doctest: +SKIP
"""

from occdata.store.manifest import SCHEMA_VERSION, read_manifest
from occdata.store.parts import FrameRecord, PartBuilder, StagedPart
from occdata.store.reader import Store
from occdata.store.schema import SCHEMA
from occdata.store.specs import DEFAULT_SPECS, UNCOMPRESSED, ArraySpec
from occdata.store.writer import StoreWriter

__all__ = [
    "DEFAULT_SPECS",
    "SCHEMA",
    "SCHEMA_VERSION",
    "ArraySpec",
    "FrameRecord",
    "PartBuilder",
    "StagedPart",
    "Store",
    "StoreWriter",
    "UNCOMPRESSED",
    "read_manifest",
]
