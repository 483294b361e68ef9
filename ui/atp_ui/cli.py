"""`atp-ui up`: serve the latent tuning page until SIGINT or SIGTERM.

    atp-ui up [--port 8080] [--host 127.0.0.1] [--prefix atp] [zenoh flags]

Zenoh flags as the other commands' (atp_client.zconfig): --mode, --listen, --connect,
--no-multicast-scouting, --config. With none it is a peer on this machine that finds the service by
multicast scouting, listening on loopback only. The page is served on loopback unless --host says
otherwise (0.0.0.0: every interface).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

from atp_client import Client
from atp_client.wire import DEFAULT_PREFIX
from atp_client.zconfig import add_zenoh_arguments, settings_from_args

from atp_ui.config import DEFAULT_HOST, DEFAULT_PORT, PLAN_TIMEOUT_S, UiConfig

READY_TEXT = "atp-ui ready"
DEFAULT_LISTEN = ("tcp/127.0.0.1:0",)


def up_argv(http_port: int, connect=(), listen=(), prefix: str = DEFAULT_PREFIX, exe: str = "atp-ui") -> list[str]:
    """The command line of `atp-ui up` on loopback with explicit zenoh endpoints, multicast scouting off
    (what tests and benchmarks start)."""
    argv = [exe, "up", "--port", str(http_port), "--no-multicast-scouting", "--prefix", prefix]
    for e in connect:
        argv += ["--connect", e]
    for e in listen:
        argv += ["--listen", e]
    return argv


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="atp-ui", description="The latent tuning page of the atp planning service.")
    sub = parser.add_subparsers(dest="command", required=True)
    up = sub.add_parser("up", help="serve the page")
    add_zenoh_arguments(up)
    up.add_argument("--prefix", default=DEFAULT_PREFIX, help="key expression prefix (default: atp)")
    up.add_argument("--host", default=DEFAULT_HOST, help=f"address the page is served on (default {DEFAULT_HOST})")
    up.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"HTTP port of the page (default {DEFAULT_PORT})")
    up.add_argument("--plan-timeout", type=float, default=PLAN_TIMEOUT_S, metavar="S",
                    help="how long one plan query may take before the page shows a timeout")
    up.add_argument("--log-level", default="WARNING", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not 0 < args.port < 65536:
        print(f"atp-ui: --port must be in 1..65535, got {args.port}", file=sys.stderr)
        return 2
    import viser   # after argument parsing: --help stays fast

    from atp_ui.page import TuningPage

    cfg = UiConfig(host=args.host, port=args.port, prefix=args.prefix, plan_timeout_s=args.plan_timeout)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with Client(settings=settings_from_args(args, DEFAULT_LISTEN), prefix=args.prefix,
                timeout_s=args.plan_timeout, attempts=1) as client:
        server = viser.ViserServer(host=args.host, port=args.port, label="atp latent tuning", verbose=False)
        page = TuningPage(server, client, cfg)
        try:
            shown = "localhost" if args.host in ("127.0.0.1", "::1") else args.host
            print(f"{READY_TEXT}: http://{shown}:{server.get_port()}/", flush=True)
            stop.wait()
        finally:
            page.close()
            server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
