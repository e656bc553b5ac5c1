"""TFRecord framing, read and written without TensorFlow.

A TFRecord file is a sequence of records, each framed as::

    uint64  length               (little-endian)
    uint32  masked_crc32c(length bytes)
    byte    data[length]
    uint32  masked_crc32c(data)

with ``masked_crc32c(b) = ((c >> 15) | (c << 17)) + 0xa282ead8 (mod 2**32)``, ``c`` the CRC-32C (Castagnoli)
of ``b``. Both CRCs are verified. Records are numbered from 1 in every message and in
:class:`occdata.errors.InputError` (its ``line`` attribute), so that "record 1" is the first frame of a file.

Memory is bounded by one record: the reader holds at most the record it is returning, and a length field that
points beyond the end of the file is refused before anything is allocated (a corrupt length would otherwise
ask for up to 16 EiB).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from occdata.errors import InputError
from occdata.formats.crc32c import crc32c

_MASK_DELTA = 0xA282EAD8
_HEADER = struct.Struct("<QI")
_FOOTER = struct.Struct("<I")
HEADER_BYTES = _HEADER.size  # 12
FOOTER_BYTES = _FOOTER.size  # 4


def masked_crc32c(data: bytes | memoryview) -> int:
    """The TFRecord masked CRC-32C of ``data``: rotate right by 15 bits, add 0xa282ead8, mod 2**32."""
    c = crc32c(data)
    return (((c >> 15) | (c << 17)) + _MASK_DELTA) & 0xFFFFFFFF


@dataclass(frozen=True)
class RecordSpan:
    """Where one record sits in its file.

    Attributes
    ----------
    number : int
        1-based record number.
    offset : int
        Byte offset of the record's header (its length field).
    length : int
        Byte length of the record's data.
    """

    number: int
    offset: int
    length: int

    @property
    def data_offset(self) -> int:
        """Byte offset of the first data byte."""
        return self.offset + HEADER_BYTES

    @property
    def end(self) -> int:
        """Byte offset just past the record's footer."""
        return self.offset + HEADER_BYTES + self.length + FOOTER_BYTES


def _read_header(f: BinaryIO, path: Path, number: int, offset: int, file_size: int) -> int | None:
    """Read and verify one header at ``offset``; return the data length, or None at a clean end of file."""
    header = f.read(HEADER_BYTES)
    if not header:
        return None
    if len(header) < HEADER_BYTES:
        raise InputError(
            path,
            f"truncated TFRecord: record header at byte {offset} has {len(header)} of {HEADER_BYTES} bytes",
            line=number,
            unit="record",
        )
    length, length_crc = _HEADER.unpack(header)
    if masked_crc32c(header[:8]) != length_crc:
        raise InputError(
            path, f"CRC mismatch in the length field of the record at byte {offset}", line=number, unit="record"
        )
    remaining = file_size - offset - HEADER_BYTES
    if length + FOOTER_BYTES > remaining:
        # Checked before any allocation: a corrupt (but CRC-valid) length must not trigger a huge read.
        raise InputError(
            path,
            f"truncated TFRecord: the record at byte {offset} declares {length} data bytes but only "
            f"{max(remaining - FOOTER_BYTES, 0)} remain in the file",
            line=number,
            unit="record",
        )
    return length


def iter_records(path: str | os.PathLike, verify: bool = True) -> Iterator[bytes]:
    """Iterate over the records of a TFRecord file, lazily, one record in memory at a time.

    Parameters
    ----------
    path
        The TFRecord file (uncompressed: Waymo ships uncompressed TFRecords).
    verify
        Check the data CRC of every record (the length CRC is always checked, since a wrong length would
        derail the framing of everything after it).

    Yields
    ------
    bytes
        The data of each record, in file order.

    Raises
    ------
    InputError
        On a truncated record or a CRC mismatch, naming the file and the 1-based record number.
    """
    for _span, data in iter_records_with_spans(path, verify=verify):
        yield data


def iter_records_with_spans(path: str | os.PathLike, verify: bool = True) -> Iterator[tuple[RecordSpan, bytes]]:
    """Like :func:`iter_records`, also yielding each record's :class:`RecordSpan` (number, offset, length)."""
    p = Path(path)
    with open(p, "rb") as f:
        file_size = os.fstat(f.fileno()).st_size
        number = 0
        offset = 0
        while True:
            number += 1
            length = _read_header(f, p, number, offset, file_size)
            if length is None:
                return
            data = f.read(length)
            footer = f.read(FOOTER_BYTES)
            if len(data) < length or len(footer) < FOOTER_BYTES:  # file shrank while reading
                raise InputError(
                    p, f"truncated TFRecord: record at byte {offset} ends early", line=number, unit="record"
                )
            if verify and masked_crc32c(data) != _FOOTER.unpack(footer)[0]:
                raise InputError(
                    p, f"CRC mismatch in the data of the record at byte {offset}", line=number, unit="record"
                )
            yield RecordSpan(number, offset, length), data
            offset += HEADER_BYTES + length + FOOTER_BYTES


def scan_records(path: str | os.PathLike) -> list[RecordSpan]:
    """Index a TFRecord file without reading record data: one seek per record.

    Only the length CRCs are verified (data CRCs are checked when a record is read with
    :func:`read_record`). Useful to count frames or to hand records of one file to several workers.

    Returns
    -------
    list of RecordSpan, in file order.
    """
    p = Path(path)
    spans: list[RecordSpan] = []
    with open(p, "rb") as f:
        file_size = os.fstat(f.fileno()).st_size
        offset = 0
        number = 0
        while True:
            number += 1
            length = _read_header(f, p, number, offset, file_size)
            if length is None:
                return spans
            spans.append(RecordSpan(number, offset, length))
            offset += HEADER_BYTES + length + FOOTER_BYTES
            f.seek(offset)


def read_record(path: str | os.PathLike, span: RecordSpan, verify: bool = True) -> bytes:
    """Read the record described by ``span`` (from :func:`scan_records`), verifying its CRCs."""
    p = Path(path)
    with open(p, "rb") as f:
        file_size = os.fstat(f.fileno()).st_size
        f.seek(span.offset)
        length = _read_header(f, p, span.number, span.offset, file_size)
        if length != span.length:
            raise InputError(
                p, f"record at byte {span.offset} changed since it was indexed", line=span.number, unit="record"
            )
        data = f.read(length)
        footer = f.read(FOOTER_BYTES)
        if len(data) < length or len(footer) < FOOTER_BYTES:
            raise InputError(
                p, f"truncated TFRecord: record at byte {span.offset} ends early", line=span.number, unit="record"
            )
        if verify and masked_crc32c(data) != _FOOTER.unpack(footer)[0]:
            raise InputError(
                p, f"CRC mismatch in the data of the record at byte {span.offset}", line=span.number, unit="record"
            )
        return data


def frame_record(data: bytes) -> bytes:
    """Frame one record: header, data and footer, exactly as TensorFlow's TFRecordWriter writes it."""
    length = struct.pack("<Q", len(data))
    return length + struct.pack("<I", masked_crc32c(length)) + data + struct.pack("<I", masked_crc32c(data))


def write_tfrecord(path: str | os.PathLike, records: Iterable[bytes]) -> int:
    """Write ``records`` (an iterable of bytes, consumed lazily) as an uncompressed TFRecord file.

    The file is written to ``path + '.tmp'`` and renamed on success, so a crash never leaves a half file
    under the final name.

    Returns
    -------
    int
        The number of records written.
    """
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    n = 0
    with open(tmp, "wb") as f:
        for data in records:
            f.write(frame_record(bytes(data)))
            n += 1
    os.replace(tmp, p)
    return n
