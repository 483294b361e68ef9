"""REP 2011 type hashes (RIHS01) of ROS 2 types, computed from their definitions.

The rules, as ros2/rosidl's rosidl_generator_type_description (95739d5, 2024-12-10) applies them:
a type's description is {"type_description": <the type>, "referenced_type_descriptions": [<every type
it refers to, directly or not, sorted by name>]}, each type {"type_name": "pkg/msg/Name", "fields":
[{"name", "type": {"type_id", "capacity", "string_capacity", "nested_type_name"}}]} in field order
(default values are left out of the hash). The hash is sha256 of that JSON written with ", " and ": "
separators and no other whitespace, in ASCII, as "RIHS01_<hex>". Field type ids are those of
type_description_interfaces/msg/FieldType: the element's id, plus 48 for a fixed array, 96 for a
bounded sequence, 144 for an unbounded one.
"""

from __future__ import annotations

import hashlib
import json

from atp_ros2.idl import ARRAY, BOUNDED_SEQUENCE, SEQUENCE, FieldType, Registry, TypeDef

RIHS01_PREFIX = "RIHS01_"
NESTED_TYPE_ID = 1
BOUNDED_STRING_ID, BOUNDED_WSTRING_ID = 21, 22
PRIMITIVE_TYPE_IDS = {"int8": 2, "uint8": 3, "char": 3, "int16": 4, "uint16": 5, "int32": 6, "uint32": 7,
                      "int64": 8, "uint64": 9, "float32": 10, "float64": 11, "bool": 15, "byte": 16,
                      "string": 17, "wstring": 18}
KIND_OFFSETS = {ARRAY: 48, BOUNDED_SEQUENCE: 96, SEQUENCE: 144}


def field_type_description(t: FieldType) -> dict:
    if not t.primitive:
        base = NESTED_TYPE_ID
    elif t.string_bound:
        base = BOUNDED_STRING_ID if t.base == "string" else BOUNDED_WSTRING_ID
    else:
        base = PRIMITIVE_TYPE_IDS[t.base]
    return {"type_id": base + KIND_OFFSETS.get(t.kind, 0),
            "capacity": t.size if t.kind in (ARRAY, BOUNDED_SEQUENCE) else 0,
            "string_capacity": t.string_bound,
            "nested_type_name": "" if t.primitive else t.base}


def individual_description(t: TypeDef) -> dict:
    return {"type_name": t.name,
            "fields": [{"name": f.name, "type": field_type_description(f.type)} for f in t.fields]}


def type_description(registry: Registry, name: str) -> dict:
    """The hashable description of one type (without default values)."""
    return {"type_description": individual_description(registry[name]),
            "referenced_type_descriptions": [individual_description(registry[n]) for n in registry.referenced(name)]}


def type_hash(registry: Registry, name: str) -> str:
    """'RIHS01_<64 hex>' of a message, service or action type."""
    text = json.dumps(type_description(registry, name), ensure_ascii=True, allow_nan=False,
                      separators=(", ", ": "), sort_keys=False)
    return RIHS01_PREFIX + hashlib.sha256(text.encode("utf-8")).hexdigest()
