"""Obstacles through the wire: a real service process on loopback, queried with zenoh and JSON only.

Request obstacles, malformed ones (each refused with its field path), a goal inside an obstacle, no way
around, scenes put on `atp/scene/<name>` (versions, a refused put, an unknown name), the service-wide
scene of `atp-service up --scene FILE`, and the Python client's obstacle arguments.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh

from atp.robot.spheres import arm_spheres
from atp.robot.kinematics import get_robot
from atp.plan.obstacles import MAX_OBSTACLES
from test_service_support import ROOT, running_service, zenoh_config

GOAL = [0.0, -0.7, 0.2]
CLEARANCE_M = 0.01


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("scene") / "cell.json"
    # a post beside the workspace: every plan of the service is checked against it
    path.write_text(json.dumps({"obstacles": [{"shape": "cylinder", "center": [0.45, -0.45, 0.3], "radius": 0.04,
                                               "height": 0.6, "name": "post"}]}))
    return path


@pytest.fixture(scope="module")
def service(tmp_path_factory, scene_file):
    with running_service(tmp_path_factory.mktemp("svc"), instance_id="obs",
                         extra=["--scene", str(scene_file)]) as svc:
        yield svc


@pytest.fixture(scope="module")
def session(service):
    with zenoh.open(zenoh_config(connect=[service.endpoint])) as s:
        yield s


def query(session, body: dict, key: str = "atp/plan") -> tuple[str, dict]:
    replies = list(session.get(key, payload=json.dumps(body).encode(), encoding="application/json", timeout=30.0))
    assert len(replies) == 1
    r = replies[0]
    if r.ok is not None:
        return "ok", json.loads(r.ok.payload.to_bytes())
    return "err", json.loads(r.err.payload.to_bytes())


def ball_on_path(plan: dict, t: int = 30, sphere: int = 20, radius: float = 0.05) -> dict:
    """A ball near the arm model's sphere `sphere` at waypoint t of a plan reply (2 cm off its centre)."""
    robot = get_robot("lwr4")
    q = np.asarray(plan["positions"])
    c = arm_spheres(robot).world_centers(robot.chain.joint_transforms(q[t][None]))[0, sphere]
    return {"shape": "sphere", "center": (c + [0.02, -0.01, 0.015]).tolist(), "radius": radius, "name": "ball"}


@pytest.fixture(scope="module")
def free_plan(session):
    kind, plan = query(session, {"goal": GOAL, "c": 1})
    assert kind == "ok", plan
    return plan


def test_service_scene_applies_to_every_plan(free_plan):
    assert free_plan["scenes"] == [{"name": "cell", "version": 1, "source": "service", "obstacles": 1}]
    assert free_plan["min_clearance_m"] >= CLEARANCE_M


def test_plan_around_request_obstacles(session, free_plan):
    from atp_client.wire import PlanReply
    ball = ball_on_path(free_plan)
    kind, plan = query(session, {"goal": GOAL, "c": 1, "constraints": {"obstacles": [ball], "clearance_m": 0.015}})
    assert kind == "ok", plan
    PlanReply.model_validate(plan)
    assert plan["min_clearance_m"] >= 0.015
    assert plan["avoidance"] in ("decoded", "other_final_posture", "restart", "sampled")
    assert plan["goal_error_m"] < 1e-4 and plan["converged"]
    assert not np.allclose(plan["positions"], free_plan["positions"])


BAD = [
    ("zero radius", {"shape": "sphere", "center": [0, -0.5, 0.5], "radius": 0}, "constraints.obstacles.0.radius"),
    ("negative half extent", {"shape": "box", "center": [0, -0.5, 0.5], "half_extents": [0.1, -0.1, 0.1]},
     "constraints.obstacles.0.half_extents.1"),
    ("string for a number", {"shape": "sphere", "center": [0, "-0.5", 0.5], "radius": 0.1},
     "constraints.obstacles.0.center.1"),
    ("unknown shape", {"shape": "cone", "center": [0, -0.5, 0.5], "radius": 0.1}, "constraints.obstacles.0.shape"),
    ("cylinder without height", {"shape": "cylinder", "center": [0, -0.5, 0.5], "radius": 0.1},
     "constraints.obstacles.0"),
    ("unknown field", {"shape": "sphere", "center": [0, -0.5, 0.5], "radius": 0.1, "colour": "red"},
     "constraints.obstacles.0.colour"),
]


@pytest.mark.parametrize("what,obstacle,field", BAD, ids=[b[0] for b in BAD])
def test_malformed_obstacles_are_invalid_arguments(session, what, obstacle, field):
    kind, err = query(session, {"goal": GOAL, "c": 1, "constraints": {"obstacles": [obstacle]}})
    assert kind == "err" and err["code"] == "invalid_argument" and err["field"] == field, err


def test_nan_and_too_many_obstacles_are_refused(session):
    data = b'{"goal": [0, -0.7, 0.2], "constraints": {"obstacles": [{"shape": "sphere", "center": [0, 0, NaN], "radius": 0.1}]}}'
    r = list(session.get("atp/plan", payload=data, encoding="application/json", timeout=10.0))[0]
    assert json.loads(r.err.payload.to_bytes())["code"] == "invalid_argument"
    many = [{"shape": "sphere", "center": [2.0, 2.0, 2.0 + i], "radius": 0.1} for i in range(MAX_OBSTACLES + 1)]
    kind, err = query(session, {"goal": GOAL, "c": 1, "constraints": {"obstacles": many}})
    assert kind == "err" and err["code"] == "invalid_argument" and err["field"] == "constraints.obstacles"
    # with the service scene's post, 256 request obstacles are one too many together
    kind, err = query(session, {"goal": GOAL, "c": 1, "constraints": {"obstacles": many[:MAX_OBSTACLES]}})
    assert kind == "err" and err["code"] == "invalid_argument" and "together" in err["message"]


def test_goal_inside_an_obstacle_is_unreachable(session):
    lid = {"shape": "box", "center": [0.0, -0.7, 0.22], "half_extents": [0.05, 0.05, 0.03], "name": "lid"}
    kind, err = query(session, {"goal": GOAL, "c": 1, "constraints": {"obstacles": [lid]}})
    assert kind == "err" and err["code"] == "unreachable_goal" and err["field"] == "goal" and "lid" in err["message"]


def test_no_way_around_is_infeasible_naming_the_obstacle(session):
    wall = {"shape": "box", "center": [0.0, -0.45, 0.5], "half_extents": [1.5, 0.02, 0.45], "name": "wall"}
    far = {"shape": "sphere", "center": [2.0, 2.0, 2.0], "radius": 0.1}
    kind, err = query(session, {"goal": GOAL, "c": 1, "constraints": {"obstacles": [far, wall]}})
    assert kind == "err" and err["code"] == "infeasible_constraints", err
    assert err["field"] == "constraints.obstacles.1" and "wall" in err["message"]


def _put(session, name: str, data: bytes) -> None:
    session.put(f"atp/scene/{name}", data)


def _wait_for_version(session, body, version, timeout_s=10.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        kind, out = query(session, body)
        if kind == "ok" and any(s["name"] == body["scene"] and s["version"] == version for s in out["scenes"]):
            return out
        time.sleep(0.1)
    raise AssertionError(f"scene version {version} not seen: {out}")


def test_published_scene_latest_put_wins(session, free_plan):
    body = {"goal": GOAL, "c": 1, "scene": "shelf"}
    kind, err = query(session, body)
    assert kind == "err" and err["code"] == "invalid_argument" and err["field"] == "scene"   # nothing put yet
    s = session
    _put(s, "shelf", json.dumps({"obstacles": [ball_on_path(free_plan)]}).encode())
    first = _wait_for_version(s, body, 1)
    assert first["min_clearance_m"] >= CLEARANCE_M
    assert not np.allclose(first["positions"], free_plan["positions"])
    # a bare list is a scene too; the newest put wins
    _put(s, "shelf", json.dumps([{"shape": "sphere", "center": [2.0, 2.0, 2.0], "radius": 0.1}]).encode())
    second = _wait_for_version(s, body, 2)
    np.testing.assert_allclose(second["positions"], free_plan["positions"], atol=1e-9)
    # a refused put is the newest version: plans naming the scene are refused until a good one comes
    _put(s, "shelf", b'{"obstacles": [{"shape": "sphere", "center": [0, 0, 0], "radius": -1}]}')
    end = time.monotonic() + 10
    while time.monotonic() < end:
        kind, err = query(s, body)
        if kind == "err":
            break
        time.sleep(0.1)
    assert err["code"] == "invalid_argument" and err["field"] == "scene" and "version 3" in err["message"]


def _scenes(session, selector: str = "atp/scenes") -> tuple[str, dict]:
    replies = list(session.get(selector, timeout=30.0))
    assert len(replies) == 1
    r = replies[0]
    return ("ok", json.loads(r.ok.payload.to_bytes())) if r.ok is not None else ("err", json.loads(r.err.payload.to_bytes()))


def test_scenes_key_answers_the_geometry_the_service_holds(service, session):
    """atp/scenes: the service scene and the newest version of each published one, with their obstacles
    (what a page draws a plan's scenes with); a refused put shows its reason and no obstacles."""
    kind, body = _scenes(session)
    assert kind == "ok" and body["instance"] == "obs"
    cell = [sc for sc in body["scenes"] if sc["name"] == "cell"]
    assert cell == [{"name": "cell", "version": 1, "source": "service", "model": None, "error": None,
                     "obstacles": [{"shape": "cylinder", "center": [0.45, -0.45, 0.3], "radius": 0.04,
                                    "height": 0.6, "name": "post"}]}]
    table = [{"shape": "box", "center": [0.3, -0.6, 0.0], "half_extents": [0.2, 0.1, 0.02], "rpy": [0.0, 0.0, 0.5]},
             {"shape": "sphere", "center": [0.1, -0.5, 0.4], "radius": 0.03, "name": "lamp"}]
    _put(session, "table", json.dumps({"obstacles": table}).encode())
    end = time.monotonic() + 10
    while time.monotonic() < end and not (got := _scenes(session, "atp/scenes?name=table")[1]["scenes"]):
        time.sleep(0.1)
    assert got == [{"name": "table", "version": 1, "source": "published", "model": None, "error": None,
                    "obstacles": table}]
    _put(session, "table", b"[{\"shape\": \"cone\", \"center\": [0, 0, 0]}]")
    while time.monotonic() < end and (got := _scenes(session, "atp/scenes?name=table")[1]["scenes"])[0]["version"] < 2:
        time.sleep(0.1)
    assert got[0]["version"] == 2 and got[0]["obstacles"] == [] and "shape" in got[0]["error"]
    assert _scenes(session, "atp/scenes?name=nothing_put") == ("ok", {"instance": "obs", "scenes": []})
    kind, err = _scenes(session, "atp/scenes?name=-bad")
    assert kind == "err" and err["code"] == "invalid_argument" and err["field"] == "name"
    from atp_client import Client
    with Client(connect=[service.endpoint], multicast_scouting=False, timeout_s=30.0) as client:
        assert [sc["name"] for sc in client.scenes()][0] == "cell"
        assert client.scenes("table")[0]["version"] == 2
    cli = [sys.executable, "-m", "atp_client.cli", "scenes", "--connect", service.endpoint, "--no-multicast-scouting"]
    out = subprocess.run(cli, capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert "cell v1 (service): 1 obstacles" in out.stdout and "cylinder post at [0.45, -0.45, 0.3]" in out.stdout
    assert "table v2 (published): refused:" in out.stdout
    out = subprocess.run(cli + ["--name", "nothing_put"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0 and "no scene named 'nothing_put'" in out.stdout


def test_python_client_obstacle_arguments(service, free_plan):
    from atp_client import Client
    with Client(connect=[service.endpoint], multicast_scouting=False, timeout_s=30.0) as client:
        plan = client.plan(GOAL, c=1, obstacles=[ball_on_path(free_plan)], clearance_m=0.02)
        assert plan.min_clearance_m >= 0.02
        assert plan.avoidance in ("decoded", "other_final_posture", "restart", "sampled")
        assert plan.scenes[0]["source"] == "service"


def test_bad_scene_file_stops_the_service_at_start(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"obstacles": [{"shape": "box", "center": [0, 0, 0]}]}')
    proc = subprocess.run([sys.executable, "-m", "atp_service.cli", "up", "--no-multicast-scouting", "--scene", str(bad),
                           "--model-store", str(ROOT / "model_store")], capture_output=True, text=True, timeout=60,
                          cwd=ROOT)
    assert proc.returncode == 2, proc.stderr
    assert "bad.json" in proc.stderr and "half_extents" in proc.stderr


def test_scene_argument_names_a_model_or_every_model(tmp_path):
    from pathlib import Path

    from atp_service.cli import _scene_arg
    from atp_service.scenes import SceneStore, load_scene_file
    f = tmp_path / "cell.json"
    f.write_text('[{"shape": "sphere", "center": [1, 1, 1], "radius": 0.1}]')
    assert _scene_arg(str(f)) == (None, f)
    assert _scene_arg(f"lwr4-grasp={f}") == ("lwr4-grasp", Path(str(f)))
    store = SceneStore({"lwr4-grasp": load_scene_file(f)})
    assert [s.name for s in store.for_plan("lwr4-grasp", None)] == ["cell"]
    assert store.for_plan("other-model", None) == []


def _walls(goal, inner=0.06, wall=0.01) -> list[dict]:
    """Six boxes closing a cubic room of half size inner (m) around goal: no posture of the arm reaches in."""
    out = []
    for axis in range(3):
        for sign in (-1, 1):
            c = list(goal)
            c[axis] += sign * (inner + wall)
            half = [inner + 2 * wall] * 3
            half[axis] = wall
            out.append({"shape": "box", "center": c, "half_extents": half, "name": f"wall{len(out)}"})
    return out


def test_plans_without_obstacles_are_not_queued_behind_plans_around_them(tmp_path):
    """Two lanes: a plain plan sent while slow obstacle plans (walled-in goals, each refused after the
    escalation's search, ~60 ms) are being worked on is answered before the last of them."""
    import threading

    goal = [0.0, -0.65, 0.25]
    walled = 6
    with running_service(tmp_path, instance_id="lanes") as svc:
        with zenoh.open(zenoh_config(connect=[svc.endpoint])) as s:
            assert query(s, {"goal": GOAL, "c": 1})[0] == "ok"            # warm: model loaded, first plan done
            arrived: dict[str, tuple[float, str, dict]] = {}

            def ask(name: str, body: dict) -> None:
                kind, out = query(s, body)
                arrived[name] = (time.perf_counter(), kind, out)

            slow = [threading.Thread(target=ask, args=(f"walled{k}", {"goal": goal, "c": 1,
                                                                      "constraints": {"obstacles": _walls(goal)}}))
                    for k in range(walled)]
            for t in slow:
                t.start()
            time.sleep(0.05)                                                 # the walled-in plans are being worked on
            ask("plain", {"goal": GOAL, "c": 1})
            for t in slow:
                t.join(60)
    t_plain, kind_plain, _ = arrived["plain"]
    ends = []
    for k in range(walled):
        t_walled, kind_walled, err = arrived[f"walled{k}"]
        assert kind_walled == "err" and err["code"] == "infeasible_constraints", err
        assert "no collision-free posture" in err["message"]
        ends.append(t_walled)
    assert kind_plain == "ok"
    assert t_plain < max(ends)
