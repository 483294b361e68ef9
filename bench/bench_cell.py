"""What securing a cell costs a plan: the same plan through a plain router and through the secured
cell router of deploy/zenoh/ (TLS with client certificates, user-password authentication, access
control), side by side in one run; a TLS-only router in between splits the cost.

Four routes on loopback, each its own `atp-router up` with its own `atp-service up` behind it (client
mode, as deployed) and a station session of this process:
  plain:    tcp, no authentication, no access control (compose.yaml's zenohd as it ships)
  plain_control: the same again, in other processes: how far two identical routes differ (the noise
            floor; one service cannot sit behind all routes, since a session that presents a user and
            password cannot link to a router that asks for none)
  tls:      TLS with client certificates (mTLS), no user-password, no access control
  secured:  deploy/zenoh/router.json5 and service.json5 as committed, the station as user `planner`
Latency: one msgpack plan query to the instance's own key (`atp/instance/<id>/plan`), interleaved
across the routes in rotating order so that the machine's load falls on all alike; p50 and p99 per
route, added p50 against plain. Session opening (TLS handshake, authentication) is timed apart: a
station pays it once.

    python -m bench.bench_cell [--queries 1000] [--opens 20] [--out bench/results/cell.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import msgpack
import numpy as np
import zenoh

from atp_client.zconfig import ZenohSettings, free_loopback_port
from atp_sim.launch import Process
from bench.common import emit
from tests.cell_support import DEPLOY, MODEL_STORE, CellSecrets, _bin, router_process, service_process, tls_endpoint

BODY = {"goal": [0.0, -0.7, 0.2], "c": 1, "z": [0.0, 1.2, 0.0, 0.0, 0.0]}
WARMUP = 100
ROUTES = ("plain", "plain_control", "tls", "secured")


def _tls_only(cell: CellSecrets, cert: str, listen: bool) -> str:
    """The transport/link/tls value of the TLS-only route (mTLS, no usrpwd, no ACL)."""
    tls = {"root_ca_certificate": cell.path("ca.pem"), "enable_mtls": True}
    if listen:
        tls.update(listen_certificate=cell.path(f"{cert}.pem"), listen_private_key=cell.path(f"{cert}.key"))
    else:
        tls.update(connect_certificate=cell.path(f"{cert}.pem"), connect_private_key=cell.path(f"{cert}.key"))
    return json.dumps(tls)


def start_routes(cell: CellSecrets) -> tuple[list[Process], dict[str, ZenohSettings]]:
    """Per route a router and a service behind it (client mode, as deployed); returns the processes and
    each route's station settings."""
    ports = {r: free_loopback_port() for r in ROUTES}
    eps = {r: (tls_endpoint(ports[r]) if r in ("tls", "secured") else f"tcp/127.0.0.1:{ports[r]}") for r in ROUTES}
    svc = [_bin("atp-service"), "up", "--model-store", str(MODEL_STORE), "--log-level", "WARNING", "--mode", "client",
           "--no-multicast-scouting"]
    env = {"OMP_NUM_THREADS": "1"}
    specs = []
    for r in ("plain", "plain_control"):
        specs += [Process([_bin("atp-router"), "up", "--listen", eps[r], "--no-multicast-scouting"], "atp-router ready",
                          f"{r} router"),
                  Process([*svc, "--connect", eps[r], "--instance-id", r], "ready", f"{r} service", env=env)]
    specs += [Process([_bin("atp-router"), "up", "--listen", eps["tls"], "--no-multicast-scouting",
                       "--cfg", "transport/link/tls:" + _tls_only(cell, "router-a", listen=True)], "atp-router ready",
                      "tls router"),
              Process([*svc, "--connect", eps["tls"], "--instance-id", "tls",
                       "--cfg", "transport/link/tls:" + _tls_only(cell, "service", listen=False)], "ready", "tls service",
                      env=env),
              router_process(cell, ports["secured"]),
              service_process(cell, ports["secured"], "secured")]
    procs: list[Process] = []
    try:
        for p in specs:
            procs.append(p.start())
    except Exception:
        for p in reversed(procs):
            p.close()
        raise
    plain = ZenohSettings(mode="client", multicast_scouting=False)
    stations = {
        "plain": dataclasses.replace(plain, connect=(eps["plain"],)),
        "plain_control": dataclasses.replace(plain, connect=(eps["plain_control"],)),
        "tls": dataclasses.replace(plain, connect=(eps["tls"],),
                                   overrides=(("transport/link/tls", _tls_only(cell, "station", listen=False)),)),
        "secured": cell.settings("planner", ports["secured"]),
    }
    return procs, stations


def _plan(session: zenoh.Session, key: str, payload: bytes) -> bytes:
    for r in session.get(key, payload=payload, encoding="application/msgpack", timeout=10.0,
                         consolidation=zenoh.ConsolidationMode.NONE):
        if r.ok is None:
            raise RuntimeError(f"{key}: {r.err.payload.to_bytes()[:200]!r}")
        return r.ok.payload.to_bytes()
    raise RuntimeError(f"{key}: no reply")


def _wait_plan(session: zenoh.Session, key: str, payload: bytes, timeout_s: float = 60.0) -> None:
    end = time.monotonic() + timeout_s
    while True:
        try:
            _plan(session, key, payload)
            return
        except RuntimeError:
            if time.monotonic() > end:
                raise
            time.sleep(0.1)


def _pcts(samples_s: list[float]) -> dict:
    a = np.asarray(samples_s) * 1000
    return {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
            "mean_ms": float(a.mean()), "n": len(a)}


def latency(stations: dict[str, ZenohSettings], queries: int) -> dict:
    payload = msgpack.packb(BODY)
    sessions = {r: zenoh.open(stations[r].to_config()) for r in ROUTES}
    try:
        keys = {r: f"atp/instance/{r}/plan" for r in ROUTES}
        for r in ROUTES:
            _wait_plan(sessions[r], keys[r], payload)
        sizes = {r: len(_plan(sessions[r], keys[r], payload)) for r in ROUTES}
        for _ in range(WARMUP):
            for r in ROUTES:
                _plan(sessions[r], keys[r], payload)
        times: dict[str, list[float]] = {r: [] for r in ROUTES}
        for i in range(queries):
            for j in range(len(ROUTES)):
                r = ROUTES[(i + j) % len(ROUTES)]
                t0 = time.perf_counter()
                _plan(sessions[r], keys[r], payload)
                times[r].append(time.perf_counter() - t0)
    finally:
        for s in sessions.values():
            s.close()
    return {"reply_bytes": sizes, **{r: _pcts(times[r]) for r in ROUTES}}


def session_open(stations: dict[str, ZenohSettings], opens: int) -> dict:
    times: dict[str, list[float]] = {r: [] for r in ROUTES}
    for i in range(opens):
        for j in range(len(ROUTES)):
            r = ROUTES[(i + j) % len(ROUTES)]
            conf = stations[r].to_config()
            t0 = time.perf_counter()
            with zenoh.open(conf):
                times[r].append(time.perf_counter() - t0)
    return {r: _pcts(times[r]) for r in ROUTES}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--queries", type=int, default=1000, help="plans per route")
    ap.add_argument("--opens", type=int, default=20, help="session openings per route")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="atp-bench-cell-") as tmp:
        cell = CellSecrets.make(Path(tmp) / "secrets")
        procs, stations = start_routes(cell)
        try:
            lat = latency(stations, args.queries)
            opened = session_open(stations, args.opens)
        finally:
            for p in reversed(procs):
                p.close()
    plain = lat["plain"]["p50_ms"]
    result = {
        "what": "one msgpack plan to atp/instance/<id>/plan through a router on loopback, per route",
        "routes": {"plain": "tcp, no auth, no ACL", "plain_control": "the same as plain, other processes (noise floor)",
                   "tls": "TLS + client certificates (mTLS)",
                   "secured": "deploy/zenoh/router.json5: mTLS + usrpwd + access control, station as planner"},
        "configs": {"router": str(DEPLOY.relative_to(DEPLOY.parents[1]) / "router.json5")},
        "latency": lat,
        "added_p50_ms": {"plain_control_over_plain": lat["plain_control"]["p50_ms"] - plain,
                         "tls_over_plain": lat["tls"]["p50_ms"] - plain,
                         "secured_over_plain": lat["secured"]["p50_ms"] - plain,
                         "acl_and_usrpwd_over_tls": lat["secured"]["p50_ms"] - lat["tls"]["p50_ms"]},
        "p50_ratio_secured_over_plain": lat["secured"]["p50_ms"] / plain,
        "session_open": opened,
    }
    emit(result, args.out)
    print(f"plan p50: plain {plain:.3f} ms, plain_control {lat['plain_control']['p50_ms']:.3f} ms, "
          f"tls {lat['tls']['p50_ms']:.3f} ms, secured {lat['secured']['p50_ms']:.3f} ms; "
          f"added by the secured cell {result['added_p50_ms']['secured_over_plain']:+.3f} ms "
          f"(ratio {result['p50_ratio_secured_over_plain']:.3f}); session open p50: "
          + ", ".join(f"{r} {opened[r]['p50_ms']:.1f} ms" for r in ROUTES), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
