"""Start `atp-sim up` (and `atp-service up`) as real subprocesses on loopback, for tests, benchmarks and
the demo: explicit `tcp/127.0.0.1:<free port>` endpoints, multicast scouting off, so parallel runs
never see each other. Each process is ended by its own pid."""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from atp_client.zconfig import free_loopback_port, loopback_config, loopback_endpoint
from atp_sim.cli import READY_LINE

STARTUP_TIMEOUT_S = 60.0
SHUTDOWN_TIMEOUT_S = 10.0


free_port = free_loopback_port
endpoint = loopback_endpoint


def client_config(*endpoints: str) -> zenoh.Config:
    """A peer that connects to the given endpoints only and listens on loopback only."""
    return loopback_config(connect=endpoints, listen=["tcp/127.0.0.1:0"])


class Process:
    """A child process that prints `ready_text` on stdout once it serves. Context manager."""

    def __init__(self, argv: list[str], ready_text: str, name: str, env: dict | None = None):
        self.argv, self.ready_text, self.name = argv, ready_text, name
        self.env = env
        self.proc: subprocess.Popen | None = None
        self.lines: "queue.Queue[str]" = queue.Queue()
        self.output: list[str] = []

    def start(self) -> "Process":
        env = dict(os.environ, PYTHONUNBUFFERED="1", **(self.env or {}))
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        threading.Thread(target=self._pump, daemon=True).start()
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.2)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            if self.ready_text in line:
                return self
        self.close()
        raise RuntimeError(f"{self.name} did not start:\n" + "".join(self.output[-40:]))

    def _pump(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            self.output.append(line)
            self.lines.put(line)

    def close(self) -> int | None:
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(SHUTDOWN_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(SHUTDOWN_TIMEOUT_S)
        return self.proc.returncode

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()


def _bin(name: str) -> str:
    exe = Path(sys.executable).with_name(name)
    return str(exe) if exe.exists() else name


def sim_process(port: int, robot: str | None = "lwr4", fast: bool = True, prefix: str = "atp",
                extra: list[str] | None = None) -> Process:
    """robot: a built-in name or URDF path; None leaves it to `extra` (e.g. --model-store DIR --model NAME)."""
    argv = [_bin("atp-sim"), "up", *(["--robot", robot] if robot else []), "--fast" if fast else "--realtime",
            "--listen", endpoint(port), "--no-multicast-scouting", "--prefix", prefix, *(extra or [])]
    return Process(argv, READY_LINE, f"atp-sim ({robot}, port {port})")


def service_process(port: int, model_store: str | Path, prefix: str = "atp", extra: list[str] | None = None) -> Process:
    argv = [_bin("atp-service"), "up", "--listen", endpoint(port), "--no-multicast-scouting",
            "--model-store", str(model_store), "--prefix", prefix, "--log-level", "WARNING", *(extra or [])]
    return Process(argv, "ready", f"atp-service (port {port})")
