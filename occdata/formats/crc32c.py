"""CRC-32C (Castagnoli), the checksum of TFRecord framing and of the store's chunks and shard indexes."""

from __future__ import annotations

import google_crc32c  # its C implementation (zarr's crc32c codec imports it too) takes any buffer, uncopied


def crc32c(data: bytes | bytearray | memoryview) -> int:
    """CRC-32C (Castagnoli) of ``data``, as an unsigned 32-bit int."""
    return int(google_crc32c.value(data))
