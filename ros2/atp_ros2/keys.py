"""Names on the wire: rmw_zenoh's key expressions, liveliness tokens, QoS strings and sample attachments,
and the key layout of zenoh-bridge-ros2dds. Pure functions of names and numbers.

rmw_zenoh: followed from ros2/rmw_zenoh docs/design.md at commit 2feea92b2e423b74ae2a4c0171c56ac851db45af
(sections "Topic and Service name mapping to Zenoh key expressions", "Graph Cache", "Publishers",
"Service Clients", "Service Servers"):
- data keys `<domain_id>/<fully qualified name without its leading '/'>/<DDS type name>/<type hash>`,
  e.g. `0/joint_states/sensor_msgs::msg::dds_::JointState_/RIHS01_a13e...`;
- liveliness tokens `@ros2_lv/<domain_id>/<session_id>/<node_id>/<node_id>/NN/<enclave>/<namespace>/<node>`
  for a node and `@ros2_lv/<domain_id>/<session_id>/<node_id>/<entity_id>/<MP|MS|SS|SC>/<enclave>/
  <namespace>/<node>/<name>/<DDS type name>/<type hash>/<qos>` for its entities, names mangled ('/'
  becomes '%', an empty one is '%');
- the attachment of every sample, request and reply: the sequence number (int64, little-endian), the
  source timestamp (int64 ns since the UNIX epoch, little-endian), one byte 16, the 16-byte GID.
The QoS string is rmw_zenoh's `qos_to_keyexpr`: `<reliability>:<durability>:<history>,<depth>:
<deadline s>,<ns>:<lifespan s>,<ns>:<liveliness>,<lease s>,<ns>`, each left empty when it is
rmw_zenoh's default (reliable, volatile, keep last, depth 42, infinite durations, automatic).

zenoh-bridge-ros2dds (eclipse-zenoh/zenoh-plugin-ros2dds 1.10.0-9-g09d68c0): a topic, service or
action's key is its fully qualified name without the leading '/' (the bridge's own namespace is
prefixed by the bridge); CDR payloads with their encapsulation header; no type name, hash or
attachment on the key.
"""

from __future__ import annotations

import hashlib
import re
import struct
from dataclasses import dataclass

from atp.errors import InvalidArgumentError

ADMIN_SPACE = "@ros2_lv"
NODE, PUBLISHER, SUBSCRIPTION, SERVICE_SERVER, SERVICE_CLIENT = "NN", "MP", "MS", "SS", "SC"
GID_SIZE = 16
ATTACHMENT = struct.Struct("<qqB")                    # sequence number, source timestamp, GID length
ATTACHMENT_SIZE = ATTACHMENT.size + GID_SIZE          # 33 bytes
LAYOUTS = ("rmw_zenoh", "ros2dds")

# rmw_qos_profile_t enum values (rmw/types.h)
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
_ZENOH_DEFAULTS = (RELIABLE, VOLATILE, KEEP_LAST, 42)   # rmw_zenoh's default QoS, left out of tokens

_TOKEN_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class QoS:
    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 10


DEFAULT_QOS = QoS()                                   # rclcpp's default: reliable, volatile, keep last 10
SERVICE_QOS = QoS(depth=10)                           # rmw_qos_profile_services_default


def qos_keyexpr(qos: QoS) -> str:
    values = (qos.reliability, qos.durability, qos.history, qos.depth)
    rel, dur, hist, depth = ("" if v == d else str(v) for v, d in zip(values, _ZENOH_DEFAULTS))
    return f"{rel}:{dur}:{hist},{depth}:,:,:,,"


def resolve_name(name: str, namespace: str = "/", field: str = "name") -> str:
    """A ROS 2 topic or service name -> its fully qualified form ('/ns/name'). Absolute names stay;
    relative ones go under the namespace. Raises InvalidArgumentError naming `field`."""
    ns = validate_namespace(namespace)
    if not isinstance(name, str) or not name or name == "/":
        raise InvalidArgumentError(f"{field}: a ROS 2 name cannot be empty", field=field)
    full = name if name.startswith("/") else (ns.rstrip("/") + "/" + name)
    tokens = full[1:].split("/")
    if any(not _TOKEN_RE.match(t) for t in tokens):
        raise InvalidArgumentError(f"{field}: '{name}' is not a ROS 2 name (tokens of letters, digits and '_', not "
                                   "starting with a digit, separated by single '/')", field=field)
    return full


def validate_namespace(namespace: str) -> str:
    if namespace == "/":
        return namespace
    if not isinstance(namespace, str) or not namespace.startswith("/") or namespace.endswith("/") or \
            any(not _TOKEN_RE.match(t) for t in namespace[1:].split("/")):
        raise InvalidArgumentError(f"namespace: '{namespace}' is not a ROS 2 namespace ('/' or '/a/b')",
                                   field="namespace")
    return namespace


def validate_node_name(name: str) -> str:
    if not isinstance(name, str) or not _TOKEN_RE.match(name):
        raise InvalidArgumentError(f"node_name: '{name}' is not a ROS 2 node name", field="node_name")
    return name


def dds_type_name(type_name: str) -> str:
    """'sensor_msgs/msg/JointState' -> 'sensor_msgs::msg::dds_::JointState_' (a service or action service
    type is named the same way: 'control_msgs::action::dds_::FollowJointTrajectory_SendGoal_')."""
    pkg, kind, name = type_name.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def mangle(name: str) -> str:
    return name.replace("/", "%") if name else "%"


def data_key(layout: str, domain_id: int, fq_name: str, type_name: str, type_hash: str) -> str:
    """The key a topic's samples or a service's queries travel on."""
    if layout == "ros2dds":
        return fq_name[1:]
    return f"{domain_id}/{fq_name[1:]}/{dds_type_name(type_name)}/{type_hash}"


def node_token(domain_id: int, session_id: str, node_id: int, namespace: str, node: str, enclave: str = "") -> str:
    return (f"{ADMIN_SPACE}/{domain_id}/{session_id}/{node_id}/{node_id}/{NODE}/{mangle(enclave)}/"
            f"{mangle(namespace if namespace != '/' else '')}/{node}")


def entity_token(domain_id: int, session_id: str, node_id: int, entity_id: int, kind: str, namespace: str,
                 node: str, fq_name: str, type_name: str, type_hash: str, qos: QoS, enclave: str = "") -> str:
    return (f"{ADMIN_SPACE}/{domain_id}/{session_id}/{node_id}/{entity_id}/{kind}/{mangle(enclave)}/"
            f"{mangle(namespace if namespace != '/' else '')}/{node}/{mangle(fq_name)}/{dds_type_name(type_name)}/"
            f"{type_hash}/{qos_keyexpr(qos)}")


def gid_of(token: str) -> bytes:
    """A 16-byte GID for an entity, from its liveliness token. (rmw_zenoh takes XXH3-128 of the token; any
    16 bytes unique to the entity serve: the other side reads the GID from the attachment as it is.)"""
    return hashlib.sha256(token.encode()).digest()[:GID_SIZE]


@dataclass(frozen=True)
class Attachment:
    sequence_number: int
    source_timestamp_ns: int
    gid: bytes


def encode_attachment(att: Attachment) -> bytes:
    if len(att.gid) != GID_SIZE:
        raise InvalidArgumentError(f"a GID is {GID_SIZE} bytes, got {len(att.gid)}", field="gid")
    return ATTACHMENT.pack(att.sequence_number, att.source_timestamp_ns, GID_SIZE) + bytes(att.gid)


def decode_attachment(data: bytes | None) -> Attachment | None:
    """The attachment of a sample, request or reply; None when there is none or it is not rmw_zenoh's
    (other tools publish without one)."""
    if data is None or len(data) != ATTACHMENT_SIZE:
        return None
    seq, ts, n = ATTACHMENT.unpack_from(data)
    if n != GID_SIZE:
        return None
    return Attachment(seq, ts, bytes(data[ATTACHMENT.size:]))
