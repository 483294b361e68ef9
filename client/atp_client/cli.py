"""`atp`: plan, stream, encode and list models from the command line.

    atp plan --goal 0,-0.7,0.2 --c 1 --z 0,1.2,0,0,0          a readable summary
    atp plan --goal 0,-0.7,0.2 --codes all --json              one JSON object per line
    atp plan --goal 0,-0.7,0.2 --c 1 --execute --arm ur5e      execute on <prefix>/arm/ur5e/ (atp-sim, atp-ros2)
    atp models | atp health [--robot lwr4]      health also lists which keys this session reaches
    atp scenes [--name shelf]                   the obstacle scenes the service holds
    atp follow --arm lwr4 --goal-key perception/goal  replan as the goals put there move (one line a replan)
"""

from __future__ import annotations

import argparse
import json
import sys

from atp_client import sim
from atp_client.client import Client
from atp_client.codec import split_list
from atp_client.errors import NO_ANSWER_HINT, AtpClientError, ServiceError, ServiceTimeout, ServiceUnavailable
from atp_client.wire import DEFAULT_PREFIX
from atp_client.zconfig import add_zenoh_arguments, settings_from_args


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in split_list(text)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a list of numbers") from None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="atp", description="Client of the atp planning service.")
    sub = parser.add_subparsers(dest="command", required=True)

    def common(p):
        add_zenoh_arguments(p)
        p.add_argument("--prefix", default=DEFAULT_PREFIX)
        p.add_argument("--timeout", type=float, default=10.0, metavar="S")
        p.add_argument("--json", action="store_true", help="print the wire JSON instead of a summary")

    plan = sub.add_parser("plan", help="plan a trajectory (or a stream of them)")
    common(plan)
    plan.add_argument("--goal", type=_floats, required=True, help="x,y,z in metres (base frame)")
    plan.add_argument("--c", type=int, default=0, help="discrete code index")
    plan.add_argument("--z", type=_floats, help="continuous latent, comma separated")
    plan.add_argument("--model")
    plan.add_argument("--version", type=int)
    plan.add_argument("--no-project", action="store_true", help="the decoder's trajectory, not projected")
    plan.add_argument("--duration", type=float, metavar="S")
    plan.add_argument("--start", type=_floats, help="start configuration (rad)")
    plan.add_argument("--codes", help="stream: 'all' or a list of codes")
    plan.add_argument("--sweep-channel", type=int, help="stream: the z channel to sweep")
    plan.add_argument("--sweep-values", type=_floats, help="stream: the values of the swept channel")
    plan.add_argument("--goal-quaternion", type=_floats, metavar="X,Y,Z,W",
                      help="the hand's orientation at the end (base frame, ROS order)")
    plan.add_argument("--goal-rpy", type=_floats, metavar="R,P,Y", help="the same as roll, pitch, yaw (rad, fixed axes)")
    plan.add_argument("--goal-axis", type=_floats, metavar="AX,AY,AZ",
                      help="a hand-frame axis that must point along --goal-direction at the end (yaw free)")
    plan.add_argument("--goal-direction", type=_floats, metavar="DX,DY,DZ", help="its direction (base frame)")
    plan.add_argument("--orientation-tolerance", type=float, metavar="RAD",
                      help="of --goal-quaternion / --goal-rpy (default 0.001) or --goal-axis (default 0.01)")
    plan.add_argument("--execute", action="store_true",
                      help="execute on the simulated arm (atp-sim up), or on --arm; without --start, plan from its "
                           "current joints")
    plan.add_argument("--arm", default=None, help="execute on the arm of this name, <prefix>/arm/<name>/ (a simulator "
                                                  "or a ROS 2 arm, atp-ros2 up) instead of the simulator's keys")
    plan.add_argument("--robot", default=None, help="the simulated arm for --execute / --png (default: the model's "
                                                   "robot, as atp/models names it)")
    plan.add_argument("--png", metavar="FILE", help="draw the plan (and its execution) as a PNG, by the simulator")

    common(sub.add_parser("models", help="the service's models"))
    fol = sub.add_parser("follow", help="follow goals put on a key: replan from the arm's reference as they move")
    common(fol)
    fol.add_argument("--arm", help="the arm's name (<prefix>/arm/<name>/: atp-sim, atp-ros2)")
    fol.add_argument("--robot", help="or the simulated robot (<prefix>/sim/<robot>/)")
    fol.add_argument("--goal-key", required=True, help='the key the goals are put on: {"goal": [x, y, z], ...} or [x, y, z]')
    fol.add_argument("--model")
    fol.add_argument("--c", type=int, default=0, help="discrete code index (a goal message may give its own)")
    fol.add_argument("--z", type=_floats, help="continuous latent, comma separated")
    fol.add_argument("--lead-ms", type=float, default=60.0, help="plan from the arm's reference this far ahead (60)")
    fol.add_argument("--min-interval-ms", type=float, default=20.0, help="at most one replan this often (20)")
    fol.add_argument("--duration", type=float, metavar="S", help="each replan's duration (default: what remains)")
    fol.add_argument("--for-s", type=float, metavar="S", help="stop after this long (default: until Ctrl-C)")

    scenes = sub.add_parser("scenes", help="the obstacle scenes the service holds (its --scene, and the newest "
                                           "put on <prefix>/scene/<name>)")
    common(scenes)
    scenes.add_argument("--name", help="only the scenes of this name")
    health = sub.add_parser("health", help="the service's health, and which keys this session reaches")
    common(health)
    health.add_argument("--robot", default="lwr4", help="the arm whose keys to check (default lwr4); '' for none")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        with Client(settings=settings_from_args(args), prefix=args.prefix, timeout_s=args.timeout) as client:
            if args.command == "plan":
                return _plan(client, args)
            if args.command == "health":
                return _health(client, args)
            if args.command == "scenes":
                return _scenes(client, args)
            if args.command == "follow":
                return _follow(client, args)
            reply = client.models()
            if args.json:
                print(json.dumps(reply))
            else:
                for m in reply["models"]:
                    print(f"{m['name']}/v{m['version']}{' (default)' if m['default'] else ''}: robot "
                          f"{m['manifest'].get('robot')}, K={m['latent_discrete']}, Z={m['latent_continuous']}, "
                          f"T={m['num_waypoints']}, versions {m['versions']}")
                for r in reply["refused"]:
                    print(f"refused {r['path']}: {r['reason']}")
            return 0
    except ServiceError as e:
        print(f"atp: {e}", file=sys.stderr)
        return 3
    except AtpClientError as e:
        print(f"atp: {type(e).__name__}: {e}", file=sys.stderr)
        return 4
    except ValueError as e:     # the zenoh settings (a config file, a --cfg value)
        print(f"atp: {e}", file=sys.stderr)
        return 2


def _scenes(client: Client, args) -> int:
    held = client.scenes(args.name)
    if args.json:
        print(json.dumps(held))
        return 0
    if not held:
        print(f"no scene{' named ' + repr(args.name) if args.name else ''} is held by the service")
    for sc in held:
        where = f", for model {sc['model']}" if sc.get("model") else ""
        state = f"refused: {sc['error']}" if sc.get("error") else f"{len(sc['obstacles'])} obstacles"
        print(f"{sc['name']} v{sc['version']} ({sc['source']}{where}): {state}")
        for i, ob in enumerate(sc["obstacles"]):
            size = {k: ob[k] for k in ("radius", "half_extents", "height") if k in ob}
            label = " ".join(v for v in (ob["shape"], ob.get("name")) if v)
            print(f"  {i}: {label} at {ob['center']} {size}")
    return 0


def _health(client: Client, args) -> int:
    """The health of one instance, then every key this session reaches (exit 4 when health got no answer)."""
    try:
        health, error = client.health(), None
    except (ServiceUnavailable, ServiceTimeout) as e:
        health, error = None, f"{type(e).__name__}: {e}"
    reachable = client.reachable(robot=args.robot or None)
    if args.json:
        print(json.dumps({"health": health, "error": error, "reachable": reachable}))
    else:
        print(json.dumps(health, indent=2) if health is not None else f"health: {error}")
        print("keys this session reaches:")
        width = max(len(k) for k in reachable)
        for k, ok in reachable.items():
            print(f"  {k:<{width}}  {'yes' if ok else 'no'}")
        if not all(reachable.values()):
            print(f"(no: {NO_ANSWER_HINT})")
    return 0 if health is not None else 4


def _orientation(args) -> dict:
    """The orientation constraint the flags give: goal_orientation or goal_axis (the service checks the rest)."""
    tol = {} if args.orientation_tolerance is None else {"tolerance_rad": args.orientation_tolerance}
    out = {}
    if args.goal_quaternion is not None or args.goal_rpy is not None:
        key = "quaternion" if args.goal_quaternion is not None else "rpy"
        out["goal_orientation"] = {key: args.goal_quaternion if key == "quaternion" else args.goal_rpy, **tol}
    if args.goal_axis is not None or args.goal_direction is not None:
        if args.goal_axis is None or args.goal_direction is None:
            raise SystemExit("atp plan: --goal-axis and --goal-direction go together")
        out["goal_axis"] = {"axis": args.goal_axis, "direction": args.goal_direction, **tol}
    return out


def _follow(client: Client, args) -> int:
    """atp follow: one line per replan, until Ctrl-C (or --for-s)."""
    import time

    if (args.arm is None) == (args.robot is None):
        raise SystemExit("atp follow: give --arm NAME (or --robot NAME for the simulator's keys)")
    on_event = (lambda e: print(json.dumps(e.__dict__), flush=True)) if args.json else (lambda e: print(e.line(), flush=True))
    follower = client.follow(args.goal_key, arm=args.arm, robot=args.robot, c=args.c, z=args.z, model=args.model,
                             lead_s=args.lead_ms / 1000, min_interval_s=args.min_interval_ms / 1000,
                             duration_s=args.duration, on_event=on_event)
    print(f"atp follow: goals on {args.goal_key} -> arm {args.arm or args.robot} (lead {args.lead_ms:.0f} ms)",
          file=sys.stderr, flush=True)
    try:
        end = None if args.for_s is None else time.monotonic() + args.for_s
        while end is None or time.monotonic() < end:
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        follower.stop()
    return 0


def _plan(client: Client, args) -> int:
    if (args.png or (args.execute and not args.arm)) and not args.robot:
        args.robot = client.robot_of(args.model)
    constraints = {"start": args.start} if args.start else {}
    if args.execute and not args.start:
        constraints = {"start": sim.state(client.session, client.prefix, args.robot, arm=args.arm).positions}
    constraints.update(_orientation(args))
    common = dict(model=args.model, version=args.version, project=not args.no_project, duration_s=args.duration,
                  **constraints)
    if args.codes or args.sweep_channel is not None:
        codes = None if not args.codes else ("all" if args.codes == "all" else [int(v) for v in split_list(args.codes)])
        plans = client.plans(args.goal, c=args.c, z=args.z, codes=codes, z_channel=args.sweep_channel,
                             z_values=args.sweep_values, **common)
    else:
        plans = [client.plan(args.goal, c=args.c, z=args.z, **common)]
    for i, p in enumerate(plans):
        print(json.dumps(p.to_dict()) if args.json else p.summary() + "\n")
        if i == 0 and (args.execute or args.png):   # a stream: only its first plan
            report = sim.execute_and_render(client, p, args.robot, args.execute, args.png, arm=args.arm)
            if report is not None:
                print(report.model_dump_json() if args.json else sim.report_summary(report) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
