"""A ROS 2 node on a zenoh session, as rmw_zenoh makes one (keys, CDR, attachments, liveliness tokens),
or on zenoh-bridge-ros2dds's plain keys. The thin adapter between zenoh and the pure `cdr`/`keys`.

    node = Ros2Node(session, registry, name="atp_bridge")
    pub = node.publisher("/arm_controller/joint_trajectory", JOINT_TRAJECTORY)
    pub.put({...})
    node.subscription("/joint_states", JOINT_STATE, callback)      # callback(message dict, Attachment | None)
    client = node.client("/arm_controller/follow_joint_trajectory/_action/send_goal",
                         "control_msgs/action/FollowJointTrajectory_SendGoal")
    response = client.call({...}, timeout_s=5)
    node.close()

Callbacks run on zenoh's threads; a sample that does not decode is logged and dropped.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from typing import Callable

import zenoh

from atp.errors import AtpError, InvalidArgumentError
from atp_ros2 import cdr
from atp_ros2.idl import Registry
from atp_ros2.keys import (DEFAULT_QOS, LAYOUTS, PUBLISHER, SERVICE_CLIENT, SERVICE_QOS, SUBSCRIPTION, Attachment, QoS,
                           data_key, decode_attachment, encode_attachment, entity_token, gid_of, node_token,
                           resolve_name, validate_namespace, validate_node_name)
from atp_ros2.typehash import type_hash

log = logging.getLogger("atp_ros2")
CDR_ENCODING = "application/cdr"
ZENOH_TIMEOUT_PAYLOAD = b"Timeout"     # zenoh-python's error reply when a get's time runs out


class ServiceCallError(AtpError):
    """A ROS 2 service call got no answer or an unreadable one."""

    code = "internal"


class Ros2Node:
    """A node: its liveliness token, and the entities declared through it. close() undeclares them all."""

    def __init__(self, session: zenoh.Session, registry: Registry, name: str = "atp_bridge", namespace: str = "/",
                 domain_id: int = 0, layout: str = "rmw_zenoh", node_id: int = 0):
        if layout not in LAYOUTS:
            raise InvalidArgumentError(f"keys must be one of {LAYOUTS}, got {layout!r}", field="keys")
        if not isinstance(domain_id, int) or not 0 <= domain_id <= 232:
            raise InvalidArgumentError(f"domain_id must be in 0..232 (ROS_DOMAIN_ID), got {domain_id}", field="domain_id")
        self.session, self.registry = session, registry
        self.name, self.namespace = validate_node_name(name), validate_namespace(namespace)
        self.domain_id, self.layout, self.node_id = domain_id, layout, node_id
        self.session_id = str(session.zid())
        self._entity_ids = itertools.count(1)
        self._closers: list[Callable[[], None]] = []
        self._lock = threading.Lock()
        if layout == "rmw_zenoh":
            self._token(node_token(domain_id, self.session_id, node_id, self.namespace, self.name))

    # --- naming ---------------------------------------------------------------------------------
    def resolve(self, name: str, field: str = "name") -> str:
        return resolve_name(name, self.namespace, field)

    def key(self, fq_name: str, type_name: str) -> str:
        return data_key(self.layout, self.domain_id, fq_name, type_name, type_hash(self.registry, type_name))

    def _entity(self, kind: str, fq_name: str, type_name: str, qos: QoS) -> bytes:
        """Declare an entity's token (rmw_zenoh layout) -> its GID."""
        token = entity_token(self.domain_id, self.session_id, self.node_id, next(self._entity_ids), kind,
                             self.namespace, self.name, fq_name, type_name, type_hash(self.registry, type_name), qos)
        if self.layout == "rmw_zenoh":
            self._token(token)
        return gid_of(token)

    def _token(self, key: str) -> None:
        tok = self.session.liveliness().declare_token(key)
        self._closers.append(tok.undeclare)

    # --- entities -------------------------------------------------------------------------------
    def publisher(self, name: str, type_name: str, qos: QoS = DEFAULT_QOS) -> "Ros2Publisher":
        fq = self.resolve(name)
        self.registry[type_name]
        gid = self._entity(PUBLISHER, fq, type_name, qos)
        pub = Ros2Publisher(self, fq, type_name, gid)
        self._closers.append(pub.close)
        return pub

    def subscription(self, name: str, type_name: str, callback: Callable[[dict, Attachment | None], None],
                     qos: QoS = DEFAULT_QOS):
        fq = self.resolve(name)
        self.registry[type_name]
        self._entity(SUBSCRIPTION, fq, type_name, qos)
        key = self.key(fq, type_name)

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                msg = cdr.decode(self.registry, type_name, sample.payload.to_bytes())
            except cdr.CdrError as e:
                log.warning("dropped a sample on %s: %s", key, e.message)
                return
            att = sample.attachment
            callback(msg, decode_attachment(att.to_bytes() if att is not None else None))

        sub = self.session.declare_subscriber(key, on_sample)
        self._closers.append(sub.undeclare)
        return sub

    def client(self, name: str, service_type: str) -> "Ros2Client":
        fq = self.resolve(name)
        for suffix in ("", "_Request", "_Response"):
            self.registry[service_type + suffix]
        gid = self._entity(SERVICE_CLIENT, fq, service_type, SERVICE_QOS)
        return Ros2Client(self, fq, service_type, gid)

    def close(self) -> None:
        with self._lock:
            closers, self._closers = self._closers, []
        for close in reversed(closers):
            try:
                close()
            except zenoh.ZError as e:     # the session is closing already: nothing left to undeclare
                log.debug("undeclare failed: %s", e)


class Ros2Publisher:
    def __init__(self, node: Ros2Node, fq_name: str, type_name: str, gid: bytes):
        self.node, self.fq_name, self.type_name, self.gid = node, fq_name, type_name, gid
        self.key = node.key(fq_name, type_name)
        self._pub = node.session.declare_publisher(self.key, encoding=CDR_ENCODING)
        self._seq = itertools.count(1)
        self._lock = threading.Lock()

    def put(self, message: dict) -> None:
        payload = cdr.encode(self.node.registry, self.type_name, message)
        with self._lock:
            seq = next(self._seq)
        if self.node.layout == "rmw_zenoh":
            att = encode_attachment(Attachment(seq, time.time_ns(), self.gid))
            self._pub.put(payload, attachment=att)
        else:
            self._pub.put(payload)

    def close(self) -> None:
        self._pub.undeclare()


class Ros2Client:
    """A service client: one zenoh get per call, to the complete queryables of the service's servers."""

    def __init__(self, node: Ros2Node, fq_name: str, service_type: str, gid: bytes):
        self.node, self.fq_name, self.service_type, self.gid = node, fq_name, service_type, gid
        self.key = node.key(fq_name, service_type)
        self._seq = itertools.count(1)          # rmw_zenoh servers refuse sequence number 0
        self._lock = threading.Lock()

    def call(self, request: dict, timeout_s: float) -> dict:
        """Send a request, wait for the response -> the response message. Raises ServiceCallError when no
        server answers within timeout_s or the answer is not a response of the service."""
        payload = cdr.encode(self.node.registry, self.service_type + "_Request", request)
        with self._lock:
            seq = next(self._seq)
        kwargs = {"payload": payload, "encoding": CDR_ENCODING, "timeout": timeout_s,
                  "target": zenoh.QueryTarget.ALL_COMPLETE}
        if self.node.layout == "rmw_zenoh":
            kwargs["attachment"] = encode_attachment(Attachment(seq, time.time_ns(), self.gid))
        for reply in self.node.session.get(self.key, **kwargs):
            if reply.ok is None:
                raw = reply.err.payload.to_bytes()
                if raw == ZENOH_TIMEOUT_PAYLOAD:
                    break
                raise ServiceCallError(f"{self.fq_name}: the call failed: {raw[:200]!r}")
            try:
                return cdr.decode(self.node.registry, self.service_type + "_Response", reply.ok.payload.to_bytes())
            except cdr.CdrError as e:
                raise ServiceCallError(f"{self.fq_name}: the response does not decode: {e.message}") from None
        raise ServiceCallError(f"{self.fq_name}: no server answered within {timeout_s} s on {self.key}")
