"""Make a certificate authority and one key + certificate per identity for a secure deployment.

    raspectloc certs --out certs --identity turtle1 --identity base --identity viewer \\
        --host base-station.local --host 10.0.0.2

writes into ``certs/``::

    ca.pem, ca-key.pem                 the CA (keep ca-key.pem off the robot)
    <identity>.pem, <identity>-key.pem one per --identity

Each identity's certificate has the identity as its common name (CN): Zenoh's access control
matches it (``cert_common_names`` in deploy/secure.yaml), so the name says who a session is.
A robot's identity is named after the robot (``turtle1``; one per robot of a fleet): its
access entry confines it to its own key root (``robots: [turtle1]``, deploy/README.md).
The certificates are valid for the names ``localhost``, ``127.0.0.1`` and every ``--host``
(a router's listen address must be one of them when clients check names), for both TLS
server and client use (a router listens and connects with the same certificate). Keys are
ECDSA P-256 in PKCS#8 PEM, written with mode 0600. Existing files are never overwritten
without ``--force``. Needs the ``cryptography`` package (``pip install raspectloc[secure]``).
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from raspectloc_common.errors import ConfigError, RaSpectLocError
from services.supervisor.security import TlsIdentity

DEFAULT_HOSTS = ("localhost", "127.0.0.1")
"""Names every certificate is valid for (loopback deployments and tests)."""


@dataclass(frozen=True)
class CertSet:
    """The files ``generate`` wrote."""

    ca_certificate: Path
    ca_key: Path
    identities: dict[str, TlsIdentity]


def _crypto() -> tuple[Any, Any, Any, Any]:
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
    except ImportError as err:
        raise RaSpectLocError(
            "raspectloc certs needs the 'cryptography' package (pip install raspectloc[secure])"
        ) from err
    return x509, hashes, serialization, ec


def _check_name(value: str, what: str) -> str:
    if not value or not all(c.isalnum() or c in "-_." for c in value) or value[0] == ".":
        raise ConfigError(f"{what}: {value!r} must be letters, digits, '-', '_' or '.'")
    return value


def _san_entries(x509: Any, hosts: Sequence[str]) -> list[Any]:
    entries, seen = [], set()
    for host in (*DEFAULT_HOSTS, *hosts):
        if host in seen:
            continue
        seen.add(host)
        try:
            entries.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            entries.append(x509.DNSName(_check_name(host, "--host")))
    return entries


def _write(path: Path, data: bytes, private: bool) -> None:
    # Create the key file with 0600 from the start: never readable by others, even briefly.
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600 if private else 0o644)


def _build(x509: Any, hashes: Any, subject: str, issuer: Any, key: Any, signer: Any, days: int,
           ca: bool, hosts: Sequence[str]) -> Any:  # fmt: skip
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = dt.datetime.now(dt.UTC)
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)])
    builder = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(issuer or name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))  # tolerate small clock skew
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), False)
    )
    usage = dict.fromkeys(
        ("content_commitment", "key_encipherment", "data_encipherment", "key_agreement",
         "encipher_only", "decipher_only"), False,
    )  # fmt: skip
    if ca:
        builder = builder.add_extension(
            x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True, **usage), True
        )
    else:
        eku = [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
        builder = (
            builder.add_extension(
                x509.KeyUsage(digital_signature=True, key_cert_sign=False, crl_sign=False, **usage),
                True,
            )  # fmt: skip
            .add_extension(x509.ExtendedKeyUsage(eku), False)
            .add_extension(x509.SubjectAlternativeName(_san_entries(x509, hosts)), False)
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(signer.public_key()), False
            )
        )
    return builder.sign(signer, hashes.SHA256())


def generate(
    out: str | Path,
    identities: Sequence[str],
    *,
    ca_name: str = "raspectloc-ca",
    hosts: Sequence[str] = (),
    days: int = 365,
    force: bool = False,
) -> CertSet:
    """Write a new CA and a key + certificate per identity (CN = identity) into ``out``.

    Raises ConfigError for a bad or repeated identity, ``days`` < 1, or (without ``force``)
    when any file to be written exists already.
    """
    x509, hashes, serialization, ec = _crypto()
    if not identities:
        raise ConfigError("--identity: give at least one identity (e.g. robot)")
    names = [_check_name(i, "--identity") for i in identities]
    if len(set(names)) != len(names):
        raise ConfigError(f"--identity: repeated in {names}")
    if {"ca"} & set(names):
        raise ConfigError("--identity: 'ca' is the CA's own file name")
    if isinstance(days, bool) or not isinstance(days, int) or days < 1:
        raise ConfigError(f"--days: expected an integer >= 1, got {days!r}")
    if not isinstance(ca_name, str) or not ca_name.strip():
        raise ConfigError(f"--ca-name: expected a non-empty name, got {ca_name!r}")
    _san_entries(x509, hosts)  # check the names before writing anything
    out = Path(out)
    files = [out / "ca.pem", out / "ca-key.pem"]
    files += [out / f"{n}{suffix}.pem" for n in names for suffix in ("", "-key")]
    existing = [str(f) for f in files if f.exists()]
    if existing and not force:
        raise ConfigError(f"{existing[0]} exists (use --force to overwrite)")
    out.mkdir(parents=True, exist_ok=True)

    pem = serialization.Encoding.PEM
    key_format = (serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_cert = _build(x509, hashes, ca_name, None, ca_key, ca_key, days, True, ())
    _write(files[0], ca_cert.public_bytes(pem), private=False)
    _write(files[1], ca_key.private_bytes(pem, *key_format), private=True)
    made = {}
    for name in names:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = _build(x509, hashes, name, ca_cert.subject, key, ca_key, days, False, hosts)
        made[name] = TlsIdentity(name, out / f"{name}.pem", out / f"{name}-key.pem")
        _write(made[name].certificate, cert.public_bytes(pem), private=False)
        _write(made[name].key, key.private_bytes(pem, *key_format), private=True)
    return CertSet(files[0], files[1], made)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="folder to write into")
    parser.add_argument(
        "--identity", action="append", default=[], required=True,
        help="an identity to make a key + certificate for (CN = identity; repeat)",
    )  # fmt: skip
    parser.add_argument(
        "--host", action="append", default=[],
        help="extra DNS name or IP address the certificates are valid for (repeat)",
    )  # fmt: skip
    parser.add_argument("--ca-name", default="raspectloc-ca", help="the CA's common name")
    parser.add_argument("--days", type=int, default=365, help="validity [days] (default 365)")
    parser.add_argument("--force", action="store_true", help="overwrite existing files")


def run(args: argparse.Namespace) -> int:
    made = generate(
        args.out, args.identity, ca_name=args.ca_name, hosts=args.host, days=args.days,
        force=args.force,
    )  # fmt: skip
    print(f"CA: {made.ca_certificate} (key {made.ca_key}: keep it off the robot)")
    for ident in made.identities.values():
        print(f"{ident.name}: {ident.certificate}, key {ident.key}")
    return 0
