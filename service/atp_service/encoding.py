"""Reply bytes on the service side. JSON goes through orjson: ~10x faster than json.dumps on a 16 kB
plan reply, which is most of the JSON path's cost over msgpack. (The thin client keeps the standard
library's json: it must import nothing but zenoh, msgpack, pydantic and numpy.)"""

from __future__ import annotations

from typing import Any

import orjson

from atp_client import codec


def encode_payload(obj: Any, fmt: str) -> tuple[bytes, str]:
    """obj -> (bytes, zenoh encoding string). Everything the service sends holds finite numbers only
    (orjson would write NaN/inf as null where json.dumps(allow_nan=False) refuses them)."""
    if fmt == "msgpack":
        return codec.encode_payload(obj, fmt)
    return orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY), codec.JSON_ENCODING
