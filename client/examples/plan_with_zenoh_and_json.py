"""Plan with nothing but zenoh and JSON: what a program in any language does (docs/wire.md).

    python client/examples/plan_with_zenoh_and_json.py [--connect tcp/127.0.0.1:7447]

No atp package is imported. One plan by selector parameters, one by JSON payload with a via point,
then a stream of one plan per discrete code (ConsolidationMode.NONE, or zenoh keeps only one reply).
"""

import argparse
import json

import zenoh


def get(session, selector, payload=None):
    """Every reply of one query, decoded: a plan dict, or an error dict {code, message, field}."""
    out = []
    for reply in session.get(selector, payload=payload, encoding="application/json" if payload else None,
                             consolidation=zenoh.ConsolidationMode.NONE, timeout=10.0):
        if reply.ok is not None:
            out.append(json.loads(reply.ok.payload.to_bytes()))
        else:
            data = reply.err.payload.to_bytes()
            out.append({"error": json.loads(data) if data.startswith(b"{") else data.decode()})
    return out


def show(plan):
    if "error" in plan:
        print("  error:", plan["error"])
        return
    print(f"  c={plan['c']} z={plan['z']} from {plan['model']['name']}/v{plan['model']['version']}: "
          f"{len(plan['positions'])} waypoints, goal error {plan['goal_error_m'] * 1000:.4f} mm "
          f"(decoder {plan['raw_goal_error_m'] * 1000:.2f} mm), duration {plan['duration_s']:.2f} s")


def main(conf: zenoh.Config, prefix: str = "atp"):
    with zenoh.open(conf) as session:
        print("by selector:")
        for p in get(session, f"{prefix}/plan?goal=0,-0.7,0.2;c=1;z=0,1.2,0,0,0"):
            show(p)
        print("by JSON payload, with a via point half way:")
        body = {"goal": [0.0, -0.7, 0.2], "c": 2,
                "constraints": {"via_points": [{"phase": 0.5, "position": [0.0, -0.55, 0.45]}]}}
        for p in get(session, f"{prefix}/plan", json.dumps(body).encode()):
            show(p)
        print("a stream, one plan per code:")
        for p in sorted(get(session, f"{prefix}/plan?goal=0,-0.7,0.2;codes=all"), key=lambda p: p.get("index", 0)):
            show(p)
        print("a bad request:")
        for p in get(session, f"{prefix}/plan?goal=0,-0.7,0.2;c=9"):
            show(p)


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--prefix", default="atp")
    args = ap.parse_args()
    conf = zenoh.Config()
    if args.connect:
        conf.insert_json5("connect/endpoints", json.dumps(args.connect))
        conf.insert_json5("scouting/multicast/enabled", "false")
    main(conf, args.prefix)
