"""Bytes <-> dicts for the wire: JSON or msgpack payloads, selector parameters, error payloads.

Pure functions, no zenoh: the service and the client both use them.
"""

from __future__ import annotations

import json
from typing import Any
from urllib.parse import unquote

import msgpack
from pydantic import ValidationError

from atp_client.wire import JSON_ENCODING, MAX_PAYLOAD_BYTES, MSGPACK_ENCODING


class WireFormatError(ValueError):
    """A request cannot be read: bad bytes, wrong types or values. `field` names the culprit."""

    def __init__(self, message: str, field: str | None = None):
        super().__init__(message)
        self.message = message
        self.field = field


# --- payloads ------------------------------------------------------------------------------------------
def _looks_msgpack(data: bytes) -> bool:
    # A msgpack map starts with 0x80-0x8f (fixmap), 0xde or 0xdf; a JSON object with '{' or whitespace.
    return bool(data) and (0x80 <= data[0] <= 0x8F or data[0] in (0xDE, 0xDF))


def payload_format(data: bytes, encoding: str | None) -> str:
    """'msgpack' or 'json': the declared encoding decides, else the first byte."""
    enc = (encoding or "").lower()
    if "msgpack" in enc:
        return "msgpack"
    if "json" in enc:
        return "json"
    return "msgpack" if _looks_msgpack(data) else "json"


def _reject_constant(name: str):
    raise WireFormatError(f"{name} is not a finite number")


def decode_payload(data: bytes, encoding: str | None = None, max_bytes: int = MAX_PAYLOAD_BYTES) -> tuple[dict, str]:
    """Request bytes -> (object, 'json' | 'msgpack'). Raises WireFormatError."""
    if len(data) > max_bytes:
        raise WireFormatError(f"payload of {len(data)} bytes exceeds the limit of {max_bytes} bytes", field="payload")
    fmt = payload_format(data, encoding)
    try:
        if fmt == "msgpack":
            obj = msgpack.unpackb(data, raw=False, strict_map_key=True)
        else:
            obj = json.loads(data.decode("utf-8"), parse_constant=_reject_constant)
    except WireFormatError as e:
        raise WireFormatError(f"malformed JSON payload: {e.message}", field="payload") from None
    except (ValueError, TypeError, RecursionError, UnicodeDecodeError, msgpack.ExtraData, msgpack.FormatError,
            msgpack.StackError) as e:
        raise WireFormatError(f"malformed {fmt} payload: {e}", field="payload") from None
    if not isinstance(obj, dict):
        raise WireFormatError(f"the {fmt} payload must be an object (a map), got {type(obj).__name__}",
                              field="payload")
    return obj, fmt


def encode_payload(obj: Any, fmt: str) -> tuple[bytes, str]:
    """obj -> (bytes, zenoh encoding string)."""
    if fmt == "msgpack":
        return msgpack.packb(obj, use_bin_type=True), MSGPACK_ENCODING
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode(), JSON_ENCODING


def decode_reply(data: bytes, encoding: str | None) -> Any:
    """Reply bytes -> object (JSON or msgpack by the reply's encoding)."""
    if payload_format(data, encoding) == "msgpack":
        return msgpack.unpackb(data, raw=False)
    return json.loads(data)


# --- selector parameters -------------------------------------------------------------------------------
def split_list(text: str) -> list[str]:
    """'0,-0.7,0.2' or '0|-0.7|0.2' -> ['0', '-0.7', '0.2']."""
    return [p.strip() for p in text.replace("|", ",").split(",") if p.strip() != ""]


def _number(text: str, name: str) -> int | float:
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        raise WireFormatError(f"{name}: '{text}' is not a number", field=name) from None


def _int(text: str, name: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise WireFormatError(f"{name}: '{text}' is not an integer", field=name) from None


def _bool(text: str, name: str) -> bool:
    t = text.strip().lower()
    if t in ("true", "1", "yes", "on"):
        return True
    if t in ("false", "0", "no", "off"):
        return False
    raise WireFormatError(f"{name}: '{text}' is not true or false", field=name)


def _numbers(text: str, name: str) -> list[int | float]:
    return [_number(p, name) for p in split_list(text)]


def _set(obj: dict, path: tuple[str, ...], value) -> None:
    for p in path[:-1]:
        obj = obj.setdefault(p, {})
    obj[path[-1]] = value


# selector name -> (parser, where it goes in the request object)
_PLAN_PARAMS = {
    "goal": ("numbers", ("goal",)),
    "c": ("int_or_numbers", ("c",)),
    "z": ("numbers", ("z",)),
    "model": ("str", ("model",)),
    "version": ("int", ("version",)),
    "project": ("bool", ("project",)),
    "duration_s": ("number", ("duration_s",)),
    "format": ("str", ("format",)),
    "start": ("numbers", ("constraints", "start")),
    "start_velocity": ("numbers", ("constraints", "start_velocity")),
    "start_phase": ("number", ("constraints", "start_phase")),
    "joint_limits": ("bool", ("constraints", "joint_limits")),
    "hold_orientation": ("bool", ("constraints", "hold_orientation")),
    "goal_tolerance_m": ("number", ("constraints", "goal_tolerance_m")),
    "clearance_m": ("number", ("constraints", "clearance_m")),
    "goal_quaternion": ("numbers", ("constraints", "goal_orientation", "quaternion")),
    "goal_rpy": ("numbers", ("constraints", "goal_orientation", "rpy")),
    "goal_axis": ("numbers", ("constraints", "goal_axis", "axis")),
    "goal_direction": ("numbers", ("constraints", "goal_axis", "direction")),
    "orientation_tolerance_rad": ("number", ("constraints", "orientation_tolerance_rad")),
    "scene": ("str", ("scene",)),
    "codes": ("codes", ("stream", "codes")),
    "sweep_channel": ("int", ("stream", "z_sweep", "channel")),
    "sweep_values": ("numbers", ("stream", "z_sweep", "values")),
}
_ENCODE_PARAMS = {"model": ("str", ("model",)), "version": ("int", ("version",)), "format": ("str", ("format",))}


def _parse_value(kind: str, text: str, name: str):
    if kind == "numbers":
        return _numbers(text, name)
    if kind == "number":
        return _number(text, name)
    if kind == "int":
        return _int(text, name)
    if kind == "bool":
        return _bool(text, name)
    if kind == "int_or_numbers":
        parts = split_list(text)
        return _int(parts[0], name) if len(parts) == 1 else [_number(p, name) for p in parts]
    if kind == "codes":
        return "all" if text.strip() == "all" else [_int(p, name) for p in split_list(text)]
    return text


def parse_parameters(params: dict[str, str], table: dict | None = None) -> dict:
    """Selector parameters {name: raw text} -> a request object. Names starting with '_' are zenoh's own
    and skipped; an unknown name is kept so that validation refuses it by name."""
    table = _PLAN_PARAMS if table is None else table
    out: dict = {}
    for name, raw in params.items():
        if not name or not name[0].isalnum():
            continue
        text = unquote(raw)
        if name in table:
            kind, path = table[name]
            _set(out, path, _parse_value(kind, text, name))
        else:
            out[name] = text
    return out


def parse_plan_parameters(params: dict[str, str]) -> dict:
    out = parse_parameters(params, _PLAN_PARAMS)
    cons = out.get("constraints", {})
    if "orientation_tolerance_rad" in cons:
        # the tolerance of whichever orientation constraint the selector gives (goal_quaternion / goal_rpy, or
        # goal_axis / goal_direction); alone it is refused as an unknown constraints field
        tol = cons["orientation_tolerance_rad"]
        targets = [k for k in ("goal_orientation", "goal_axis") if k in cons]
        for k in targets:
            cons[k]["tolerance_rad"] = tol
        if targets:
            del cons["orientation_tolerance_rad"]
    return out


def parse_encode_parameters(params: dict[str, str]) -> dict:
    return parse_parameters(params, _ENCODE_PARAMS)


def plan_parameters(goal, c=None, z=None, **scalars) -> str:
    """The selector-parameter form of a simple plan request: 'goal=0,-0.7,0.2;c=1;z=0,1.2,0,0,0'."""
    parts = [f"goal={','.join(repr(float(v)) for v in goal)}"]
    if c is not None:
        parts.append(f"c={int(c)}")
    if z is not None:
        parts.append(f"z={','.join(repr(float(v)) for v in z)}")
    parts += [f"{k}={v}" for k, v in scalars.items() if v is not None]
    return ";".join(parts)


# --- validation errors ---------------------------------------------------------------------------------
_TYPE_TAGS = {"int", "float", "str", "bool", "list", "dict", "none", "literal"}


def _field_path(loc: tuple) -> str | None:
    parts = []
    for p in loc:
        if isinstance(p, int):
            parts.append(str(p))
            continue
        s = str(p)
        if "[" in s or "(" in s or s.lower() in _TYPE_TAGS or s.startswith("function-") or s.startswith("constrained-"):
            continue
        parts.append(s)
    return ".".join(parts) or None


def validation_error(e: ValidationError) -> WireFormatError:
    """The first pydantic error as a WireFormatError naming the field ('constraints.via_points.0.position')."""
    errs = e.errors(include_url=False)
    first = errs[0]
    field = _field_path(tuple(first.get("loc", ())))
    msg = first.get("msg", "invalid value")
    if first.get("type") == "finite_number":
        msg = "NaN and infinity are not allowed"
    elif first.get("type") == "extra_forbidden":
        msg = "unknown field"
    return WireFormatError(f"{field or 'request'}: {msg}", field=field)
