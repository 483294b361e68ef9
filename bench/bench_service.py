"""Planning through Zenoh end to end, against a bare zenoh queryable, side by side in one run.

Two server processes on loopback, each on its own port:
  service: `atp-service up` with the bundled model (decode + projection + time parametrization)
  bare:    a zenoh queryable that answers every query with stored bytes of a real plan reply of the
           same encoding and size (no parsing, no planning)
Latency: the same querying loop (one raw zenoh session, queries interleaved service/bare) for JSON by
selector and msgpack by payload, plus the thin Client's plan() (its decode into numpy included).
Throughput: 16 concurrent clients (threads, each its own Client session) for a fixed time, and the
same 16 clients against the bare queryable.
Targets on the 2-core machine: p50 added over the bare round trip <= 1 ms; >= 1000 plans/s.

    python -m bench.bench_service [--queries 500] [--seconds 5] [--out bench/results/service.json]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import numpy as np

from bench.common import run_meta
import zenoh

from atp_client import Client
from atp_client.zconfig import free_loopback_port, loopback_config

ROOT = Path(__file__).resolve().parents[1]
SELECTOR = "atp/plan?goal=0,-0.7,0.2;c=1;z=0,1.2,0,0,0"
BODY = {"goal": [0.0, -0.7, 0.2], "c": 1, "z": [0.0, 1.2, 0.0, 0.0, 0.0]}
TARGET_ADDED_P50_MS = 1.0
TARGET_PLANS_PER_S = 1000.0
CLIENTS = 16


def bare_server(port: int, json_file: str, msgpack_file: str) -> None:
    """The bare queryable: the stored reply of the request's encoding, nothing else."""
    replies = {"json": Path(json_file).read_bytes(), "msgpack": Path(msgpack_file).read_bytes()}
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())

    def on_query(query):
        with query:
            fmt = "msgpack" if query.payload is not None and len(query.payload) else "json"
            query.reply(query.key_expr, replies[fmt], encoding="application/" + fmt)

    with zenoh.open(loopback_config(listen=[f"tcp/127.0.0.1:{port}"])) as s:
        qs = [s.declare_queryable(k, on_query) for k in ("atp/plan", "atp/instance/bare/plan")]
        token = s.liveliness().declare_token("atp/alive/bare")
        print("ready", flush=True)
        stop.wait()
        token.undeclare()
        for q in qs:
            q.undeclare()


def _spawn(cmd: list[str]) -> subprocess.Popen:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)


def _wait(session: zenoh.Session, selector: str, timeout_s: float = 60.0) -> bytes:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        for r in session.get(selector, timeout=2.0):
            if r.ok is not None:
                return r.ok.payload.to_bytes()
        time.sleep(0.1)
    raise RuntimeError(f"no answer on {selector}")


def _get(session, selector, payload=None, encoding=None) -> bytes:
    for r in session.get(selector, payload=payload, encoding=encoding, timeout=10.0,
                         consolidation=zenoh.ConsolidationMode.NONE):
        if r.ok is None:
            raise RuntimeError(r.err.payload.to_bytes())
        return r.ok.payload.to_bytes()
    raise RuntimeError("no reply")


def _pcts(samples_s: list[float]) -> dict:
    a = np.asarray(samples_s) * 1000
    return {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)), "n": len(a)}


def latency(svc_ep: str, bare_ep: str, queries: int) -> dict:
    out = {}
    payload = msgpack.packb(BODY)
    with zenoh.open(loopback_config(connect=[svc_ep])) as s_svc, zenoh.open(loopback_config(connect=[bare_ep])) as s_bare:
        cases = {"json_selector": (SELECTOR, None, None), "msgpack_payload": ("atp/plan", payload, "application/msgpack")}
        for name, (sel, pl, enc) in cases.items():
            for _ in range(50):                                   # warm up both
                _get(s_svc, sel, pl, enc)
                _get(s_bare, sel, pl, enc)
            t_svc, t_bare = [], []
            for _ in range(queries):                              # interleaved: same machine state for both
                t0 = time.perf_counter()
                _get(s_svc, sel, pl, enc)
                t1 = time.perf_counter()
                _get(s_bare, sel, pl, enc)
                t2 = time.perf_counter()
                t_svc.append(t1 - t0)
                t_bare.append(t2 - t1)
            svc, bare = _pcts(t_svc), _pcts(t_bare)
            out[name] = {"service": svc, "bare": bare, "added_p50_ms": svc["p50_ms"] - bare["p50_ms"],
                         "added_p99_ms": svc["p99_ms"] - bare["p99_ms"]}
    with Client(connect=[svc_ep], multicast_scouting=False) as c_svc, \
            Client(connect=[bare_ep], multicast_scouting=False) as c_bare:
        c_svc.wait_for_service()
        c_bare.wait_for_service()
        for _ in range(50):
            c_svc.plan(BODY["goal"], c=1, z=BODY["z"])
            c_bare.plan(BODY["goal"], c=1, z=BODY["z"])
        t_svc, t_bare = [], []
        for _ in range(queries):
            t0 = time.perf_counter()
            c_svc.plan(BODY["goal"], c=1, z=BODY["z"])
            t1 = time.perf_counter()
            c_bare.plan(BODY["goal"], c=1, z=BODY["z"])      # the same client code; the bare reply is a real plan
            t2 = time.perf_counter()
            t_svc.append(t1 - t0)
            t_bare.append(t2 - t1)
        svc, bare = _pcts(t_svc), _pcts(t_bare)
        out["client_plan"] = {"service": svc, "bare": bare, "added_p50_ms": svc["p50_ms"] - bare["p50_ms"],
                              "added_p99_ms": svc["p99_ms"] - bare["p99_ms"]}
    return out


def throughput(endpoint: str, seconds: float, clients: int = CLIENTS) -> dict:
    counts = [0] * clients
    errors: list[str] = []
    stop = threading.Event()
    rng = np.random.default_rng(0)
    goals = rng.uniform([-0.1, -0.72, 0.1], [0.1, -0.58, 0.3], size=(clients, 64, 3))
    sessions = [Client(connect=[endpoint], multicast_scouting=False, timeout_s=20.0) for _ in range(clients)]
    try:
        for c in sessions:
            c.wait_for_service()

        def work(i):
            k = 0
            while not stop.is_set():
                try:
                    sessions[i].plan(goals[i, k % 64], c=k % 4)
                    counts[i] += 1
                except Exception as e:  # noqa: BLE001 - counted and reported
                    errors.append(f"{type(e).__name__}: {e}")
                k += 1

        ts = [threading.Thread(target=work, args=(i,)) for i in range(clients)]
        t0 = time.perf_counter()
        for t in ts:
            t.start()
        time.sleep(seconds)
        stop.set()
        for t in ts:
            t.join(timeout=30)
        elapsed = time.perf_counter() - t0
    finally:
        for c in sessions:
            c.close()
    return {"clients": clients, "plans": sum(counts), "seconds": elapsed, "plans_per_s": sum(counts) / elapsed,
            "errors": len(errors), "first_errors": errors[:3]}


def planner_alone(queries: int) -> dict:
    """The core planner in this process, batch of 1: the part of the added latency that is planning."""
    import torch

    from atp.plan.planner import PlanRequest, Planner
    from atp.store import load_model
    torch.set_num_threads(1)
    planner = Planner(load_model(ROOT / "model_store", "lwr4-grasp"))
    req = PlanRequest(goal=tuple(BODY["goal"]), c=BODY["c"], z=tuple(BODY["z"]))
    for _ in range(50):
        planner.plan_batch([req])
    ts = []
    for _ in range(queries):
        t0 = time.perf_counter()
        planner.plan_batch([req])
        ts.append(time.perf_counter() - t0)
    return _pcts(ts)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--queries", type=int, default=500)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--service-args", default="", help="extra atp-service flags, e.g. '--gil-switch-ms 1'")
    ap.add_argument("--bare-server", nargs=3, metavar=("PORT", "JSON", "MSGPACK"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.bare_server:
        bare_server(int(args.bare_server[0]), args.bare_server[1], args.bare_server[2])
        return 0

    svc_port, bare_port = free_loopback_port(), free_loopback_port()
    svc_ep, bare_ep = f"tcp/127.0.0.1:{svc_port}", f"tcp/127.0.0.1:{bare_port}"
    svc = _spawn([sys.executable, "-m", "atp_service.cli", "up", "--listen", svc_ep, "--no-multicast-scouting",
                  "--instance-id", "bench", "--log-level", "WARNING", *args.service_args.split()])
    bare = None
    tmp = Path(os.environ.get("TMPDIR", "/tmp")) / f"atp-bench-{os.getpid()}"
    tmp.mkdir(parents=True, exist_ok=True)
    try:
        with zenoh.open(loopback_config(connect=[svc_ep])) as s:
            _wait(s, "atp/instance/bench/health")
            (tmp / "reply.json").write_bytes(_get(s, SELECTOR))
            (tmp / "reply.msgpack").write_bytes(_get(s, "atp/plan", msgpack.packb(BODY), "application/msgpack"))
        bare = _spawn([sys.executable, "-m", "bench.bench_service", "--bare-server", str(bare_port),
                       str(tmp / "reply.json"), str(tmp / "reply.msgpack")])
        assert bare.stdout.readline().strip() == "ready"
        lat = latency(svc_ep, bare_ep, args.queries)
        alone = planner_alone(args.queries)
        thr_svc = throughput(svc_ep, args.seconds)
        thr_bare = throughput(bare_ep, args.seconds)
    finally:
        for p in (svc, bare):
            if p is not None:
                p.send_signal(signal.SIGTERM)
                p.wait(timeout=30)
    result = {
        "reply_bytes": {"json": (tmp / "reply.json").stat().st_size, "msgpack": (tmp / "reply.msgpack").stat().st_size},
        "latency": lat, "planner_alone_batch1": alone, "throughput": {"service": thr_svc, "bare": thr_bare,
                                       "service_over_bare": thr_svc["plans_per_s"] / thr_bare["plans_per_s"]},
        "targets": {"added_p50_ms_max": TARGET_ADDED_P50_MS, "plans_per_s_min": TARGET_PLANS_PER_S},
    }
    print(f"reply size: JSON {result['reply_bytes']['json']} B, msgpack {result['reply_bytes']['msgpack']} B")
    print(f"{'latency':<18}{'service p50':>12}{'p99':>9}{'bare p50':>10}{'p99':>9}{'added p50':>11}{'p99':>9}  (ms)")
    for name, r in lat.items():
        print(f"{name:<18}{r['service']['p50_ms']:>12.3f}{r['service']['p99_ms']:>9.3f}{r['bare']['p50_ms']:>10.3f}"
              f"{r['bare']['p99_ms']:>9.3f}{r['added_p50_ms']:>11.3f}{r['added_p99_ms']:>9.3f}")
    print(f"of which the core planner alone (batch of 1, in-process): p50 {alone['p50_ms']:.3f} ms, "
          f"p99 {alone['p99_ms']:.3f} ms")
    print(f"throughput, {CLIENTS} clients: service {thr_svc['plans_per_s']:.0f} plans/s "
          f"({thr_svc['errors']} errors), bare {thr_bare['plans_per_s']:.0f} replies/s, "
          f"ratio {result['throughput']['service_over_bare']:.2f}")
    best_added = min(r["added_p50_ms"] for r in lat.values())
    print(f"targets: added p50 <= {TARGET_ADDED_P50_MS} ms: msgpack {lat['msgpack_payload']['added_p50_ms']:.3f}, "
          f"JSON {lat['json_selector']['added_p50_ms']:.3f}, client {lat['client_plan']['added_p50_ms']:.3f} "
          f"(best {best_added:.3f}); >= {TARGET_PLANS_PER_S:.0f} plans/s: {thr_svc['plans_per_s']:.0f}")
    if args.out:
        result.setdefault("meta", run_meta())
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
