"""raspectloc certs: a CA and per-identity certificates Zenoh's mutual TLS and ACL can use."""

from __future__ import annotations

import argparse
import ipaddress
import stat
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from raspectloc_common.errors import ConfigError
from services.tools import certs_cli
from services.tools.certs_cli import generate


def _cert(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def _cn(name: x509.Name) -> str:
    return name.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value


def test_identities_are_signed_by_the_ca_with_their_name_as_cn(tmp_path: Path) -> None:
    made = generate(
        tmp_path / "c", ["robot", "base"], ca_name="my-ca", hosts=["base.local", "10.0.0.2"]
    )
    ca = _cert(made.ca_certificate)
    assert _cn(ca.subject) == "my-ca"
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for name in ("robot", "base"):
        ident = made.identities[name]
        cert = _cert(ident.certificate)
        assert _cn(cert.subject) == name and cert.issuer == ca.subject
        cert.verify_directly_issued_by(ca)  # raises if the signature does not check
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert san.get_values_for_type(x509.DNSName) == ["localhost", "base.local"]
        assert san.get_values_for_type(x509.IPAddress) == [
            ipaddress.ip_address("127.0.0.1"), ipaddress.ip_address("10.0.0.2"),
        ]  # fmt: skip
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH} <= set(eku)
        key = serialization.load_pem_private_key(ident.key.read_bytes(), password=None)
        assert isinstance(key, ec.EllipticCurvePrivateKey)
        assert key.public_key().public_numbers() == cert.public_key().public_numbers()


def test_keys_are_private_and_certificates_readable(tmp_path: Path) -> None:
    made = generate(tmp_path, ["robot"])
    for key in (made.ca_key, made.identities["robot"].key):
        assert stat.S_IMODE(key.stat().st_mode) == 0o600
    assert stat.S_IMODE(made.identities["robot"].certificate.stat().st_mode) == 0o644
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "ca-key.pem", "ca.pem", "robot-key.pem", "robot.pem",
    ]  # fmt: skip


def test_refuses_to_overwrite_without_force(tmp_path: Path) -> None:
    first = generate(tmp_path, ["robot"])
    before = first.identities["robot"].certificate.read_bytes()
    with pytest.raises(ConfigError, match=r"ca\.pem exists \(use --force"):
        generate(tmp_path, ["robot"])
    assert first.identities["robot"].certificate.read_bytes() == before
    again = generate(tmp_path, ["robot"], force=True)
    assert again.identities["robot"].certificate.read_bytes() != before


@pytest.mark.parametrize(
    ("identities", "kwargs", "message"),
    [
        ([], {}, r"--identity: give at least one"),
        (["robot", "robot"], {}, r"--identity: repeated"),
        (["ro bot"], {}, r"--identity: 'ro bot' must be"),
        (["../x"], {}, r"--identity: '\.\./x' must be"),
        (["ca"], {}, r"'ca' is the CA's own file name"),
        (["robot"], {"days": 0}, r"--days: expected an integer >= 1"),
        (["robot"], {"hosts": ["bad host"]}, r"--host: 'bad host' must be"),
        (["robot"], {"ca_name": " "}, r"--ca-name: expected a non-empty name"),
    ],
)
def test_bad_arguments_are_config_errors(tmp_path, identities, kwargs, message) -> None:
    with pytest.raises(ConfigError, match=message):
        generate(tmp_path / "out", identities, **kwargs)
    assert not (tmp_path / "out").exists()  # nothing half-written


def test_command_line(tmp_path: Path, capsys) -> None:
    parser = argparse.ArgumentParser()
    certs_cli.add_arguments(parser)
    args = parser.parse_args(["--out", str(tmp_path), "--identity", "robot", "--identity", "viewer",
                              "--host", "base.local", "--days", "30"])  # fmt: skip
    assert certs_cli.run(args) == 0
    out = capsys.readouterr().out
    assert "robot:" in out and "viewer:" in out and "keep it off the robot" in out
    cert = _cert(tmp_path / "viewer.pem")
    assert (cert.not_valid_after_utc - cert.not_valid_before_utc).days in (29, 30)
