"""The bridge's settings: one place for its tolerances and times, with units. The checks of a trajectory
before it moves the arm are the simulator's (`atp_sim.trajectory`, `atp_sim.config`)."""

from __future__ import annotations

import re
from dataclasses import dataclass

from atp.errors import InvalidArgumentError
from atp_ros2.keys import LAYOUTS, resolve_name, validate_namespace, validate_node_name
from atp_sim.config import NAME_PATTERN, START_TOLERANCE_RAD

INTERFACES = ("topic", "action")
STATE_STALE_S = 0.5                  # a joint state older than this is no answer about the arm
ARRIVAL_TOLERANCE_RAD = 1e-3         # every joint this close to the last waypoint: the motion has arrived
EXECUTE_TIMEOUT_MARGIN_S = 2.0       # no arrival (or action result) by the duration plus this: "timeout"
SEND_GOAL_TIMEOUT_S = 5.0            # the action server accepts or rejects a goal within this
CANCEL_TIMEOUT_S = 2.0
STATE_PUBLISH_MAX_HZ = 100.0         # <prefix>/arm/<name>/state is put at most this often
RATE_WINDOW = 50                     # joint states over which their rate is measured
MAX_CLOCK_OFFSET_S = 1.0             # joint state stamps farther than this from our clock are not used as times


@dataclass(frozen=True)
class BridgeConfig:
    """One ROS 2 arm. name: the arm's chunk of atp's keys (<prefix>/arm/<name>/...); controller: the
    ros2_control controller's name (its topic /<controller>/joint_trajectory, its action
    /<controller>/follow_joint_trajectory); interface: topic | action; joint_states: the topic of the
    joint_state_broadcaster; names not starting with '/' resolve under `namespace`. keys: rmw_zenoh |
    ros2dds (the layout of zenoh-bridge-ros2dds)."""

    name: str
    controller: str
    interface: str = "topic"
    joint_states: str = "joint_states"
    domain_id: int = 0
    node_name: str = "atp_bridge"
    namespace: str = "/"
    keys: str = "rmw_zenoh"
    start_tolerance_rad: float = START_TOLERANCE_RAD
    arrival_tolerance_rad: float = ARRIVAL_TOLERANCE_RAD
    stale_after_s: float = STATE_STALE_S
    timeout_margin_s: float = EXECUTE_TIMEOUT_MARGIN_S

    def __post_init__(self):
        if not isinstance(self.name, str) or not re.fullmatch(NAME_PATTERN, self.name):
            raise InvalidArgumentError(f"name '{self.name}' must match {NAME_PATTERN} (it is a key chunk)", field="name")
        if self.interface not in INTERFACES:
            raise InvalidArgumentError(f"interface must be one of {INTERFACES}, got {self.interface!r}", field="interface")
        if self.keys not in LAYOUTS:
            raise InvalidArgumentError(f"keys must be one of {LAYOUTS}, got {self.keys!r}", field="keys")
        validate_namespace(self.namespace)
        validate_node_name(self.node_name)
        resolve_name(self.controller, self.namespace, "controller")
        resolve_name(self.joint_states, self.namespace, "joint_states")
        if not isinstance(self.domain_id, int) or not 0 <= self.domain_id <= 232:
            raise InvalidArgumentError(f"domain_id must be in 0..232, got {self.domain_id}", field="domain_id")
        for field in ("start_tolerance_rad", "arrival_tolerance_rad", "stale_after_s"):
            if not getattr(self, field) > 0:
                raise InvalidArgumentError(f"{field} must be > 0", field=field)
        if not self.timeout_margin_s >= 0:
            raise InvalidArgumentError("timeout_margin_s must be >= 0", field="timeout_margin_s")

    def topic(self) -> str:
        return f"{self.controller}/joint_trajectory"

    def action(self) -> str:
        return f"{self.controller}/follow_joint_trajectory"
