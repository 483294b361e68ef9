"""Moving goals (issue 24): following a goal that moves while the arm moves, against a single plan and a DMP.

Real processes on loopback (`atp-service up` with the bundled model, `atp-sim up --realtime` of the lwr4),
this process as the client, the follower (atp_client.follow) in it:
  follow    the goal starts at GOAL_M; 1 s into the motion it moves 10 cm along x over 1.5 s, put at
            20 Hz on a key the follower subscribes to (c = 1, lead 60 ms). From the arm's state stream
            (100 Hz): the hand's final error to the last goal, the joint velocities against their limits,
            the largest sample-to-sample velocity change (per 10 ms of simulated time, measured and
            reference), and for every goal put the time until the arm is on its trajectory (the state's
            motion_id), p50 and p99, against 3x the replans' plan round trip (p50) + the lead.
  single    the same arm executing one plan for the first goal, no replans: its largest velocity change
            (the follow's target is at most 2x it).
  whole     the follow again with every replan a whole motion from the arm's state (Follower(phase=False)):
            what going on from the phase of the taught motion buys.
  dmp       movement_primitives' DMP of the demonstration of motion type c (the one nearest the goal),
            fit in joint space, integrated at 100 Hz from the arm's start with its goal set to the IK of
            each goal as it is put (warm-started from the last), executed on the same arm: final error,
            the largest velocity change, and for both: the joint RMS to the plan made for the final goal
            from the start (how much of the taught style survives).
  bad input a replacement that does not start at the arm's reference (refused, the motion goes on), a
            start velocity past a joint's limit (refused by the service), a goal key flooded at 1 kHz
            for 1 s (plans against messages, the last goal taken, the time from the last put to its
            takeover).

    python -m bench.bench_follow [--out bench/results/follow.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicHermiteSpline, CubicSpline

from atp.learn.demos import load_demonstrations
from atp.plan.planner import Planner
from atp.robot.ik import solve_ik
from atp.store import load_model
from atp_client import Client, sim
from atp_client.errors import InvalidArgument, ServiceError
from atp_client.follow import DEFAULT_LEAD_S
from atp_sim.launch import endpoint, free_port, service_process, sim_process
from bench.common import emit

ROOT = Path(__file__).resolve().parent.parent
STORE = ROOT / "model_store"
DEMOS = STORE / "demos" / "paper_grasps_lwr4.npz"
ROBOT = "lwr4"
PREFIX = "atpbenchfollow"
C = 1
GOAL_M = np.array([0.0, -0.7, 0.2])
MOVE_M = np.array([0.1, 0.0, 0.0])
MOVE_AFTER_S = 1.0                 # the goal starts moving this long into the motion
MOVE_FOR_S = 1.5
PUT_HZ = 20.0
STATE_HZ = 100.0                   # the simulator's default state rate: the velocity change's sampling
DMP_WEIGHTS_PER_DIM = 20
FLOOD_HZ = 1000.0
FLOOD_S = 1.0
TARGET_FINAL_ERROR_M = 1e-3
TARGET_DV_RATIO = 2.0
TARGET_LATENCY_PLAN_FACTOR = 3.0   # p50 put -> on the arm <= this x the plan's round trip + the lead
VELOCITY_LIMIT_SLACK = 0.02        # the simulator's own slack on the limits


class StateLog:
    """The arm's state stream, kept in arrival order."""

    def __init__(self):
        self.lock = threading.Lock()
        self.states: list[sim.SimState] = []

    def __call__(self, s: sim.SimState) -> None:
        with self.lock:
            self.states.append(s)

    def since(self, unix_s: float) -> list[sim.SimState]:
        with self.lock:
            return [s for s in self.states if s.unix_time_s is not None and s.unix_time_s >= unix_s]


def wait_until(cond, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return False


def settle(client: Client) -> None:
    if not wait_until(lambda: not sim.state(client.session, PREFIX, None, arm=ROBOT).moving, 30.0):
        raise RuntimeError("the arm did not come to rest")


def goal_schedule() -> list[tuple[float, np.ndarray]]:
    """(seconds after the motion's start, goal (3,) m): the puts of the moving goal."""
    n = int(round(MOVE_FOR_S * PUT_HZ))
    return [(MOVE_AFTER_S + k / PUT_HZ, GOAL_M + MOVE_M * k / n) for k in range(1, n + 1)]


def motion_states(states: list[sim.SimState]) -> list[sim.SimState]:
    """From the first moving state to the last (the motion, replacements included)."""
    moving = [i for i, s in enumerate(states) if s.moving]
    return states[moving[0]:moving[-1] + 1] if moving else []


def largest_change(t: np.ndarray, v: np.ndarray) -> float:
    """The largest sample-to-sample change of v (N, D), any joint, per 1 / STATE_HZ of the samples' own time
    t (N,) s: the stream's samples are not exactly 1 / STATE_HZ apart (a late one spans more motion)."""
    dt = np.diff(t)
    keep = dt > 0
    return float((np.abs(np.diff(v, axis=0))[keep] / dt[keep, None]).max() / STATE_HZ)


def velocity_figures(states: list[sim.SimState], limits: np.ndarray) -> dict:
    """The largest sample-to-sample joint velocity change (rad/s per 1 / STATE_HZ of simulated time, any joint)
    of the measured and the reference velocities, and the largest |velocity| / limit."""
    t = np.array([s.sim_time_s for s in states])
    measured = np.array([s.velocities for s in states])
    with_ref = [i for i, s in enumerate(states) if s.reference is not None]
    reference = np.array([states[i].reference["velocities"] for i in with_ref])
    return {"max_dv_measured_rad_s": largest_change(t, measured),
            "max_dv_reference_rad_s": largest_change(t[with_ref], reference),
            "max_speed_over_limit_measured": float((np.abs(measured) / limits).max()),
            "max_speed_over_limit_reference": float((np.abs(reference) / limits).max()),
            "samples": len(states)}


def reference_curve(states: list[sim.SimState]) -> tuple[np.ndarray, np.ndarray]:
    """(t (N,) s from the motion's first state, reference positions (N, D)) of a motion's states."""
    kept = [s for s in states if s.reference is not None]
    t = np.array([s.unix_time_s for s in kept])
    return t - t[0], np.array([s.reference["positions"] for s in kept])


def rms_to(t: np.ndarray, q: np.ndarray, plan) -> float:
    """Joint RMS (rad) of a motion (t (N,), q (N, D)) to a plan's Hermite curve over the same times (either
    held at its end after it)."""
    curve = CubicHermiteSpline(plan.time_from_start, plan.positions, plan.velocities, axis=0)
    tt = np.clip(t, 0.0, plan.time_from_start[-1])
    return float(np.sqrt(np.mean((q - curve(tt)) ** 2)))


# --- the scenarios ---------------------------------------------------------------------------------
def run_single(client: Client, log: StateLog, limits: np.ndarray) -> dict:
    """One plan for the first goal, executed with no replans."""
    settle(client)
    sim.reset(client.session, PREFIX, ROBOT)
    t0 = time.time()
    plan, report = client.plan_and_execute(GOAL_M.tolist(), c=C, arm=ROBOT)
    states = motion_states(log.since(t0))
    return {"final_error_m": report.final_goal_error_m, "duration_s": plan.duration_s,
            **velocity_figures(states, limits)}


def run_follow(client: Client, log: StateLog, limits: np.ndarray, phase: bool = True) -> tuple[dict, list]:
    """The moving goal, followed (phase=False: every replan a whole motion from the arm's state)."""
    settle(client)
    sim.reset(client.session, PREFIX, ROBOT)
    key = f"{PREFIX}/bench/goal"
    pub = client.session.declare_publisher(key)
    puts: list[tuple[float, list[float]]] = []
    t0 = time.time()
    with client.follow(key, arm=ROBOT, c=C, phase=phase) as follower:
        puts.append((time.time(), GOAL_M.tolist()))
        pub.put(json.dumps({"goal": GOAL_M.tolist()}))
        if not wait_until(lambda: sim.state(client.session, PREFIX, None, arm=ROBOT).moving, 5.0):
            raise RuntimeError("the arm did not start")
        start = time.monotonic()
        for at, goal in goal_schedule():
            time.sleep(max(0.0, start + at - time.monotonic()))
            puts.append((time.time(), goal.tolist()))
            pub.put(json.dumps({"goal": goal.tolist()}))
        settle(client)
    pub.undeclare()
    states = motion_states(log.since(t0))
    final = sim.state(client.session, PREFIX, None, arm=ROBOT)
    events = follower.events
    taken = [e for e in events if e.outcome == "taken"]
    latency = takeover_latencies(puts, taken, states)
    plan_ms = np.array([e.plan_ms for e in events if e.plan_ms is not None])
    out = {"puts": len(puts), "replans": len(events), "taken": len(taken),
           "refused": [e.line() for e in events if e.outcome != "taken"],
           "final_error_m": float(np.linalg.norm(np.asarray(final.ee_position_m) - puts[-1][1])),
           "plan_ms_p50": float(np.median(plan_ms)), "plan_ms_p99": float(np.percentile(plan_ms, 99)),
           "lead_ms": DEFAULT_LEAD_S * 1e3, **latency, **velocity_figures(states, limits)}
    out["latency_target_ms"] = TARGET_LATENCY_PLAN_FACTOR * out["plan_ms_p50"] + out["lead_ms"]
    return out, states


def takeover_latencies(puts: list, taken: list, states: list[sim.SimState]) -> dict:
    """For every goal put whose plan was taken: put -> the first state of its motion (motion ids are given in
    the order the arm takes the trajectories: the first taken is the motion's first id). p50/p99 in ms,
    with the nominal takeover (its start_time_unix_s) beside it."""
    first_seen: dict[int, float] = {}
    for s in states:
        first_seen.setdefault(s.motion_id, s.unix_time_s)
    ids = sorted(first_seen)
    observed, nominal = [], []
    for i, e in enumerate(taken):
        put_unix = puts[e.seq - 1][0]
        if i < len(ids):
            observed.append((first_seen[ids[i]] - put_unix) * 1e3)
        nominal.append((e.takeover_unix_s - put_unix) * 1e3)
    return {"latency_ms_p50": float(np.median(observed)), "latency_ms_p99": float(np.percentile(observed, 99)),
            "nominal_latency_ms_p50": float(np.median(nominal)), "motions_seen": len(ids),
            "latencies_measured": len(observed)}


def demonstration_of_type(planner: Planner, demos: np.ndarray, robot) -> np.ndarray:
    """The demonstration the model gives motion type C whose goal is nearest GOAL_M (T, D)."""
    kinds = [planner.encode(d)["c"] for d in demos]
    members = [i for i, k in enumerate(kinds) if k == C] or list(range(len(demos)))
    dist = [np.linalg.norm(robot.fk(demos[i][-1]) - GOAL_M) for i in members]
    return demos[members[int(np.argmin(dist))]]


def dmp_trajectory(robot, demo: np.ndarray, start: np.ndarray, duration_s: float) -> dict:
    """A DMP of the demonstration (resampled to 100 Hz by a cubic spline), integrated from `start` over
    duration_s at 100 Hz with its goal set to the IK of each goal as it is put -> a trajectory payload
    (every 5th sample, with velocities) and the dense (t, q, qd)."""
    from movement_primitives.dmp import DMP

    dt = 1.0 / STATE_HZ
    demo_t = np.linspace(0.0, duration_s, len(demo))
    dense_t = np.arange(0.0, duration_s + 0.5 * dt, dt)
    dmp = DMP(n_dims=robot.dof, execution_time=duration_s, dt=dt, n_weights_per_dim=DMP_WEIGHTS_PER_DIM)
    dmp.imitate(dense_t, CubicSpline(demo_t, demo)(dense_t))
    q_goal, _ = solve_ik(robot, GOAL_M, None, demo[-1])
    dmp.configure(start_y=start, goal_y=q_goal)
    schedule = goal_schedule()
    y, yd = start.copy(), np.zeros(robot.dof)
    ts, qs, qds = [0.0], [y], [yd]
    for k in range(1, len(dense_t)):
        t = k * dt
        while schedule and schedule[0][0] <= t + 1e-9:
            q_goal, _ = solve_ik(robot, schedule.pop(0)[1], None, q_goal)
            dmp.configure(goal_y=q_goal)
        y, yd = dmp.step(y, yd)
        ts.append(t), qs.append(y), qds.append(yd)
    t, q, qd = np.array(ts), np.array(qs), np.array(qds)
    keep = np.unique(np.r_[np.arange(0, len(t), 5), len(t) - 1])
    payload = {"positions": q[keep].tolist(), "velocities": qd[keep].tolist(),
               "time_from_start": t[keep].tolist(), "goal": (GOAL_M + MOVE_M).tolist()}
    return {"payload": payload, "t": t, "q": q, "qd": qd}


def run_dmp(client: Client, log: StateLog, robot, planner: Planner, limits: np.ndarray, duration_s: float) -> tuple:
    settle(client)
    sim.reset(client.session, PREFIX, ROBOT)
    start = np.asarray(sim.state(client.session, PREFIX, None, arm=ROBOT).positions)
    demos = load_demonstrations(DEMOS, robot).positions
    traj = dmp_trajectory(robot, demonstration_of_type(planner, demos, robot), start, duration_s)
    out = {"own_max_dv_rad_s": largest_change(traj["t"], traj["qd"]),
           "own_max_speed_over_limit": float((np.abs(traj["qd"]) / limits).max()),
           "own_final_error_m": float(np.linalg.norm(robot.fk(traj["q"][-1]) - (GOAL_M + MOVE_M)))}
    t0 = time.time()
    try:
        report = sim.execute(client.session, PREFIX, None, traj["payload"], arm=ROBOT)
    except InvalidArgument as e:
        out["executed"], out["refused"] = False, f"{e.field}: {e}"
        return out, None, traj
    states = motion_states(log.since(t0))
    out.update(executed=True, final_error_m=report.final_goal_error_m, **velocity_figures(states, limits))
    return out, states, traj


def run_bad_input(client: Client, limits: np.ndarray) -> dict:
    out = {}
    settle(client)
    sim.reset(client.session, PREFIX, ROBOT)
    plan = client.plan(GOAL_M.tolist(), c=C)
    runner = threading.Thread(target=lambda: sim.execute(client.session, PREFIX, None, plan, arm=ROBOT), daemon=True)
    runner.start()
    wait_until(lambda: sim.state(client.session, PREFIX, None, arm=ROBOT).moving, 5.0)
    time.sleep(0.5)
    before = sim.state(client.session, PREFIX, None, arm=ROBOT).motion_id
    off = sim.trajectory_payload(plan)
    off["positions"] = (np.asarray(off["positions"]) + 0.2).tolist()
    try:
        sim.execute(client.session, PREFIX, None, off, arm=ROBOT)
        out["off_reference"] = {"refused": False}
    except InvalidArgument as e:
        st = sim.state(client.session, PREFIX, None, arm=ROBOT)
        out["off_reference"] = {"refused": True, "field": e.field, "message": str(e),
                                "motion_went_on": bool(st.moving and st.motion_id == before)}
    runner.join(timeout=15)
    q0 = sim.state(client.session, PREFIX, None, arm=ROBOT).positions
    too_fast = [0.0] * len(q0)
    too_fast[0] = 2.0 * float(limits[0])
    try:
        client.plan(GOAL_M.tolist(), c=C, start=q0, start_velocity=too_fast)
        out["start_velocity_past_limit"] = {"refused": False}
    except ServiceError as e:
        out["start_velocity_past_limit"] = {"refused": True, "code": e.code, "field": getattr(e, "field", None),
                                            "message": str(e)}
    out["flood"] = run_flood(client)
    return out


def run_flood(client: Client) -> dict:
    settle(client)
    sim.reset(client.session, PREFIX, ROBOT)
    key = f"{PREFIX}/bench/flood"
    pub = client.session.declare_publisher(key)
    with client.follow(key, arm=ROBOT, c=C) as follower:
        end, k = time.monotonic() + FLOOD_S, 0
        period = 1.0 / FLOOD_HZ
        next_put = time.monotonic()
        while time.monotonic() < end:
            pub.put(json.dumps({"goal": (GOAL_M + MOVE_M * (k % 100) / 100).tolist()}))
            k += 1
            next_put += period
            time.sleep(max(0.0, next_put - time.monotonic()))
        last = (GOAL_M + MOVE_M * ((k - 1) % 100) / 100).tolist()
        last_put = time.time()
        ok = wait_until(lambda: follower.events and follower.events[-1].goal == last, 5.0)
        settle(client)
    pub.undeclare()
    events = follower.events
    final = sim.state(client.session, PREFIX, None, arm=ROBOT)
    return {"messages": k, "seconds": FLOOD_S, "replans": len(events),
            "taken": sum(e.outcome == "taken" for e in events), "last_goal_planned": bool(ok),
            "last_outcome": events[-1].outcome if events else None,
            "last_put_to_takeover_ms": ((events[-1].takeover_unix_s - last_put) * 1e3
                                        if ok and events[-1].takeover_unix_s else None),
            "final_error_m": float(np.linalg.norm(np.asarray(final.ee_position_m) - last))}


def run() -> dict:
    loaded = load_model(STORE, "lwr4-grasp")
    robot, planner = loaded.robot, Planner(loaded)
    limits = np.asarray(robot.velocity_limits)
    service, arm = free_port(), free_port()
    log = StateLog()
    with service_process(service, STORE, prefix=PREFIX), sim_process(arm, ROBOT, fast=False, prefix=PREFIX):
        with Client(connect=[endpoint(service), endpoint(arm)], multicast_scouting=False, prefix=PREFIX,
                    timeout_s=30) as client:
            client.wait_for_service(60)
            sim.wait_for_sim(client.session, PREFIX, None, arm=ROBOT)
            client.plan(GOAL_M.tolist(), c=C)                       # loaded and warm
            sub = sim.subscribe_state(client.session, PREFIX, None, log, arm=ROBOT)
            try:
                single = run_single(client, log, limits)
                follow, follow_states = run_follow(client, log, limits)
                whole, whole_states = run_follow(client, log, limits, phase=False)
                dmp, dmp_states, traj = run_dmp(client, log, robot, planner, limits, single["duration_s"])
                bad = run_bad_input(client, limits)
            finally:
                sub.undeclare()
            settle(client)
            sim.reset(client.session, PREFIX, ROBOT)
            q_home = sim.state(client.session, PREFIX, None, arm=ROBOT).positions
            final_plan = client.plan((GOAL_M + MOVE_M).tolist(), c=C, start=q_home)
    t, q = reference_curve(follow_states)
    follow["rms_to_final_goal_plan_rad"] = rms_to(t, q, final_plan)
    t, q = reference_curve(whole_states)
    whole["rms_to_final_goal_plan_rad"] = rms_to(t, q, final_plan)
    dmp["rms_to_final_goal_plan_rad"] = rms_to(traj["t"], traj["q"], final_plan)
    return assemble(single, follow, whole, dmp, bad)


def assemble(single: dict, follow: dict, whole: dict, dmp: dict, bad: dict) -> dict:
    ratio = follow["max_dv_measured_rad_s"] / single["max_dv_measured_rad_s"]
    checks = {
        "final_error": follow["final_error_m"] < TARGET_FINAL_ERROR_M,
        "velocity_limits": follow["max_speed_over_limit_measured"] <= 1.0 + VELOCITY_LIMIT_SLACK,
        "velocity_change": ratio <= TARGET_DV_RATIO,
        "latency": follow["latency_ms_p50"] <= follow["latency_target_ms"],
        "bad_input": (bad["off_reference"].get("refused", False) and bad["off_reference"].get("motion_went_on", False)
                      and bad["start_velocity_past_limit"]["refused"] and bad["flood"]["last_goal_planned"]
                      and bad["flood"]["replans"] < bad["flood"]["messages"] / 5),
    }
    return {"scenario": {"goal_m": GOAL_M.tolist(), "move_m": MOVE_M.tolist(), "move_after_s": MOVE_AFTER_S,
                         "move_for_s": MOVE_FOR_S, "put_hz": PUT_HZ, "c": C, "state_hz": STATE_HZ},
            "targets": {"final_error_m": TARGET_FINAL_ERROR_M, "dv_ratio": TARGET_DV_RATIO,
                        "latency_plan_factor": TARGET_LATENCY_PLAN_FACTOR},
            "single": single, "follow": follow, "dv_ratio_measured": ratio,
            "follow_whole_motions": whole,
            "whole_dv_ratio_measured": whole["max_dv_measured_rad_s"] / single["max_dv_measured_rad_s"],
            "dv_ratio_reference": follow["max_dv_reference_rad_s"] / single["max_dv_reference_rad_s"],
            "dmp": dmp, "bad_input": bad, "checks": checks, "met": all(checks.values())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    emit(run(), args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
