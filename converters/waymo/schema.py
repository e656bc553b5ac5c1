"""The Waymo protobuf messages live in the core, :mod:`occdata.formats.waymo_protos` (the converters, the
synthesiser and the evaluation share them). This name is kept only for tests/test_machine_settings.py, which
must not change; new code imports :mod:`occdata.formats.waymo_protos`."""

from occdata.formats.waymo_protos import *  # noqa: F403
