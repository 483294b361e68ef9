"""`atp-sim`: the PyBullet simulated arm.

    atp-sim up --robot lwr4 [--fast | --realtime] [--gui] [--state-rate-hz 100] [zenoh flags]
    atp-sim up --robot PATH.urdf [--ee-link LINK] [--name NAME] [--home Q1,...,QD]
    atp-sim up --model-store DIR --model NAME                          (the robot and home a model carries)
    atp-sim teach --robot lwr4 --keys keys.json --out demos.npz       (Cartesian key poses through IK)
    atp-sim teach --robot lwr4 --replay states.json --out demos.npz   (replay recorded joint states)
    atp-sim render --plan plan.json [--report report.json] --out plan.png

Zenoh flags as the service's: --mode peer|client|router, --listen ENDPOINT, --connect ENDPOINT,
--no-multicast-scouting, --config FILE, --prefix (default atp). See docs/sim.md.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from pathlib import Path

import numpy as np

from atp.constants import NUM_WAYPOINTS
from atp.errors import AtpError, InvalidArgumentError
from atp.robot.kinematics import ROBOT_NAMES
from atp_sim.config import DEFAULT_STATE_RATE_HZ, SETTLE_S, START_TOLERANCE_RAD, SimConfig
from atp_client.zconfig import add_zenoh_arguments, settings_from_args

READY_LINE = "atp-sim ready"
# As the service: with no flags a peer on this machine, listening on loopback only.
DEFAULT_LISTEN = ("tcp/127.0.0.1:0",)


def serve(conf, cfg: SimConfig, prefix: str, stop: threading.Event, scene: str | None = None,
          scene_file: Path | None = None, exclude: tuple[str, ...] = ()) -> None:
    """Run the simulator on Zenoh until `stop` is set. scene: follow puts on <prefix>/scene/<scene>;
    scene_file: obstacles (JSON) to start with; exclude: scene bodies that do not collide with the arm."""
    import zenoh

    from atp_sim.controller import Controller
    from atp_sim.node import SimNode

    node: SimNode | None = None

    def on_state(state: dict) -> None:
        if node is not None:
            node.publish_state(state)

    with zenoh.open(conf) as session:
        with Controller(cfg, on_state=on_state) as controller:
            if scene_file is not None or exclude:
                from atp_sim.node import scene_obstacles, scene_document

                doc = scene_document(Path(scene_file).read_bytes()) if scene_file is not None else {}
                controller.set_scene(scene_obstacles(doc), exclude)
            node = SimNode(session, controller, prefix, scene=scene)
            try:
                name = controller.robot.name
                print(f"{READY_LINE} robot={name} prefix={prefix} realtime={cfg.realtime} "
                      f"state_rate_hz={cfg.state_rate_hz} keys={prefix}/sim/{name}/*", flush=True)
                stop.wait()
            finally:
                n, node = node, None
                n.close()


def _home(text: str | None) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        return tuple(float(v) for v in text.replace(" ", "").split(","))
    except ValueError:
        raise InvalidArgumentError(f"--home: '{text}' is not comma-separated radians", field="home") from None


def _robot(args):
    """The robot named by --robot/--ee-link/--name/--home, or by --model-store/--model."""
    from atp_sim.controller import sim_robot

    return sim_robot(_sim_config(args))


def _sim_config(args, **kw) -> SimConfig:
    return SimConfig(robot=args.robot, ee_link=args.ee_link, name=args.name, home=_home(args.home),
                     model_store=str(args.model_store) if args.model_store else None, model=args.model, **kw)


def _up(args) -> int:
    objects = True if args.objects else (False if args.no_objects else None)
    cfg = _sim_config(args, realtime=not args.fast, state_rate_hz=args.state_rate_hz, settle_s=args.settle_s,
                      start_tolerance_rad=args.start_tolerance_rad, gui=args.gui, with_objects=objects)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    serve(settings_from_args(args, DEFAULT_LISTEN).to_config(), cfg, args.prefix, stop, scene=args.scene,
          scene_file=args.scene_file, exclude=tuple(args.exclude))
    return 0


def _teach(args) -> int:
    from atp.learn.demos import Demonstrations, save_demonstrations
    from atp_sim.teach import key_poses_from_doc, record, record_key_poses
    from atp_sim.world import world

    robot = _robot(args)
    if args.task:
        from atp_sim.tasks import DENSE_IK_ITERATIONS, grasp_key_poses, task_goal

        entries = [{"label": label, "task_keys": keys} for label, keys in grasp_key_poses(robot, task_goal(robot))]
    else:
        src = Path(args.keys or args.replay)
        try:
            doc = json.loads(src.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise AtpError(f"{src}: cannot read: {e}") from None
        entries = doc.get("demonstrations") if isinstance(doc, dict) else None
        if not isinstance(entries, list) or not entries:
            raise AtpError(f"{src}: expected {{'demonstrations': [...]}}")
    home_rot = robot.fk_pose(robot.home)[:3, :3]
    trajs, labels, report = [], [], {}
    with world(robot, with_objects=robot.name in ROBOT_NAMES) as w:
        for i, entry in enumerate(entries):
            label = str(entry.get("label", f"demo_{i}"))
            if args.task:
                rec, figures = record_key_poses(w, robot, entry["task_keys"], args.num_waypoints, DENSE_IK_ITERATIONS)
            elif args.keys:
                rec, figures = record_key_poses(w, robot, key_poses_from_doc(entry.get("keys"), home_rot),
                                                args.num_waypoints)
            else:
                rec, figures = record(w, np.asarray(entry["positions"], dtype=np.float64),
                                      np.asarray(entry["time_from_start"], dtype=np.float64), args.num_waypoints)
            trajs.append(rec)
            labels.append(label)
            report[label] = figures
    save_demonstrations(args.out, Demonstrations(robot=robot.name, joint_names=robot.joint_names,
                                                 positions=np.stack(trajs), labels=tuple(labels)))
    print(json.dumps({"out": str(args.out), "demonstrations": report}, indent=2))
    return 0


def _render(args) -> int:
    from atp_sim.render import render_png_from_docs, save_png

    robot = _robot(args)
    plan = json.loads(Path(args.plan).read_text())
    report = json.loads(Path(args.report).read_text()) if args.report else None
    save_png(args.out, render_png_from_docs(robot, plan, report, args.title))
    print(args.out)
    return 0


def _robot_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--robot", default="lwr4", metavar="NAME|PATH.urdf",
                    help=f"a built-in robot {ROBOT_NAMES} or a URDF file (default lwr4)")
    ap.add_argument("--ee-link", help="the chain's tip link in the URDF (default: its one obvious tip)")
    ap.add_argument("--name", help="the robot's name on the keys atp/sim/<name>/ (default: the robot's own: "
                                   "the URDF's robot name)")
    ap.add_argument("--home", help="home posture, D comma-separated radians (default: the model's, the built-in "
                                   "robot's, or the zero posture moved inside the limits)")
    ap.add_argument("--model-store", type=Path, help="take the robot and home from a stored model (with --model)")
    ap.add_argument("--model", help="the stored model's name (its newest version)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="atp-sim", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)

    up = sub.add_parser("up", help="run the simulated arm as a Zenoh controller")
    _robot_arguments(up)
    speed = up.add_mutually_exclusive_group()
    speed.add_argument("--realtime", action="store_true", help="execute motions in real time (default)")
    speed.add_argument("--fast", action="store_true", help="execute motions as fast as possible")
    up.add_argument("--gui", action="store_true", help="open PyBullet's window (default headless)")
    up.add_argument("--state-rate-hz", type=float, default=DEFAULT_STATE_RATE_HZ,
                    help=f"state publication rate, of simulated time (default {DEFAULT_STATE_RATE_HZ:g})")
    up.add_argument("--settle-s", type=float, default=SETTLE_S,
                    help=f"hold the final waypoint this long after a trajectory (default {SETTLE_S} s)")
    up.add_argument("--start-tolerance-rad", type=float, default=START_TOLERANCE_RAD,
                    help=f"refuse trajectories starting farther from the arm (default {START_TOLERANCE_RAD} rad)")
    objects = up.add_mutually_exclusive_group()
    objects.add_argument("--objects", action="store_true", help="the paper's table, bottle and bag (default for "
                                                                 f"the built-in arms {ROBOT_NAMES})")
    objects.add_argument("--no-objects", action="store_true", help="no table, bottle or bag")
    up.add_argument("--scene", metavar="NAME", help="take the obstacles put on <prefix>/scene/NAME as collision bodies")
    up.add_argument("--scene-file", type=Path, metavar="FILE.json", help="obstacles to start with (as a scene put)")
    up.add_argument("--exclude", action="append", default=[], metavar="BODY",
                    help="a scene body (e.g. the grasp target 'bottle') that does not collide with the arm")
    add_zenoh_arguments(up)
    up.add_argument("--prefix", default="atp", help="key-expression prefix (default: atp)")
    up.set_defaults(func=_up)

    teach = sub.add_parser("teach", help="record demonstrations on the simulated arm into a demonstrations file")
    _robot_arguments(teach)
    src = teach.add_mutually_exclusive_group(required=True)
    src.add_argument("--keys", help="JSON {'demonstrations': [{'label', 'keys': [{position, rpy_deg|rotation, "
                                    "duration_s}]}]}")
    src.add_argument("--replay", help="JSON {'demonstrations': [{'label', 'time_from_start': [N], "
                                      "'positions': [N x D]}]}")
    src.add_argument("--task", choices=["grasps"], help="a built-in teaching script for any arm: the paper's four "
                     "grasps (two side grasps, two top grasps) placed forward of and below the hand at home")
    teach.add_argument("--num-waypoints", type=int, default=NUM_WAYPOINTS)
    teach.add_argument("--out", type=Path, required=True, help=".npz, .csv or .json (atp-train reads all three)")
    teach.set_defaults(func=_teach)

    render = sub.add_parser("render", help="draw a plan (and an execution report) as a PNG")
    _robot_arguments(render)
    render.add_argument("--plan", required=True, help="a plan reply or trajectory, JSON")
    render.add_argument("--report", help="an execution report, JSON")
    render.add_argument("--title")
    render.add_argument("--out", type=Path, required=True)
    render.set_defaults(func=_render)
    return ap


def main(argv=None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except AtpError as e:
        print(json.dumps(e.to_dict()), file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
