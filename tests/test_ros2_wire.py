"""The ROS 2 wire as atp writes and reads it: type hashes from the definitions (REP 2011) against the
values real ROS 2 Jazzy graphs show, CDR against mcap-ros2-support's own codec in both directions
(through MCAP files, its public API), and rmw_zenoh's key expressions, liveliness tokens and
attachments against the examples of its design document (ros2/rmw_zenoh docs/design.md, 2feea92)."""

from __future__ import annotations

import io
import math
import re

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer

from atp_ros2 import cdr
from atp_ros2.idl import InterfaceError, Registry
from atp_ros2.interfaces import DEFINITIONS
from atp_ros2.keys import (Attachment, QoS, data_key, decode_attachment, encode_attachment, entity_token, node_token,
                           qos_keyexpr, resolve_name)
from atp_ros2.typehash import type_hash

# Seen on real ROS 2 Jazzy graphs (`ros2 topic info -v`, rmw_zenoh keys): the values.
JAZZY_HASHES = {
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "sensor_msgs/msg/JointState": "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    "trajectory_msgs/msg/JointTrajectory": "RIHS01_179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e",
}
# A service's hash, from rmw_zenoh's design document (its add_two_ints example key).
ADD_TWO_INTS = ("example_interfaces/srv/AddTwoInts", "int64 a\nint64 b\n---\nint64 sum",
                "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a")
# Action-derived types of example_interfaces/action/Fibonacci and action_msgs' types, as another
# project's tests state them for Jazzy (third-party values: a corroboration, not an authority).
FIBONACCI = ("example_interfaces/action/Fibonacci", "int32 order\n---\nint32[] sequence\n---\nint32[] sequence")
THIRD_PARTY_HASHES = {
    "example_interfaces/action/Fibonacci_SendGoal_Request": "RIHS01_3d088942b413247db536576f0286768c6be8fcd5d0c9a5d544f359fba090a238",
    "example_interfaces/action/Fibonacci_GetResult_Request": "RIHS01_c8a4f5e7d13b81286ee1043e2ecd084281cecf1ff06aaa799464f5f15479f003",
    "example_interfaces/action/Fibonacci_FeedbackMessage": "RIHS01_c1de71afd52e49a89c53d8262366884185bc0a02f78ce051c4e46b0a7fe59bb2",
    "action_msgs/srv/CancelGoal_Request": "RIHS01_3d3c84653c1f96918086887e1dcb236faec88b81a5b14fd4cf4840065bcdf8af",
    "action_msgs/msg/GoalStatusArray": "RIHS01_6c1684b00f177d37438febe6e709fc4e2b0d4248dca4854946f9ed8b30cda83e",
}
# FollowJointTrajectory (control_msgs 5.x, Jazzy) as atp computes them: a regression record, checked by
# the rules above, not against an outside value.
FOLLOW_JOINT_TRAJECTORY_HASHES = {
    "control_msgs/action/FollowJointTrajectory": "RIHS01_738ebcb7a2d7cfa42f9f1001cc99ce3a4383d1cfe508015d9be8485e4b1c66f6",
    "control_msgs/action/FollowJointTrajectory_SendGoal": "RIHS01_b13789dddc325a7a962825c45e28c77d37237ec129dd0c34dc5994562938c57f",
    "control_msgs/action/FollowJointTrajectory_GetResult": "RIHS01_e3ceb38e3e1867c8dc0f46014df26e90eb93422f27e9e97f936e07f94be4bc8b",
    "control_msgs/action/FollowJointTrajectory_FeedbackMessage": "RIHS01_80398fcb9674a79081a9906e2ccf0c804dd7cb15e22e362e606ee87186beab71",
    "action_msgs/srv/CancelGoal": "RIHS01_573d8b0a534451d7bc2ac8c5ffde8ac14b8593b7001175d0cd6516dcbeb8689a",
}


@pytest.fixture(scope="module")
def registry():
    return Registry({**DEFINITIONS, ADD_TWO_INTS[0]: ADD_TWO_INTS[1], FIBONACCI[0]: FIBONACCI[1]})


# --- type hashes -----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(JAZZY_HASHES))
def test_message_hashes_equal_those_of_jazzy_graphs(registry, name):
    assert type_hash(registry, name) == JAZZY_HASHES[name]


def test_a_service_hash_equals_rmw_zenohs_example(registry):
    assert type_hash(registry, ADD_TWO_INTS[0]) == ADD_TWO_INTS[2]


@pytest.mark.parametrize("name", sorted(THIRD_PARTY_HASHES))
def test_action_derived_hashes_equal_third_party_values(registry, name):
    assert type_hash(registry, name) == THIRD_PARTY_HASHES[name]


@pytest.mark.parametrize("name", sorted(FOLLOW_JOINT_TRAJECTORY_HASHES))
def test_follow_joint_trajectory_hashes(registry, name):
    assert type_hash(registry, name) == FOLLOW_JOINT_TRAJECTORY_HASHES[name]


def test_a_changed_field_changes_the_hash_and_a_default_does_not():
    base = type_hash(Registry({"p/msg/A": "float64 x"}), "p/msg/A")
    assert type_hash(Registry({"p/msg/A": "float64 x 1.5"}), "p/msg/A") == base          # defaults are not hashed
    assert type_hash(Registry({"p/msg/A": "float64 x\nint8 K=3"}), "p/msg/A") == base   # nor constants
    assert type_hash(Registry({"p/msg/A": "float32 x"}), "p/msg/A") != base
    assert type_hash(Registry({"p/msg/A": "float64 y"}), "p/msg/A") != base


def test_bad_definitions_are_refused_naming_the_line():
    with pytest.raises(InterfaceError, match=r"p/msg/A, line 2: 'flt\[x\]' is not a field type"):
        Registry({"p/msg/A": "float64 x\nflt[x] y"})
    with pytest.raises(InterfaceError, match=r"p/msg/A.b: its type 'p/msg/Missing' is not defined"):
        Registry({"p/msg/A": "Missing b"})
    with pytest.raises(InterfaceError, match="expected 3 sections"):
        Registry({"p/action/A": "int8 a\n---\nint8 b"})


# --- CDR against mcap-ros2-support ---------------------------------------------------------------------
def _stamp(sec, ns):
    return {"sec": sec, "nanosec": ns}


TRAJECTORY = {"header": {"stamp": _stamp(12, 999_999_999), "frame_id": "base_link"},
              "joint_names": ["j1", "j2"],
              "points": [{"positions": [0.5, -1.25], "velocities": [0.0, 0.0], "accelerations": [],
                          "effort": [], "time_from_start": _stamp(0, 0)},
                         {"positions": [0.75, math.pi], "velocities": [1e-12, -3.5], "accelerations": [2.0, 1.0],
                          "effort": [], "time_from_start": _stamp(1, 500_000_000)}]}
SAMPLES = [
    ("std_msgs/msg/String", {"data": "grüße, ロボット"}),
    ("sensor_msgs/msg/JointState", {"header": {"stamp": _stamp(1_700_000_000, 5), "frame_id": ""},
                                    "name": ["a", "bb", "ccc"], "position": [0.1, -2.5, 1e300],
                                    "velocity": [], "effort": [3.0, 4.0, 5.0]}),
    ("trajectory_msgs/msg/JointTrajectory", TRAJECTORY),
    ("trajectory_msgs/msg/JointTrajectory", {"header": {"stamp": _stamp(0, 0), "frame_id": ""}, "joint_names": ["j1"],
                                             "points": []}),
    ("control_msgs/action/FollowJointTrajectory_SendGoal_Request",
     {"goal_id": {"uuid": bytes(range(16))}, "goal": {"trajectory": TRAJECTORY,
      "multi_dof_trajectory": {"header": {"stamp": _stamp(0, 0), "frame_id": ""}, "joint_names": [], "points": []},
      "path_tolerance": [{"name": "j1", "position": 0.1, "velocity": 0.0, "acceleration": 0.0}],
      "component_path_tolerance": [], "goal_tolerance": [],
      "component_goal_tolerance": [{"joint_name": "j2", "component": 4, "position": 0.01, "velocity": 0.0,
                                    "acceleration": 0.0}],
      "goal_time_tolerance": _stamp(0, 250_000_000)}}),
    ("control_msgs/action/FollowJointTrajectory_SendGoal_Response", {"accepted": True, "stamp": _stamp(3, 4)}),
    ("control_msgs/action/FollowJointTrajectory_GetResult_Response",
     {"status": 6, "result": {"error_code": -4, "error_string": "PATH_TOLERANCE_VIOLATED"}}),
    ("action_msgs/srv/CancelGoal_Request", {"goal_info": {"goal_id": {"uuid": bytes(16)}, "stamp": _stamp(0, 0)}}),
    ("action_msgs/srv/CancelGoal_Response", {"return_code": 0, "goals_canceling": [
        {"goal_id": {"uuid": b"\xff" * 16}, "stamp": _stamp(2**31 - 1, 2**32 - 1)}]}),
]


def _alias(text: str) -> str:
    """mcap-ros2-support's parser takes message names without '_' (pkg/Name_Goal -> pkg/NameGoal); CDR
    carries no names, so an alias changes nothing on the wire."""
    return re.sub(r"\b([a-z][a-z0-9_]*)/(?:msg/|srv/|action/)?([A-Za-z][A-Za-z0-9_]*)",
                  lambda m: f"{m.group(1)}/{m.group(2).replace('_', '')}", text)


def _plain(obj):
    if isinstance(obj, (bytes, str, int, float, bool)) or obj is None:
        return obj
    if isinstance(obj, list):
        return [_plain(v) for v in obj]
    return {k: _plain(getattr(obj, k)) for k in obj.__slots__}


@pytest.mark.parametrize("name,message", SAMPLES, ids=[f"{n.rsplit('/', 1)[-1]}-{i}" for i, (n, _) in enumerate(SAMPLES)])
def test_what_atp_writes_decodes_with_mcap_ros2(registry, name, message):
    data = cdr.encode(registry, name, message)
    buf = io.BytesIO()
    w = McapWriter(buf)
    w.start(profile="ros2")
    schema = w.register_schema(_alias(name), "ros2msg", _alias(registry.message_definition(name)).encode())
    channel = w.register_channel("/t", "cdr", schema)
    w.add_message(channel, log_time=1, data=data, publish_time=1)
    w.finish()
    buf.seek(0)
    decoded = [m for *_, m in make_reader(buf, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    assert len(decoded) == 1
    assert _plain(decoded[0]) == cdr.decode(registry, name, data) == _full(registry, name, message)


@pytest.mark.parametrize("name,message", SAMPLES, ids=[f"{n.rsplit('/', 1)[-1]}-{i}" for i, (n, _) in enumerate(SAMPLES)])
def test_what_mcap_ros2_writes_atp_reads(registry, name, message):
    buf = io.BytesIO()
    with Ros2Writer(buf) as w:
        schema = w.register_msgdef(_alias(name), _alias(registry.message_definition(name)))
        w.write_message("/t", schema, message, log_time=1)
    buf.seek(0)
    raw = [m.data for _, _, m in make_reader(buf).iter_messages()]
    assert len(raw) == 1
    assert cdr.decode(registry, name, raw[0]) == _full(registry, name, message)
    assert raw[0] == cdr.encode(registry, name, message)             # and byte for byte the same


def _full(registry, name, message):
    """The message with every field its type has (missing ones at their zero value)."""
    return cdr.decode(registry, name, cdr.encode(registry, name, message))


def test_numpy_values_encode_as_lists(registry):
    q = np.array([0.25, -1.0])
    msg = {"name": ["a", "b"], "position": q, "velocity": np.zeros(2), "effort": []}
    out = cdr.decode(registry, "sensor_msgs/msg/JointState", cdr.encode(registry, "sensor_msgs/msg/JointState", msg))
    assert out["position"] == [0.25, -1.0] and out["velocity"] == [0.0, 0.0]


def test_bad_values_and_bytes_are_typed_errors_naming_the_field(registry):
    jt = "trajectory_msgs/msg/JointTrajectory"
    bad = {"joint_names": ["j"], "points": [{"positions": [0.0]}, {"positions": ["x"]}]}
    with pytest.raises(cdr.CdrError, match=r"points\.1\.positions: expected a number") as info:
        cdr.encode(registry, jt, bad)
    assert info.value.field == "points.1.positions"
    with pytest.raises(cdr.CdrError, match="has no field"):
        cdr.encode(registry, jt, {"joint_name": []})
    with pytest.raises(cdr.CdrError, match=r"outside uint32's range"):
        cdr.encode(registry, "builtin_interfaces/msg/Time", {"sec": 0, "nanosec": -1})
    with pytest.raises(cdr.CdrError, match="expected 16 elements"):
        cdr.encode(registry, "unique_identifier_msgs/msg/UUID", {"uuid": b"short"})
    data = cdr.encode(registry, jt, TRAJECTORY)
    with pytest.raises(cdr.CdrError, match="the data ends inside"):
        cdr.decode(registry, jt, data[:-9])
    with pytest.raises(cdr.CdrError, match="not a plain CDR message"):
        cdr.decode(registry, jt, b"\x00\x03\x00\x00" + data[4:])
    with pytest.raises(cdr.CdrError, match="cannot be in"):
        cdr.decode(registry, jt, data[:4] + b"\x00" * 12 + b"\xff\xff\xff\x7f" + data[20:])


def test_big_endian_cdr_is_read(registry):
    data = b"\x00\x00\x00\x00" + (7).to_bytes(4, "big", signed=True) + (9).to_bytes(4, "big")
    assert cdr.decode(registry, "builtin_interfaces/msg/Time", data) == {"sec": 7, "nanosec": 9}


# --- keys, tokens, attachments -------------------------------------------------------------------------
def test_keys_and_tokens_are_rmw_zenohs(registry):
    h = JAZZY_HASHES["std_msgs/msg/String"]
    assert data_key("rmw_zenoh", 0, "/chatter", "std_msgs/msg/String", h) == \
        f"0/chatter/std_msgs::msg::dds_::String_/{h}"
    assert data_key("rmw_zenoh", 0, resolve_name("chatter", "/robot1"), "std_msgs/msg/String", h) == \
        f"0/robot1/chatter/std_msgs::msg::dds_::String_/{h}"
    assert data_key("rmw_zenoh", 2, "/add_two_ints", ADD_TWO_INTS[0], ADD_TWO_INTS[2]) == \
        f"2/add_two_ints/example_interfaces::srv::dds_::AddTwoInts_/{ADD_TWO_INTS[2]}"
    assert data_key("ros2dds", 0, "/arm_controller/joint_trajectory", "x/msg/Y", "ignored") == \
        "arm_controller/joint_trajectory"
    zid = "aac3178e146ba6f1fc6e6a4085e77f21"
    assert node_token(2, zid, 0, "/", "listener") == f"@ros2_lv/2/{zid}/0/0/NN/%/%/listener"
    assert entity_token(2, zid, 0, 10, "MS", "/", "listener", "/chatter", "std_msgs/msg/String", h, QoS()) == \
        f"@ros2_lv/2/{zid}/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/{h}/::,10:,:,:,,"
    assert qos_keyexpr(QoS(depth=7)) == "::,7:,:,:,,"
    assert qos_keyexpr(QoS(reliability=2, durability=1, depth=42)) == "2:1:,:,:,:,,"


def test_attachment_round_trip_and_its_absence():
    att = Attachment(41, 1_700_000_000_123_456_789, bytes(range(16)))
    raw = encode_attachment(att)
    assert len(raw) == 33 and raw[:8] == (41).to_bytes(8, "little") and raw[16] == 16
    assert decode_attachment(raw) == att
    assert decode_attachment(None) is None and decode_attachment(b"\x01\x02") is None


@pytest.mark.parametrize("name,ns,field", [("", "/", "topic"), ("a//b", "/", "topic"), ("9lives", "/", "topic"),
                                           ("ok", "ns/", "namespace")])
def test_bad_ros_names_are_refused_naming_the_field(name, ns, field):
    with pytest.raises(Exception, match=field) as info:
        resolve_name(name, ns, field="topic")
    assert getattr(info.value, "field", None) == field
