"""`atp-service up`: run the planning service until SIGINT or SIGTERM."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from pathlib import Path

from atp.errors import AtpError
from atp_client.wire import DEFAULT_PREFIX
from atp_client.zconfig import add_zenoh_arguments, settings_from_args

from atp_service.server import PlanningService, ServiceConfig

# With no flags the service is a peer on this machine: it listens on loopback only, and multicast
# scouting lets local peers find it. Pass --listen to be reachable from elsewhere.
DEFAULT_LISTEN = ("tcp/127.0.0.1:0",)
DEFAULT_STORE = Path(__file__).resolve().parents[2] / "model_store"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="atp-service", description="The atp planning service on Zenoh.")
    sub = parser.add_subparsers(dest="command", required=True)
    up = sub.add_parser("up", help="serve plan, encode, models and health queries")
    add_zenoh_arguments(up)
    up.add_argument("--model-store", type=Path, default=DEFAULT_STORE, help=f"model store folder (default {DEFAULT_STORE})")
    up.add_argument("--prefix", default=DEFAULT_PREFIX, help="key expression prefix (default: atp)")
    up.add_argument("--instance-id", help="this instance's id in <prefix>/alive/<id> (default: random)")
    up.add_argument("--default-model", help="model used when a request names none (default: lwr4-grasp)")
    up.add_argument("--reload-interval", type=float, default=1.0, metavar="S", help="model store rescan period (s)")
    up.add_argument("--batch-window-ms", type=float, default=0.0,
                    help="wait this long for more requests before planning a batch (default 0: take what is queued)")
    up.add_argument("--max-batch", type=int, default=64, help="plans per decode/projection call")
    up.add_argument("--drain-timeout", type=float, default=5.0, metavar="S",
                    help="on shutdown, keep answering queued plans for at most this long")
    up.add_argument("--torch-threads", type=int, default=1)
    up.add_argument("--gil-switch-ms", type=float, default=5.0,
                    help="Python's GIL switch interval (ms); shorter takes in queries sooner under load")
    up.add_argument("--scene", action="append", default=[], metavar="[MODEL=]FILE.json",
                    help="obstacles every plan (of MODEL, or of every model) is checked against; repeatable")
    up.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return parser


def _scene_arg(text: str) -> tuple[str | None, Path]:
    model, sep, path = text.partition("=")
    return (model, Path(path)) if sep and not Path(text).is_file() else (None, Path(text))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not args.model_store.is_dir():
        print(f"atp-service: model store {args.model_store} is not a folder", file=sys.stderr)
        return 2
    config = ServiceConfig(store=args.model_store, prefix=args.prefix, instance_id=args.instance_id,
                           default_model=args.default_model, reload_interval_s=args.reload_interval,
                           max_batch=args.max_batch, batch_window_s=args.batch_window_ms / 1000.0,
                           drain_timeout_s=args.drain_timeout, torch_threads=args.torch_threads,
                           gil_switch_interval_s=args.gil_switch_ms / 1000.0,
                           scene_files=tuple(_scene_arg(a) for a in args.scene))
    stop = threading.Event()

    def on_signal(signum, _frame):
        logging.getLogger("atp_service").info("signal %s received", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        service = PlanningService(settings_from_args(args, DEFAULT_LISTEN), config)
    except AtpError as e:
        print(f"atp-service: {e.message}", file=sys.stderr)
        return 2
    with service:
        print(f"atp-service {service.instance_id} ready", flush=True)
        while not stop.wait(0.5):
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
