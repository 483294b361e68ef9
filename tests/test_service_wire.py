"""A real service process on loopback, queried by a client that uses nothing of ours: zenoh, JSON, msgpack.

The replies are then checked against the wire models, and every kind of bad request must come back as
`reply_err` with its typed code while the service keeps answering.
"""

from __future__ import annotations

import json
import math

import msgpack
import numpy as np
import pytest
import zenoh

from test_service_support import running_service, zenoh_config

PLAN_SELECTOR = "atp/plan?goal=0,-0.7,0.2;c=1;z=0,1.2,0,0,0"
GOAL = [0.0, -0.7, 0.2]
T, D = 50, 7


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    with running_service(tmp_path_factory.mktemp("svc"), instance_id="wire") as svc:
        yield svc


@pytest.fixture(scope="module")
def session(service):
    with zenoh.open(zenoh_config(connect=[service.endpoint])) as s:
        yield s


def get_all(session, selector, payload=None, encoding=None, timeout=10.0):
    """Every reply of one query: [('ok', encoding, bytes) | ('err', encoding, bytes)]."""
    out = []
    for r in session.get(selector, payload=payload, encoding=encoding, timeout=timeout,
                         consolidation=zenoh.ConsolidationMode.NONE):
        if r.ok is not None:
            out.append(("ok", str(r.ok.encoding), r.ok.payload.to_bytes()))
        else:
            out.append(("err", str(r.err.encoding), r.err.payload.to_bytes()))
    return out


def one_plan(session, selector, payload=None, encoding=None):
    replies = get_all(session, selector, payload, encoding)
    assert len(replies) == 1, replies
    kind, enc, data = replies[0]
    assert kind == "ok", data
    return enc, data


def check_plan(reply: dict, goal=GOAL, c=None, z=None):
    from atp_client.wire import PlanReply  # the contract, to check what the bare client got
    PlanReply.model_validate(reply)
    pos = np.asarray(reply["positions"])
    assert pos.shape == (T, D)
    assert np.asarray(reply["velocities"]).shape == (T, D)
    tfs = np.asarray(reply["time_from_start"])
    assert tfs.shape == (T,) and tfs[0] == 0.0 and np.all(np.diff(tfs) > 0)
    assert len(reply["joint_names"]) == D
    assert reply["goal"] == pytest.approx(goal)
    assert reply["converged"] is True
    assert reply["goal_error_m"] < 1e-3            # projected onto the goal (GOAL_TOLERANCE_M is 0.1 mm)
    assert reply["raw_goal_error_m"] >= reply["goal_error_m"]
    assert reply["model"]["name"] == "lwr4-grasp" and reply["model"]["version"] >= 1
    if c is not None:
        assert reply["c"] == c
    if z is not None:
        assert reply["z"] == pytest.approx(z)
    assert {"decode", "project", "queue"} <= set(reply["timing_ms"])


def test_plan_by_selector(session):
    enc, data = one_plan(session, PLAN_SELECTOR)
    assert enc == "application/json"
    check_plan(json.loads(data), c=1, z=[0, 1.2, 0, 0, 0])


def test_plan_by_selector_with_bar_lists(session):
    enc, data = one_plan(session, "atp/plan?goal=0|-0.7|0.2;c=2;z=0|1.2|0|0|0")
    check_plan(json.loads(data), c=2, z=[0, 1.2, 0, 0, 0])


def test_plan_by_json_payload(session):
    body = {"goal": GOAL, "c": [0, 0, 0, 1], "z": [0, -1.0, 0, 0, 0], "duration_s": 6.0}
    enc, data = one_plan(session, "atp/plan", json.dumps(body).encode(), "application/json")
    reply = json.loads(data)
    check_plan(reply, c=3, z=[0, -1.0, 0, 0, 0])
    assert reply["duration_s"] >= 6.0


def test_plan_by_msgpack_payload(session):
    body = {"goal": GOAL, "c": 0}
    enc, data = one_plan(session, "atp/plan", msgpack.packb(body), "application/msgpack")
    assert enc == "application/msgpack"
    check_plan(msgpack.unpackb(data), c=0)


def test_msgpack_reply_asked_by_selector(session):
    enc, data = one_plan(session, PLAN_SELECTOR + ";format=msgpack")
    assert enc == "application/msgpack"
    check_plan(msgpack.unpackb(data), c=1)


def test_plan_with_start_and_via_point(session):
    start = [1.5708, 0.0, 0.0, -1.7, 0.0, -1.0, 0.0]
    body = {"goal": GOAL, "c": 1, "constraints": {
        "start": start, "via_points": [{"phase": 0.5, "joints": None, "position": [0.0, -0.55, 0.45]}]}}
    body["constraints"]["via_points"][0].pop("joints")
    enc, data = one_plan(session, "atp/plan", json.dumps(body).encode())
    reply = json.loads(data)
    check_plan(reply, c=1)
    assert reply["positions"][0] == pytest.approx(start, abs=1e-9)
    assert len(reply["via_errors"]) == 1 and reply["via_errors"][0] < 1e-3


def test_stream_every_code(session):
    replies = get_all(session, "atp/plan?goal=0,-0.7,0.2;codes=all")
    assert [r[0] for r in replies] == ["ok"] * 4
    bodies = sorted((json.loads(r[2]) for r in replies), key=lambda b: b["index"])
    assert [b["index"] for b in bodies] == [0, 1, 2, 3] and {b["count"] for b in bodies} == {4}
    for i, b in enumerate(bodies):
        check_plan(b, c=i)


def test_stream_z_sweep_and_goals_by_payload(session):
    goals = [[0.0, -0.7, 0.2], [0.05, -0.65, 0.25]]
    body = {"goal": GOAL, "c": 1, "stream": {"z_sweep": {"channel": 1, "values": [-1.0, 0.0, 1.0]}, "goals": goals}}
    replies = get_all(session, "atp/plan", json.dumps(body).encode())
    assert len(replies) == 6 and all(r[0] == "ok" for r in replies)
    got = sorted((json.loads(r[2]) for r in replies), key=lambda b: b["index"])
    for b in got:
        zi, gi = divmod(b["index"], 2)
        check_plan(b, goal=goals[gi], c=1, z=[0, [-1.0, 0.0, 1.0][zi], 0, 0, 0])


def test_stock_consolidation_collapses_a_stream(session):
    # The reason the contract says ConsolidationMode.NONE: the default keeps one reply per key.
    replies = list(session.get("atp/plan?goal=0,-0.7,0.2;codes=all", timeout=10.0))
    assert len(replies) < 4


def test_models_and_health(session):
    (kind, _, data), = get_all(session, "atp/models")
    models = json.loads(data)
    assert kind == "ok" and models["instance"] == "wire"
    m = [m for m in models["models"] if m["name"] == "lwr4-grasp"][0]
    assert m["default"] and m["latent_discrete"] == 4 and m["latent_continuous"] == 5
    assert m["manifest"]["robot"] == "lwr4" and len(m["joint_names"]) == 7
    (kind, _, data), = get_all(session, "atp/health")
    health = json.loads(data)
    assert health["status"] == "ok" and health["instance"] == "wire"


def test_encode_round_trip(session):
    _, data = one_plan(session, "atp/plan?goal=0,-0.7,0.2;c=2;project=false")
    plan = json.loads(data)
    replies = get_all(session, "atp/encode", json.dumps({"positions": plan["positions"]}).encode())
    assert replies[0][0] == "ok"
    enc = json.loads(replies[0][2])
    assert len(enc["c_probs"]) == 4 and math.isclose(sum(enc["c_probs"]), 1.0, rel_tol=1e-5)
    assert len(enc["z"]) == 5 and len(enc["predicted_goal"]) == 3


BAD_REQUESTS = [
    # (what, selector, payload, encoding, expected code, expected field prefix)
    ("malformed JSON", "atp/plan", b'{"goal": [0, -0.7', "application/json", "invalid_argument", "payload"),
    ("malformed msgpack", "atp/plan", b"\x83\xa4goal\x93\x00", "application/msgpack", "invalid_argument", "payload"),
    ("deeply nested JSON", "atp/plan", b"[" * 100_000 + b"]" * 100_000, None, "invalid_argument", "payload"),
    ("deeply nested msgpack", "atp/plan", b"\x91" * 100_000 + b"\x00", "application/msgpack", "invalid_argument",
     "payload"),
    ("payload not an object", "atp/plan", b"[1, 2, 3]", "application/json", "invalid_argument", "payload"),
    ("wrong type", "atp/plan", b'{"goal": ["a", 0, 0]}', None, "invalid_argument", "goal"),
    ("c as a string", "atp/plan", b'{"goal": [0, -0.7, 0.2], "c": "1"}', None, "invalid_argument", "c"),
    ("selector not a number", "atp/plan?goal=0,x,0.2", None, None, "invalid_argument", "goal"),
    ("goal too short", "atp/plan?goal=0,-0.7", None, None, "invalid_argument", "goal"),
    ("z too long", "atp/plan?goal=0,-0.7,0.2;z=0,0,0,0,0,0", None, None, "invalid_argument", "z"),
    ("start too short", "atp/plan", b'{"goal": [0, -0.7, 0.2], "constraints": {"start": [0, 0]}}', None,
     "invalid_argument", "constraints.start"),
    ("NaN in the selector", "atp/plan?goal=0,-0.7,nan", None, None, "invalid_argument", "goal"),
    ("inf in z", "atp/plan?goal=0,-0.7,0.2;z=0,inf,0,0,0", None, None, "invalid_argument", "z"),
    ("NaN in JSON", "atp/plan", b'{"goal": [0, -0.7, NaN]}', None, "invalid_argument", "payload"),
    ("NaN in msgpack", "atp/plan", msgpack.packb({"goal": [0, -0.7, float("nan")]}), None, "invalid_argument", "goal"),
    ("c out of range", "atp/plan?goal=0,-0.7,0.2;c=4", None, None, "invalid_argument", "c"),
    ("negative c", "atp/plan?goal=0,-0.7,0.2;c=-1", None, None, "invalid_argument", "c"),
    ("one-hot not one-hot", "atp/plan?goal=0,-0.7,0.2;c=1,1,0,0", None, None, "invalid_argument", "c"),
    ("unknown field", "atp/plan?goal=0,-0.7,0.2;colour=red", None, None, "invalid_argument", "colour"),
    ("unknown model", "atp/plan?goal=0,-0.7,0.2;model=no-such-model", None, None, "unknown_model", "model"),
    ("unknown version", "atp/plan?goal=0,-0.7,0.2;version=999", None, None, "unknown_model", "version"),
    ("goal outside the workspace", "atp/plan?goal=2,2,2", None, None, "unreachable_goal", "goal"),
    ("via point on the goal waypoint elsewhere", "atp/plan",
     b'{"goal": [0, -0.7, 0.2], "constraints": {"via_points": [{"index": 49, "position": [0.1, -0.6, 0.3]}]}}',
     None, "infeasible_constraints", "constraints.via_points.0"),
    ("two via points on one waypoint", "atp/plan",
     b'{"goal": [0, -0.7, 0.2], "constraints": {"via_points": [{"index": 20, "position": [0.1, -0.6, 0.3]},'
     b' {"index": 20, "position": [-0.1, -0.6, 0.3]}]}}', None, "infeasible_constraints", "constraints.via_points.1"),
    ("unreachable via point", "atp/plan",
     b'{"goal": [0, -0.7, 0.2], "constraints": {"via_points": [{"phase": 0.5, "position": [3.0, 0.0, 0.3]}]}}',
     None, "infeasible_constraints", "constraints"),
    ("via point needs one target", "atp/plan",
     b'{"goal": [0, -0.7, 0.2], "constraints": {"via_points": [{"index": 10}]}}', None, "invalid_argument",
     "constraints.via_points.0"),
    ("via index past the end", "atp/plan",
     b'{"goal": [0, -0.7, 0.2], "constraints": {"via_points": [{"index": 50, "joints": [0,0,0,0,0,0,0]}]}}',
     None, "invalid_argument", "constraints.via_points.0.index"),
    ("duration out of range", "atp/plan?goal=0,-0.7,0.2;duration_s=0.001", None, None, "invalid_argument",
     "duration_s"),
    ("stream too long", "atp/plan", json.dumps({"goal": GOAL, "stream": {"codes": "all", "z_sweep": {
        "channel": 0, "values": [0.01 * i for i in range(100)]}}}).encode(), None, "invalid_argument", "stream"),
    ("oversized payload", "atp/plan", json.dumps({"goal": GOAL, "pad": "x" * 300_000}).encode(), None,
     "invalid_argument", "payload"),
    ("encode without positions", "atp/encode", None, None, "invalid_argument", "positions"),
    ("encode with wrong length", "atp/encode", b'{"positions": [[0, 0, 0]]}', None, "invalid_argument", "positions"),
    ("encode ragged", "atp/encode", json.dumps({"positions": [[0.0] * 7] * 49 + [[0.0] * 6]}).encode(), None,
     "invalid_argument", "positions"),
]


@pytest.mark.parametrize("what,selector,payload,encoding,code,field", BAD_REQUESTS, ids=[b[0] for b in BAD_REQUESTS])
def test_bad_request_gets_typed_error(session, what, selector, payload, encoding, code, field):
    replies = get_all(session, selector, payload, encoding)
    assert len(replies) == 1, replies
    kind, enc, data = replies[0]
    assert kind == "err", data[:300]
    err = json.loads(data)
    from atp_client.wire import ERROR_CODES, ErrorReply
    ErrorReply.model_validate(err)
    assert err["code"] in ERROR_CODES
    assert err["code"] == code, err
    assert (err["field"] or "").startswith(field), err
    assert err["message"]
    # ...and the service still answers.
    enc, data = one_plan(session, PLAN_SELECTOR)
    check_plan(json.loads(data), c=1)


def test_failed_item_of_a_stream_carries_its_index(session):
    body = {"goal": GOAL, "c": 1, "stream": {"goals": [GOAL, [2.0, 2.0, 2.0], GOAL]}}
    replies = get_all(session, "atp/plan", json.dumps(body).encode())
    assert sorted(r[0] for r in replies) == ["err", "ok", "ok"]
    err = [json.loads(r[2]) for r in replies if r[0] == "err"][0]
    assert err["code"] == "unreachable_goal" and err["index"] == 1


def test_bad_requests_in_a_burst_do_not_stall(session):
    # Many bad and good requests at once, asynchronously: all answered, each with the right kind.
    handlers = []
    for i in range(60):
        sel = PLAN_SELECTOR if i % 3 == 0 else ("atp/plan?goal=0,-0.7,nan" if i % 3 == 1 else "atp/plan?goal=9,9,9")
        handlers.append((i, session.get(sel, timeout=20.0, consolidation=zenoh.ConsolidationMode.NONE)))
    for i, h in handlers:
        rs = list(h)
        assert len(rs) == 1
        if i % 3 == 0:
            assert rs[0].ok is not None
        else:
            assert json.loads(rs[0].err.payload.to_bytes())["code"] == ("invalid_argument" if i % 3 == 1
                                                                         else "unreachable_goal")


def test_example_with_only_zenoh_and_json(service):
    import subprocess
    import sys

    from test_service_support import ROOT
    out = subprocess.run([sys.executable, str(ROOT / "client/examples/plan_with_zenoh_and_json.py"),
                          "--connect", service.endpoint], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("goal error") == 6           # 1 by selector + 1 by payload + 4 codes
    assert "'code': 'invalid_argument'" in out.stdout
