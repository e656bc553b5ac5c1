"""The store schema (occdata.store.schema): the tables' columns are checked and cast when parts are written, per
dataset; schemas/store.schema.json is in sync with it."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pytest
from store_records import CFG, REPO, record

from occdata.errors import StoreError
from occdata.store import SCHEMA_VERSION, Store, StoreWriter
from occdata.store.schema import schema_json


def test_schema_checks(tmp_path):
    root = tmp_path / "s"
    with StoreWriter(root, "kitti", durable=False) as w:
        r = record(0)
        del r["frame"]["source_image"]
        with pytest.raises(StoreError, match="column 'source_image' .* is missing"):
            w.write_part("a", [r])
        r = record(0)
        r["frame"]["image_height"] = "tall"
        with pytest.raises(StoreError, match="column 'image_height' is string"):
            w.write_part("a", [r])
        r = record(0)
        r["frame"]["image_height"] = 2**40  # does not fit the schema's int32
        with pytest.raises(StoreError, match="image_height"):
            w.write_part("a", [r])
        r = record(0)
        r["frame"]["waymo_only"] = np.float32(1.5)  # extra columns are fine
        r["frame"]["image_width"] = 1242  # a Python int is cast to int32 exactly
        r["frame"]["K"] = r["frame"]["K"].astype(np.float32)  # and a float32 matrix to float64
        w.write_part("a", [r])
        w.commit({"default": CFG}, "default")
    s = Store(root)
    assert s.frames.schema.field("image_width").type == pa.int32()
    assert s.frames.schema.field("K").type == pa.list_(pa.float64(), 9)
    assert s.column("waymo_only")[0] == np.float32(1.5)
    # another dataset: only the common columns are required
    with StoreWriter(tmp_path / "w", "waymo", durable=False) as w:
        r = record(0)
        r["calibration"] = {"camera_name": "FRONT"}
        w.write_part("segment-1", [r])
        w.commit({"default": CFG}, "default")
    assert Store(tmp_path / "w").calibration.column("camera_name").to_pylist() == ["FRONT"]


def test_schema_json_in_sync():
    path = REPO / "schemas" / "store.schema.json"
    assert path.read_text() == schema_json(), "regenerate: python -m occdata.store.schema > schemas/store.schema.json"
    assert json.loads(path.read_text())["schema_version"] == SCHEMA_VERSION
