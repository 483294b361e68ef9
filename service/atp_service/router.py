"""`atp-router`: zenoh's own router, run from Python (a zenoh-python session in router mode), and the
certificates of a secured cell.

    atp-router up [--config deploy/zenoh/router.json5] [--listen tls/0.0.0.0:7447] [--connect ...] [--cfg KEY:VALUE]
    atp-router certs ca --out DIR
    atp-router certs issue --ca DIR --name router-a --file-name router [--host router-a.cell.example] [--out DIR]

`up` reads the same JSON5 config zenohd reads (`zenohd -c FILE`), so deploy/zenoh/router.json5 serves
both; it prints one line starting with READY_LINE when the router listens, and ends cleanly on SIGINT
or SIGTERM. The router itself is zenoh's: TLS, user-password authentication, access control and
router-to-router links are its features, configured, not reimplemented (docs/deploy.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
import threading
from pathlib import Path

import zenoh

from atp_client.zconfig import ZenohSettings, parse_override

from atp_service import certs

READY_LINE = "atp-router ready"
STOPPED_LINE = "atp-router stopped"


def _get(conf: zenoh.Config, path: str):
    try:
        return json.loads(conf.get_json(path))
    except (zenoh.ZError, ValueError):
        return None


def describe(conf: zenoh.Config) -> str:
    """What the router will enforce, from its config (no secret printed): endpoints, TLS, auth, ACL."""
    listen = _get(conf, "listen/endpoints")
    connect = _get(conf, "connect/endpoints") or []
    tls = _get(conf, "transport/link/tls") or {}
    usrpwd = _get(conf, "transport/auth/usrpwd") or {}
    acl = _get(conf, "access_control") or {}
    uses_tls = any(str(e).startswith("tls/") for e in [*(listen or []), *connect])
    parts = [f"listen={listen if listen is not None else 'zenoh default'}", f"connect={connect}",
             "tls=" + (("mtls" if tls.get("enable_mtls") else "server-only") if uses_tls else "off"),
             "usrpwd=" + ("on" if usrpwd.get("dictionary_file") else "off"),
             "access_control=" + (f"on(default {acl.get('default_permission', 'deny')}, "
                                  f"{len(acl.get('policies') or [])} policies)" if acl.get("enabled") else "off")]
    return " ".join(parts)


def serve(settings: ZenohSettings, stop: threading.Event) -> None:
    """Run a router with these settings (mode forced to router) until `stop` is set."""
    conf = dataclasses.replace(settings, mode="router").to_config()
    summary = describe(conf)
    with zenoh.open(conf) as session:
        print(f"{READY_LINE} zid={session.zid()} {summary}", flush=True)
        stop.wait()
    print(STOPPED_LINE, flush=True)


def _up(args) -> int:
    settings = ZenohSettings(mode="router", listen=tuple(args.listen), connect=tuple(args.connect),
                             multicast_scouting=False if args.no_multicast_scouting else None,
                             config_file=args.config_file, overrides=tuple(args.cfg))
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        serve(settings, stop)
    except (ValueError, zenoh.ZError) as e:
        print(f"atp-router: cannot start: {e}", file=sys.stderr)
        return 2
    return 0


def _certs_ca(args) -> int:
    files = certs.make_ca(args.out, common_name=args.common_name, days=args.days)
    print(json.dumps({"certificate": str(files.certificate), "private_key": str(files.private_key)}))
    return 0


def _certs_issue(args) -> int:
    files = certs.issue(args.ca, args.name, args.out, hosts=tuple(args.host), days=args.days, file_name=args.file_name)
    print(json.dumps({"certificate": str(files.certificate), "private_key": str(files.private_key)}))
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="atp-router", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)

    up = sub.add_parser("up", help="run a zenoh router until SIGINT or SIGTERM")
    up.add_argument("--config", "-c", dest="config_file", metavar="FILE",
                    help="a zenoh JSON5 config (the one zenohd -c reads), e.g. deploy/zenoh/router.json5")
    up.add_argument("--listen", "-l", action="append", default=[], metavar="ENDPOINT",
                    help="endpoint to listen on, e.g. tls/0.0.0.0:7447 (repeatable; replaces the config's)")
    up.add_argument("--connect", "-e", action="append", default=[], metavar="ENDPOINT",
                    help="another router to link to, e.g. tls/site-a.example:7447 (repeatable; replaces the config's)")
    up.add_argument("--no-multicast-scouting", action="store_true", help="disable multicast scouting")
    up.add_argument("--cfg", action="append", default=[], type=parse_override, metavar="KEY:VALUE",
                    help="insert a JSON5 value at a config key, as zenohd's --cfg (repeatable)")
    up.set_defaults(func=_up)

    cs = sub.add_parser("certs", help="make a cell CA and certificates signed by it (PEM)")
    csub = cs.add_subparsers(dest="certs_command", required=True)
    ca = csub.add_parser("ca", help="a new CA: OUT/ca.pem and OUT/ca.key")
    ca.add_argument("--out", type=Path, required=True)
    ca.add_argument("--common-name", default="atp cell CA")
    ca.add_argument("--days", type=int, default=certs.DEFAULT_VALIDITY_DAYS)
    ca.set_defaults(func=_certs_ca)
    iss = csub.add_parser("issue", help="a certificate signed by the CA: OUT/NAME.pem and OUT/NAME.key")
    iss.add_argument("--ca", type=Path, required=True, help="the folder holding ca.pem and ca.key")
    iss.add_argument("--name", required=True, help="the common name (a router's name is what the ACL's routers subject lists)")
    iss.add_argument("--host", action="append", default=[],
                     help="a DNS name or IP address the holder listens at (routers; repeatable)")
    iss.add_argument("--out", type=Path, help="output folder (default: the CA's)")
    iss.add_argument("--file-name", help="write FILE_NAME.pem / FILE_NAME.key (default: NAME), e.g. router, station")
    iss.add_argument("--days", type=int, default=certs.DEFAULT_VALIDITY_DAYS)
    iss.set_defaults(func=_certs_issue)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except certs.CertificateError as e:
        print(f"atp-router: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
