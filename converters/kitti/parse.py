"""Readers of the KITTI 3D object benchmark's binary files: velodyne, image_2.

Pure functions: each reads one file and nothing else, and turns every malformed input into an
:class:`occdata.errors.InputError` that names the file. The text files (calib, label_2) are read and written by
:mod:`occdata.formats.kitti_files`, which the synthesiser and the evaluation share.

Formats (KITTI object devkit, ``readme.txt``):

- ``velodyne/*.bin``: little-endian float32 records (x, y, z, reflectance) in the velodyne frame, metres.
- ``image_2/*.png``: 8-bit colour PNG.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import cv2
import numpy as np

from occdata.errors import InputError
from occdata.formats.kitti_files import read_file_bytes

__all__ = ["count_nonfinite", "read_image", "read_image_size", "read_velodyne"]

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def read_velodyne(path: str | Path) -> np.ndarray:
    """Read a KITTI ``velodyne/*.bin`` scan.

    Returns
    -------
    (N, 4) float32
        x, y, z (velodyne frame: x forward, y left, z up, metres) and reflectance (0..1). Non-finite values
        are returned as they are (see :func:`count_nonfinite`): whether to drop them is the caller's choice.

    Raises
    ------
    InputError
        The file size is not a multiple of 16 bytes (4 float32 per point).
    """
    path = Path(path)
    data = read_file_bytes(path)
    if len(data) % 16:
        raise InputError(
            path,
            f"holds {len(data)} bytes, not a multiple of 16 (4 float32 per point): truncated or not a scan",
        )
    return np.frombuffer(data, dtype="<f4").astype(np.float32).reshape(-1, 4)


def count_nonfinite(points: np.ndarray) -> int:
    """Number of points (rows) with at least one NaN or infinite value, of an (N, C) array."""
    p = np.asarray(points)
    if p.ndim != 2:
        raise ValueError(f"points must be an (N, C) array, got shape {p.shape}")
    return int(np.count_nonzero(~np.all(np.isfinite(p), axis=1)))


# --------------------------------------------------------------------------------------------------------
# image_2


MAX_IMAGE_PIXELS = 1 << 26
"""Largest image accepted (67 M pixels, 27x a Waymo camera image): a header declaring more is refused before
OpenCV allocates the declared buffer."""


def read_image(path: str | Path) -> np.ndarray:
    """Read an image_2 file as RGB.

    A PNG's chunk structure is checked in full first (signature, every chunk's length and CRC, IHDR first,
    IEND last), because OpenCV decodes a truncated PNG partially, without an error. Other formats OpenCV
    reads (JPEG, ...) are only checked by decoding.

    Returns
    -------
    (H, W, 3) uint8
        RGB (grey images are expanded to 3 channels, 16-bit ones reduced to 8).

    Raises
    ------
    InputError
        The file is truncated, corrupt, or not an image.
    """
    path = Path(path)
    data = read_file_bytes(path)
    if not data:
        raise InputError(path, "is empty (0 bytes): an interrupted copy, or a full disk?")
    if not data.startswith(_PNG_SIGNATURE):
        # KITTI's image_2 is PNG; other formats would reach OpenCV's decoders with sizes no one checked
        raise InputError(path, "is not a PNG file (KITTI's image_2 files are PNG)")
    _check_png(path, data)
    width, height = struct.unpack(">II", data[16:24])
    if width * height > MAX_IMAGE_PIXELS:
        raise InputError(path, f"declares a {width} x {height} image, more than the {MAX_IMAGE_PIXELS} pixels accepted")
    try:
        image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    except cv2.error as e:
        raise InputError(path, f"cannot be decoded as an image: {str(e).strip().splitlines()[-1]}") from None
    if image is None or image.ndim != 3 or image.shape[2] != 3 or image.size == 0:
        raise InputError(path, "cannot be decoded as an image: corrupt, or not an image file")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)  # the same bytes as image[:, :, ::-1], faster (benchmarks/README.md)


def read_image_size(path: str | Path) -> tuple[int, int]:
    """Size ``(H, W)`` of a PNG, read from its IHDR header only (the first 33 bytes), for fast listing.

    Raises
    ------
    InputError
        The file does not start with a PNG signature and a valid IHDR chunk. (A truncated tail is not
        detected here: :func:`read_image` does that.)
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(33)
    except FileNotFoundError:
        raise InputError(path, "the file does not exist") from None
    except OSError as e:
        raise InputError(path, f"cannot be read: {e.strerror or e}") from None
    if not head.startswith(_PNG_SIGNATURE):
        raise InputError(path, "is not a PNG file (no PNG signature)")
    if len(head) < 33:
        raise InputError(path, "is truncated: the PNG header (IHDR) is incomplete")
    length, ctype = struct.unpack(">I4s", head[8:16])
    if ctype != b"IHDR" or length != 13:
        raise InputError(path, "is not a valid PNG: the first chunk is not a 13-byte IHDR")
    if zlib.crc32(head[12:29]) != struct.unpack(">I", head[29:33])[0]:
        raise InputError(path, "is corrupt: the PNG header (IHDR) fails its CRC check")
    width, height = struct.unpack(">II", head[16:24])
    if width == 0 or height == 0:
        raise InputError(path, f"is not a valid PNG: its size is {width}x{height}")
    return int(height), int(width)


def _check_png(path: Path, data: bytes) -> None:
    """Walk the chunks of a PNG; raise InputError unless it is complete and every CRC matches."""
    pos = len(_PNG_SIGNATURE)
    first = True
    view = memoryview(data)  # CRCs over views: no copy of each chunk
    while True:
        if pos + 8 > len(data):
            raise InputError(path, "is a truncated PNG: it ends before its IEND chunk")
        length, ctype = struct.unpack(">I4s", data[pos : pos + 8])
        end = pos + 12 + length
        if end > len(data):
            raise InputError(path, f"is a truncated PNG: its {ctype!r} chunk at byte {pos} is cut short")
        if first and ctype != b"IHDR":
            raise InputError(path, "is not a valid PNG: the first chunk is not IHDR")
        first = False
        crc = struct.unpack(">I", data[end - 4 : end])[0]
        if zlib.crc32(view[pos + 4 : end - 4]) != crc:
            raise InputError(path, f"is a corrupt PNG: its {ctype!r} chunk at byte {pos} fails its CRC check")
        if ctype == b"IEND":
            return
        pos = end
