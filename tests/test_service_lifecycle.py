"""Service lifecycle with real processes: hot reload of a new model version, refusal of a corrupt one,
failover between two instances when one is SIGKILLed under load, clean shutdown on SIGTERM."""

from __future__ import annotations

import hashlib
import json
import signal
import threading
import time

import pytest
import zenoh

from atp_client import Client, ServiceError, codec
from test_service_support import (copy_model_version, endpoint, free_port, running_service, start_service,
                                  zenoh_config)
from test_service_support import plan_load as _load

GOAL = [0.0, -0.7, 0.2]


def test_new_version_is_served_without_restart_and_corrupt_one_refused(tmp_path):
    store = tmp_path / "store"
    copy_model_version(store, 1)
    with running_service(tmp_path, store=store, instance_id="reload", extra=["--reload-interval", "0.2"]) as svc, \
            Client(connect=[svc.endpoint], multicast_scouting=False, timeout_s=20.0) as client:
        client.wait_for_service()
        assert client.plan(GOAL, c=1).model_version == 1
        stop, results, errors = threading.Event(), [], []
        threads = _load(client, stop, results, errors, threads=3)
        try:
            time.sleep(0.5)
            # A corrupt version: weights that do not match the manifest's sha256.
            bad = copy_model_version(store, 2)
            (bad / "weights.pt").write_bytes(b"not a torch file")
            # A half-written one: a manifest that is cut off.
            half = copy_model_version(store, 3)
            text = (half / "manifest.json").read_text()
            (half / "manifest.json").write_text(text[: len(text) // 2])
            # Weights truncated, with a manifest that matches them: torch.load itself fails.
            cut = copy_model_version(store, 5)
            data = (cut / "weights.pt").read_bytes()[:5000]
            (cut / "weights.pt").write_bytes(data)
            manifest = json.loads((cut / "manifest.json").read_text())
            manifest["weights"]["sha256"] = hashlib.sha256(data).hexdigest()
            (cut / "manifest.json").write_text(json.dumps(manifest))
            time.sleep(1.0)
            models = client.models()
            refused = {r["path"].rsplit("/", 1)[-1]: r["reason"] for r in models["refused"]}
            assert set(refused) == {"v2", "v3", "v5"}, refused
            assert "sha256" in refused["v2"] and "JSON" in refused["v3"] and "weights" in refused["v5"]
            assert client.plan(GOAL, c=1).model_version == 1   # the good version keeps serving
            copy_model_version(store, 4)
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and client.plan(GOAL, c=1).model_version != 4:
                time.sleep(0.1)
            time.sleep(0.3)
        finally:
            stop.set()
            for th in threads:
                th.join(timeout=30)
        assert not errors, errors[:5]
        versions = [v for _, v in results]
        assert 1 in versions and versions[-1] == 4 and set(versions) <= {1, 4}
        assert client.plan(GOAL, c=1).model_version == 4
        assert client.plan(GOAL, c=1, version=1).model_version == 1   # older loaded versions stay addressable
        log = svc.log()
        assert "refused model" in log and "loaded lwr4-grasp/v4" in log


def test_failover_when_an_instance_is_killed(tmp_path):
    a = start_service(tmp_path, instance_id="alpha")
    b = start_service(tmp_path, instance_id="beta", connect=[a.endpoint])
    try:
        with Client(connect=[a.endpoint, b.endpoint], multicast_scouting=False, timeout_s=5.0, attempts=3) as client:
            assert set(client.wait_for_service(count=2)) == {"alpha", "beta"}
            stop, results, errors = threading.Event(), [], []
            threads = _load(client, stop, results, errors, threads=8)
            time.sleep(1.5)
            served_before = {i for i, _ in results}
            b.proc.send_signal(signal.SIGKILL)
            b.proc.wait(timeout=10)
            n_at_kill = len(results)
            time.sleep(2.0)
            stop.set()
            for th in threads:
                th.join(timeout=60)
            assert not errors, errors[:5]
            assert served_before == {"alpha", "beta"}          # queries were spread over both
            after = [i for i, _ in results[n_at_kill + 50:]]
            assert after and set(after) == {"alpha"}
            assert client.instances == ["alpha"]
            assert len(results) > n_at_kill + 100
    finally:
        b.stop(signal.SIGKILL)
        a.stop()


# Far below the client's default timeout (10 s): a query that waited out the timeout of a get zenoh had
# routed to the replica as it died would take over 10 s.
ANSWER_WITHIN_S = 3.0


def test_every_query_sent_while_a_replica_is_killed_gets_its_plan(tmp_path):
    """Two replicas, four threads planning, one replica SIGKILLed: every query sent from 0.5 s before the
    kill to 1 s after it gets its own plan, with one retry at most (attempts=2) and the default timeout,
    within ANSWER_WITHIN_S."""
    a = start_service(tmp_path, instance_id="alpha")
    b = start_service(tmp_path, instance_id="beta", connect=[a.endpoint])
    sent = []     # (t sent, t answered, instance, or the failure's text)
    try:
        with Client(connect=[a.endpoint, b.endpoint], multicast_scouting=False, attempts=2) as client:
            assert set(client.wait_for_service(count=2)) == {"alpha", "beta"}
            stop = threading.Event()

            def work(t: int):
                i = 0
                while not stop.is_set():
                    z = [0.0, (t * 10000 + i) / 1e5, 0.0, 0.0, 0.0]
                    t0 = time.monotonic()
                    try:
                        p = client.plan(GOAL, c=1, z=z)
                        what = p.instance if list(p.z) == pytest.approx(z) else f"mixed-up reply on thread {t}"
                    except Exception as e:  # noqa: BLE001 - asserted below
                        what = f"{type(e).__name__}: {e}"
                    sent.append((t0, time.monotonic(), what))
                    i += 1
            threads = [threading.Thread(target=work, args=(t,)) for t in range(4)]
            for th in threads:
                th.start()
            try:
                time.sleep(1.0)
                t_kill = time.monotonic()
                b.proc.send_signal(signal.SIGKILL)
                b.proc.wait(timeout=10)
                time.sleep(1.5)
            finally:
                stop.set()
                for th in threads:
                    th.join(timeout=30)
            assert client.instances == ["alpha"]
    finally:
        b.stop(signal.SIGKILL)
        a.stop()
    window = [s for s in sent if t_kill - 0.5 <= s[0] <= t_kill + 1.0]
    lost = [(round(t0 - t_kill, 3), what) for t0, _, what in window if what not in ("alpha", "beta")]
    late = [(round(t0 - t_kill, 3), round(t1 - t0, 3)) for t0, t1, _ in window if t1 - t0 > ANSWER_WITHIN_S]
    print(f"{len(sent)} queries, {len(window)} sent within [-0.5, +1] s of the kill; lost {len(lost)}, "
          f"late {len(late)}; slowest {max(t1 - t0 for t0, t1, _ in window):.3f} s")
    assert len(window) >= 100, len(window)          # the load was real
    assert not lost, lost[:5]
    assert not late, late[:5]
    assert {what for _, _, what in window} == {"alpha", "beta"}
    assert {what for t0, _, what in sent if t0 > t_kill + 0.5} == {"alpha"}


def test_a_query_waiting_on_an_instance_that_leaves_goes_to_another(tmp_path):
    """What zenoh does now and then to a get routed to a replica just as it dies (the get waits out its
    whole timeout), made certain: a 'ghost' instance with a liveliness token and a queryable on its own
    plan key that holds every query. When the ghost's token goes, the plans and the stream waiting on it
    (nothing of them received) go to the live instance at once, not after the 10 s timeout."""
    a = start_service(tmp_path, instance_id="alpha")
    ghost_ep = endpoint(free_port())
    held = []
    with zenoh.open(zenoh_config(listen=[ghost_ep], connect=[a.endpoint])) as ghost:
        queryable = ghost.declare_queryable("atp/instance/ghost/plan", held.append, complete=True)
        token = ghost.liveliness().declare_token("atp/alive/ghost")
        try:
            with Client(connect=[a.endpoint, ghost_ep], multicast_scouting=False, attempts=2) as client:
                assert set(client.wait_for_service(count=2)) == {"alpha", "ghost"}
                outcomes = []

                def one(k: int):
                    try:
                        if k == 1:
                            outcomes.append(("stream", [p.instance for p in client.plans(GOAL, codes="all")],
                                             time.monotonic()))
                        else:
                            outcomes.append(("plan", [client.plan(GOAL, c=1).instance], time.monotonic()))
                    except Exception as e:  # noqa: BLE001 - asserted below
                        outcomes.append(("error", f"{type(e).__name__}: {e}", time.monotonic()))
                ts = []
                for k in range(6):          # round robin: about half of them ask the ghost first
                    ts.append(threading.Thread(target=one, args=(k,)))
                    ts[-1].start()
                    time.sleep(0.05)
                deadline = time.monotonic() + 5.0
                while len(outcomes) + len(held) < 6 and time.monotonic() < deadline:
                    time.sleep(0.02)
                assert held and len(outcomes) + len(held) == 6, (len(held), outcomes)
                bodies = [codec.decode_payload(q.payload.to_bytes(), str(q.encoding))[0] for q in held]
                assert any("stream" in body for body in bodies)     # the ghost holds the stream too
                t_gone = time.monotonic()
                token.undeclare()
                for th in ts:
                    th.join(timeout=30)
        finally:
            queryable.undeclare()
            for q in held:
                q.drop()
            a.stop()
    assert len(outcomes) == 6 and not [o for o in outcomes if o[0] == "error"], outcomes
    assert all(t - t_gone < ANSWER_WITHIN_S for _, _, t in outcomes), [round(t - t_gone, 3) for *_, t in outcomes]
    assert all(set(what) == {"alpha"} for _, what, _ in outcomes)
    assert [len(what) for kind, what, _ in outcomes if kind == "stream"] == [4]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_answers_in_flight_queries_and_exits_cleanly(tmp_path, sig):
    svc = start_service(tmp_path, instance_id=f"term{int(sig)}")
    try:
        with Client(connect=[svc.endpoint], multicast_scouting=False, timeout_s=10.0, attempts=1) as client:
            client.wait_for_service()
            outcomes = []
            big = {"codes": "all", "z_channel": 1, "z_values": [0.01 * i for i in range(60)]}
            in_flight = [threading.Event() for _ in range(4)]

            def stream(k: int):
                try:
                    got = 0
                    for _ in client.plans(GOAL, **big):
                        got += 1
                        in_flight[k].set()          # the service is answering this query
                    outcomes.append(("ok", got))
                except ServiceError as e:
                    outcomes.append(("err", e.code))
                except Exception as e:  # noqa: BLE001 - asserted below
                    outcomes.append(("other", f"{type(e).__name__}: {e}"))
                finally:
                    in_flight[k].set()

            ts = [threading.Thread(target=stream, args=(k,)) for k in range(4)]
            for th in ts:
                th.start()
            # the signal comes while all four queries are being answered (each has had its first plan)
            assert all(ev.wait(10.0) for ev in in_flight)
            t0 = time.monotonic()
            rc = svc.stop(sig)
            for th in ts:
                th.join(timeout=30)
            assert rc == 0 and time.monotonic() - t0 < 15.0
            assert len(outcomes) == 4
            # Each query got a complete answer: all its plans, or a typed error (refused while stopping).
            for kind, what in outcomes:
                assert (kind == "ok" and what == 240) or (kind == "err" and what == "internal"), outcomes
            assert "stopped:" in svc.log()
    finally:
        svc.stop(signal.SIGKILL)


def test_service_and_client_in_client_mode_behind_a_router(tmp_path):
    """The compose.yaml topology: a router (a zenoh-python session in router mode stands in for zenohd),
    the service and the client both in client mode, connected to it only."""
    router_ep = endpoint(free_port())
    conf = zenoh_config(listen=[router_ep])
    conf.insert_json5("mode", '"router"')
    with zenoh.open(conf):
        svc = start_service(tmp_path, instance_id="behind", connect=[router_ep], extra=["--mode", "client"],
                            listen=False)
        try:
            with Client(mode="client", connect=[router_ep], multicast_scouting=False, timeout_s=10.0) as client:
                assert client.wait_for_service() == ["behind"]
                p = client.plan(GOAL, c=1, z=[0, 1.2, 0, 0, 0])
                assert p.instance == "behind" and p.converged
                assert len(list(client.plans(GOAL, codes="all"))) == 4
        finally:
            svc.stop()
