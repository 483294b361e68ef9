"""Certificates for a secured cell (docs/deploy.md): a cell CA, and a certificate per machine or user
signed by it, as PEM files zenoh's TLS link reads (`transport/link/tls/...`).

The CA is the cell's root of trust: with mutual TLS on the router's listener, only holders of a
certificate it signed can open a link, and routers recognise each other by their certificates' common
names (the `routers` subject of deploy/zenoh/router.json5). Keys are ECDSA P-256, written 0600, never
overwritten. `openssl` does the same; docs/deploy.md gives both ways.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

DEFAULT_VALIDITY_DAYS = 365
CLOCK_SKEW_S = 300             # certificates are valid from this long before now (machines' clocks differ)
CA_NAME = "ca"                 # <dir>/ca.pem, <dir>/ca.key


class CertificateError(ValueError):
    """A certificate cannot be made: a file exists already, the CA is missing or unreadable, a bad host."""


@dataclass(frozen=True)
class CertFiles:
    """certificate: PEM certificate path; private_key: PEM PKCS#8 key path (0600)."""

    certificate: Path
    private_key: Path


def make_ca(out_dir: Path | str, common_name: str = "atp cell CA", days: int = DEFAULT_VALIDITY_DAYS) -> CertFiles:
    """A self-signed CA that may sign end certificates only (path length 0): out_dir/ca.pem, ca.key."""
    out = Path(out_dir)
    files = _files(out, CA_NAME)
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
    not_before, not_after = _validity(days)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(not_before).not_valid_after(not_after)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    _write(files, key, cert)
    return files


def issue(ca_dir: Path | str, name: str, out_dir: Path | str | None = None, hosts: tuple[str, ...] = (),
          days: int = DEFAULT_VALIDITY_DAYS, file_name: str | None = None) -> CertFiles:
    """A certificate with common name `name`, signed by the CA in ca_dir: out_dir/<file_name>.pem and
    <file_name>.key (file_name default: name; e.g. name "router-a", file_name "router", the file the
    deploy configs read).

    hosts: the DNS names and IP addresses the holder is reached at, when it listens (a router); a client
    connecting to `tls/<host>:7447` checks that the router's certificate names <host>. Good for both
    ends of a link (server and client authentication)."""
    file_name = name if file_name is None else file_name
    if not name.strip():
        raise CertificateError("a certificate needs a common name")
    if not file_name or "/" in file_name or file_name.startswith("."):
        raise CertificateError(f"certificate file name must be a plain file name, got {file_name!r}")
    if file_name == CA_NAME:
        raise CertificateError(f"'{CA_NAME}' is the CA's own file name; pick another name")
    ca_files = Path(ca_dir) / f"{CA_NAME}.pem", Path(ca_dir) / f"{CA_NAME}.key"
    try:
        ca_cert = x509.load_pem_x509_certificate(ca_files[0].read_bytes())
        ca_key = serialization.load_pem_private_key(ca_files[1].read_bytes(), password=None)
    except (OSError, ValueError) as e:
        raise CertificateError(f"cannot read the CA in {ca_dir} ({CA_NAME}.pem, {CA_NAME}.key): {e}") from None
    files = _files(Path(out_dir) if out_dir is not None else Path(ca_dir), file_name)
    key = ec.generate_private_key(ec.SECP256R1())
    not_before, not_after = _validity(days)
    builder = (x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
               .issuer_name(ca_cert.subject).public_key(key.public_key()).serial_number(x509.random_serial_number())
               .not_valid_before(not_before).not_valid_after(not_after)
               .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=True, key_encipherment=False, key_cert_sign=False,
                                            crl_sign=False, content_commitment=False, data_encipherment=False,
                                            key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
               .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                              critical=False)
               .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_cert.public_key()), critical=False))
    if hosts:
        builder = builder.add_extension(x509.SubjectAlternativeName([_general_name(h) for h in hosts]), critical=False)
    _write(files, key, builder.sign(ca_key, hashes.SHA256()))
    return files


def _general_name(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        pass
    if not host or any(c.isspace() or c in "/:@" for c in host):
        raise CertificateError(f"host must be a DNS name or an IP address, got {host!r}")
    return x509.DNSName(host)


def _validity(days: int) -> tuple[datetime.datetime, datetime.datetime]:
    if days < 1:
        raise CertificateError(f"days must be >= 1, got {days}")
    now = datetime.datetime.now(datetime.timezone.utc)
    return now - datetime.timedelta(seconds=CLOCK_SKEW_S), now + datetime.timedelta(days=days)


def _files(out: Path, name: str) -> CertFiles:
    files = CertFiles(out / f"{name}.pem", out / f"{name}.key")
    for p in (files.certificate, files.private_key):
        if p.exists():
            raise CertificateError(f"{p} exists already; certificates and keys are never overwritten")
    return files


def _write(files: CertFiles, key: ec.EllipticCurvePrivateKey, cert: x509.Certificate) -> None:
    files.private_key.parent.mkdir(parents=True, exist_ok=True)
    pem_key = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                serialization.NoEncryption())
    fd = os.open(files.private_key, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(pem_key)
    files.certificate.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
