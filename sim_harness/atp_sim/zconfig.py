"""Zenoh session configuration from the command line, the same flags as the service: a config file
first, then the flags layered over it."""

from __future__ import annotations

import argparse
import json

import zenoh

MODES = ("peer", "client", "router")


def add_zenoh_args(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", choices=MODES, default=None, help="zenoh mode (default: peer, or the config file's)")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--no-multicast-scouting", action="store_true", help="do not discover peers by UDP multicast")
    g.add_argument("--config", default=None, metavar="FILE", help="a zenoh JSON5 config file, applied first")
    g.add_argument("--prefix", default="atp", help="key-expression prefix (default: atp)")


def zenoh_config(mode: str | None = None, listen=(), connect=(), multicast_scouting: bool = True,
                 config_file: str | None = None) -> zenoh.Config:
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    if mode is not None or config_file is None:
        conf.insert_json5("mode", json.dumps(mode or "peer"))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if not multicast_scouting:
        conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    return zenoh_config(args.mode, args.listen, args.connect, not args.no_multicast_scouting, args.config)
