"""The store: one folder per converted dataset, written in atomically published parts, read by the rest.

Parquet tables (frames, calibration, objects), zarr v3 sharded arrays (one frame per chunk, one file per array
per part), label sets cached by configuration, a manifest replaced atomically on each commit, a writer lock.
The layout, every column and array, the codecs and the version policy: schemas/README.md.

>>> from occdata.store import StoreWriter, Store, SCHEMA_VERSION, ArraySpec  # doctest: +SKIP
"""

from occdata.store.labelsets import add_label_set
from occdata.store.manifest import SCHEMA_VERSION, read_manifest
from occdata.store.reader import Store
from occdata.store.schema import SCHEMA
from occdata.store.specs import DEFAULT_SPECS, ArraySpec, Codec
from occdata.store.writer import FrameRecord, StoreWriter

__all__ = [
    "DEFAULT_SPECS",
    "SCHEMA",
    "SCHEMA_VERSION",
    "ArraySpec",
    "Codec",
    "FrameRecord",
    "Store",
    "StoreWriter",
    "add_label_set",
    "read_manifest",
]
