"""A compiled reader of nuScenes results files in the shape codebases write: the bytes straight to arrays.

``json.loads`` of a val-sized results file (3 M boxes, 1.2 GB) builds some 60 M Python objects, most of a minute.
This module reads the common shape -- a top-level object whose ``results`` maps each sample token to a list of
box objects with the format's keys (``sample_token``, ``translation``, ``size``, ``rotation``, ``velocity``,
``detection_name``, ``detection_score``, ``attribute_name``, optionally ``num_pts``), strings without escapes,
numbers as JSON writes them (NaN and Infinity as Python writes them) -- in a compiled pass over each chunk of
samples. The numbers' text goes to Arrow's parser, which rounds correctly: the same float64 as Python's
``float()`` and so as ``json.loads``.

Anything else returns None, and the caller reads the file with the json module, which gives the same arrays or
names what is wrong: other keys, escapes, duplicate keys, a number of more than 40 characters or an integer of
more than 18 digits, too many boxes in a sample, or text that is not JSON. Checking the values (finite, sizes
> 0, the split's tokens, ``meta``) is the caller's.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

__all__ = ["NUMBER_SLOTS", "ScannedResults", "scan_results"]

NUMBER_SLOTS = {"translation": (0, 3), "size": (3, 6), "rotation": (6, 10), "velocity": (10, 12),
                "detection_score": (12, 13), "num_pts": (13, 14)}  # fmt: skip
"""The numeric fields of a box and their places in the 14 numbers the scanner reads of each, as (start, stop)."""

_FIELDS = ("sample_token", "translation", "size", "rotation", "velocity", "detection_name", "detection_score",
           "attribute_name", "num_pts")  # fmt: skip
_REQUIRED_MASK = sum(1 << _FIELDS.index(k) for k in _FIELDS if k not in ("detection_score", "num_pts"))
_N_SLOTS = 14
_SMALLEST_BOX = (
    b'{"sample_token":"","translation":[0,0,0],"size":[0,0,0],"rotation":[0,0,0,0],"velocity":[0,0],'
    b'"detection_name":"bus","attribute_name":""}'
)
# the fewest bytes a box of the common shape takes (the required fields, the shortest name and values): no file
# holds more than its size // len(_SMALLEST_BOX) + 1 boxes
_MAX_NUMBER_CHARS = 40

_QUOTE, _BACKSLASH, _COMMA, _COLON = 34, 92, 44, 58
_LBRACE, _RBRACE, _LBRACKET, _RBRACKET = 123, 125, 91, 93
_MINUS, _PLUS, _DOT, _ZERO, _NINE = 45, 43, 46, 48, 57
_NAN = np.frombuffer(b"NaN", np.uint8)
_INFINITY = np.frombuffer(b"Infinity", np.uint8)


@dataclass(frozen=True)
class ScannedResults:
    """A results file's content as arrays; N boxes in the file's order, S samples.

    Attributes
    ----------
    members : the top-level members other than ``results``, parsed by the json module (``meta`` among them).
    tokens : (S,) the sample tokens of ``results``, in the file's order.
    counts : (S,) int64, each sample's number of boxes.
    fields : the numeric fields by name (those of :data:`NUMBER_SLOTS`), float64, (N, 3) ``translation`` and
        ``size``, (N, 4) ``rotation``, (N, 2) ``velocity``, (N,) ``detection_score`` and ``num_pts`` (-1 where
        absent).
    label : (N,) int64, the ``detection_name``'s index in the ``names`` given.
    attribute : (N,) int64, the ``attribute_name``'s value in the ``attributes`` given.
    """

    members: dict[str, Any]
    tokens: list[str]
    counts: np.ndarray
    fields: dict[str, np.ndarray]
    label: np.ndarray
    attribute: np.ndarray


def scan_results(
    data: bytes,
    names: dict[str, int],
    attributes: dict[str, int],
    max_boxes_per_sample: int,
    chunk_boxes: int = 1 << 16,
) -> ScannedResults | None:
    """The content of a results file in the common shape (module docstring), or None for any other text.

    Parameters
    ----------
    data : the file's bytes.
    names : detection name -> label (a name not in it: None).
    attributes : attribute name -> value (an attribute not in it: None).
    max_boxes_per_sample : a sample with more boxes gives None (the caller names it).
    chunk_boxes : boxes parsed between two hand-overs to Arrow (memory: ~800 bytes a box).
    """
    buf = np.frombuffer(data, dtype=np.uint8)
    name_table = _table(names)
    attribute_table = _table(attributes)
    i = _ws(buf, 0)
    if _byte(buf, i) != _LBRACE:
        return None
    i = _ws(buf, i + 1)
    members: dict[str, Any] = {}
    results = None
    while True:
        end = _plain_string_end(buf, i)
        if end < 0:
            return None
        try:
            key = data[i + 1 : end - 1].decode()
        except UnicodeDecodeError:
            return None
        if key in members or (key == "results" and results is not None):
            return None
        i = _ws(buf, end)
        if _byte(buf, i) != _COLON:
            return None
        i = _ws(buf, i + 1)
        if key == "results":
            scanned = _scan_results_object(buf, data, i, name_table, attribute_table, max_boxes_per_sample, chunk_boxes)
            if scanned is None:
                return None
            results, i = scanned
        else:
            end = _skip_value(buf, i)
            if end < 0:
                return None
            try:
                members[key] = json.loads(data[i:end])
            except ValueError:  # JSONDecodeError and UnicodeDecodeError
                return None
            i = end
        i = _ws(buf, i)
        if _byte(buf, i) == _RBRACE:
            break
        if _byte(buf, i) != _COMMA:
            return None
        i = _ws(buf, i + 1)
    if results is None or _ws(buf, i + 1) != buf.size:
        return None
    tokens, counts, fields, label, attribute = results
    if len(set(tokens)) != len(tokens):
        return None
    return ScannedResults(members, tokens, counts, fields, label, attribute)


def _table(values: dict[str, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # names as a padded (K, L) uint8 matrix, their lengths and their values, for the compiled matcher
    encoded = [k.encode() for k in values]
    width = max((len(e) for e in encoded), default=0)
    matrix = np.zeros((len(encoded), max(width, 1)), dtype=np.uint8)
    for k, e in enumerate(encoded):
        matrix[k, : len(e)] = np.frombuffer(e, dtype=np.uint8)
    lengths = np.array([len(e) for e in encoded], dtype=np.int64)
    return matrix, lengths, np.array(list(values.values()), dtype=np.int64)


_FIELD_TABLE = _table({k: j for j, k in enumerate(_FIELDS)})


def _scan_results_object(buf, data, i, name_table, attribute_table, max_boxes, chunk_boxes):
    # the results object from i, chunk by chunk: ((tokens, counts, fields, label, attribute), end) or None
    capacity = max(chunk_boxes, max_boxes)
    key_spans = np.zeros((capacity, 2), dtype=np.int64)
    counts = np.zeros(capacity, dtype=np.int64)
    spans = np.zeros((2, _N_SLOTS), dtype=np.int64)  # one box's numbers: start and length in the file
    text = np.zeros(capacity * _N_SLOTS * _MAX_NUMBER_CHARS, dtype=np.uint8)
    offsets = np.zeros(capacity * _N_SLOTS + 1, dtype=np.int32)
    # room for every box the file could hold, filled in place: only the pages written become memory
    most = buf.size // len(_SMALLEST_BOX) + 1
    fields = {k: np.empty((most, b - a) if b - a > 1 else most) for k, (a, b) in NUMBER_SLOTS.items()}
    label = np.empty(most, dtype=np.int64)
    attribute = np.empty(most, dtype=np.int64)
    tokens: list[str] = []
    sample_counts: list[np.ndarray] = []
    done = 0
    first = True
    while True:
        status, i, n_samples, n_boxes = _results_chunk(
            buf, i, first, max_boxes, key_spans, counts, spans, text, offsets, label, attribute, done,
            _FIELD_TABLE, name_table, attribute_table,
        )  # fmt: skip
        if status < 0:
            return None
        try:
            tokens += [data[s:e].decode() for s, e in key_spans[:n_samples].tolist()]
        except UnicodeDecodeError:
            return None
        sample_counts.append(counts[:n_samples].copy())
        n_text = offsets[n_boxes * _N_SLOTS]
        strings = pa.StringArray.from_buffers(
            n_boxes * _N_SLOTS, pa.py_buffer(offsets[: n_boxes * _N_SLOTS + 1]), pa.py_buffer(text[:n_text])
        )
        numbers = pc.cast(strings, pa.float64()).to_numpy(zero_copy_only=False).reshape(n_boxes, _N_SLOTS)
        for k, (a, b) in NUMBER_SLOTS.items():
            fields[k][done : done + n_boxes] = numbers[:, a:b] if b - a > 1 else numbers[:, a]
        done += n_boxes
        if status == 0:
            break
        first = False
    fields = {k: v[:done] for k, v in fields.items()}
    return (tokens, np.concatenate(sample_counts), fields, label[:done], attribute[:done]), i


@numba.njit(cache=True, nogil=True)
def _byte(buf, i):
    # the byte at i, -1 past the end (numba does not check bounds)
    return np.int64(buf[i]) if i < buf.size else -1


@numba.njit(cache=True, nogil=True)
def _ws(buf, i):
    # the first index from i that is not JSON whitespace (space, tab, LF, CR)
    while i < buf.size and (buf[i] == 32 or buf[i] == 10 or buf[i] == 13 or buf[i] == 9):
        i += 1
    return i


@numba.njit(cache=True, nogil=True)
def _plain_string_end(buf, i):
    # i at '"': the index after the closing quote of a string without escapes or control characters; else -1
    if _byte(buf, i) != _QUOTE:
        return -1
    i += 1
    while i < buf.size:
        c = buf[i]
        if c == _QUOTE:
            return i + 1
        if c == _BACKSLASH or c < 32:
            return -1
        i += 1
    return -1


@numba.njit(cache=True, nogil=True)
def _skip_value(buf, i):
    # the end of the value at i by its brackets and strings alone (the caller parses it); -1 if unmatched
    depth = 0
    while i < buf.size:
        c = buf[i]
        if c == _QUOTE:
            i += 1
            while i < buf.size and buf[i] != _QUOTE:
                i += 2 if buf[i] == _BACKSLASH else 1
            if i >= buf.size:
                return -1
        elif c == _LBRACE or c == _LBRACKET:
            depth += 1
        elif c == _RBRACE or c == _RBRACKET:
            if depth == 0:
                return i
            depth -= 1
            if depth == 0:
                return i + 1
        elif c == _COMMA and depth == 0:
            return i
        i += 1
    return i if depth == 0 else -1


@numba.njit(cache=True, nogil=True)
def _matches(buf, i, word):
    if i + word.size > buf.size:
        return False
    for k in range(word.size):
        if buf[i + k] != word[k]:
            return False
    return True


@numba.njit(cache=True, nogil=True)
def _digits_end(buf, i):
    while i < buf.size and _ZERO <= buf[i] <= _NINE:
        i += 1
    return i


@numba.njit(cache=True, nogil=True)
def _number_end(buf, i):
    # the end of the JSON number at i (or NaN, Infinity, -Infinity, which Python's json reads); -1 if none, longer
    # than 40 characters, or an integer of more than 18 digits (beyond int64, which the json path handles)
    start = i
    c = _byte(buf, i)
    if c == _MINUS:
        i += 1
        c = _byte(buf, i)
    if _ZERO < c <= _NINE:  # the common case first
        i = _digits_end(buf, i + 1)
    elif c == _ZERO:
        i += 1
    elif _matches(buf, i, _INFINITY):
        return i + _INFINITY.size
    elif i == start and _matches(buf, i, _NAN):
        return i + _NAN.size
    else:
        return -1
    integer_digits = i - start - (1 if buf[start] == _MINUS else 0)
    whole = True
    if _byte(buf, i) == _DOT:
        end = _digits_end(buf, i + 1)
        if end == i + 1:
            return -1
        i, whole = end, False
    c = _byte(buf, i)
    if c == 101 or c == 69:  # e, E
        i += 1
        if _byte(buf, i) == _PLUS or _byte(buf, i) == _MINUS:
            i += 1
        end = _digits_end(buf, i)
        if end == i:
            return -1
        i, whole = end, False
    if i - start > _MAX_NUMBER_CHARS or (whole and integer_digits > 18):
        return -1
    return i


@numba.njit(cache=True, nogil=True)
def _match_name(buf, start, end, table):
    # the value of the table's name equal to buf[start:end], -9 if none
    matrix, lengths, values = table
    n = end - start
    for k in range(lengths.size):
        if lengths[k] != n:
            continue
        same = True
        for j in range(n):
            if buf[start + j] != matrix[k, j]:
                same = False
                break
        if same:
            return values[k]
    return -9


@numba.njit(cache=True, nogil=True)
def _string_value(buf, i, table):
    # (end, value of the table) of the plain string at i; end -1 if not a plain string or not in the table
    end = _plain_string_end(buf, i)
    if end < 0:
        return -1, 0
    value = _match_name(buf, i + 1, end - 1, table)
    return (end, value) if value != -9 else (-1, 0)


@numba.njit(cache=True, nogil=True)
def _box(
    buf, i, key_start, key_end, b, out, spans, text, offsets, label, attribute, field_table, name_table,
    attribute_table,
):  # fmt: skip
    # the box object at i: its numbers' text after box b - 1's of the chunk, its names at row out; the index after
    # it, or -1 if not of the common shape
    if _byte(buf, i) != _LBRACE:
        return -1
    i = _ws(buf, i + 1)
    spans[1, 12], spans[1, 13] = 0, 0  # absent: -1
    seen = 0
    while True:
        end = _plain_string_end(buf, i)
        if end < 0:
            return -1
        f = _match_name(buf, i + 1, end - 1, field_table)
        if f < 0 or seen & (1 << f):
            return -1
        seen |= 1 << f
        i = _ws(buf, end)
        if _byte(buf, i) != _COLON:
            return -1
        i = _ws(buf, i + 1)
        if f == 0:  # sample_token: the key the box is listed under
            end = _plain_string_end(buf, i)
            if end - i - 2 != key_end - key_start:
                return -1
            for j in range(key_end - key_start):
                if buf[i + 1 + j] != buf[key_start + j]:
                    return -1
            i = end
        elif f <= 4:  # translation, size, rotation, velocity
            first = (0, 0, 3, 6, 10)[f]
            n = (0, 3, 3, 4, 2)[f]
            if _byte(buf, i) != _LBRACKET:
                return -1
            i = _ws(buf, i + 1)
            for k in range(n):
                if k > 0:
                    if _byte(buf, i) != _COMMA:
                        return -1
                    i = _ws(buf, i + 1)
                end = _number_end(buf, i)
                if end < 0:
                    return -1
                spans[0, first + k], spans[1, first + k] = i, end - i
                i = _ws(buf, end)
            if _byte(buf, i) != _RBRACKET:
                return -1
            i += 1
        elif f == 5 or f == 7:  # detection_name, attribute_name
            end, value = _string_value(buf, i, name_table if f == 5 else attribute_table)
            if end < 0:
                return -1
            if f == 5:
                label[out] = value
            else:
                attribute[out] = value
            i = end
        else:  # detection_score, num_pts
            end = _number_end(buf, i)
            if end < 0:
                return -1
            slot = 12 if f == 6 else 13
            spans[0, slot], spans[1, slot] = i, end - i
            i = end
        i = _ws(buf, i)
        if _byte(buf, i) == _RBRACE:
            break
        if _byte(buf, i) != _COMMA:
            return -1
        i = _ws(buf, i + 1)
    if seen & _REQUIRED_MASK != _REQUIRED_MASK:
        return -1
    _emit_numbers(buf, spans, b, text, offsets)  # while the box's bytes are in cache
    return i + 1


@numba.njit(cache=True, nogil=True)
def _results_chunk(
    buf, i, first, max_boxes, key_spans, counts, spans, text, offsets, label, attribute, done,
    field_table, name_table, attribute_table,
):  # fmt: skip
    # Samples of the results object from i (at its '{' if first, else at the ',' or '}' after a sample) until the
    # outputs could not hold another sample. (status, i, samples, boxes): status 0 at the object's end (i after
    # it), 1 when full (i at the ',' before the next sample), -1 if not of the common shape.
    capacity = counts.size
    n_samples = 0
    n_boxes = 0
    i = _ws(buf, i)
    if first:
        if _byte(buf, i) != _LBRACE:
            return -1, i, 0, 0
        i = _ws(buf, i + 1)
        if _byte(buf, i) == _RBRACE:
            return 0, i + 1, 0, 0
    else:
        if _byte(buf, i) == _RBRACE:
            return 0, i + 1, 0, 0
        if _byte(buf, i) != _COMMA:
            return -1, i, 0, 0
        i = _ws(buf, i + 1)
    while True:
        end = _plain_string_end(buf, i)
        if end < 0:
            return -1, i, 0, 0
        key_start, key_end = i + 1, end - 1
        key_spans[n_samples, 0], key_spans[n_samples, 1] = key_start, key_end
        i = _ws(buf, end)
        if _byte(buf, i) != _COLON:
            return -1, i, 0, 0
        i = _ws(buf, i + 1)
        if _byte(buf, i) != _LBRACKET:
            return -1, i, 0, 0
        i = _ws(buf, i + 1)
        count = 0
        if _byte(buf, i) == _RBRACKET:
            i += 1
        else:
            while True:
                b = n_boxes + count
                if count == max_boxes or done + b >= label.size:  # the second: beyond a bound, never in place
                    return -1, i, 0, 0
                i = _box(buf, i, key_start, key_end, b, done + b, spans, text, offsets, label, attribute,
                         field_table, name_table, attribute_table)  # fmt: skip
                if i < 0:
                    return -1, i, 0, 0
                count += 1
                i = _ws(buf, i)
                if _byte(buf, i) == _RBRACKET:
                    i += 1
                    break
                if _byte(buf, i) != _COMMA:
                    return -1, i, 0, 0
                i = _ws(buf, i + 1)
        counts[n_samples] = count
        n_samples += 1
        n_boxes += count
        i = _ws(buf, i)
        if _byte(buf, i) == _RBRACE:
            return 0, i + 1, n_samples, n_boxes
        if _byte(buf, i) != _COMMA:
            return -1, i, 0, 0
        if n_samples == capacity or n_boxes + max_boxes > capacity:
            return 1, i, n_samples, n_boxes
        i = _ws(buf, i + 1)


@numba.njit(cache=True, nogil=True)
def _emit_numbers(buf, spans, b, text, offsets):
    # box b's numbers' text after box b - 1's, in slot order, for Arrow: NaN and Infinity spelled as Arrow reads
    # them, an integer -0 as 0 (the json module reads it as the int 0, so +0.0), an absent field as -1
    first = b * _N_SLOTS
    o = offsets[first]
    for s in range(_N_SLOTS):
        p, n = spans[0, s], spans[1, s]
        if n == 0:
            text[o], text[o + 1] = _MINUS, 49  # "-1"
            o += 2
        elif buf[p] == 78 or buf[p] == 73 or (buf[p] == _MINUS and buf[p + 1] == 73):  # NaN, Infinity
            if buf[p] == _MINUS:
                text[o] = _MINUS
                o += 1
            c0, c1, c2 = (110, 97, 110) if buf[p] == 78 else (105, 110, 102)  # "nan", "inf"
            text[o], text[o + 1], text[o + 2] = c0, c1, c2
            o += 3
        elif n == 2 and buf[p] == _MINUS and buf[p + 1] == _ZERO:
            text[o] = _ZERO
            o += 1
        else:
            text[o : o + n] = buf[p : p + n]
            o += n
        offsets[first + s + 1] = o
