"""ROS 2 interface definitions (.msg, .srv, .action text) parsed into types, with the derived types
rosidl makes of them: a service's `_Request`, `_Response` and `_Event` messages, an action's `_Goal`,
`_Result`, `_Feedback`, its `_SendGoal` and `_GetResult` services and its `_FeedbackMessage`.

Every type, message, service or action, is a `TypeDef`: a full name (`sensor_msgs/msg/JointState`)
and its fields in order. A service's fields are `request_message`, `response_message`,
`event_message`; an action's `goal`, `result`, `feedback`, `send_goal_service`,
`get_result_service`, `feedback_message` (rosidl's own representation, which the type hash covers).
Constants and default values are parsed and dropped: neither is on the wire, nor in the hash.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass

from atp.errors import InvalidArgumentError

# .msg primitive names (char is uint8 and byte is octet, as rosidl maps them)
PRIMITIVES = ("bool", "byte", "char", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64",
              "float32", "float64", "string", "wstring")
SINGLE, ARRAY, BOUNDED_SEQUENCE, SEQUENCE = "single", "array", "bounded_sequence", "sequence"
EMPTY_STRUCTURE_MEMBER = "structure_needs_at_least_one_member"   # rosidl's member of an empty message

_TYPE_RE = re.compile(r"^(?P<base>[A-Za-z][A-Za-z0-9_]*(?:/[A-Za-z][A-Za-z0-9_]*)?)(?:<=(?P<sbound>\d+))?"
                      r"(?:\[(?P<le><=)?(?P<n>\d*)\])?$")
_NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")
_CONSTANT_RE = re.compile(r"^[A-Z][A-Z0-9_]*\s*=")


class InterfaceError(InvalidArgumentError):
    """An interface definition that cannot be parsed; the message names the type and the line."""


@dataclass(frozen=True)
class FieldType:
    """base: a primitive name or a nested type's full name (`pkg/msg/Name`); kind: single | array |
    bounded_sequence | sequence; size: an array's length or a bounded sequence's bound;
    string_bound: the bound of a bounded string (0: unbounded)."""

    base: str
    kind: str = SINGLE
    size: int = 0
    string_bound: int = 0

    @property
    def primitive(self) -> bool:
        return self.base in PRIMITIVES


@dataclass(frozen=True)
class Field:
    name: str
    type: FieldType


@dataclass(frozen=True)
class TypeDef:
    """A message, service or action type: full name and fields in order."""

    name: str
    fields: tuple[Field, ...]


def _nested(pkg: str, base: str) -> str:
    if "/" in base:
        p, n = base.split("/")
        return f"{p}/msg/{n}"
    return f"{pkg}/msg/{base}"


def parse_field_type(pkg: str, text: str) -> FieldType:
    """One .msg type token (`float64[]`, `string<=8`, `uint8[16]`, `Pose[<=3]`, `std_msgs/Header`)."""
    m = _TYPE_RE.match(text)
    if m is None:
        raise InterfaceError(f"'{text}' is not a field type", field="type")
    base, sbound, le, n = m.group("base"), m.group("sbound"), m.group("le"), m.group("n")
    if sbound is not None and base not in ("string", "wstring"):
        raise InterfaceError(f"'{text}': only strings take a bound", field="type")
    if "[" not in text:
        kind, size = SINGLE, 0
    elif le:
        if not n:
            raise InterfaceError(f"'{text}': a bounded sequence needs its bound", field="type")
        kind, size = BOUNDED_SEQUENCE, int(n)
    elif n:
        kind, size = ARRAY, int(n)
    else:
        kind, size = SEQUENCE, 0
    resolved = base if base in PRIMITIVES else _nested(pkg, base)
    return FieldType(resolved, kind, size, int(sbound) if sbound else 0)


def parse_fields(type_name: str, text: str) -> tuple[Field, ...]:
    """The fields of one message's lines (constants and default values dropped)."""
    pkg = type_name.split("/")[0]
    fields = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split(None, 1)
        if len(parts) < 2:
            raise InterfaceError(f"{type_name}, line {number}: '{line}' has no field name", field="definition")
        type_text, rest = parts
        if _CONSTANT_RE.match(rest):
            continue
        name = rest.split(None, 1)[0]
        if not _NAME_RE.match(name):
            raise InterfaceError(f"{type_name}, line {number}: '{name}' is not a field name", field="definition")
        try:
            fields.append(Field(name, parse_field_type(pkg, type_text)))
        except InterfaceError as e:
            raise InterfaceError(f"{type_name}, line {number}: {e.message}", field="definition") from None
    if not fields:
        fields.append(Field(EMPTY_STRUCTURE_MEMBER, FieldType("uint8")))
    return tuple(fields)


def _split_sections(type_name: str, text: str, count: int) -> list[str]:
    sections = re.split(r"^\s*---\s*$", text, flags=re.MULTILINE)
    if len(sections) != count:
        raise InterfaceError(f"{type_name}: expected {count} sections separated by '---', got {len(sections)}",
                             field="definition")
    return sections


def _nested_field(name: str, type_name: str, kind: str = SINGLE, size: int = 0) -> Field:
    return Field(name, FieldType(type_name, kind, size))


class Registry:
    """Every type of a set of definitions, derived types included. `types[name]` -> TypeDef."""

    def __init__(self, definitions: Mapping[str, str]):
        self.types: dict[str, TypeDef] = {}
        for name, text in definitions.items():
            kind = name.split("/")[1] if name.count("/") == 2 else None
            if kind == "msg":
                self._add(TypeDef(name, parse_fields(name, text)))
            elif kind == "srv":
                request, response = _split_sections(name, text, 2)
                self._add_service(name, parse_fields(name + "_Request", request),
                                  parse_fields(name + "_Response", response))
            elif kind == "action":
                self._add_action(name, *_split_sections(name, text, 3))
            else:
                raise InterfaceError(f"'{name}' is not pkg/msg/Name, pkg/srv/Name or pkg/action/Name",
                                     field="definition")
        self._check_references()

    def __getitem__(self, name: str) -> TypeDef:
        try:
            return self.types[name]
        except KeyError:
            raise InterfaceError(f"unknown ROS 2 type '{name}'", field="type") from None

    def __contains__(self, name: str) -> bool:
        return name in self.types

    def _add(self, typedef: TypeDef) -> None:
        if typedef.name in self.types:
            raise InterfaceError(f"'{typedef.name}' is defined twice", field="definition")
        self.types[typedef.name] = typedef

    def _add_service(self, name: str, request: tuple[Field, ...], response: tuple[Field, ...]) -> None:
        req, resp, event = name + "_Request", name + "_Response", name + "_Event"
        self._add(TypeDef(req, request))
        self._add(TypeDef(resp, response))
        self._add(TypeDef(event, (_nested_field("info", "service_msgs/msg/ServiceEventInfo"),
                                  _nested_field("request", req, BOUNDED_SEQUENCE, 1),
                                  _nested_field("response", resp, BOUNDED_SEQUENCE, 1))))
        self._add(TypeDef(name, (_nested_field("request_message", req), _nested_field("response_message", resp),
                                 _nested_field("event_message", event))))

    def _add_action(self, name: str, goal: str, result: str, feedback: str) -> None:
        g, r, f = name + "_Goal", name + "_Result", name + "_Feedback"
        self._add(TypeDef(g, parse_fields(g, goal)))
        self._add(TypeDef(r, parse_fields(r, result)))
        self._add(TypeDef(f, parse_fields(f, feedback)))
        uuid = _nested_field("goal_id", "unique_identifier_msgs/msg/UUID")
        self._add_service(name + "_SendGoal", (uuid, _nested_field("goal", g)),
                          (Field("accepted", FieldType("bool")), _nested_field("stamp", "builtin_interfaces/msg/Time")))
        self._add_service(name + "_GetResult", (uuid,),
                          (Field("status", FieldType("int8")), _nested_field("result", r)))
        self._add(TypeDef(name + "_FeedbackMessage", (uuid, _nested_field("feedback", f))))
        self._add(TypeDef(name, (_nested_field("goal", g), _nested_field("result", r), _nested_field("feedback", f),
                                 _nested_field("send_goal_service", name + "_SendGoal"),
                                 _nested_field("get_result_service", name + "_GetResult"),
                                 _nested_field("feedback_message", name + "_FeedbackMessage"))))

    def _check_references(self) -> None:
        for t in self.types.values():
            for f in t.fields:
                if not f.type.primitive and f.type.base not in self.types:
                    raise InterfaceError(f"{t.name}.{f.name}: its type '{f.type.base}' is not defined",
                                         field="definition")

    def referenced(self, name: str) -> list[str]:
        """Every type `name` refers to, directly or not, sorted by name (itself excluded)."""
        seen: set[str] = set()
        queue = [f.type.base for f in self[name].fields if not f.type.primitive]
        while queue:
            n = queue.pop()
            if n not in seen:
                seen.add(n)
                queue.extend(f.type.base for f in self[n].fields if not f.type.primitive)
        seen.discard(name)
        return sorted(seen)

    def message_definition(self, name: str) -> str:
        """The concatenated .msg text of a message and its dependencies, as rosbag2 stores it in an MCAP
        schema (`ros2msg` encoding): the message's fields, then per dependency a line of 80 '=' and
        `MSG: pkg/Name` followed by its fields."""
        def short(full: str) -> str:            # pkg/msg/Name (or pkg/action/Name_Goal) -> pkg/Name
            pkg, _, type_name = full.split("/")
            return f"{pkg}/{type_name}"

        def lines(t: TypeDef) -> str:
            out = []
            for f in t.fields:
                base = f.type.base if f.type.primitive else short(f.type.base)
                if f.type.string_bound:
                    base += f"<={f.type.string_bound}"
                suffix = {SINGLE: "", ARRAY: f"[{f.type.size}]", BOUNDED_SEQUENCE: f"[<={f.type.size}]",
                          SEQUENCE: "[]"}[f.type.kind]
                out.append(f"{base}{suffix} {f.name}")
            return "\n".join(out) + "\n"

        parts = [lines(self[name])]
        for dep in self.referenced(name):
            parts.append("=" * 80 + f"\nMSG: {short(dep)}\n" + lines(self[dep]))
        return "".join(parts)
