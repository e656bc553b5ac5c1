"""TFRecord framing lives in the core, :mod:`occdata.formats.tfrecord` (the converter reads it, the synthesiser
writes it). This name is kept only for tests/test_machine_settings.py, which must not change; new code imports
:mod:`occdata.formats.tfrecord`."""

from occdata.formats.tfrecord import iter_records_with_spans

__all__ = ["iter_records_with_spans"]
