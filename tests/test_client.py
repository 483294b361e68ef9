"""The thin client against a real service process on loopback: plans, streams, encode, models, errors,
timeouts, the `atp` CLI, and 16 threads x 200 queries with no mixed-up replies."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh

from atp_client import (Client, InfeasibleConstraints, InvalidArgument, ServiceTimeout, ServiceUnavailable,
                        UnknownModel, UnreachableGoal)
from test_service_support import ROOT, endpoint, free_port, running_service, zenoh_config

GOAL = [0.0, -0.7, 0.2]


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    with running_service(tmp_path_factory.mktemp("svc"), instance_id="cli1") as svc:
        yield svc


@pytest.fixture(scope="module")
def client(service):
    with Client(connect=[service.endpoint], multicast_scouting=False, timeout_s=20.0) as c:
        c.wait_for_service()
        yield c


def test_client_imports_no_torch():
    code = "import sys, atp_client, atp_client.cli; from atp_client import Client; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "False"


def test_plan(client):
    p = client.plan(GOAL, c=1, z=[0, 1.2, 0, 0, 0])
    assert p.positions.shape == (50, 7) and p.velocities.shape == (50, 7) and p.time_from_start.shape == (50,)
    assert p.positions.dtype == np.float64
    assert p.c == 1 and np.allclose(p.z, [0, 1.2, 0, 0, 0])
    assert p.converged and p.goal_error_m < 1e-3 and p.raw_goal_error_m >= p.goal_error_m
    assert p.model == "lwr4-grasp" and p.instance == "cli1"
    assert "plan from lwr4-grasp" in p.summary()


def test_plan_json_format_and_constraints(service):
    start = [1.5708, 0.0, 0.0, -1.7, 0.0, -1.0, 0.0]
    with Client(connect=[service.endpoint], multicast_scouting=False, fmt="json") as c:
        p = c.plan(GOAL, c=2, start=start, via_points=[{"phase": 0.5, "position": [0.0, -0.55, 0.45]}],
                   goal_tolerance_m=1e-3)
    assert np.allclose(p.positions[0], start, atol=1e-9)
    assert len(p.via_errors) == 1 and p.via_errors[0] < 1e-3 and p.goal_error_m < 1e-3


def test_unprojected_plan(client):
    p = client.plan(GOAL, c=0, project=False)
    assert p.iterations == 0 and p.goal_error_m == pytest.approx(p.raw_goal_error_m)


def test_stream_of_codes_and_sweep(client):
    plans = list(client.plans(GOAL, codes="all"))
    assert sorted(p.c for p in plans) == [0, 1, 2, 3] and {p.count for p in plans} == {4}
    sweep = list(client.plans(GOAL, c=1, z_channel=1, z_values=[-1.0, 0.0, 1.0]))
    assert sorted(float(p.z[1]) for p in sweep) == [-1.0, 0.0, 1.0]


def test_stream_errors_raise_or_skip(client):
    goals = [GOAL, [3.0, 3.0, 3.0]]
    with pytest.raises(UnreachableGoal):
        list(client.plans(goals=goals, c=1))
    ok = list(client.plans(goals=goals, c=1, skip_errors=True))
    assert len(ok) == 1 and np.allclose(ok[0].goal, GOAL)


def test_encode(client):
    p = client.plan(GOAL, c=3, project=False)
    e = client.encode(p)
    assert e.c_probs.shape == (4,) and e.z.shape == (5,) and e.predicted_goal.shape == (3,)
    assert e.c == int(np.argmax(e.c_probs))


def test_models_and_health(client):
    m = client.models()
    assert any(x["name"] == "lwr4-grasp" and x["default"] for x in m["models"])
    assert client.health()["status"] == "ok"


def test_typed_errors(client):
    with pytest.raises(InvalidArgument, match="c must be a code index") as ei:
        client.plan(GOAL, c=7)
    assert ei.value.field == "c" and ei.value.code == "invalid_argument"
    with pytest.raises(InvalidArgument, match="NaN"):
        client.plan([0.0, float("nan"), 0.2])
    with pytest.raises(UnknownModel):
        client.plan(GOAL, model="nope")
    with pytest.raises(UnreachableGoal):
        client.plan([1.0, 1.0, 1.0])
    with pytest.raises(InfeasibleConstraints):
        client.plan(GOAL, via_points=[{"phase": 0.5, "position": [3.0, 0.0, 0.3]}])
    with pytest.raises(TypeError, match="unknown constraint"):
        client.plan(GOAL, colour="red")


def test_no_service_is_a_clear_error(tmp_path):
    with Client(connect=[endpoint(free_port())], multicast_scouting=False, timeout_s=1.0) as c:
        t0 = time.monotonic()
        with pytest.raises(ServiceUnavailable, match="no answer on atp/plan: no instance is reachable, or access control "
                                                      "denies this key to you"):
            c.plan(GOAL)
        assert time.monotonic() - t0 < 5.0


def test_no_arm_is_a_clear_error_and_a_late_route_is_waited_for():
    """An arm query on a session that just opened: with nothing there, ServiceUnavailable naming the key
    after about DISCOVERY_WAIT_S; with an arm whose queryable the session learns of only after the first
    get (declared 0.3 s in), its answer."""
    from atp_client import sim
    from atp_client.wire import DISCOVERY_WAIT_S

    with Client(connect=[endpoint(free_port())], multicast_scouting=False, timeout_s=1.0) as c:
        t0 = time.monotonic()
        with pytest.raises(ServiceUnavailable, match="no answer on atp/arm/none/state: no instance is reachable"):
            sim.state(c.session, "atp", None, timeout=3.0, arm="none")
        assert DISCOVERY_WAIT_S * 0.9 <= time.monotonic() - t0 < 3.0
    port = free_port()
    state = {"robot": "a", "sim_time_s": 0.0, "joint_names": [f"j{i}" for i in range(7)], "positions": [0.0] * 7,
             "velocities": [0.0] * 7, "ee_position_m": [0.0, 0.0, 0.0], "ee_rotation": np.eye(3).tolist(),
             "moving": False, "state_rate_hz": 100.0}
    with zenoh.open(zenoh_config(listen=[endpoint(port)])) as arm:
        def answer(query):
            with query:
                query.reply(query.key_expr, json.dumps(state).encode())

        def declare_late():
            time.sleep(0.3)
            holder.append(arm.declare_queryable("late/arm/a/state", answer))
        holder = []
        with zenoh.open(zenoh_config(connect=[endpoint(port)])) as s:
            threading.Thread(target=declare_late, daemon=True).start()
            got = sim.state(s, "late", None, timeout=3.0, arm="a")
            assert got.positions == state["positions"]
        for q in holder:
            q.undeclare()


def test_timeout_is_a_clear_error():
    # A queryable that never answers on the plan key, announced by a liveliness token like a service.
    port = free_port()
    held = []
    with zenoh.open(zenoh_config(listen=[endpoint(port)])) as s:
        q1 = s.declare_queryable("slow/instance/mute/plan", held.append)
        q2 = s.declare_queryable("slow/plan", held.append)
        token = s.liveliness().declare_token("slow/alive/mute")
        with Client(connect=[endpoint(port)], multicast_scouting=False, prefix="slow", timeout_s=0.5,
                    attempts=2) as c:
            c.wait_for_service()
            t0 = time.monotonic()
            with pytest.raises(ServiceTimeout, match="within 0.5 s"):
                c.plan(GOAL)
            assert 0.9 <= time.monotonic() - t0 < 5.0      # two attempts of 0.5 s
        for q in held:
            q.drop()
        token.undeclare()
        q1.undeclare()
        q2.undeclare()


def test_cli_plan_summary_and_json(service):
    z = ["--connect", service.endpoint, "--no-multicast-scouting"]
    cmd = [sys.executable, "-m", "atp_client.cli", "plan", "--goal", "0,-0.7,0.2", "--c", "1", "--z", "0,1.2,0,0,0", *z]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert "plan from lwr4-grasp" in out.stdout and "code c=1" in out.stdout
    out = subprocess.run(cmd + ["--json"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    d = json.loads(out.stdout)
    assert np.asarray(d["positions"]).shape == (50, 7) and d["c"] == 1
    bad = subprocess.run([sys.executable, "-m", "atp_client.cli", "plan", "--goal", "2,2,2", *z],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert bad.returncode == 3 and "unreachable_goal" in bad.stderr


def test_16_threads_x_200_queries_no_mixups(service, client):
    """Each query asks for its own goal and z; each reply must carry exactly those back."""
    threads, per_thread = 16, 200
    failures: list[str] = []
    done = [0] * threads
    batch_sizes: list[float] = []
    rng = np.random.default_rng(7)
    goals = rng.uniform([-0.1, -0.72, 0.1], [0.1, -0.58, 0.3], size=(threads, per_thread, 3))

    def work(t):
        for i in range(per_thread):
            z = [t / 10.0, i / 100.0, 0.0, 0.0, 0.0]
            c = (t + i) % 4
            try:
                p = client.plan(goals[t, i], c=c, z=z)
            except Exception as e:  # noqa: BLE001 - collected and asserted below
                failures.append(f"thread {t} query {i}: {type(e).__name__}: {e}")
                continue
            if not (np.allclose(p.goal, goals[t, i]) and np.allclose(p.z, z) and p.c == c):
                failures.append(f"thread {t} query {i}: got the reply of another query")
            elif not p.goal_error_m < 1e-3:
                failures.append(f"thread {t} query {i}: goal error {p.goal_error_m}")
            batch_sizes.append(p.timing_ms["batch_size"])
            done[t] += 1

    t0 = time.perf_counter()
    ts = [threading.Thread(target=work, args=(t,)) for t in range(threads)]
    for th in ts:
        th.start()
    for th in ts:
        th.join(timeout=180)
    elapsed = time.perf_counter() - t0
    assert not failures, failures[:5]
    assert sum(done) == threads * per_thread
    # Concurrent queries were planned together: one decode and one projection call for several.
    assert max(batch_sizes) > 1
    print(f"\n{threads * per_thread} plans in {elapsed:.2f} s: {threads * per_thread / elapsed:.0f} plans/s, "
          f"mean batch {np.mean(batch_sizes):.1f}")
    h = client.health()
    assert h["status"] == "ok"


def test_client_distribution_has_no_torch():
    """client/pyproject.toml ships atp_client alone; its modules import only zenoh, msgpack, pydantic, numpy
    and the standard library."""
    import ast
    import tomllib
    meta = tomllib.loads((ROOT / "client/pyproject.toml").read_text())
    deps = " ".join(meta["project"]["dependencies"])
    assert "torch" not in deps and meta["project"]["scripts"]["atp"] == "atp_client.cli:main"
    allowed = {"zenoh", "msgpack", "pydantic", "numpy", "atp_client"} | set(sys.stdlib_module_names)
    for path in (ROOT / "client/atp_client").glob("*.py"):
        if path.name == "sim.py":
            continue    # the simulator engineer's module
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module] if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 else [])
            for n in names:
                assert n.split(".")[0] in allowed, f"{path.name} imports {n}"


def test_client_from_a_zenoh_config_file(service, tmp_path):
    conf = tmp_path / "client.json5"
    conf.write_text('{ mode: "peer", connect: { endpoints: ["%s"] }, scouting: { multicast: { enabled: false } } }'
                    % service.endpoint)
    with Client(config_file=str(conf)) as c:
        assert c.plan(GOAL, c=1).instance == "cli1"
