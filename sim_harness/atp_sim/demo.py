"""The end of `make demo`: the bundled model plans through the service, the simulated arm executes.

Starts `atp-service up` and `atp-sim up` as separate processes on loopback, then as the client:
for every discrete code, plan from home to the paper's goal and execute; then move the arm elsewhere
and plan from its current joints (Client.plan_and_execute). Prints one line per execution and writes
PNGs of the plans and the executed motions.

    python -m atp_sim.demo [--out-dir demo_out/sim] [--realtime] [--model-store model_store]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from atp.constants import PAPER_GOAL_M
from atp_client import sim
from atp_client.client import Client
from atp_sim.config import EXECUTION_GOAL_TOLERANCE_M
from atp_sim.launch import endpoint, free_port, service_process, sim_process

ROBOT = "lwr4"
ELSEWHERE_OFFSET_RAD = (0.3, 0.2, -0.2, 0.25, 0.1, -0.2, 0.3)   # from home, for the "plan from here" run
DEFAULT_STORE = Path(__file__).resolve().parents[2] / "model_store"


def run(out_dir: Path, store: Path, realtime: bool) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    service_port, sim_port = free_port(), free_port()
    results = []
    with service_process(service_port, store), sim_process(sim_port, ROBOT, fast=not realtime):
        with Client(connect=[endpoint(service_port), endpoint(sim_port)], multicast_scouting=False,
                    timeout_s=30.0) as client:
            client.wait_for_service(timeout_s=60.0)
            sim.wait_for_sim(client.session, client.prefix, ROBOT)
            model = next(m for m in client.models()["models"] if m["default"])
            print(f"model {model['name']}/v{model['version']}: K={model['latent_discrete']} codes; "
                  f"goal {list(PAPER_GOAL_M)} m")
            runs = [(f"c{c}_from_home", c, None) for c in range(model["latent_discrete"])]
            home = np.array(model["manifest"]["home"])
            runs.append(("c0_from_elsewhere", 0, home + np.array(ELSEWHERE_OFFSET_RAD)))
            for label, c, start in runs:
                sim.reset(client.session, client.prefix, ROBOT, positions=start)
                plan, report = sim.plan_and_execute(client, PAPER_GOAL_M, c, robot=ROBOT)
                png = out_dir / f"execute_{label}.png"
                png.write_bytes(sim.render(client.session, client.prefix, ROBOT, plan, report,
                                           title=f"{label}: {report.final_goal_error_m * 1000:.3f} mm from the goal"))
                print(f"{label:18s} planned goal error {plan.goal_error_m:.1e} m | "
                      + sim.report_summary(report) + f" | {png}")
                results.append({"label": label, "c": c, "planned_goal_error_m": plan.goal_error_m,
                                **report.model_dump(exclude={"executed"})})
    ok = all(r["final_goal_error_m"] <= EXECUTION_GOAL_TOLERANCE_M and r["status"] == "completed" for r in results)
    summary = {"ok": ok, "goal_tolerance_m": EXECUTION_GOAL_TOLERANCE_M, "runs": results}
    (out_dir / "execute_report.json").write_text(json.dumps(summary, indent=2))
    print(f"{'all' if ok else 'NOT all'} executions ended within {EXECUTION_GOAL_TOLERANCE_M * 1000:.0f} mm of the "
          f"goal; report {out_dir / 'execute_report.json'}")
    return summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out-dir", type=Path, default=Path("demo_out/sim"))
    ap.add_argument("--model-store", type=Path, default=DEFAULT_STORE)
    ap.add_argument("--realtime", action="store_true", help="execute in real time (default: as fast as possible)")
    args = ap.parse_args(argv)
    return 0 if run(args.out_dir, args.model_store, args.realtime)["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
