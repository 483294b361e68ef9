"""A stand-in ROS 2 arm, written from the specs and nothing of atp_ros2: a joint_state_broadcaster and a
joint_trajectory_controller (topic and FollowJointTrajectory action) on rmw_zenoh's keys, CDR and
attachments (ros2/rmw_zenoh docs/design.md, 2feea92), or on zenoh-bridge-ros2dds's plain keys. Its
zenoh session is a router: the ROS 2 graph's `rmw_zenohd`.

CDR comes from mcap-ros2-support's dynamic codec (an implementation other than atp's), over the message
definitions written below; the JointState and JointTrajectory type hashes are the literal values a
ROS 2 Jazzy graph shows. The action's hashes have no outside reference here: they come on the command
line (the test passes the values atp computes, so a wrong rule there would not be caught by this arm).

The arm tracks its controller's reference exactly: a cubic Hermite through the points' positions and
velocities (linear without velocities), from the time the trajectory arrives; an empty trajectory, or a
cancelled goal, holds the arm where it is. Every trajectory and goal received is appended to --log as
one JSON line. `standin/pause_states` (a query, payload seconds) stops the joint states for a while.

    python tests/ros2_standin_arm.py --listen tcp/127.0.0.1:PORT --joints j1,j2 --home 0,0 --log FILE
"""

from __future__ import annotations

import argparse
import json
import signal
import struct
import threading
import time

import numpy as np
import zenoh
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic
from scipy.interpolate import CubicHermiteSpline

READY = "standin ready"
STATE_RATE_HZ = 100.0
JOINT_STATE_HASH = "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
JOINT_TRAJECTORY_HASH = "RIHS01_179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e"
SUCCEEDED, CANCELED = 4, 5
SEP = "=" * 80 + "\n"
TIME = "int32 sec\nuint32 nanosec\n"
HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
POINT = ("float64[] positions\nfloat64[] velocities\nfloat64[] accelerations\nfloat64[] effort\n"
         "builtin_interfaces/Duration time_from_start\n")
TRAJ = "std_msgs/Header header\nstring[] joint_names\ntrajectory_msgs/JointTrajectoryPoint[] points\n"
DEPS_TRAJ = (SEP + "MSG: std_msgs/Header\n" + HEADER + SEP + "MSG: builtin_interfaces/Time\n" + TIME + SEP
             + "MSG: trajectory_msgs/JointTrajectoryPoint\n" + POINT + SEP + "MSG: builtin_interfaces/Duration\n" + TIME)
MULTI = ("std_msgs/Header header\nstring[] joint_names\ntrajectory_msgs/MultiDOFJointTrajectoryPoint[] points\n")
MULTI_POINT = ("geometry_msgs/Transform[] transforms\ngeometry_msgs/Twist[] velocities\ngeometry_msgs/Twist[] "
               "accelerations\nbuiltin_interfaces/Duration time_from_start\n")
GOAL = ("trajectory_msgs/JointTrajectory trajectory\ntrajectory_msgs/MultiDOFJointTrajectory multi_dof_trajectory\n"
        "control_msgs/JointTolerance[] path_tolerance\ncontrol_msgs/JointComponentTolerance[] component_path_tolerance\n"
        "control_msgs/JointTolerance[] goal_tolerance\ncontrol_msgs/JointComponentTolerance[] component_goal_tolerance\n"
        "builtin_interfaces/Duration goal_time_tolerance\n")
GOAL_DEPS = (SEP + "MSG: trajectory_msgs/JointTrajectory\n" + TRAJ + DEPS_TRAJ
             + SEP + "MSG: trajectory_msgs/MultiDOFJointTrajectory\n" + MULTI
             + SEP + "MSG: trajectory_msgs/MultiDOFJointTrajectoryPoint\n" + MULTI_POINT
             + SEP + "MSG: geometry_msgs/Transform\ngeometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n"
             + SEP + "MSG: geometry_msgs/Twist\ngeometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n"
             + SEP + "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
             + SEP + "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"
             + SEP + "MSG: control_msgs/JointTolerance\nstring name\nfloat64 position\nfloat64 velocity\nfloat64 acceleration\n"
             + SEP + "MSG: control_msgs/JointComponentTolerance\nstring joint_name\nuint16 component\nfloat64 position\n"
                     "float64 velocity\nfloat64 acceleration\n")
UUID = SEP + "MSG: unique_identifier_msgs/UUID\nuint8[16] uuid\n"
GOAL_INFO = SEP + "MSG: action_msgs/GoalInfo\nunique_identifier_msgs/UUID goal_id\nbuiltin_interfaces/Time stamp\n"
# mcap-ros2-support's parser takes message names without '_': the action's types go by such aliases
# (CDR carries no names, only the fields in order).
SCHEMAS = {
    "sensor_msgs/JointState": ("std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
                               "float64[] effort\n" + SEP + "MSG: std_msgs/Header\n" + HEADER + SEP
                               + "MSG: builtin_interfaces/Time\n" + TIME),
    "trajectory_msgs/JointTrajectory": TRAJ + DEPS_TRAJ,
    "control_msgs/SendGoalRequest": ("unique_identifier_msgs/UUID goal_id\ncontrol_msgs/FJTGoal goal\n" + UUID + SEP
                                     + "MSG: control_msgs/FJTGoal\n" + GOAL + GOAL_DEPS),
    "control_msgs/SendGoalResponse": "bool accepted\nbuiltin_interfaces/Time stamp\n" + SEP + "MSG: builtin_interfaces/Time\n" + TIME,
    "control_msgs/GetResultRequest": "unique_identifier_msgs/UUID goal_id\n" + UUID,
    "control_msgs/GetResultResponse": ("int8 status\ncontrol_msgs/FJTResult result\n" + SEP
                                       + "MSG: control_msgs/FJTResult\nint32 error_code\nstring error_string\n"),
    "action_msgs/CancelGoalRequest": "action_msgs/GoalInfo goal_info\n" + GOAL_INFO + UUID + SEP + "MSG: builtin_interfaces/Time\n" + TIME,
    "action_msgs/CancelGoalResponse": ("int8 return_code\naction_msgs/GoalInfo[] goals_canceling\n" + GOAL_INFO + UUID
                                       + SEP + "MSG: builtin_interfaces/Time\n" + TIME),
}
DECODE = {name: generate_dynamic(name, text)[name] for name, text in SCHEMAS.items()}
ENCODE = {name: serialize_dynamic(name, text)[name] for name, text in SCHEMAS.items()}


def attachment(seq: int, gid: bytes) -> bytes:
    """rmw_zenoh's: int64 sequence number, int64 source timestamp (ns), a length byte 16, the GID."""
    return struct.pack("<qqB", seq, time.time_ns(), 16) + gid


def echo_attachment(query: zenoh.Query) -> bytes | None:
    att = query.attachment
    if att is None:
        return None
    raw = att.to_bytes()
    seq, _, n = struct.unpack_from("<qqB", raw)
    return attachment(seq, raw[17:17 + n])


class Arm:
    """The joints and the controller's reference; thread-safe."""

    def __init__(self, joints: list[str], home: np.ndarray):
        self.joints, self.lock = joints, threading.Lock()
        self.q = home.copy()
        self.spline = None          # (t0, times, callable) of the running trajectory
        self.on_done = None

    def follow(self, names: list[str], points: list, on_done=None) -> None:
        """Start a trajectory (names in any order); an empty one holds."""
        now = time.monotonic()
        with self.lock:
            if self.on_done is not None:
                done, self.on_done = self.on_done, None
                threading.Thread(target=done, args=(CANCELED,), daemon=True).start()
            if not points:
                self.spline = None
                return
            order = [names.index(j) for j in self.joints]
            t = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in points])
            pos = np.array([[p.positions[i] for i in order] for p in points])
            with_velocities = all(len(p.velocities) == len(names) for p in points)
            vel = np.array([[p.velocities[i] for i in order] for p in points]) if with_velocities else None
            if t[0] > 0:        # from where the arm is, as the joint_trajectory_controller does
                t, pos = np.concatenate([[0.0], t]), np.vstack([self.q, pos])
                vel = np.vstack([np.zeros(len(self.joints)), vel]) if vel is not None else None
            if vel is not None:
                f = CubicHermiteSpline(t, pos, vel, axis=0)
            else:
                def f(s, t=t, pos=pos):
                    return np.array([np.interp(s, t, pos[:, j]) for j in range(pos.shape[1])])
            self.spline, self.on_done = (now, t, f), on_done

    def step(self) -> np.ndarray:
        with self.lock:
            if self.spline is not None:
                t0, t, f = self.spline
                s = time.monotonic() - t0
                self.q = np.asarray(f(min(s, t[-1])), dtype=np.float64)
                if s >= t[-1]:
                    self.spline = None
                    if self.on_done is not None:
                        done, self.on_done = self.on_done, None
                        threading.Thread(target=done, args=(SUCCEEDED,), daemon=True).start()
            return self.q.copy()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--listen", required=True)
    ap.add_argument("--joints", required=True)
    ap.add_argument("--home", required=True)
    ap.add_argument("--log", required=True)
    ap.add_argument("--controller", default="arm_controller")
    ap.add_argument("--layout", choices=["rmw_zenoh", "ros2dds"], default="rmw_zenoh")
    ap.add_argument("--action-hashes", default="{}", help='JSON {"send_goal": h, "get_result": h, "cancel_goal": h}')
    ap.add_argument("--attach-every", type=int, default=1,
                    help="put rmw_zenoh's attachment on every Nth joint state only (0: never): other tools publish "
                         "without one")
    args = ap.parse_args()
    joints = args.joints.split(",")
    arm = Arm(joints, np.array([float(v) for v in args.home.split(",")]))
    hashes = json.loads(args.action_hashes)
    zenoh_keys = args.layout == "rmw_zenoh"
    ctl = args.controller

    def key(name: str, dds_type: str, hash_: str) -> str:
        return f"0/{name}/{dds_type}/{hash_}" if zenoh_keys else name

    js_key = key("joint_states", "sensor_msgs::msg::dds_::JointState_", JOINT_STATE_HASH)
    jt_key = key(f"{ctl}/joint_trajectory", "trajectory_msgs::msg::dds_::JointTrajectory_", JOINT_TRAJECTORY_HASH)
    act = f"{ctl}/follow_joint_trajectory/_action"
    sg_key = key(f"{act}/send_goal", "control_msgs::action::dds_::FollowJointTrajectory_SendGoal_", hashes.get("send_goal", "x"))
    gr_key = key(f"{act}/get_result", "control_msgs::action::dds_::FollowJointTrajectory_GetResult_", hashes.get("get_result", "x"))
    cg_key = key(f"{act}/cancel_goal", "action_msgs::srv::dds_::CancelGoal_", hashes.get("cancel_goal", "x"))
    log_lock = threading.Lock()
    goals: dict[bytes, dict] = {}       # goal id -> {"status": int | None, "query": pending get_result}
    pause_until = [0.0]
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())

    def log(entry: dict) -> None:
        with log_lock, open(args.log, "a") as f:
            f.write(json.dumps(entry) + "\n")

    def points_doc(traj) -> list:
        return [{"positions": list(p.positions), "velocities": list(p.velocities),
                 "time_from_start": [p.time_from_start.sec, p.time_from_start.nanosec]} for p in traj.points]

    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps([args.listen]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as session:
        zid = str(session.zid())
        gid = bytes(range(16))
        tokens = []
        if zenoh_keys:
            node = "arm_controller_node"
            base = f"@ros2_lv/0/{zid}/0"
            qos = "::,10:,:,:,,"
            tokens.append(f"{base}/0/NN/%/%/{node}")
            tokens.append(f"{base}/1/MP/%/%/{node}/%joint_states/sensor_msgs::msg::dds_::JointState_/{JOINT_STATE_HASH}/{qos}")
            tokens.append(f"{base}/2/MS/%/%/{node}/%{ctl}%joint_trajectory/trajectory_msgs::msg::dds_::JointTrajectory_/"
                          f"{JOINT_TRAJECTORY_HASH}/{qos}")
        tokens = [session.liveliness().declare_token(t) for t in tokens]

        def on_trajectory(sample: zenoh.Sample) -> None:
            traj = DECODE["trajectory_msgs/JointTrajectory"](sample.payload.to_bytes())
            log({"kind": "topic", "joint_names": list(traj.joint_names), "points": points_doc(traj),
                 "attachment": sample.attachment is not None and len(sample.attachment.to_bytes()) == 33})
            arm.follow(list(traj.joint_names), traj.points)

        def finish(goal_id: bytes, status: int) -> None:
            g = goals.get(goal_id)
            if g is None or g["status"] is not None:
                return
            g["status"] = status
            q = g.pop("query", None)
            if q is not None:
                reply_result(q, status)

        def reply_result(q: zenoh.Query, status: int) -> None:
            body = ENCODE["control_msgs/GetResultResponse"]({"status": status, "result": {"error_code": 0, "error_string": ""}})
            q.reply(q.key_expr, body, attachment=echo_attachment(q))
            q.drop()

        def on_send_goal(q: zenoh.Query) -> None:
            with q:
                req = DECODE["control_msgs/SendGoalRequest"](q.payload.to_bytes())
                traj = req.goal.trajectory
                goal_id = bytes(req.goal_id.uuid)
                ok = sorted(traj.joint_names) == sorted(joints)
                log({"kind": "goal" if ok else "rejected", "goal_id": goal_id.hex(), "joint_names": list(traj.joint_names),
                     "points": points_doc(traj), "attachment": q.attachment is not None})
                if ok:
                    goals[goal_id] = {"status": None}
                    arm.follow(list(traj.joint_names), traj.points, on_done=lambda s: finish(goal_id, s))
                now = time.time_ns()
                body = ENCODE["control_msgs/SendGoalResponse"]({"accepted": ok, "stamp": {"sec": now // 10**9,
                                                                                            "nanosec": now % 10**9}})
                q.reply(q.key_expr, body, attachment=echo_attachment(q))

        def on_get_result(q: zenoh.Query) -> None:
            req = DECODE["control_msgs/GetResultRequest"](q.payload.to_bytes())
            g = goals.get(bytes(req.goal_id.uuid))
            if g is None:
                reply_result(q, 0)
            elif g["status"] is not None:
                reply_result(q, g["status"])
            else:
                g["query"] = q              # answered when the goal ends

        def on_cancel(q: zenoh.Query) -> None:
            with q:
                req = DECODE["action_msgs/CancelGoalRequest"](q.payload.to_bytes())
                gid_ = bytes(req.goal_info.goal_id.uuid)
                live = [k for k, g in goals.items() if g["status"] is None and (gid_ == bytes(16) or k == gid_)]
                log({"kind": "cancel", "goal_id": gid_.hex(), "canceling": [k.hex() for k in live]})
                arm.follow(joints, [])      # hold where the arm is; the running goal ends as canceled
                body = ENCODE["action_msgs/CancelGoalResponse"]({"return_code": 0, "goals_canceling": [
                    {"goal_id": {"uuid": k}, "stamp": {"sec": 0, "nanosec": 0}} for k in live]})
                q.reply(q.key_expr, body, attachment=echo_attachment(q))

        def on_pause(q: zenoh.Query) -> None:
            with q:
                pause_until[0] = time.monotonic() + float(q.payload.to_bytes().decode())
                q.reply(q.key_expr, b"ok")

        decls = [session.declare_subscriber(jt_key, on_trajectory),
                 session.declare_queryable(sg_key, on_send_goal, complete=True),
                 session.declare_queryable(gr_key, on_get_result, complete=True),
                 session.declare_queryable(cg_key, on_cancel, complete=True),
                 session.declare_queryable("standin/pause_states", on_pause)]
        pub = session.declare_publisher(js_key)
        print(f"{READY} js={js_key} jt={jt_key} send_goal={sg_key}", flush=True)
        names = list(reversed(joints)) + ["finger_joint"]     # another order, and a joint off the chain
        seq, period, next_t = 0, 1.0 / STATE_RATE_HZ, time.monotonic()
        while not stop.is_set():
            q = arm.step()
            if time.monotonic() >= pause_until[0]:
                seq += 1
                now = time.time_ns()
                msg = {"header": {"stamp": {"sec": now // 10**9, "nanosec": now % 10**9}, "frame_id": ""},
                       "name": names, "position": [float(q[joints.index(n)]) if n in joints else 0.01 for n in names],
                       "velocity": [], "effort": []}
                data = ENCODE["sensor_msgs/JointState"](msg)
                if zenoh_keys and args.attach_every and seq % args.attach_every == 0:
                    pub.put(data, attachment=attachment(seq, gid))
                else:
                    pub.put(data)
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))
        for d in decls:
            d.undeclare()
        pub.undeclare()
        for t in tokens:
            t.undeclare()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
