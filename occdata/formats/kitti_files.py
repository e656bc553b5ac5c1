"""KITTI's files, read and written as the benchmark writes them: calib, label_2 (and result files), velodyne,
image_2, depth_2 and the split lists.

Shared by the converter (``occdata.converters.kitti``), the synthesiser (:mod:`occdata.synth.kitti`), the export
to a KITTI folder (:mod:`occdata.export.kitti_folder`) and the evaluation's prediction reader
(:mod:`occdata.eval.kitti_files`), so that a bad byte or a bad number is refused in the same words wherever it is
met: the file, the 1-based line, the field's name and position, and the value. Each reader reads one file and
nothing else, and turns every malformed input into an :class:`occdata.errors.InputError` that names the file.
Nothing here interprets geometry: :func:`occdata.geometry.kitti_frame` and :func:`occdata.geometry.kitti_to_boxes`
do that (../shared/CONVENTIONS.md).

Formats (KITTI object devkit, ``readme.txt``):

- ``calib/*.txt``: lines ``KEY: v1 v2 ...``; P0..P3 are 3x4 row-major, R0_rect 3x3, Tr_velo_to_cam 3x4, and
  Tr_imu_to_velo 3x4 where given (optional). Other keys (calib_time, ...) are ignored.
- ``label_2/*.txt``: one object per line, 15 whitespace-separated fields
  ``type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y``, plus a 16th ``score`` in result files.
- ``velodyne/*.bin``: little-endian float32 records (x, y, z, reflectance) in the velodyne frame, metres.
- ``image_2/*.png``: 8-bit colour PNG.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from occdata.classes import KITTI_CLASSES
from occdata.errors import InputError
from occdata.geometry.frame import KittiCalibration

LABEL_FIELD_NAMES = (
    "type", "truncated", "occluded", "alpha", "x1", "y1", "x2", "y2", "h", "w", "l", "x", "y", "z",
    "rotation_y", "score",
)  # fmt: skip
"""label_2's 15 field names in file order, and the 16th of result (prediction) files."""


def read_file_bytes(path: Path) -> bytes:
    """The bytes of a file, or InputError naming it (missing, a directory, unreadable)."""
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise InputError(path, "the file does not exist") from None
    except IsADirectoryError:
        raise InputError(path, "is a directory, not a file") from None
    except OSError as e:
        raise InputError(path, f"cannot be read: {e.strerror or e}") from None


def read_text(path: Path) -> str:
    """The content of a KITTI text file (ASCII, as every file of the benchmark is).

    Raises
    ------
    InputError
        The file cannot be read, or holds a non-ASCII byte (named with its line).
    """
    data = read_file_bytes(path)
    try:
        return data.decode("ascii")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise InputError(path, "holds a non-ASCII byte: it is not a KITTI text file", line=line) from None


def read_text_lines(path: Path) -> list[str]:
    """The lines of a KITTI text file (:func:`read_text`)."""
    return read_text(path).split("\n")  # "\n" only: the line numbers of every message count these


def parse_float(s: str) -> float | None:
    """``float(s)``, or None if ``s`` is not a number."""
    try:
        return float(s)
    except ValueError:
        return None


def excerpt(s: str, n: int = 40) -> str:
    """``repr`` of ``s``, cut after ``n`` characters (for messages)."""
    return repr(s if len(s) <= n else s[:n] + "...")


def parse_label_field(fields: list[str], index: int, path: str | Path, line: int) -> float:
    """Field ``index`` (0-based) of a split label_2 line as a finite float.

    Raises
    ------
    InputError
        naming the file, the line, the field's name and 1-based position and its value, e.g.
        ``alpha (field 4) is not a number: 'banana'``.
    """
    text = fields[index]
    v = parse_float(text)
    if v is None:
        raise InputError(path, f"{LABEL_FIELD_NAMES[index]} (field {index + 1}) is not a number: {excerpt(text)}", line)
    if not math.isfinite(v):
        raise InputError(path, f"{LABEL_FIELD_NAMES[index]} (field {index + 1}) is not finite: {excerpt(text)}", line)
    return v


def _parse_int(s: str) -> int | None:
    try:
        return int(s)
    except ValueError:
        pass
    # tolerate "2.0" from writers that print every field as a float, but never a fractional state
    v = parse_float(s)
    if v is not None and math.isfinite(v) and v.is_integer():
        return int(v)
    return None


def _write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    # newline="" so that the file holds "\n" line ends on every platform, as KITTI's do
    with open(path, "w", encoding="ascii", newline="") as f:
        f.write(text)


CALIB_KEYS = ("P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam")
"""The calibration entries read, in the order KITTI writes them."""

OPTIONAL_CALIB_KEYS = ("Tr_imu_to_velo",)
"""Entries read where given (KittiCalibration holds None for a file without them); KITTI writes them last."""

_CALIB_SHAPES = {
    "P0": (3, 4),
    "P1": (3, 4),
    "P2": (3, 4),
    "P3": (3, 4),
    "R0_rect": (3, 3),
    "Tr_velo_to_cam": (3, 4),
    "Tr_imu_to_velo": (3, 4),
}
# Spellings seen in the wild (KITTI raw and some tracking/odometry exports) -> the canonical key.
_CALIB_ALIASES = {"R_rect": "R0_rect", "Tr_velo_cam": "Tr_velo_to_cam"}


# calib


def read_calib(path: str | Path) -> KittiCalibration:
    """Read a KITTI ``calib/*.txt`` file.

    Parameters
    ----------
    path
        The calibration file.

    Returns
    -------
    KittiCalibration
        P0..P3 (3, 4), R0_rect (3, 3), Tr_velo_to_cam (3, 4), float64, exactly the file's numbers, and
        Tr_imu_to_velo (3, 4) likewise, or None when the file has no such line.
        P matrices map the rectified reference camera to pixels; Tr_velo_to_cam maps the velodyne frame to
        the (unrectified) reference camera, Tr_imu_to_velo the IMU to the velodyne frame, metres.

    Raises
    ------
    InputError
        A required key is missing, a key is given twice, an entry (Tr_imu_to_velo included) has the wrong
        number of values, a value is not a finite number, or P2's left 3x3 block is not a pinhole intrinsic
        matrix.
    """
    path = Path(path)
    found: dict[str, tuple[np.ndarray, int]] = {}
    for lineno, raw in enumerate(read_text_lines(path), start=1):
        line = raw.strip()
        if not line:
            continue
        key, sep, rest = line.partition(":")
        if not sep:
            raise InputError(path, f"expected 'KEY: values', got {excerpt(line)}", line=lineno)
        key = _CALIB_ALIASES.get(key.strip(), key.strip())
        if key not in _CALIB_SHAPES:
            continue  # calib_time, ...: not needed here
        if key in found:
            raise InputError(path, f"{key} is given twice (first on line {found[key][1]})", line=lineno)
        shape = _CALIB_SHAPES[key]
        fields = rest.split()
        n = shape[0] * shape[1]
        if len(fields) != n:
            raise InputError(path, f"{key} must have {n} values, found {len(fields)}", line=lineno)
        values = np.empty(n, dtype=np.float64)
        for i, f in enumerate(fields):
            v = parse_float(f)
            if v is None:
                raise InputError(path, f"value {i + 1} of {key} is not a number: {excerpt(f)}", line=lineno)
            if not math.isfinite(v):
                raise InputError(path, f"value {i + 1} of {key} is not finite: {f}", line=lineno)
            values[i] = v
        found[key] = (values.reshape(shape), lineno)
    missing = [k for k in CALIB_KEYS if k not in found]
    if missing:
        raise InputError(path, f"the calibration has no {', '.join(missing)} entry")
    P2, p2_line = found["P2"]
    K = P2[:, :3]
    # kitti_frame() solves K t = P2[:, 3] and the projection divides by depth: check the form here, where the
    # line number can still be given, rather than fail obscurely downstream.
    if not (K[1, 0] == 0 and K[2, 0] == 0 and K[2, 1] == 0 and K[2, 2] == 1 and K[0, 0] > 0 and K[1, 1] > 0):
        raise InputError(
            path,
            "P2[:, :3] is not a pinhole intrinsic matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]], fx, fy > 0",
            line=p2_line,
        )
    optional = {k: found[k][0] for k in OPTIONAL_CALIB_KEYS if k in found}
    return KittiCalibration(**{k: found[k][0] for k in CALIB_KEYS}, **optional)


def write_calib(
    path: str | Path, calib: KittiCalibration, extra: Mapping[str, np.ndarray] | None = None, exact: bool = False
) -> None:
    """Write a calibration in KITTI's exact text format (``KEY: `` then values in ``%.12e``).

    Parameters
    ----------
    path
        Output file; parent folders are created.
    calib
        The calibration; P0..P3 (3, 4), R0_rect (3, 3), Tr_velo_to_cam (3, 4).
    extra
        Further entries written after the six, in order (e.g. ``{"Tr_imu_to_velo": (3, 4) array}``), so that
        a KITTI file can be reproduced byte for byte. Their values are written row-major.
    exact
        Write each value in the shortest form that reads back to the same float64 (``repr``) instead of
        ``%.12e``: for numbers that are not KITTI's 7-digit ones (a Waymo camera's K, a composed transform).

    Notes
    -----
    Like KITTI's own files, the output ends with an empty line. A value written here reads back with
    :func:`read_calib` exactly when it has at most 13 significant digits (KITTI's have 7).
    """
    lines = []
    for key in CALIB_KEYS:
        a = np.asarray(getattr(calib, key), dtype=np.float64)
        if a.shape != _CALIB_SHAPES[key]:
            raise ValueError(f"calib.{key} must have shape {_CALIB_SHAPES[key]}, got {a.shape}")
        lines.append(_calib_line(key, a, exact))
    for key, value in (extra or {}).items():
        if not key or ":" in key or any(c.isspace() for c in key):
            raise ValueError(f"calibration key {key!r} must be a non-empty word without ':'")
        lines.append(_calib_line(key, np.asarray(value, dtype=np.float64), exact))
    _write_text(Path(path), "\n".join(lines) + "\n\n")


def _calib_line(key: str, a: np.ndarray, exact: bool = False) -> str:
    if not np.all(np.isfinite(a)):
        raise ValueError(f"calibration entry {key} has non-finite values")
    return key + ": " + " ".join(repr(float(v)) if exact else f"{v:.12e}" for v in a.reshape(-1))


# --------------------------------------------------------------------------------------------------------
# label_2


@dataclass(frozen=True)
class KittiObjects:
    """The objects of one label_2 (or result) file, one row per line, in file order.

    Attributes
    ----------
    type : (M,) str
        Object class, one of :data:`KITTI_CLASSES`.
    truncated : (M,) float64
        Fraction of the object leaving the image, in [0, 1] (-1 for DontCare).
    occluded : (M,) int64
        0 fully visible, 1 partly occluded, 2 largely occluded, 3 unknown (-1 for DontCare).
    alpha : (M,) float64
        Observation angle, radians, in [-pi, pi] (-10 for DontCare).
    bbox : (M, 4) float64
        2D box (x1, y1, x2, y2) in image_2 pixels.
    dimensions_hwl : (M, 3) float64
        Height, width, length, metres (KITTI's order).
    location : (M, 3) float64
        Bottom centre in the rectified reference camera, metres.
    rotation_y : (M,) float64
        Yaw about the rectified camera's y axis, radians.
    score : (M,) float64
        Detection score of result files; NaN where the line has no 16th field.
    """

    type: np.ndarray
    truncated: np.ndarray
    occluded: np.ndarray
    alpha: np.ndarray
    bbox: np.ndarray
    dimensions_hwl: np.ndarray
    location: np.ndarray
    rotation_y: np.ndarray
    score: np.ndarray

    def __post_init__(self):
        m = len(self.type)
        for name, width in (
            ("truncated", None), ("occluded", None), ("alpha", None), ("bbox", 4), ("dimensions_hwl", 3),
            ("location", 3), ("rotation_y", None), ("score", None),
        ):  # fmt: skip
            a = getattr(self, name)
            want = (m,) if width is None else (m, width)
            if np.shape(a) != want:
                raise ValueError(f"KittiObjects.{name} must have shape {want} for {m} objects, got {np.shape(a)}")

    def __len__(self) -> int:
        return len(self.type)

    @classmethod
    def empty(cls) -> KittiObjects:
        """No objects (what an empty label file holds)."""
        return cls.from_columns([], [], [], [], np.zeros((0, 4)), np.zeros((0, 3)), np.zeros((0, 3)), [], [])

    @classmethod
    def from_columns(
        cls, type, truncated, occluded, alpha, bbox, dimensions_hwl, location, rotation_y, score=None
    ) -> KittiObjects:
        """Build from array-likes, converting each column to its documented dtype (score NaN if None)."""
        t = np.asarray(type, dtype=str) if len(type) else np.zeros(0, dtype="<U1")
        m = len(t)
        return cls(
            type=t,
            truncated=np.asarray(truncated, dtype=np.float64).reshape(m),
            occluded=np.asarray(occluded, dtype=np.int64).reshape(m),
            alpha=np.asarray(alpha, dtype=np.float64).reshape(m),
            bbox=np.asarray(bbox, dtype=np.float64).reshape(m, 4),
            dimensions_hwl=np.asarray(dimensions_hwl, dtype=np.float64).reshape(m, 3),
            location=np.asarray(location, dtype=np.float64).reshape(m, 3),
            rotation_y=np.asarray(rotation_y, dtype=np.float64).reshape(m),
            score=np.full(m, np.nan) if score is None else np.asarray(score, dtype=np.float64).reshape(m),
        )

    def subset(self, index) -> KittiObjects:
        """The rows selected by a boolean mask or an integer index array, as a new KittiObjects."""
        return KittiObjects(**{f: getattr(self, f)[index] for f in self.__dataclass_fields__})


def read_labels(path: str | Path) -> KittiObjects:
    """Read a KITTI ``label_2/*.txt`` file (or a result file, whose lines carry a 16th field, the score).

    Blank lines are skipped; an empty file holds 0 objects.

    Parameters
    ----------
    path
        The label file.

    Returns
    -------
    KittiObjects
        One row per object line, in file order (see its attributes for units and frames).

    Raises
    ------
    InputError
        A line with other than 15 or 16 fields, an unknown class, a field that is not a (finite) number, or
        an occlusion state outside -1..3; the message names the field and the error's ``line`` is 1-based.
    """
    path = Path(path)
    types: list[str] = []
    floats: list[list[float]] = []
    occluded: list[int] = []
    for lineno, raw in enumerate(read_text_lines(path), start=1):
        fields = raw.split()
        if not fields:
            continue
        if len(fields) not in (15, 16):
            raise InputError(
                path, f"a label line has 15 fields (16 with a score), this one has {len(fields)}", line=lineno
            )
        if fields[0] not in KITTI_CLASSES:
            raise InputError(
                path,
                f"unknown object type {excerpt(fields[0])}; known: {', '.join(KITTI_CLASSES)}",
                line=lineno,
            )
        occ = _parse_int(fields[2])
        if occ is None:
            raise InputError(path, f"occluded must be an integer, got {excerpt(fields[2])}", line=lineno)
        if not -1 <= occ <= 3:
            raise InputError(path, f"occluded must be 0, 1, 2, 3 (or -1 for DontCare), got {occ}", line=lineno)
        row = [parse_label_field(fields, i, path, lineno) for i in [1, *range(3, len(fields))]]
        if len(fields) == 15:
            row.append(math.nan)
        types.append(fields[0])
        occluded.append(occ)
        floats.append(row)
    if not types:
        return KittiObjects.empty()
    f = np.asarray(floats, dtype=np.float64)  # columns: truncated, alpha, bbox(4), hwl(3), xyz(3), ry, score
    return KittiObjects.from_columns(
        types, f[:, 0], occluded, f[:, 1], f[:, 2:6], f[:, 6:9], f[:, 9:12], f[:, 12], f[:, 13]
    )


def write_labels(path: str | Path, objects: KittiObjects, digits: int | None = 2) -> None:
    """Write objects in KITTI's label_2 text format.

    Floats have ``digits`` decimals (2, as in KITTI's files; None: the shortest form that reads back to the
    same float64) and ``occluded`` is an integer; a row with a finite score gets it as a 16th field (result
    files). DontCare rows write their integral placeholder values (-1, -10,
    -1000) as integers, as KITTI does, so a KITTI label file is reproduced byte for byte. An empty
    ``objects`` writes an empty file.

    Raises
    ------
    ValueError
        A class outside :data:`KITTI_CLASSES` or a non-finite value (other than a NaN score).
    """
    out = []
    for i in range(len(objects)):
        t = str(objects.type[i])
        if t not in KITTI_CLASSES:
            raise ValueError(f"object {i} has unknown type {t!r}; known: {', '.join(KITTI_CLASSES)}")
        values = [
            float(objects.truncated[i]), float(objects.alpha[i]), *objects.bbox[i].tolist(),
            *objects.dimensions_hwl[i].tolist(), *objects.location[i].tolist(), float(objects.rotation_y[i]),
        ]  # fmt: skip
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"object {i} ({t}) has non-finite values")
        text = [_label_number(v, digits) for v in values]
        if t == "DontCare":
            # every field but the 2D box
            for j in (0, 1, 6, 7, 8, 9, 10, 11, 12):
                if values[j].is_integer():
                    text[j] = str(int(values[j]))
        fields = [t, text[0], str(int(objects.occluded[i])), *text[1:]]
        score = float(objects.score[i])
        if math.isfinite(score):
            fields.append(_label_number(score, digits))
        out.append(" ".join(fields) + "\n")
    _write_text(Path(path), "".join(out))


def _label_number(v: float, digits: int | None) -> str:
    return repr(v) if digits is None else f"{v:.{digits}f}"


# --------------------------------------------------------------------------------------------------------
# velodyne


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


def write_velodyne(path: str | Path, points: np.ndarray) -> None:
    """Write a ``velodyne/*.bin`` scan: (N, 4) x, y, z, intensity as little-endian float32, row after row.

    Raises
    ------
    ValueError
        ``points`` is not (N, 4), or not float32 (a float64 scan would be rounded here, silently).
    """
    a = np.asarray(points)
    if a.ndim != 2 or a.shape[1] != 4 or a.dtype != np.float32:
        raise ValueError(f"a velodyne scan is (N, 4) float32 x, y, z, intensity, got {a.dtype} {a.shape}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(np.ascontiguousarray(a, dtype="<f4").tobytes())


# --------------------------------------------------------------------------------------------------------
# image_2, depth_2

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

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
    import cv2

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


def write_image_png(path: str | Path, rgb: np.ndarray) -> None:
    """Write an ``image_2/*.png``: (H, W, 3) uint8 RGB, losslessly (PNG: zlib level 1, run-length strategy)."""

    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise ValueError(f"an image_2 image is (H, W, 3) uint8 RGB, got {a.dtype} {a.shape}")
    _write_png(Path(path), np.ascontiguousarray(a[:, :, ::-1]))


DEPTH_PNG_SCALE = 256.0
"""KITTI depth maps (``depth_2``, the depth-completion benchmark's format, as CaDDN reads them): uint16 PNG of
depth x 256, 0 where no depth; so at most 65535 / 256 = 255.996 m, in steps of 1/256 m."""


def write_depth_png(path: str | Path, depth: np.ndarray) -> None:
    """Write a ``depth_2/*.png``: (H, W) depth in metres (0: none) as uint16 of round(depth x 256).

    A positive depth that would round to 0 is written 1 (a point stays a point); depths beyond 255.996 m are
    refused, not clipped.
    """
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2 or not np.all(np.isfinite(d)) or (d < 0).any():
        raise ValueError(f"a depth map is (H, W) finite metres >= 0, got {np.asarray(depth).dtype} {d.shape}")
    q = np.rint(d * DEPTH_PNG_SCALE)
    if q.max(initial=0) > 65535:
        raise ValueError(f"depth {d.max():.3f} m exceeds the depth_2 format's {65535 / DEPTH_PNG_SCALE:.3f} m")
    q[(d > 0) & (q == 0)] = 1
    _write_png(Path(path), q.astype(np.uint16))


def _write_png(path: Path, pixels: np.ndarray) -> None:
    import cv2

    # level 1 with the run-length strategy: faster and smaller than OpenCV's default filtering on real KITTI
    # images (benchmarks/README.md, export.py)
    options = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
    ok, png = cv2.imencode(".png", pixels, options)
    if not ok:
        raise ValueError(f"OpenCV could not encode {path} as PNG")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(png.tobytes())


# --------------------------------------------------------------------------------------------------------
# split lists


def write_image_set(path: str | Path, frame_ids: list[str]) -> None:
    """Write an ``ImageSets/*.txt`` split list: one six-digit id a line, no final newline (as KITTI's)."""
    _write_text(Path(path), "\n".join(frame_ids))
