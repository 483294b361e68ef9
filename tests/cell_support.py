"""Helpers for the secured-cell tests and bench (no tests here): the secrets of a cell made on the fly
(a CA, certificates, users.txt with random passwords), and the `--cfg` overrides that point the
committed configs of deploy/zenoh/ at them. Everything else (modes, TLS flags, usernames, the access
control rules) comes from the committed files as they are.

The processes are the project's own (`atp-router up`, `atp-service up`, `atp-sim up`), each given
explicit tls/127.0.0.1:<free port> endpoints; multicast scouting is off in every deploy config.
"""

from __future__ import annotations

import json
import secrets
import sys
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from atp_client.zconfig import ZenohSettings, free_loopback_port
from atp_service import certs
from atp_service.router import READY_LINE as ROUTER_READY
from atp_sim.cli import READY_LINE as SIM_READY
from atp_sim.launch import Process

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy" / "zenoh"
MODEL_STORE = ROOT / "model_store"
USERS = ("service", "arm", "planner", "operator")
ROUTERS = ("router-a", "router-b")          # the common names router.json5's `routers` subject lists
CERT_OF_USER = {"service": "service", "arm": "arm", "planner": "station", "operator": "station"}


def tls_endpoint(port: int) -> str:
    return f"tls/127.0.0.1:{port}"


def _bin(name: str) -> str:
    exe = Path(sys.executable).with_name(name)
    return str(exe) if exe.exists() else name


@dataclass
class CellSecrets:
    """A cell's secrets in `folder`: ca.pem/.key, <name>.pem/.key per router and machine, users.txt."""

    folder: Path
    passwords: dict[str, str] = field(default_factory=dict)

    @classmethod
    def make(cls, folder: Path) -> "CellSecrets":
        folder.mkdir(parents=True, exist_ok=True)
        certs.make_ca(folder)
        for name in ROUTERS:
            certs.issue(folder, name, hosts=("127.0.0.1", "localhost"))
        for name in sorted(set(CERT_OF_USER.values())):
            certs.issue(folder, name)
        passwords = {u: secrets.token_urlsafe(12) for u in (*USERS, *ROUTERS)}
        (folder / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in passwords.items()))
        return cls(folder, passwords)

    def path(self, name: str) -> str:
        return str(self.folder / name)

    def router_overrides(self, name: str = "router-a") -> list[tuple[str, str]]:
        """Point router.json5 at this cell's files, as router `name` (its certificate, user, password)."""
        tls = "transport/link/tls/"
        return [(tls + "root_ca_certificate", json.dumps(self.path("ca.pem"))),
                (tls + "listen_certificate", json.dumps(self.path(f"{name}.pem"))),
                (tls + "listen_private_key", json.dumps(self.path(f"{name}.key"))),
                (tls + "connect_certificate", json.dumps(self.path(f"{name}.pem"))),
                (tls + "connect_private_key", json.dumps(self.path(f"{name}.key"))),
                ("transport/auth/usrpwd/user", json.dumps(name)),
                ("transport/auth/usrpwd/password", json.dumps(self.passwords[name])),
                ("transport/auth/usrpwd/dictionary_file", json.dumps(self.path("users.txt")))]

    def client_overrides(self, user: str, password: str | None = None, cert: str | None = "",
                         ca: str | None = None) -> list[tuple[str, str]]:
        """Point a client config (service, arm, planner, operator .json5) at this cell's files.
        password: default the user's own; cert: default the user's machine certificate, None for none
        (both key and certificate removed); ca: another CA file (default the cell's)."""
        tls = "transport/link/tls/"
        cert = CERT_OF_USER[user] if cert == "" else cert
        out = [(tls + "root_ca_certificate", json.dumps(ca or self.path("ca.pem")))]
        if cert is None:
            out += [(tls + "connect_certificate", "null"), (tls + "connect_private_key", "null")]
        else:
            out += [(tls + "connect_certificate", json.dumps(self.path(f"{cert}.pem"))),
                    (tls + "connect_private_key", json.dumps(self.path(f"{cert}.key")))]
        out.append(("transport/auth/usrpwd/password", json.dumps(self.passwords[user] if password is None else password)))
        return out

    def settings(self, user: str, port: int, **kw) -> ZenohSettings:
        """A station's (or any client's) settings: deploy/zenoh/<user>.json5 connected to the router at port."""
        return ZenohSettings(config_file=str(DEPLOY / f"{user}.json5"), connect=(tls_endpoint(port),),
                             overrides=tuple(self.client_overrides(user, **kw)))


def cfg_args(overrides: list[tuple[str, str]]) -> list[str]:
    out: list[str] = []
    for path, value in overrides:
        out += ["--cfg", f"{path}:{value}"]
    return out


def router_process(cell: CellSecrets, port: int, name: str = "router-a", connect: tuple[str, ...] = (),
                   config: Path | None = DEPLOY / "router.json5") -> Process:
    argv = [_bin("atp-router"), "up", "--listen", tls_endpoint(port)]
    if config is not None:
        argv += ["--config", str(config), *cfg_args(cell.router_overrides(name))]
    for c in connect:
        argv += ["--connect", c]
    return Process(argv, ROUTER_READY, f"atp-router {name} (port {port})")


def service_process(cell: CellSecrets, router_port: int, instance_id: str) -> Process:
    argv = [_bin("atp-service"), "up", "--config", str(DEPLOY / "service.json5"), "--connect", tls_endpoint(router_port),
            *cfg_args(cell.client_overrides("service")), "--instance-id", instance_id, "--model-store", str(MODEL_STORE),
            "--log-level", "WARNING"]
    return Process(argv, "ready", f"atp-service {instance_id} (router port {router_port})", env={"OMP_NUM_THREADS": "1"})


def arm_process(cell: CellSecrets, router_port: int, robot: str = "lwr4", fast: bool = True) -> Process:
    argv = [_bin("atp-sim"), "up", "--robot", robot, "--fast" if fast else "--realtime", "--config",
            str(DEPLOY / "arm.json5"), "--connect", tls_endpoint(router_port), *cfg_args(cell.client_overrides("arm"))]
    return Process(argv, SIM_READY, f"atp-sim {robot} (router port {router_port})")


def free_port() -> int:
    return free_loopback_port()


@contextmanager
def running(*stages: list[Process]):
    """Start each stage's processes at once (a service takes seconds to load its models), a stage
    after the previous one is ready (routers before their clients); end them all, last first."""
    started: list[Process] = []
    try:
        for stage in stages:
            with ThreadPoolExecutor(max_workers=len(stage)) as pool:
                futures = [pool.submit(p.start) for p in stage]
            for f in futures:
                f.result()            # the first start that failed raises here, with that process's output
            started += stage
        yield started
    finally:
        for p in reversed([p for stage in stages for p in stage]):
            p.close()
