"""nuScenes in its official layout (``ROOT/v1.0-*/*.json``, ``samples/``, ``sweeps/``, ``maps/``).

- :mod:`occdata.converters.nuscenes.scene_splits`: the official scene split lists (``splits/*.txt``) and a
  scene's split by name for a version.

The tables are read by :mod:`occdata.formats.nuscenes_tables`.
"""
