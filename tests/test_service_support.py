"""Helpers for the service tests (no tests here): start real `atp-service` processes on loopback.

Every process gets explicit tcp/127.0.0.1:<free port> endpoints with multicast scouting off, so tests
running in parallel never see each other. Only zenoh, numpy and the standard library are used here.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import zenoh

from atp_client.zconfig import free_loopback_port, loopback_config, loopback_endpoint
ROOT = Path(__file__).resolve().parents[1]
BUNDLED_MODEL = ROOT / "model_store" / "lwr4-grasp"
STARTUP_TIMEOUT_S = 60.0


free_port = free_loopback_port
endpoint = loopback_endpoint
zenoh_config = loopback_config


def newest_version_folder(model_dir: Path = BUNDLED_MODEL) -> Path:
    versions = sorted((int(p.name[1:]), p) for p in model_dir.iterdir() if p.is_dir() and p.name[1:].isdigit()
                      and p.name.startswith("v"))
    return versions[-1][1]


def copy_model_version(store: Path, version: int, src: Path | None = None, name: str = "lwr4-grasp") -> Path:
    """Copy the bundled model's newest version into store/name/v<version> (atomically, by rename),
    with the manifest's version rewritten: the fast way to make 'a new version'."""
    src = src or newest_version_folder()
    dst_root = store / name
    dst_root.mkdir(parents=True, exist_ok=True)
    tmp = dst_root / f".incoming-test-{version}"
    shutil.copytree(src, tmp, ignore=shutil.ignore_patterns("report", "*.png"))
    manifest = json.loads((tmp / "manifest.json").read_text())
    manifest["version"] = version
    (tmp / "manifest.json").write_text(json.dumps(manifest))
    os.rename(tmp, dst_root / f"v{version}")
    return dst_root / f"v{version}"


class ServiceProcess:
    def __init__(self, proc: subprocess.Popen, port: int, instance_id: str, log_path: Path):
        self.proc, self.port, self.instance_id, self.log_path = proc, port, instance_id, log_path

    @property
    def endpoint(self) -> str:
        return endpoint(self.port)

    def log(self) -> str:
        return self.log_path.read_text() if self.log_path.exists() else ""

    def stop(self, sig=signal.SIGTERM, timeout_s: float = 20.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        return self.proc.returncode


def start_service(tmp_path: Path, store: Path | None = None, instance_id: str = "svc", connect: list[str] = (),
                  extra: list[str] = (), listen: bool = True) -> ServiceProcess:
    """listen=False: no listening endpoint (client mode behind a router); readiness is then checked
    through the first `connect` endpoint."""
    port = free_port()
    log_path = tmp_path / f"service-{instance_id}.log"
    cmd = [sys.executable, "-m", "atp_service.cli", "up", "--no-multicast-scouting",
           "--instance-id", instance_id, "--model-store", str(store or ROOT / "model_store"), *extra]
    if listen:
        cmd += ["--listen", endpoint(port)]
    for c in connect:
        cmd += ["--connect", c]
    env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1")
    with open(log_path, "wb") as logf:
        proc = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, cwd=ROOT, env=env)
    svc = ServiceProcess(proc, port, instance_id, log_path)
    wait_ready(svc, via=None if listen else connect[0])
    return svc


def wait_ready(svc: ServiceProcess, prefix: str = "atp", via: str | None = None) -> dict:
    """Poll <prefix>/instance/<id>/health (through `via`, default the service's endpoint) until it answers."""
    end = time.monotonic() + STARTUP_TIMEOUT_S
    with zenoh.open(zenoh_config(connect=[via or svc.endpoint])) as s:
        while time.monotonic() < end:
            if svc.proc.poll() is not None:
                raise RuntimeError(f"atp-service exited with {svc.proc.returncode}:\n{svc.log()}")
            for r in s.get(f"{prefix}/instance/{svc.instance_id}/health", timeout=2.0):
                if r.ok is not None:
                    return json.loads(r.ok.payload.to_bytes())
            time.sleep(0.1)
    svc.stop(signal.SIGKILL)
    raise RuntimeError(f"atp-service did not answer health within {STARTUP_TIMEOUT_S} s:\n{svc.log()}")


@contextmanager
def running_service(tmp_path: Path, **kw):
    svc = start_service(tmp_path, **kw)
    try:
        yield svc
    finally:
        svc.stop()


def plan_load(client, stop: threading.Event, results: list, errors: list, threads: int = 4, goal=(0.0, -0.7, 0.2)):
    """Threads planning in a loop until `stop`, each with its own z; appends (instance, model version)
    to results, and the text of every failure (or a reply that answers another query) to errors."""
    def work(t):
        i = 0
        while not stop.is_set():
            z = [0.0, (t * 1000 + i) / 1e4, 0.0, 0.0, 0.0]
            try:
                p = client.plan(list(goal), c=1, z=z)
                if not np.allclose(p.z, z):
                    errors.append(f"mixed-up reply on thread {t}")
                results.append((p.instance, p.model_version))
            except Exception as e:  # noqa: BLE001 - collected and asserted by the test
                errors.append(f"{type(e).__name__}: {e}")
            i += 1
    ts = [threading.Thread(target=work, args=(t,)) for t in range(threads)]
    for th in ts:
        th.start()
    return ts
