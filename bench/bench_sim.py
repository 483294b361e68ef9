"""The simulated arm as a separate process: how fast it executes, and how its state stream arrives.

One run, real processes on loopback (`atp-sim up --fast` and `atp-sim up --realtime`), this process as
the client over zenoh:
  speed:  a 5 s trajectory (the bundled model's plan to the paper's goal, c = 0, duration_s = 5)
          executed in fast mode: simulated seconds per wall second, as the sim measures it (physics
          loop) and as the client sees it (query to reply); target >= 20x real time.
  stream: state messages delivered per second of simulated time while that fast motion runs (every
          message published, or how many were dropped), and per wall second from the real-time sim
          while idle and while moving, against the stated rate (100 Hz).

    python -m bench.bench_sim [--repeats 3] [--out bench/results/sim.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from atp.constants import PAPER_GOAL_M
from atp.plan.planner import Planner, PlanRequest
from atp.store import load_model
from atp_client import sim
from atp_sim.config import DEFAULT_STATE_RATE_HZ
from atp_sim.launch import client_config, endpoint, free_port, sim_process

TARGET_SPEEDUP = 20.0
TRAJECTORY_S = 5.0
STREAM_WINDOW_S = 3.0
ROBOT = "lwr4"
STORE = Path(__file__).resolve().parent.parent / "model_store"


def five_second_plan() -> dict:
    loaded = load_model(STORE, "lwr4-grasp")
    res = Planner(loaded).plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=0, duration_s=TRAJECTORY_S)])[0]
    return {"joint_names": list(loaded.robot.joint_names), "positions": res.positions.tolist(),
            "velocities": res.velocities.tolist(), "time_from_start": res.time_from_start.tolist(),
            "goal": list(PAPER_GOAL_M)}


class StateCounter:
    def __init__(self):
        self.lock = threading.Lock()
        self.samples: list[tuple[float, float, bool]] = []   # (wall s, sim s, moving)

    def __call__(self, s: sim.SimState) -> None:
        with self.lock:
            self.samples.append((time.monotonic(), s.sim_time_s, s.moving))

    def between(self, t0: float, t1: float) -> list[tuple[float, float, bool]]:
        with self.lock:
            return [x for x in self.samples if t0 <= x[0] <= t1]


def bench_fast(plan: dict, repeats: int) -> dict:
    port, prefix = free_port(), "benchfast"
    runs = []
    with sim_process(port, ROBOT, fast=True, prefix=prefix), zenoh.open(client_config(endpoint(port))) as session:
        sim.wait_for_sim(session, prefix, ROBOT)
        counter = StateCounter()
        sub = sim.subscribe_state(session, prefix, ROBOT, counter)
        for _ in range(repeats):
            sim.reset(session, prefix, ROBOT)
            time.sleep(0.2)
            t0 = time.monotonic()
            report = sim.execute(session, prefix, ROBOT, plan)
            t1 = time.monotonic()
            time.sleep(0.2)                      # let the last messages of the motion arrive
            moving = [x for x in counter.between(t0 - 0.05, t1 + 0.2) if x[2]]
            expected = report.executed_s * DEFAULT_STATE_RATE_HZ
            runs.append({
                "duration_s": report.duration_s,
                "executed_s": report.executed_s,
                "sim_wall_s": report.wall_s,
                "client_wall_s": t1 - t0,
                "speedup_sim": report.executed_s / report.wall_s,
                "speedup_client": report.executed_s / (t1 - t0),
                "final_goal_error_m": report.final_goal_error_m,
                "states_while_moving": len(moving),
                "states_expected": expected,
                "delivered_fraction": len(moving) / expected,
            })
        sub.undeclare()
    return {"runs": runs,
            "speedup_sim_median": float(np.median([r["speedup_sim"] for r in runs])),
            "speedup_client_median": float(np.median([r["speedup_client"] for r in runs])),
            "delivered_fraction_min": float(min(r["delivered_fraction"] for r in runs))}


def _rates(samples) -> dict:
    walls = np.array([w for w, _, _ in samples])
    sims = np.array([s for _, s, _ in samples])
    return {"messages": len(samples),
            "per_wall_second": float((len(walls) - 1) / (walls[-1] - walls[0])),
            "per_sim_second": float((len(sims) - 1) / (sims[-1] - sims[0])),
            "max_gap_wall_ms": float(np.diff(walls).max() * 1000)}


def bench_realtime_stream(plan: dict) -> dict:
    port, prefix = free_port(), "benchrt"
    with sim_process(port, ROBOT, fast=False, prefix=prefix), zenoh.open(client_config(endpoint(port))) as session:
        sim.wait_for_sim(session, prefix, ROBOT)
        counter = StateCounter()
        sub = sim.subscribe_state(session, prefix, ROBOT, counter)
        time.sleep(0.5)
        t0 = time.monotonic()
        time.sleep(STREAM_WINDOW_S)
        t1 = time.monotonic()
        report = sim.execute(session, prefix, ROBOT, plan)
        t2 = time.monotonic()
        sub.undeclare()
    idle = counter.between(t0, t1)
    moving = [x for x in counter.between(t1, t2) if x[2]]
    return {"stated_rate_hz": DEFAULT_STATE_RATE_HZ, "idle": _rates(idle), "moving": _rates(moving),
            "realtime_speed": report.executed_s / report.wall_s}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("bench/results/sim.json"))
    args = ap.parse_args(argv)
    plan = five_second_plan()
    fast = bench_fast(plan, args.repeats)
    stream = bench_realtime_stream(plan)
    result = {
        "trajectory_s": plan["time_from_start"][-1],
        "fast": fast,
        "realtime_stream": stream,
        "target_speedup": TARGET_SPEEDUP,
        "speedup_vs_target": fast["speedup_client_median"] / TARGET_SPEEDUP,
        "idle_rate_vs_stated": stream["idle"]["per_wall_second"] / DEFAULT_STATE_RATE_HZ,
        "moving_rate_vs_stated": stream["moving"]["per_wall_second"] / DEFAULT_STATE_RATE_HZ,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(f"fast mode, {result['trajectory_s']:.1f} s trajectory: {fast['speedup_sim_median']:.1f}x real time "
          f"in the physics loop, {fast['speedup_client_median']:.1f}x seen by the client "
          f"(target {TARGET_SPEEDUP:.0f}x: {result['speedup_vs_target']:.2f} of it); state messages delivered "
          f"while moving fast: {fast['delivered_fraction_min']:.3f} of {DEFAULT_STATE_RATE_HZ:.0f} per sim second")
    print(f"real-time state stream: idle {stream['idle']['per_wall_second']:.1f} Hz, moving "
          f"{stream['moving']['per_wall_second']:.1f} Hz (stated {DEFAULT_STATE_RATE_HZ:.0f} Hz of simulated time), "
          f"largest gap {max(stream['idle']['max_gap_wall_ms'], stream['moving']['max_gap_wall_ms']):.1f} ms")
    print(f"wrote {args.out}")
    return 0 if fast["speedup_client_median"] >= TARGET_SPEEDUP else 1


if __name__ == "__main__":
    sys.exit(main())
