"""A cell spread over two routers linked to each other (two machines, or two sites), all secured by the
committed deploy/zenoh/ configs (routers know each other by their certificates' common names):

    router-a  <-- tls, mTLS, usrpwd -->  router-b
      |  service "alpha"                  |  service "beta", the arm (atp-sim), the operator station
      |  a planner station                |

Plans, streams, liveliness and failover between the two instances all work across the link, and the
access control of router-a still keeps its planner from moving the arm behind router-b.
"""

from __future__ import annotations

import signal
import threading
import time

import numpy as np
import pytest

from atp_client import Client, ServiceUnavailable, sim
from atp_client.errors import NO_ANSWER_HINT
from test_service_support import plan_load
from cell_support import CellSecrets, arm_process, free_port, router_process, running, service_process, tls_endpoint

pytestmark = pytest.mark.timeout(300)

ROBOT = "lwr4"
PREFIX = "atp"
GOAL = [0.0, -0.7, 0.2]
STILL_TOL_RAD = 1e-4
LOAD_THREADS = 4
CLIENT_TIMEOUT_S = 20.0


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    secrets = CellSecrets.make(tmp_path_factory.mktemp("cell2") / "secrets")
    port_a, port_b = free_port(), free_port()
    router_a = router_process(secrets, port_a, "router-a")
    router_b = router_process(secrets, port_b, "router-b", connect=(tls_endpoint(port_a),))
    alpha = service_process(secrets, port_a, "alpha")
    with running([router_a], [router_b],
                 [alpha, service_process(secrets, port_b, "beta"), arm_process(secrets, port_b, ROBOT, fast=True)]):
        yield {"secrets": secrets, "port_a": port_a, "port_b": port_b, "alpha": alpha,
               "routers": (router_a, router_b)}


@pytest.fixture(scope="module")
def operator(cell):
    """The operator station, behind router-b with the arm and "beta"."""
    with Client(settings=cell["secrets"].settings("operator", cell["port_b"]), timeout_s=CLIENT_TIMEOUT_S,
                attempts=3) as c:
        c.wait_for_service(timeout_s=60, count=2)
        sim.wait_for_sim(c.session, PREFIX, ROBOT)
        yield c


@pytest.fixture(scope="module")
def planner(cell):
    """A planner station behind router-a, with "alpha"; the arm is behind the other router."""
    with Client(settings=cell["secrets"].settings("planner", cell["port_a"]), timeout_s=CLIENT_TIMEOUT_S) as c:
        c.wait_for_service(timeout_s=60, count=2)
        sim.wait_for_sim(c.session, PREFIX, ROBOT)
        yield c


def test_routers_link_over_tls(cell):
    _, router_b = cell["routers"]
    ready = next(line for line in router_b.output if "atp-router ready" in line)
    assert f"connect=['{tls_endpoint(cell['port_a'])}']" in ready and "access_control=on" in ready


def test_liveliness_of_both_instances_across_the_link(operator, planner):
    assert operator.instances == ["alpha", "beta"]
    assert planner.instances == ["alpha", "beta"]


def test_plans_and_streams_come_from_both_instances(operator):
    instances = {operator.plan(GOAL, c=1, z=[0, 0.1 * i, 0, 0, 0]).instance for i in range(6)}
    assert instances == {"alpha", "beta"}
    k = operator.models()["models"][0]["latent_discrete"]
    streamed = set()
    for _ in range(4):
        plans = list(operator.plans(GOAL, codes="all"))
        assert sorted(p.c for p in plans) == list(range(k))
        assert len({p.instance for p in plans}) == 1            # one stream, one instance
        streamed.add(plans[0].instance)
    assert streamed == {"alpha", "beta"}


def test_the_arm_across_the_link(operator, planner):
    """A plan made by alpha (router-a) runs on the arm behind router-b; router-a's planner watches the
    arm's state stream across the link but its execute is dropped at its own router."""
    sim.reset(operator.session, PREFIX, ROBOT)
    start = sim.state(operator.session, PREFIX, ROBOT).positions
    plan = next(p for p in (operator.plan(GOAL, c=1, start=start) for _ in range(4)) if p.instance == "alpha")
    report = operator.execute(plan, robot=ROBOT)
    assert report.status == "completed" and report.success

    sim.reset(operator.session, PREFIX, ROBOT)
    time.sleep(0.2)
    before = sim.state(planner.session, PREFIX, ROBOT)
    seen = []
    sub = sim.subscribe_state(planner.session, PREFIX, ROBOT, seen.append)
    try:
        mine = planner.plan(GOAL, c=1, start=before.positions)
        with pytest.raises(ServiceUnavailable, match=f"no answer on atp/sim/{ROBOT}/execute: {NO_ANSWER_HINT}"):
            planner.execute(mine, robot=ROBOT)
        time.sleep(0.5)
    finally:
        sub.undeclare()
    assert len(seen) >= 5 and not any(s.moving for s in seen)
    for s in seen:
        np.testing.assert_allclose(s.positions, before.positions, atol=STILL_TOL_RAD)


def test_failover_when_the_instance_behind_the_other_router_dies(cell, operator):
    """Last in this module: it kills alpha."""
    stop, results, errors = threading.Event(), [], []
    threads = plan_load(operator, stop, results, errors, threads=LOAD_THREADS, goal=GOAL)
    try:
        time.sleep(1.5)
        served_before = {i for i, _ in results}
        alpha = cell["alpha"].proc
        alpha.send_signal(signal.SIGKILL)
        alpha.wait(timeout=10)
        n_at_kill = len(results)
        time.sleep(2.5)
    finally:
        stop.set()
        for th in threads:
            th.join(timeout=60)
    assert not errors, errors[:5]
    assert served_before == {"alpha", "beta"}
    after = [i for i, _ in results[n_at_kill + 20:]]
    assert after and set(after) == {"beta"}
    assert operator.instances == ["beta"]
