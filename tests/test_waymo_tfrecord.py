"""TFRecord framing: CRCs, laziness, bounded reads, errors naming the file and the record."""

from __future__ import annotations

import struct

import pytest

from occdata.errors import InputError
from occdata.formats import tfrecord


def test_crc32c_known_vector():
    # The CRC-32C check value (RFC 3720, iSCSI): crc32c(b"123456789") == 0xE3069283.
    assert tfrecord.crc32c(b"123456789") == 0xE3069283
    c = 0xE3069283
    assert tfrecord.masked_crc32c(b"123456789") == (((c >> 15) | (c << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def test_round_trip_and_spans(tmp_path):
    records = [b"", b"a", b"hello world" * 100, bytes(range(256))]
    path = tmp_path / "x.tfrecord"
    assert tfrecord.write_tfrecord(path, iter(records)) == 4
    assert list(tfrecord.iter_records(path)) == records
    spans = tfrecord.scan_records(path)
    assert [s.number for s in spans] == [1, 2, 3, 4]
    assert [s.length for s in spans] == [len(r) for r in records]
    assert spans[-1].end == path.stat().st_size
    assert tfrecord.read_record(path, spans[2]) == records[2]
    assert not (tmp_path / "x.tfrecord.tmp").exists()


def test_real_file_framing_is_reproduced_byte_for_byte(shared_data, tmp_path):
    src = shared_data / "waymo" / "v1" / "mmdet3d_val.tfrecord"
    out = tmp_path / "copy.tfrecord"
    tfrecord.write_tfrecord(out, tfrecord.iter_records(src))
    assert out.read_bytes() == src.read_bytes()


def test_reader_is_lazy(tmp_path):
    path = tmp_path / "x.tfrecord"
    tfrecord.write_tfrecord(path, [b"first", b"second"])
    data = bytearray(path.read_bytes())
    data[-5] ^= 0xFF  # corrupt the second record's data
    path.write_bytes(bytes(data))
    it = tfrecord.iter_records(path)
    assert next(it) == b"first"  # the first record is delivered before the second is even read
    with pytest.raises(InputError) as e:
        next(it)
    assert e.value.line == 2 and str(path) in str(e.value) and "CRC" in str(e.value)


@pytest.mark.parametrize("cut", [3, 12, 20, -2])
def test_truncated_record(tmp_path, cut):
    path = tmp_path / "t.tfrecord"
    tfrecord.write_tfrecord(path, [b"x" * 10, b"y" * 30])
    first = 12 + 10 + 4
    data = path.read_bytes()
    end = first + cut if cut > 0 else len(data) + cut
    path.write_bytes(data[:end])
    with pytest.raises(InputError) as e:
        list(tfrecord.iter_records(path))
    assert e.value.line == 2 and "truncated" in str(e.value) and e.value.path == str(path)
    with pytest.raises(InputError):  # the index refuses it too, from the header alone
        tfrecord.scan_records(path)


def test_length_crc_mismatch(tmp_path):
    path = tmp_path / "c.tfrecord"
    tfrecord.write_tfrecord(path, [b"abc"])
    data = bytearray(path.read_bytes())
    data[8] ^= 0x01  # the length's CRC
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match="length field") as e:
        list(tfrecord.iter_records(path))
    assert e.value.line == 1


def test_absurd_length_refused_without_allocating(tmp_path):
    # A CRC-valid header declaring 2**62 bytes: must be refused from the file size, not by trying to read it.
    length = struct.pack("<Q", 2**62)
    header = length + struct.pack("<I", tfrecord.masked_crc32c(length))
    path = tmp_path / "huge.tfrecord"
    path.write_bytes(header + b"tiny")
    with pytest.raises(InputError, match="declares") as e:
        list(tfrecord.iter_records(path))
    assert e.value.line == 1


def test_data_crc_can_be_skipped(tmp_path):
    path = tmp_path / "s.tfrecord"
    tfrecord.write_tfrecord(path, [b"payload"])
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))
    assert list(tfrecord.iter_records(path, verify=False)) == [b"payload"]
