"""CDR of ROS 2 messages (plain XCDR1, as rmw_zenoh and the DDS RMWs put it on the wire), driven by the
types of `atp_ros2.idl`. Messages are plain dicts of field name -> value.

Layout: a 4-byte encapsulation header (0x00 0x01 0x00 0x00 for little-endian CDR; big-endian, 0x00
0x00, is read too), then the fields in order, each primitive aligned to its own size (1, 2, 4 or 8
bytes) counted from the end of the header. A string is a uint32 length that counts a terminating NUL,
its UTF-8 bytes and the NUL; a sequence a uint32 count and its elements; a fixed array its elements
only; a nested message its fields inline.

Values: numbers as Python ints and floats (numpy arrays and scalars are accepted when encoding);
uint8, byte and char arrays and sequences as `bytes`; other sequences as lists; a missing field
encodes as its zero value. A value of the wrong type, size or range raises CdrError naming the field
path (`points.3.positions`); so does data that ends early or has trailing garbage.
"""

from __future__ import annotations

import math
import struct

import numpy as np

from atp.errors import InvalidArgumentError
from atp_ros2.idl import ARRAY, BOUNDED_SEQUENCE, SEQUENCE, SINGLE, FieldType, Registry

HEADER_LE = b"\x00\x01\x00\x00"
_FORMATS = {"bool": "?", "byte": "B", "char": "B", "int8": "b", "uint8": "B", "int16": "h", "uint16": "H",
            "int32": "i", "uint32": "I", "int64": "q", "uint64": "Q", "float32": "f", "float64": "d"}
_SIZES = {k: struct.calcsize(v) for k, v in _FORMATS.items()}
_INT_RANGES = {"int8": (-2**7, 2**7 - 1), "uint8": (0, 2**8 - 1), "byte": (0, 255), "char": (0, 255),
               "int16": (-2**15, 2**15 - 1), "uint16": (0, 2**16 - 1), "int32": (-2**31, 2**31 - 1),
               "uint32": (0, 2**32 - 1), "int64": (-2**63, 2**63 - 1), "uint64": (0, 2**64 - 1)}
_OCTETS = ("uint8", "byte", "char")
MAX_SEQUENCE_LENGTH = 1 << 24          # a decoded count beyond this is corrupt data, not a message


class CdrError(InvalidArgumentError):
    """A value that does not fit its ROS 2 type, or bytes that are not a CDR message of it."""


def _join(path: str, name) -> str:
    return f"{path}.{name}" if path else str(name)


class _Writer:
    def __init__(self):
        self.buf = bytearray(HEADER_LE)

    def align(self, size: int) -> None:
        pad = (-(len(self.buf) - 4)) % size
        if pad:
            self.buf += b"\x00" * pad

    def primitives(self, base: str, values, path: str) -> None:
        """Consecutive values of one primitive type (all of one array or sequence), aligned once."""
        if base in ("string", "wstring"):
            for i, v in enumerate(values):
                self.string(base, v, _join(path, i) if len(values) > 1 else path)
            return
        if not values:
            return
        self.align(_SIZES[base])
        try:
            self.buf += struct.pack(f"<{len(values)}{_FORMATS[base]}", *[_check(base, v, path) for v in values])
        except struct.error as e:
            raise CdrError(f"{path}: {e}", field=path) from None

    def string(self, base: str, value, path: str) -> None:
        if base == "wstring":
            raise CdrError(f"{path}: wstring is not supported", field=path)
        if not isinstance(value, str):
            raise CdrError(f"{path}: expected a string, got {type(value).__name__}", field=path)
        data = value.encode("utf-8")
        if b"\x00" in data:
            raise CdrError(f"{path}: a string cannot hold NUL", field=path)
        self.align(4)
        self.buf += struct.pack("<I", len(data) + 1) + data + b"\x00"


def _check(base: str, v, path: str):
    if isinstance(v, np.generic):
        v = v.item()
    if base == "bool":
        if not isinstance(v, bool):
            raise CdrError(f"{path}: expected a bool, got {type(v).__name__}", field=path)
        return v
    if base in ("float32", "float64"):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise CdrError(f"{path}: expected a number, got {type(v).__name__}", field=path)
        return float(v)
    if isinstance(v, bool) or not isinstance(v, int):
        raise CdrError(f"{path}: expected an integer, got {type(v).__name__}", field=path)
    lo, hi = _INT_RANGES[base]
    if not lo <= v <= hi:
        raise CdrError(f"{path}: {v} is outside {base}'s range [{lo}, {hi}]", field=path)
    return v


def _zero(registry: Registry, t: FieldType):
    if t.kind in (SEQUENCE, BOUNDED_SEQUENCE):
        return b"" if t.base in _OCTETS else []
    if t.kind == ARRAY:
        return bytes(t.size) if t.base in _OCTETS else [_zero(registry, FieldType(t.base)) for _ in range(t.size)]
    if t.primitive:
        return {"bool": False, "string": "", "wstring": "", "float32": 0.0, "float64": 0.0}.get(t.base, 0)
    return {}


def _elements(value, t: FieldType, path: str) -> list:
    if isinstance(value, (bytes, bytearray)):
        items = list(value)
    elif isinstance(value, np.ndarray):
        if value.ndim != 1:
            raise CdrError(f"{path}: expected a 1-D sequence, got shape {value.shape}", field=path)
        items = value.tolist()
    elif isinstance(value, (list, tuple)):
        items = list(value)
    else:
        raise CdrError(f"{path}: expected a sequence, got {type(value).__name__}", field=path)
    if t.kind == ARRAY and len(items) != t.size:
        raise CdrError(f"{path}: expected {t.size} elements, got {len(items)}", field=path)
    if t.kind == BOUNDED_SEQUENCE and len(items) > t.size:
        raise CdrError(f"{path}: at most {t.size} elements, got {len(items)}", field=path)
    return items


def _write_message(w: _Writer, registry: Registry, type_name: str, value, path: str) -> None:
    if not isinstance(value, dict):
        raise CdrError(f"{path or type_name}: expected a message (dict) of {type_name}, got {type(value).__name__}",
                       field=path or None)
    typedef = registry[type_name]
    unknown = set(value) - {f.name for f in typedef.fields}
    if unknown:
        raise CdrError(f"{path or type_name}: {type_name} has no field(s) {sorted(unknown)}",
                       field=_join(path, sorted(unknown)[0]))
    for f in typedef.fields:
        t, fpath = f.type, _join(path, f.name)
        v = value.get(f.name, None)
        if v is None:
            v = _zero(registry, t)
        if t.kind == SINGLE:
            if t.primitive:
                w.primitives(t.base, [v], fpath)
            else:
                _write_message(w, registry, t.base, v, fpath)
            continue
        items = _elements(v, t, fpath)
        if t.kind != ARRAY:
            w.align(4)
            w.buf += struct.pack("<I", len(items))
        if t.primitive:
            w.primitives(t.base, items, fpath)
        else:
            for i, item in enumerate(items):
                _write_message(w, registry, t.base, item, _join(fpath, i))


def encode(registry: Registry, type_name: str, value: dict) -> bytes:
    """A message (dict) of `type_name` -> CDR bytes with the little-endian encapsulation header."""
    w = _Writer()
    _write_message(w, registry, type_name, value, "")
    return bytes(w.buf)


class _Reader:
    def __init__(self, data: bytes, type_name: str):
        if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
            raise CdrError(f"{type_name}: not a plain CDR message (encapsulation header {bytes(data[:4])!r})",
                           field="payload")
        self.data, self.pos, self.type_name = data, 4, type_name
        self.order = "<" if data[1] == 1 else ">"

    def take(self, fmt: str, count: int, size: int, path: str) -> tuple:
        if count == 0:          # writers align only before an element: an empty sequence has none
            return ()
        self.pos += (-(self.pos - 4)) % size
        end = self.pos + count * size
        if end > len(self.data):
            raise CdrError(f"{self.type_name}: the data ends inside {path or 'the message'}", field=path or "payload")
        out = struct.unpack_from(f"{self.order}{count}{fmt}", self.data, self.pos)
        self.pos = end
        return out

    def count(self, path: str) -> int:
        n = self.take("I", 1, 4, path)[0]
        if n > MAX_SEQUENCE_LENGTH or n > len(self.data):
            raise CdrError(f"{self.type_name}: {path}: a sequence of {n} elements cannot be in "
                           f"{len(self.data)} bytes", field=path)
        return n

    def string(self, path: str) -> str:
        n = self.take("I", 1, 4, path)[0]
        if n == 0 or self.pos + n > len(self.data):     # some writers put 0 for ""; a length is never past the end
            if n == 0:
                return ""
            raise CdrError(f"{self.type_name}: the data ends inside the string {path}", field=path)
        raw = self.data[self.pos:self.pos + n]
        self.pos += n
        try:
            return raw[:-1].decode("utf-8") if raw[-1:] == b"\x00" else raw.decode("utf-8")
        except UnicodeDecodeError:
            raise CdrError(f"{self.type_name}: {path} is not UTF-8", field=path) from None

    def primitives(self, base: str, count: int, path: str):
        if base in ("string", "wstring"):
            if base == "wstring":
                raise CdrError(f"{path}: wstring is not supported", field=path)
            return [self.string(_join(path, i) if count > 1 else path) for i in range(count)]
        values = self.take(_FORMATS[base], count, _SIZES[base], path)
        if base in _OCTETS:
            return bytes(values)
        return list(values)


def _read_message(r: _Reader, registry: Registry, type_name: str, path: str) -> dict:
    out = {}
    for f in registry[type_name].fields:
        t, fpath = f.type, _join(path, f.name)
        if t.kind == SINGLE:
            if t.primitive:
                out[f.name] = r.primitives(t.base, 1, fpath)[0]
            else:
                out[f.name] = _read_message(r, registry, t.base, fpath)
            continue
        n = t.size if t.kind == ARRAY else r.count(fpath)
        if t.kind == BOUNDED_SEQUENCE and n > t.size:
            raise CdrError(f"{type_name}: {fpath} holds {n} elements, its bound is {t.size}", field=fpath)
        if t.primitive:
            out[f.name] = r.primitives(t.base, n, fpath)
        else:
            out[f.name] = [_read_message(r, registry, t.base, _join(fpath, i)) for i in range(n)]
    return out


# Writers pad a message's end to a multiple of 4 or 8 bytes: that much may follow the last field.
MAX_TRAILING_PADDING = 8


def decode(registry: Registry, type_name: str, data: bytes) -> dict:
    """CDR bytes of `type_name` -> the message as a dict. Raises CdrError on malformed data."""
    r = _Reader(bytes(data), type_name)
    out = _read_message(r, registry, type_name, "")
    if len(r.data) - r.pos > MAX_TRAILING_PADDING:
        raise CdrError(f"{type_name}: {len(r.data) - r.pos} bytes follow the message", field="payload")
    return out


def duration(seconds: float) -> dict:
    """builtin_interfaces Duration/Time {sec, nanosec} of a non-negative time in seconds, to the ns."""
    if not math.isfinite(seconds) or seconds < 0:
        raise CdrError(f"a time must be finite and >= 0 s, got {seconds}", field="time_from_start")
    ns = int(round(seconds * 1e9))
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def seconds(stamp: dict) -> float:
    """Seconds of a builtin_interfaces Duration/Time dict."""
    return stamp["sec"] + stamp["nanosec"] * 1e-9
