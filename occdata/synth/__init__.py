"""Synthetic datasets in the real formats, with the truth they were made from.

- :mod:`occdata.synth.kitti`: KITTI 3D object frames (``occdata synth kitti``).
- :mod:`occdata.synth.waymo`: Waymo frames (v1 TFRecords, v2 Parquet); needs protobuf (the ``waymo`` extra).

Nothing is imported here: ``import occdata.synth`` loads neither submodule (nor the Waymo protobuf schema).
"""
