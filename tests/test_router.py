"""`atp-router`: the router as a real process (ready line, routing, clean end on SIGINT / SIGTERM,
refusals at start), the cell certificates it makes, and the `--cfg KEY:VALUE` overrides."""

from __future__ import annotations

import argparse
import json
import os
import signal
import stat
import subprocess
import time

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec

from atp_client.zconfig import ZenohSettings, parse_override
from atp_service import certs
from atp_service.router import READY_LINE, STOPPED_LINE
from atp_sim.launch import Process
from cell_support import DEPLOY, CellSecrets, _bin, cfg_args, free_port

pytestmark = pytest.mark.timeout(120)

STOP_WITHIN_S = 10.0


def _client_conf(endpoint: str) -> zenoh.Config:
    return ZenohSettings(mode="client", connect=(endpoint,), multicast_scouting=False).to_config()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_router_routes_and_stops_cleanly(sig):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = Process([_bin("atp-router"), "up", "--listen", ep, "--no-multicast-scouting"], READY_LINE, "atp-router")
    with router:
        ready = next(line for line in router.output if READY_LINE in line)
        assert f"listen=['{ep}']" in ready and "tls=off" in ready and "access_control=off" in ready
        # two clients that only know the router reach each other through it
        with zenoh.open(_client_conf(ep)) as a, zenoh.open(_client_conf(ep)) as b:
            q = a.declare_queryable("t/echo", lambda query: (query.reply(query.key_expr, b"pong"), query.drop()))
            time.sleep(0.3)
            replies = [r.ok.payload.to_bytes() for r in b.get("t/echo", timeout=5.0) if r.ok is not None]
            q.undeclare()
        assert replies == [b"pong"]
        t0 = time.monotonic()
        router.proc.send_signal(sig)
        rc = router.proc.wait(timeout=STOP_WITHIN_S)
        time.sleep(0.1)
    assert rc == 0 and time.monotonic() - t0 < STOP_WITHIN_S
    assert any(STOPPED_LINE in line for line in router.output)


def test_router_refuses_to_start_on_a_bad_config(tmp_path):
    missing = subprocess.run([_bin("atp-router"), "up", "--config", str(tmp_path / "nope.json5")],
                             capture_output=True, text=True, timeout=30)
    assert missing.returncode == 2 and "cannot start" in missing.stderr and "nope.json5" in missing.stderr
    # deploy/zenoh/router.json5 accepts TLS only: a TCP listener is refused, not opened unauthenticated
    cell = CellSecrets.make(tmp_path / "secrets")
    tcp = subprocess.run([_bin("atp-router"), "up", "--config", str(DEPLOY / "router.json5"),
                          *cfg_args(cell.router_overrides()), "--listen", f"tcp/127.0.0.1:{free_port()}"],
                         capture_output=True, text=True, timeout=30)
    assert tcp.returncode == 2 and "Unsupported protocol: tcp" in tcp.stderr
    bad_cfg = subprocess.run([_bin("atp-router"), "up", "--cfg", "transport/nonsense:1"], capture_output=True,
                             text=True, timeout=30)
    assert bad_cfg.returncode == 2 and "transport/nonsense" in bad_cfg.stderr


def test_every_deploy_config_parses():
    for name in ("router", "service", "arm", "planner", "operator"):
        conf = zenoh.Config.from_file(str(DEPLOY / f"{name}.json5"))
        assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
        mode = json.loads(conf.get_json("mode"))
        assert mode == ("router" if name == "router" else "client")
        tls = json.loads(conf.get_json("transport/link/tls"))
        assert tls["enable_mtls"] is True and tls["root_ca_certificate"]


# --- certificates -----------------------------------------------------------------------------
def test_certificates_chain_to_the_ca_and_name_their_hosts(tmp_path):
    ca = certs.make_ca(tmp_path)
    files = certs.issue(tmp_path, "router-a", hosts=("127.0.0.1", "router-a.cell.example"))
    ca_cert = x509.load_pem_x509_certificate(ca.certificate.read_bytes())
    cert = x509.load_pem_x509_certificate(files.certificate.read_bytes())
    cert.verify_directly_issued_by(ca_cert)
    assert cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)[0].value == "router-a"
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.DNSName) == ["router-a.cell.example"]
    assert [str(ip) for ip in san.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
    assert ca_cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    assert isinstance(cert.public_key(), ec.EllipticCurvePublicKey)
    for key in (ca.private_key, files.private_key):
        assert stat.S_IMODE(os.stat(key).st_mode) == 0o600


def test_certificates_are_never_overwritten_and_bad_input_is_refused(tmp_path):
    certs.make_ca(tmp_path)
    certs.issue(tmp_path, "planner-station")
    before = (tmp_path / "planner-station.key").read_bytes()
    with pytest.raises(certs.CertificateError, match="exists already"):
        certs.issue(tmp_path, "planner-station")
    assert (tmp_path / "planner-station.key").read_bytes() == before
    with pytest.raises(certs.CertificateError, match="exists already"):
        certs.make_ca(tmp_path)
    with pytest.raises(certs.CertificateError, match="DNS name or an IP address"):
        certs.issue(tmp_path, "x", hosts=("tls/1.2.3.4:7447",))
    with pytest.raises(certs.CertificateError, match="plain file name"):
        certs.issue(tmp_path, "../escape")
    with pytest.raises(certs.CertificateError, match="CA's own file name"):
        certs.issue(tmp_path, "router-a", file_name="ca")
    with pytest.raises(certs.CertificateError, match="cannot read the CA"):
        certs.issue(tmp_path / "no-ca-here", "x")
    with pytest.raises(certs.CertificateError, match="days must be"):
        certs.issue(tmp_path, "y", days=0)


def test_certs_cli(tmp_path):
    run = lambda *a: subprocess.run([_bin("atp-router"), "certs", *a], capture_output=True, text=True, timeout=30)  # noqa: E731
    made = run("ca", "--out", str(tmp_path))
    assert made.returncode == 0 and json.loads(made.stdout)["certificate"] == str(tmp_path / "ca.pem")
    issued = run("issue", "--ca", str(tmp_path), "--name", "alice", "--out", str(tmp_path / "alice"))
    assert issued.returncode == 0 and (tmp_path / "alice" / "alice.key").exists()
    router = run("issue", "--ca", str(tmp_path), "--name", "router-a", "--file-name", "router", "--host", "10.0.0.5")
    assert router.returncode == 0
    cert = x509.load_pem_x509_certificate((tmp_path / "router.pem").read_bytes())
    assert cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)[0].value == "router-a"
    again = run("issue", "--ca", str(tmp_path), "--name", "alice", "--out", str(tmp_path / "alice"))
    assert again.returncode == 2 and "exists already" in again.stderr


# --- --cfg KEY:VALUE --------------------------------------------------------------------------
def test_cfg_overrides_are_inserted_last_and_hide_their_values():
    s = ZenohSettings(mode="client", connect=("tcp/127.0.0.1:1",),
                      overrides=(parse_override('transport/auth/usrpwd/password:"s3cret"'), parse_override("mode:\"peer\"")))
    conf = s.to_config()
    assert json.loads(conf.get_json("transport/auth/usrpwd/password")) == "s3cret"
    assert json.loads(conf.get_json("mode")) == "peer"           # after --mode, as zenohd's --cfg
    assert "s3cret" not in repr(s) and "transport/auth/usrpwd/password" in repr(s)
    with pytest.raises(argparse.ArgumentTypeError, match="KEY:VALUE"):
        parse_override("no-colon-here")
    with pytest.raises(argparse.ArgumentTypeError, match="KEY:VALUE"):
        parse_override("mode:")
    with pytest.raises(ValueError, match="override of 'transport/nonsense' refused"):
        ZenohSettings(overrides=(("transport/nonsense", "1"),)).to_config()
    with pytest.raises(ValueError, match="key path, JSON5 value"):
        ZenohSettings(overrides=(("only-a-key",),))
