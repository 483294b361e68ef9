"""The wire contract without a network: schema files up to date, selector parsing, payload decoding,
field names in validation errors."""

from __future__ import annotations

import json
import subprocess
import sys

import msgpack
import pytest
from pydantic import ValidationError

from atp_client import codec
from atp_client.codec import WireFormatError
from atp_client.schema import schemas
from atp_client.wire import ERROR_CODES, MAX_PAYLOAD_BYTES, PlanQuery
from test_service_support import ROOT

SCHEMA_DIR = ROOT / "docs" / "schemas"


def test_schema_files_are_current():
    """Fails when a wire model changed without `python -m atp_client.schema docs/schemas`."""
    want = schemas()
    have = {p.name: p.read_text() for p in SCHEMA_DIR.glob("*.json")}
    assert set(have) == set(want), "schema files differ from the wire models: regenerate them"
    stale = [name for name in want if have[name] != want[name]]
    assert not stale, f"stale schema files {stale}: run `python -m atp_client.schema docs/schemas`"


def test_error_codes_match_the_core():
    from atp.errors import ERROR_CODES as CORE_CODES
    assert tuple(ERROR_CODES) == tuple(CORE_CODES)
    schema = json.loads((SCHEMA_DIR / "error_reply.json").read_text())
    assert schema["properties"]["code"]["enum"] == list(ERROR_CODES)


def test_selector_parameters():
    obj = codec.parse_plan_parameters({"goal": "0,-0.7,0.2", "c": "1", "z": "0|1.2|0|0|0", "start": "1,2,3",
                                       "project": "false", "codes": "all", "sweep_channel": "1",
                                       "sweep_values": "-1,0,1", "_time": "ignored"})
    assert obj == {"goal": [0, -0.7, 0.2], "c": 1, "z": [0, 1.2, 0, 0, 0], "constraints": {"start": [1, 2, 3]},
                   "project": False, "stream": {"codes": "all", "z_sweep": {"channel": 1, "values": [-1, 0, 1]}}}
    q = PlanQuery.model_validate(obj)
    assert q.code_index() == 1 and q.stream.z_sweep.channel == 1
    assert codec.parse_plan_parameters({"c": "0,1,0,0"})["c"] == [0, 1, 0, 0]
    assert codec.parse_plan_parameters({"model": "my%20model"})["model"] == "my model"
    assert codec.parse_plan_parameters({"start_phase": "0.25"})["constraints"] == {"start_phase": 0.25}


@pytest.mark.parametrize("params,field", [({"goal": "0,a,1"}, "goal"), ({"c": "x"}, "c"),
                                          ({"project": "maybe"}, "project"), ({"version": "1.5"}, "version")])
def test_selector_parameters_refused_by_name(params, field):
    with pytest.raises(WireFormatError) as ei:
        codec.parse_plan_parameters(params)
    assert ei.value.field == field


def test_payload_formats():
    body = {"goal": [0, -0.7, 0.2]}
    assert codec.decode_payload(json.dumps(body).encode()) == (body, "json")
    assert codec.decode_payload(msgpack.packb(body)) == (body, "msgpack")
    assert codec.decode_payload(msgpack.packb(body), "application/msgpack") == (body, "msgpack")
    with pytest.raises(WireFormatError, match="exceeds the limit"):
        codec.decode_payload(b" " * (MAX_PAYLOAD_BYTES + 1))
    with pytest.raises(WireFormatError, match="malformed JSON"):
        codec.decode_payload(b'{"goal": [1, Infinity]}')
    with pytest.raises(WireFormatError, match="malformed msgpack"):
        codec.decode_payload(b"\x81\xa4goal", "application/msgpack")
    for fmt in ("json", "msgpack"):
        data, enc = codec.encode_payload(body, fmt)
        assert codec.decode_reply(data, enc) == body


@pytest.mark.parametrize("obj,field", [
    ({"goal": [0, 0]}, "goal"),
    ({"goal": [0, 0, float("nan")]}, "goal.2"),
    ({"goal": [0, 0, 0], "c": 1.0}, "c"),
    ({"goal": [0, 0, 0], "constraints": {"via_points": [{"index": 3, "joints": [0] * 7, "position": [0, 0, 0]}]}},
     "constraints.via_points.0"),
    ({"goal": [0, 0, 0], "constraints": {"goal_tolerance_m": -1}}, "constraints.goal_tolerance_m"),
    ({"goal": [0, 0, 0], "constraints": {"start": [0] * 7, "start_phase": 1.0}}, "constraints.start_phase"),
    ({"c": 1}, None),
])
def test_validation_errors_name_the_field(obj, field):
    with pytest.raises(ValidationError) as ei:
        PlanQuery.model_validate(obj)
    err = codec.validation_error(ei.value)
    assert err.field == field


def test_schema_generator_cli(tmp_path):
    out = subprocess.run([sys.executable, "-m", "atp_client.schema", str(tmp_path)], capture_output=True, text=True,
                         check=True, cwd=ROOT)
    assert "plan_query.json" in out.stdout
    assert json.loads((tmp_path / "plan_query.json").read_text())["title"] == "PlanQuery"
