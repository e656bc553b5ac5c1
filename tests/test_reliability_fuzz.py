"""Fuzzing the readers of source files with mutations of real files.

Readers: KITTI ``read_calib``, ``read_labels``, ``read_velodyne``, ``read_image`` (and ``read_image_size``)
on the shipped real KITTI sample; the TFRecord reader (``iter_records`` with and without data CRCs,
``scan_records`` + ``read_record``) on the real Waymo v1 files of ../shared/data.

Mutations: byte flips, byte sets, truncations, insertions of random junk, deletions, duplicated slices;
for text, token and line edits with hostile numbers (nan, inf, 1e999, 5000 digits, hex, underscores...);
for PNG, chunk lengths set huge, chunks dropped or repeated, and edits of IHDR / IDAT / any chunk with the
CRCs recomputed so that the decoder (not only the CRC check) meets them; for TFRecord, record lengths set
huge or wrong with a valid length CRC, and data edits with a valid data CRC.

Property, per input: it is parsed into a well-formed value, or refused with an ``OccDataError`` (the
project's ``InputError``) naming the file; never another exception, never a hang (``signal`` timer of
:data:`TIME_LIMIT` s per input, and a faulthandler watchdog that kills the run on a hang inside C code),
never an allocation beyond :data:`MEMORY_HEADROOM` over the process's current address space (the reader runs
under ``RLIMIT_AS``: an allocation that would need more fails, as a non-OccDataError, and so fails the test).

Once-known bugs, now fixed and pinned by the tests at the end as well as fuzzed: ``read_image`` raised
``cv2.error`` on an empty file, and on an image whose header declares more pixels than OpenCV's limit (2^30),
or asked for memory in proportion to a declared size (2.7 GB for a 150-byte PNG); it now refuses an empty
file and a declared size over its limit (``MAX_IMAGE_PIXELS``) before decoding. The IHDR edits draw sizes up
to 2^31 - 1 a side.

The number of inputs fuzzed is printed by the last test (``pytest -s``).
"""

from __future__ import annotations

import atexit
import collections
import contextlib
import faulthandler
import resource
import shutil
import signal
import struct
import tempfile
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from occdata.classes import KITTI_CLASSES
from occdata.errors import OccDataError
from occdata.formats import tfrecord
from occdata.formats.kitti_files import read_calib, read_image, read_image_size, read_labels, read_velodyne

TIME_LIMIT = 5.0
"""Seconds one input may take (a real KITTI PNG decodes in ~15 ms)."""
WATCHDOG = 120.0
"""Seconds after which a reader stuck in C code kills the test run (with a traceback)."""
MEMORY_HEADROOM = 512 << 20
"""Bytes of address space a reader may add while reading one input (files here are <= 2.2 MB)."""

COUNTS: collections.Counter = collections.Counter()  # reader -> inputs fuzzed
REFUSED: collections.Counter = collections.Counter()  # reader -> inputs refused with an OccDataError

FUZZ = settings(
    # the same inputs on every run (drawn from each test's name): a fuzz run that passed stays passing, and
    # test_fuzz_counts' "both parsed and refused" cannot fail by the luck of the draw (it did: 0 of 100
    # mutated calib files parsed once in a random run)
    derandomize=True,
    deadline=None,  # the time limit is the signal timer: hypothesis' deadline would re-run slow examples
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.function_scoped_fixture],
    print_blob=True,
)

REDUCED = 4
"""The default run fuzzes a quarter of the examples of the exhaustive tier (``pytest -m slow``)."""


def fuzz_tiers(body, examples: int):
    """``body(..., data)`` as two tests: ``examples // REDUCED`` inputs in the default run, ``examples`` in the
    exhaustive tier."""
    reduced = settings(FUZZ, max_examples=examples // REDUCED)(given(data=st.data())(body))
    full = pytest.mark.slow(settings(FUZZ, max_examples=examples)(given(data=st.data())(body)))
    return reduced, full


_TMP = Path(tempfile.mkdtemp(prefix="occdata-fuzz-"))
atexit.register(shutil.rmtree, _TMP, ignore_errors=True)


# ----------------------------------------------------------------------------------------------------------
# guards


class Hang(Exception):
    """A reader took longer than TIME_LIMIT on one input."""


def _vm_size() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmSize:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError("no VmSize in /proc/self/status")


@contextlib.contextmanager
def guarded():
    """Time limit (SIGALRM timer + watchdog) and address-space limit for one call of a reader."""

    def on_alarm(signum, frame):
        raise Hang(f"a reader took more than {TIME_LIMIT} s on one input")

    old_handler = signal.signal(signal.SIGALRM, on_alarm)
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    limit = _vm_size() + MEMORY_HEADROOM
    for bound in (soft, hard):  # never loosen a limit the environment set
        if bound != resource.RLIM_INFINITY:
            limit = min(limit, bound)
    faulthandler.dump_traceback_later(WATCHDOG, exit=True)
    signal.setitimer(signal.ITIMER_REAL, TIME_LIMIT)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
        signal.setitimer(signal.ITIMER_REAL, 0)
        faulthandler.cancel_dump_traceback_later()
        signal.signal(signal.SIGALRM, old_handler)


def _fuzz_one(name: str, reader, data: bytes, check, suffix: str = ".bin"):
    """Write ``data`` to a file, read it with ``reader`` under the guards; check the value or the refusal."""
    path = _TMP / f"{name}{suffix}"
    path.write_bytes(data)
    COUNTS[name] += 1
    try:
        with guarded():
            value = reader(path)
    except OccDataError as e:
        REFUSED[name] += 1
        assert str(path) in str(e), f"the refusal does not name the file: {e}"
        return None
    check(value, data)
    return value


# ----------------------------------------------------------------------------------------------------------
# mutations


def _blob(fn):
    """Make a composite strategy's bytes a Blob (short repr in hypothesis' reports)."""

    def wrapped(draw, *args, **kwargs):
        return Blob(fn(draw, *args, **kwargs))

    wrapped.__name__ = fn.__name__
    wrapped.__doc__ = fn.__doc__
    return wrapped


@st.composite
def positions(draw, size: int, hot: tuple[int, ...] = ()):
    """A byte offset in [0, size): anywhere, or near a structural offset (chunk / record headers)."""
    if size <= 0:
        return 0
    if hot and draw(st.booleans()):
        base = draw(st.sampled_from(hot))
        return min(max(base + draw(st.integers(-4, 16)), 0), size - 1)
    return draw(st.integers(0, size - 1))


@st.composite
@_blob
def byte_mutations(draw, data: bytes, hot: tuple[int, ...] = (), max_ops: int = 4) -> bytes:
    """1..max_ops generic edits of ``data``."""
    b = bytearray(data)
    for _ in range(draw(st.integers(1, max_ops))):
        op = draw(st.sampled_from(["flip", "set", "truncate", "insert", "delete", "junk", "duplicate"]))
        i = draw(positions(len(b), hot))
        if op == "flip" and b:
            b[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "set" and b:
            b[i] = draw(st.sampled_from([0x00, 0xFF, 0x7F, 0x80, 0x20, 0x0A, 0x0D, 0x3A, 0x2D, 0x2E, 0x65]))
        elif op == "truncate":
            del b[i:]
        elif op == "insert":
            b[i:i] = draw(st.binary(min_size=1, max_size=64))
        elif op == "delete":
            del b[i : i + draw(st.integers(1, 64))]
        elif op == "junk":
            return draw(st.binary(max_size=512)) if draw(st.integers(0, 9)) == 0 else bytes(b)
        elif op == "duplicate" and b:
            n = draw(st.integers(1, 256))
            b[i:i] = b[i : i + n]
    return bytes(b)


HOSTILE_TOKENS = [
    "nan", "NaN", "-nan", "inf", "-inf", "Infinity", "1e999", "-1e999", "1e-999", "9" * 5000, "1" * 400 + ".5",
    "0x10", "1_000", "1e", ".", "-", "+", "", "--1", "1.2.3", "1,5", "٣", "0", "-0", "3", "4", "-1", "2.0",
    "2.5", "Car", "DontCare", "car", "P2:", ":", "P2", "R0_rect:", "Tr_velo_to_cam:", "R_rect:", "\t", "\x0b",
    "\x0c", "\x1c",
]  # fmt: skip


@st.composite
@_blob
def text_mutations(draw, data: bytes) -> bytes:
    """Token and line edits of a text file (and, at times, byte edits on top)."""
    lines = data.decode("ascii").split("\n")
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["token", "drop_token", "add_token", "drop_line", "dup_line", "swap", "key"]))
        k = draw(st.integers(0, max(len(lines) - 1, 0)))
        if not lines:
            lines = [""]
        tokens = lines[k].split(" ")
        j = draw(st.integers(0, max(len(tokens) - 1, 0)))
        if op == "token":
            tokens[j] = draw(st.sampled_from(HOSTILE_TOKENS))
        elif op == "drop_token" and tokens:
            del tokens[j]
        elif op == "add_token":
            tokens.insert(j, draw(st.sampled_from(HOSTILE_TOKENS)))
        elif op == "drop_line":
            del lines[k]
            continue
        elif op == "dup_line":
            lines.insert(k, lines[k])
            continue
        elif op == "swap":
            k2 = draw(st.integers(0, len(lines) - 1))
            lines[k], lines[k2] = lines[k2], lines[k]
            continue
        elif op == "key" and tokens:
            tokens[0] = draw(st.sampled_from(["P0:", "P1:", "P2:", "P3:", "R0_rect:", "Tr_velo_to_cam:", "X:", "P2"]))
        lines[k] = " ".join(tokens)
    out = "\n".join(lines).encode("utf-8")
    if draw(st.integers(0, 3)) == 0:
        out = draw(byte_mutations(out, max_ops=2))
    return out


# PNG --------------------------------------------------------------------------------------------------


def _chunks(data: bytes) -> list[tuple[int, bytes, int]]:
    """(offset, type, length) of each chunk of a well-formed PNG."""
    out, pos = [], 8
    while pos + 8 <= len(data):
        length, ctype = struct.unpack(">I4s", data[pos : pos + 8])
        out.append((pos, ctype, length))
        pos += 12 + length
        if ctype == b"IEND":
            break
    return out


def _chunk(ctype: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + ctype + payload + struct.pack(">I", zlib.crc32(ctype + payload))


def _fix_crcs(data: bytes) -> bytes:
    """Recompute the CRC of every chunk that fits in the file (the rest is left as it is)."""
    b = bytearray(data)
    pos = 8
    while pos + 12 <= len(b):
        length = struct.unpack(">I", b[pos : pos + 4])[0]
        end = pos + 12 + length
        if end > len(b):
            break
        b[end - 4 : end] = struct.pack(">I", zlib.crc32(bytes(b[pos + 4 : end - 4])))
        if bytes(b[pos + 4 : pos + 8]) == b"IEND":
            break
        pos = end
    return bytes(b)


@st.composite
@_blob
def png_mutations(draw, data: bytes) -> bytes:
    chunks = _chunks(data)
    hot = tuple(o for off, _t, n in chunks for o in (off, off + 4, off + 8, off + 8 + n))
    op = draw(st.sampled_from(["bytes", "bytes+crc", "ihdr", "idat", "chunk_length", "drop", "repeat"]))
    if op == "bytes":
        return draw(byte_mutations(data, hot))
    if op == "bytes+crc":
        return _fix_crcs(draw(byte_mutations(data, hot, max_ops=3)))
    if op == "ihdr":
        off = chunks[0][0]
        w, h = struct.unpack(">II", data[off + 8 : off + 16])
        fields = list(data[off + 16 : off + 21])  # bit depth, colour type, compression, filter, interlace
        for _ in range(draw(st.integers(1, 3))):
            what = draw(st.sampled_from(["w", "h", "field"]))
            huge = st.sampled_from([1 << 13, 1 << 16, 1 << 24, 2**31 - 1])
            if what == "w":
                w = draw(st.one_of(st.integers(0, 4 * w), st.sampled_from([0, 1, w - 1, w + 1, 2 * w]), huge))
            elif what == "h":
                h = draw(st.one_of(st.integers(0, 4 * h), st.sampled_from([0, 1, h - 1, h + 1, 2 * h]), huge))
            else:
                fields[draw(st.integers(0, 4))] = draw(st.sampled_from([0, 1, 2, 3, 4, 6, 8, 16, 255]))
        w, h = max(w, 0), max(h, 0)
        ihdr = _chunk(b"IHDR", struct.pack(">II", w, h) + bytes(fields))
        return data[:off] + ihdr + data[off + 25 :]
    if op == "idat":
        idats = [c for c in chunks if c[1] == b"IDAT"]
        off, _t, n = draw(st.sampled_from(idats))
        payload = draw(byte_mutations(data[off + 8 : off + 8 + n], max_ops=3))
        return data[:off] + _chunk(b"IDAT", payload) + data[off + 12 + n :]
    if op == "chunk_length":
        off, _t, n = draw(st.sampled_from(chunks))
        length = draw(st.sampled_from([n + 1, n - 1 if n else 1, 2**31 - 1, 2**31, 2**32 - 1, 0]))
        return data[:off] + struct.pack(">I", length) + data[off + 4 :]
    k = draw(st.integers(0, len(chunks) - 1))
    off, _t, n = chunks[k]
    if op == "drop":
        return data[:off] + data[off + 12 + n :]
    return data[: off + 12 + n] + data[off : off + 12 + n] + data[off + 12 + n :]  # repeat


# TFRecord ---------------------------------------------------------------------------------------------


def _header(length: int) -> bytes:
    b = struct.pack("<Q", length)
    return b + struct.pack("<I", tfrecord.masked_crc32c(b))


@st.composite
@_blob
def tfrecord_mutations(draw, data: bytes) -> bytes:
    spans = _spans(data)
    hot = tuple(o for off, n in spans for o in (off, off + 8, off + 12, off + 12 + n))
    op = draw(st.sampled_from(["bytes", "length", "length_huge", "data+crc", "cut_at_record"]))
    if op == "bytes":
        return draw(byte_mutations(data, hot))
    off, n = draw(st.sampled_from(spans))
    if op in ("length", "length_huge"):
        if op == "length":
            length = draw(st.one_of(st.integers(0, n + 64), st.sampled_from([n - 1, n + 1, n + 4, 0])))
        else:
            length = draw(st.one_of(st.integers(len(data), 2**64 - 1), st.sampled_from([2**63, 2**64 - 1, 2**32])))
        return data[:off] + _header(max(length, 0)) + data[off + 12 :]
    if op == "data+crc":
        payload = draw(byte_mutations(data[off + 12 : off + 12 + n], max_ops=2))
        framed = tfrecord.frame_record(payload)
        return data[:off] + framed + data[off + 16 + n :]
    cut = off + draw(st.integers(0, 12 + n + 4))
    return data[:cut]


def _spans(data: bytes) -> list[tuple[int, int]]:
    out, pos = [], 0
    while pos + 12 <= len(data):
        n = struct.unpack("<Q", data[pos : pos + 8])[0]
        out.append((pos, n))
        pos += 16 + n
    return out


# ----------------------------------------------------------------------------------------------------------
# checks of what a reader returns


def _check_calib(c, _data):
    for k in ("P0", "P1", "P2", "P3", "Tr_velo_to_cam"):
        a = getattr(c, k)
        assert a.shape == (3, 4) and a.dtype == np.float64 and np.all(np.isfinite(a))
    assert c.R0_rect.shape == (3, 3) and np.all(np.isfinite(c.R0_rect))


def _check_labels(o, _data):
    m = len(o)
    assert o.bbox.shape == (m, 4) and o.location.shape == (m, 3) and o.dimensions_hwl.shape == (m, 3)
    assert set(o.type.tolist()) <= set(KITTI_CLASSES)
    assert np.all((o.occluded >= -1) & (o.occluded <= 3))
    for f in ("truncated", "alpha", "bbox", "dimensions_hwl", "location", "rotation_y"):
        assert np.all(np.isfinite(getattr(o, f)))


def _check_velodyne(p, data):
    assert p.dtype == np.float32 and p.ndim == 2 and p.shape == (len(data) // 16, 4)


def _check_image(im, _data):
    assert im.dtype == np.uint8 and im.ndim == 3 and im.shape[2] == 3 and im.shape[0] > 0 and im.shape[1] > 0


def _check_size(hw, _data):
    assert isinstance(hw, tuple) and len(hw) == 2 and all(isinstance(v, int) and v > 0 for v in hw)


def _check_records(records, data):
    assert all(isinstance(r, bytes) for r in records)
    assert sum(len(r) + 16 for r in records) <= len(data)


# ----------------------------------------------------------------------------------------------------------
# seeds: real files


class Blob(bytes):
    """bytes with a short repr (hypothesis prints the arguments of strategies and of failing examples)."""

    def __repr__(self) -> str:
        return f"<{len(self)} bytes>"


class Seeds(list):
    """The seed files' bytes, with a short repr."""

    def __init__(self, what: str, items):
        super().__init__(Blob(b) for b in items)
        self.what = what

    def __repr__(self) -> str:
        return f"<{len(self)} {self.what}: {', '.join(str(len(b)) for b in self)} bytes>"


@pytest.fixture(scope="module")
def calib_seeds(kitti_root) -> list[bytes]:
    return Seeds("real KITTI calib files", [p.read_bytes() for p in sorted(kitti_root.glob("*/calib/*.txt"))])


@pytest.fixture(scope="module")
def label_seeds(kitti_root) -> list[bytes]:
    return Seeds("real KITTI label files", [p.read_bytes() for p in sorted(kitti_root.glob("training/label_2/*.txt"))])


@pytest.fixture(scope="module")
def velodyne_seeds(kitti_root) -> list[bytes]:
    full = (kitti_root / "training" / "velodyne" / "000000.bin").read_bytes()
    test = (kitti_root / "testing" / "velodyne" / "000000.bin").read_bytes()
    return Seeds("real KITTI scans (whole, first 257 points, first 256)", [full, full[: 16 * 257], test[:4096]])


@pytest.fixture(scope="module")
def png_seeds(kitti_root) -> list[bytes]:
    """The real PNG, and crops of real images re-encoded (decoded in < 1 ms: more inputs per second)."""
    full = (kitti_root / "training" / "image_2" / "000000.png").read_bytes()
    out = [full]
    for name, (y, x, h, w), level in (("000001", (150, 600, 24, 40), 1), ("000006", (200, 100, 17, 33), 9)):
        im = cv2.imread(str(kitti_root / "training" / "image_2" / f"{name}.png"), cv2.IMREAD_COLOR)
        ok, enc = cv2.imencode(".png", im[y : y + h, x : x + w], [cv2.IMWRITE_PNG_COMPRESSION, level])
        assert ok
        out.append(enc.tobytes())
    return Seeds("PNG: a real KITTI image, two real crops", out)


@pytest.fixture(scope="module")
def tfrecord_seeds(shared_data) -> list[bytes]:
    small = (shared_data / "waymo" / "v1" / "mmdet3d_val.tfrecord").read_bytes()
    big = (shared_data / "waymo" / "v1" / "pvps_data_one_frame.tfrecord").read_bytes()
    return Seeds("real Waymo v1 TFRecords (1 record, 3 records, 1 big record)", [small, small + small + small, big])


# ----------------------------------------------------------------------------------------------------------
# the fuzz tests


def test_seeds_are_read(calib_seeds, label_seeds, velodyne_seeds, png_seeds, tfrecord_seeds):
    """The unmutated real files parse (so the mutations start from valid inputs)."""
    for d in calib_seeds:
        assert _fuzz_one("seed_calib", read_calib, d, _check_calib, ".txt") is not None
    for d in label_seeds:
        assert _fuzz_one("seed_labels", read_labels, d, _check_labels, ".txt") is not None
    for d in velodyne_seeds:
        assert _fuzz_one("seed_velodyne", read_velodyne, d, _check_velodyne) is not None
    for d in png_seeds:
        assert _fuzz_one("seed_image", read_image, d, _check_image, ".png") is not None
    for d in tfrecord_seeds:
        assert _fuzz_one("seed_tfrecord", lambda p: list(tfrecord.iter_records(p)), d, _check_records)


def _fuzz_text_readers(calib_seeds, label_seeds, data):
    """A mutated calib or label file, given to both text readers (a damaged calib file is a malformed label
    file too) and to the velodyne reader."""
    seed = data.draw(st.sampled_from([*calib_seeds, *label_seeds]))
    raw = data.draw(st.one_of(text_mutations(seed), byte_mutations(seed)))
    _fuzz_one("read_calib", read_calib, raw, _check_calib, ".txt")
    _fuzz_one("read_labels", read_labels, raw, _check_labels, ".txt")
    _fuzz_one("read_velodyne", read_velodyne, raw, _check_velodyne)


test_fuzz_text_readers, test_fuzz_text_readers_exhaustive = fuzz_tiers(_fuzz_text_readers, 400)


def _fuzz_read_velodyne(velodyne_seeds, data):
    seed = data.draw(st.sampled_from(velodyne_seeds))
    hot = tuple(range(0, len(seed), 16 * 97))[:64] + (len(seed) - 1,)
    raw = data.draw(byte_mutations(seed, hot))
    _fuzz_one("read_velodyne", read_velodyne, raw, _check_velodyne)


test_fuzz_read_velodyne, test_fuzz_read_velodyne_exhaustive = fuzz_tiers(_fuzz_read_velodyne, 150)


def _fuzz_read_image(png_seeds, data):
    # the full real image one time in six, the small real crops otherwise (decoding dominates the cost)
    k = data.draw(st.sampled_from([0, 1, 1, 2, 2, 1]))
    raw = data.draw(png_mutations(png_seeds[k]))
    _fuzz_one("read_image", read_image, raw, _check_image, ".png")
    _fuzz_one("read_image_size", read_image_size, raw, _check_size, ".png")


test_fuzz_read_image, test_fuzz_read_image_exhaustive = fuzz_tiers(_fuzz_read_image, 300)


def _read_spans(path: Path) -> list[bytes]:
    return [tfrecord.read_record(path, s) for s in tfrecord.scan_records(path)]


def _fuzz_tfrecord(tfrecord_seeds, data):
    seed = data.draw(st.sampled_from([0, 0, 1, 1, 2]))
    raw = data.draw(tfrecord_mutations(tfrecord_seeds[seed]))
    got = _fuzz_one("iter_records", lambda p: list(tfrecord.iter_records(p)), raw, _check_records, ".tfrecord")
    unverified = _fuzz_one(
        "iter_records(verify=False)", lambda p: list(tfrecord.iter_records(p, verify=False)), raw, _check_records
    )
    spans = _fuzz_one("scan_records+read_record", _read_spans, raw, _check_records, ".tfrecord")
    if got is not None:  # what passes the full check is what the other two routes give
        assert unverified == got and spans == got


test_fuzz_tfrecord, test_fuzz_tfrecord_exhaustive = fuzz_tiers(_fuzz_tfrecord, 200)


def test_fuzz_counts():
    """How many inputs were fuzzed (printed with -s); every reader saw both parsed and refused inputs."""
    fuzzed = {k: v for k, v in COUNTS.items() if not k.startswith("seed_")}
    total = sum(fuzzed.values())
    for name, n in sorted(fuzzed.items()):
        print(f"fuzz {name}: {n} inputs, {REFUSED[name]} refused with an OccDataError, {n - REFUSED[name]} parsed")
    print(f"fuzz: {total} malformed inputs in total, none raised another exception, hung or over-allocated")
    if len(fuzzed) < 8:
        pytest.skip("run with the fuzz tests above for the counts")
    # 400 x 3 + 150 + 300 x 2 + 200 x 3 = 2550 inputs in the exhaustive tier when every example runs, a quarter
    # in the default run; -m slow runs only the exhaustive tests, so it counts those alone
    assert total >= 2250 // REDUCED
    for name, n in fuzzed.items():
        assert 0 < REFUSED[name] < n or name.startswith("read_velodyne"), (name, n, REFUSED[name])


# ----------------------------------------------------------------------------------------------------------
# Once known: an empty file; images declaring huge sizes


def test_read_image_refuses_an_empty_file():
    path = _TMP / "empty.png"
    path.write_bytes(b"")
    with pytest.raises(OccDataError, match="empty.png"):
        read_image(path)


def _png(width: int, height: int, raw: bytes = b"\x00" * 100) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(raw)) + _chunk(b"IEND", b"")


def _bmp(width: int, height: int) -> bytes:
    info = struct.pack("<IiiHHIIiiII", 40, width, height, 1, 24, 0, 0, 0, 0, 0, 0)
    return b"BM" + struct.pack("<IHHI", 1000, 0, 0, 54) + info + b"\x00" * 64


def _gif(width: int, height: int) -> bytes:
    screen = struct.pack("<HHBBB", width, height, 0, 0, 0)
    image = b"," + struct.pack("<HHHHB", 0, 0, width, height, 0) + b"\x08\x02\x4c\x01\x00"
    return b"GIF89a" + screen + image + b";"


HUGE_HEADERS = {
    # a few hundred bytes each; every one is a well-formed header of an image OpenCV reads
    "PNG 60000 x 60000 (valid CRCs, 100 data bytes)": _png(60000, 60000),
    "PNG 30000 x 30000 (valid CRCs, 100 data bytes)": _png(30000, 30000),
    "BMP 30000 x 30000": _bmp(30000, 30000),
    "BMP 2147483647 x 1": _bmp(2**31 - 1, 1),
    "PPM 30000 x 30000": b"P6\n30000 30000\n255\n" + b"\x00" * 64,
    "PGM 99999 x 30000": b"P5\n99999 30000\n255\n" + b"\x00" * 64,
    "PFM 2147483648 x 5": b"PF\n2147483648 5\n255\n" + b"\x00" * 64,
    "GIF 65535 x 65535": _gif(65535, 65535),
}


@pytest.mark.parametrize("what", sorted(HUGE_HEADERS))
def test_read_image_refuses_a_huge_declared_size_within_bounded_memory(what):
    COUNTS["huge headers"] += 1
    raw = HUGE_HEADERS[what]
    path = _TMP / "huge.img"
    path.write_bytes(raw)
    try:
        with guarded():
            read_image(path)
    except OccDataError as e:
        assert str(path) in str(e)
        return
    pytest.fail(f"{what}: read as an image")
