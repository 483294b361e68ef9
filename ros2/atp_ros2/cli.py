"""`atp-ros2`: a ros2_control arm as an atp arm, over rmw_zenoh's wire (or zenoh-bridge-ros2dds's keys).

    atp-ros2 up --name NAME --controller CONTROLLER [--interface topic|action] [--joint-states joint_states]
                [--domain-id 0] [--node-name atp_bridge] [--namespace /] [--keys rmw_zenoh|ros2dds]
                [--model-store DIR --model M | --robot lwr4|PATH.urdf --ee-link LINK]
                [zenoh flags: --connect tcp/localhost:7447 ...] [--ros-connect ENDPOINT] [--prefix atp]
    atp-ros2 types            the ROS 2 types atp speaks: DDS name and RIHS01 hash, one JSON line each

A ROS 2 graph on rmw_zenoh has a Zenoh router (`ros2 run rmw_zenoh_cpp rmw_zenohd`, tcp/localhost:7447 by
default): --connect it. With --ros-connect the ROS 2 graph is reached over a session of its own, and the
zenoh flags are for atp's side only (a secured cell). See docs/ros2.md.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from pathlib import Path

from atp.errors import AtpError, InvalidArgumentError
from atp.robot.kinematics import ROBOT_NAMES, Robot, resolve_robot
from atp_client.zconfig import add_zenoh_arguments, loopback_config, settings_from_args
from atp_ros2.config import ARRIVAL_TOLERANCE_RAD, INTERFACES, STATE_STALE_S, BridgeConfig
from atp_ros2.keys import LAYOUTS
from atp_sim.config import START_TOLERANCE_RAD

READY_LINE = "atp-ros2 ready"
DEFAULT_LISTEN = ("tcp/127.0.0.1:0",)       # as the service and the simulator: loopback unless told otherwise
TYPES_SHOWN = ("std_msgs/msg/String", "sensor_msgs/msg/JointState", "trajectory_msgs/msg/JointTrajectory",
               "control_msgs/action/FollowJointTrajectory", "control_msgs/action/FollowJointTrajectory_SendGoal",
               "control_msgs/action/FollowJointTrajectory_GetResult",
               "control_msgs/action/FollowJointTrajectory_FeedbackMessage", "action_msgs/srv/CancelGoal",
               "action_msgs/msg/GoalStatusArray")


def bridge_robot(args) -> Robot:
    """The arm's model: a stored model's robot (its URDF copy, limits, home), or a built-in name / URDF."""
    if args.model_store is not None:
        from atp.store import model_robot     # the store's weights format needs torch: only when asked

        return model_robot(args.model_store, args.model)
    return resolve_robot(args.robot, ee_link=args.ee_link)


def serve(conf, ros_conf, cfg: BridgeConfig, robot: Robot, prefix: str, stop: threading.Event) -> None:
    """Run the bridge until `stop` is set. ros_conf None: the ROS 2 graph is on the same session."""
    import zenoh

    from atp_ros2.arm import Ros2Arm
    from atp_ros2.idl import Registry
    from atp_ros2.interfaces import DEFINITIONS
    from atp_ros2.node import Ros2Node
    from atp_ros2.service import ArmService

    registry = Registry(DEFINITIONS)
    service: ArmService | None = None

    def on_state(state: dict) -> None:
        if service is not None:
            service.publish_state(state)

    with zenoh.open(conf) as session:
        ros_session = zenoh.open(ros_conf) if ros_conf is not None else session
        try:
            node = Ros2Node(ros_session, registry, cfg.node_name, cfg.namespace, cfg.domain_id, cfg.keys)
            try:
                arm = Ros2Arm(cfg, robot, node, on_state=on_state)
                service = ArmService(session, arm, prefix)
                print(f"{READY_LINE} arm={cfg.name} robot={robot.name} interface={cfg.interface} keys={cfg.keys} "
                      f"atp={prefix}/arm/{cfg.name}/* joint_states={node.key(arm.joint_states_topic, 'sensor_msgs/msg/JointState')} "
                      f"controller={arm.command_key}", flush=True)
                stop.wait()
            finally:
                if service is not None:
                    s, service = service, None
                    s.close()
                node.close()
        finally:
            if ros_session is not session:
                ros_session.close()


def _up(args) -> int:
    cfg = BridgeConfig(name=args.name, controller=args.controller, interface=args.interface,
                       joint_states=args.joint_states, domain_id=args.domain_id, node_name=args.node_name,
                       namespace=args.namespace, keys=args.keys, start_tolerance_rad=args.start_tolerance_rad,
                       arrival_tolerance_rad=args.arrival_tolerance_rad, stale_after_s=args.stale_after_s)
    if (args.model_store is None) != (args.model is None):
        raise InvalidArgumentError("--model-store and --model go together", field="model")
    robot = bridge_robot(args)
    # A peer that connects to the ROS 2 graph's router(s) only (scouting off, listening nowhere).
    ros_conf = loopback_config(connect=args.ros_connect, listen=[]) if args.ros_connect else None
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    serve(settings_from_args(args, DEFAULT_LISTEN).to_config(), ros_conf, cfg, robot, args.prefix, stop)
    return 0


def _types(args) -> int:
    from atp_ros2.idl import Registry
    from atp_ros2.interfaces import DEFINITIONS
    from atp_ros2.keys import dds_type_name
    from atp_ros2.typehash import type_hash

    registry = Registry(DEFINITIONS)
    for name in TYPES_SHOWN:
        print(json.dumps({"type": name, "dds_type": dds_type_name(name), "hash": type_hash(registry, name)}))
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="atp-ros2", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    up = sub.add_parser("up", help="serve a ros2_control arm on <prefix>/arm/<name>/...")
    up.add_argument("--name", required=True, help="the arm's name on atp's keys: <prefix>/arm/<name>/...")
    up.add_argument("--controller", required=True, help="the joint_trajectory_controller's name (e.g. "
                                                        "joint_trajectory_controller, arm_controller)")
    up.add_argument("--interface", choices=INTERFACES, default="topic",
                    help="topic: a JointTrajectory on /<controller>/joint_trajectory (default); action: a "
                         "FollowJointTrajectory goal to /<controller>/follow_joint_trajectory")
    up.add_argument("--joint-states", default="joint_states", help="the joint_state_broadcaster's topic "
                                                                     "(default joint_states, under --namespace)")
    up.add_argument("--domain-id", type=int, default=0, help="ROS_DOMAIN_ID of the graph (default 0)")
    up.add_argument("--node-name", default="atp_bridge", help="this node's name in the ROS 2 graph")
    up.add_argument("--namespace", default="/", help="this node's namespace; relative names resolve under it")
    up.add_argument("--keys", choices=LAYOUTS, default="rmw_zenoh",
                    help="rmw_zenoh (default), or ros2dds: zenoh-bridge-ros2dds's plain keys (Fast DDS, Cyclone DDS)")
    up.add_argument("--robot", default="lwr4", metavar="NAME|PATH.urdf",
                    help=f"the arm's model: a built-in {ROBOT_NAMES} or a URDF (its joints are matched by name)")
    up.add_argument("--ee-link", help="the chain's tip link in the URDF (default: its one obvious tip)")
    up.add_argument("--model-store", type=Path, help="take the arm's model from a stored model (with --model)")
    up.add_argument("--model", help="the stored model's name (its newest version)")
    up.add_argument("--start-tolerance-rad", type=float, default=START_TOLERANCE_RAD,
                    help=f"refuse trajectories starting farther from the arm (default {START_TOLERANCE_RAD} rad)")
    up.add_argument("--arrival-tolerance-rad", type=float, default=ARRIVAL_TOLERANCE_RAD,
                    help=f"a motion has arrived when every joint is this close to the last waypoint (default "
                         f"{ARRIVAL_TOLERANCE_RAD} rad)")
    up.add_argument("--stale-after-s", type=float, default=STATE_STALE_S,
                    help=f"a joint state older than this is an error, not an answer (default {STATE_STALE_S} s)")
    add_zenoh_arguments(up)
    up.add_argument("--ros-connect", action="append", default=[], metavar="ENDPOINT",
                    help="reach the ROS 2 graph's router over a session of its own (repeatable)")
    up.add_argument("--prefix", default="atp", help="atp's key-expression prefix (default: atp)")
    up.set_defaults(func=_up)
    types = sub.add_parser("types", help="the ROS 2 types atp speaks, with their DDS names and type hashes")
    types.set_defaults(func=_types)
    return ap


def main(argv=None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except AtpError as e:
        print(json.dumps(e.to_dict()), file=sys.stderr)
        return 2
    except ValueError as e:     # the zenoh settings (a config file, a --cfg value)
        print(f"atp-ros2: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
