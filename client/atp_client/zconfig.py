"""Zenoh session settings, named as zenoh's own tools name them, layered as zenoh's examples do:
a JSON5 config file first, then the command-line overrides (mode, listen, connect, scouting), then
`--cfg KEY:VALUE` insertions as zenohd's own `--cfg` (e.g. a secured cell's certificate paths and
password, docs/deploy.md)."""

from __future__ import annotations

import argparse
import json
import socket
from dataclasses import dataclass

import zenoh

MODES = ("peer", "client", "router")


@dataclass(frozen=True)
class ZenohSettings:
    """mode: peer | client | router (None: the config file's or zenoh's default, peer);
    listen / connect: endpoints such as 'tcp/127.0.0.1:7447'; multicast_scouting False turns
    `scouting/multicast/enabled` off; config_file: a zenoh JSON5 config read first; overrides:
    (key path, JSON5 value) pairs inserted last, e.g. ("transport/auth/usrpwd/password", '"s3cret"')."""

    mode: str | None = None
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool | None = None
    config_file: str | None = None
    overrides: tuple[tuple[str, str], ...] = ()

    def __post_init__(self):
        if self.mode is not None and self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        for item in self.overrides:
            if not (isinstance(item, tuple) and len(item) == 2 and all(isinstance(v, str) for v in item) and item[0]):
                raise ValueError(f"overrides must be (key path, JSON5 value) string pairs, got {item!r}")

    def to_config(self) -> zenoh.Config:
        try:
            conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        except zenoh.ZError as e:
            raise ValueError(f"zenoh config file {self.config_file}: {e}") from None
        if self.mode is not None:
            conf.insert_json5("mode", json.dumps(self.mode))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.multicast_scouting is not None:
            conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        for path, value in self.overrides:
            try:
                conf.insert_json5(path, value)
            except zenoh.ZError as e:   # the value is not echoed: it may be a password
                raise ValueError(f"zenoh config override of {path!r} refused: {e}") from None
        return conf

    def __repr__(self) -> str:
        # An override may carry a password and this repr lands in error messages: name its key only.
        fields = [f"{k}={getattr(self, k)!r}" for k in ("mode", "listen", "connect", "multicast_scouting", "config_file")]
        if self.overrides:
            fields.append(f"overrides on {[path for path, _ in self.overrides]}")
        return f"ZenohSettings({', '.join(fields)})"


def free_loopback_port() -> int:
    """A TCP port free on 127.0.0.1 now (for tests, benchmarks and launchers on one machine)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loopback_endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def loopback_config(connect=(), listen=()) -> zenoh.Config:
    """A peer that reaches only the given endpoints: multicast scouting off, connect and listen set
    explicitly (an empty listen list listens nowhere, where zenoh's default listens on every
    interface)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return conf


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", "-m", choices=MODES, help="zenoh session mode (default: peer)")
    g.add_argument("--listen", "-l", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--connect", "-e", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--no-multicast-scouting", action="store_true", help="disable multicast scouting")
    g.add_argument("--config", dest="config_file", metavar="FILE", help="a zenoh JSON5 config file")
    g.add_argument("--cfg", dest="cfg", action="append", default=[], type=parse_override, metavar="KEY:VALUE",
                   help="insert a JSON5 value at a config key after everything else, as zenohd's --cfg, e.g. "
                        "--cfg 'transport/auth/usrpwd/password:\"s3cret\"' (repeatable)")


def parse_override(text: str) -> tuple[str, str]:
    """'KEY:VALUE' (zenohd's --cfg form) -> (key path, JSON5 value); the key is split at the first ':'."""
    path, sep, value = text.partition(":")
    path = path.strip().strip("/")
    if not sep or not path or not value.strip():
        raise argparse.ArgumentTypeError(f"expected KEY:VALUE (a zenoh config key path and a JSON5 value), got {text!r}")
    return path, value


def settings_from_args(args: argparse.Namespace, default_listen: tuple[str, ...] = ()) -> ZenohSettings:
    listen = tuple(args.listen) or (default_listen if not args.config_file and args.mode in (None, "peer") else ())
    return ZenohSettings(mode=args.mode, listen=listen, connect=tuple(args.connect),
                         multicast_scouting=False if args.no_multicast_scouting else None,
                         config_file=args.config_file, overrides=tuple(getattr(args, "cfg", ())))
