"""A small PKI for the fleet (the `cryptography` package): one CA, one certificate per node.

    init_ca(DIR)                          → DIR/ca.pem, DIR/ca.key
    issue(DIR, "ego1", role="vehicle")    → DIR/ego1.pem, DIR/ego1.key

Every Zenoh link is mutual TLS against this CA (seod.offload.session); the certificate's common name
is the node's id (vehicle id, edge id, plant id), which the access-control rules name
(`cert_common_names`). The role is kept in the certificate too (OU), for people reading it. Keys are
ECDSA P-256, written 0600 inside a 0700 directory and never overwritten. Every certificate carries
the loopback SANs (`localhost`, 127.0.0.1, ::1) — what clients dial on a single machine or bench —
plus `--san` extras for a real deployment.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from seod.names import check_name

Role = Literal["vehicle", "edge", "plant", "router"]
ROLES: tuple[Role, ...] = ("vehicle", "edge", "plant", "router")
CA_NAME = "ca"
LOOPBACK_SANS = ("localhost", "127.0.0.1", "::1")


class PkiError(RuntimeError):
    """A PKI operation that cannot be done (missing CA, existing file, bad name …)."""


@dataclass(frozen=True)
class Identity:
    """The files a node presents on its TLS links."""

    ca: Path
    certificate: Path
    private_key: Path
    name: str

    @classmethod
    def of(cls, directory: Path | str, name: str) -> Identity:
        d = Path(directory)
        return cls(d / f"{CA_NAME}.pem", d / f"{name}.pem", d / f"{name}.key", name)

    def missing(self) -> list[Path]:
        return [p for p in (self.ca, self.certificate, self.private_key) if not p.is_file()]


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _write_private(path: Path, data: bytes) -> None:
    """Create `path` 0600 (never replacing an existing file)."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise PkiError(f"{path} exists: not overwriting a private key") from None
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _write_public(path: Path, data: bytes) -> None:
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:
        raise PkiError(f"{path} exists: not overwriting it") from None
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def _prepare_dir(directory: Path) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)


def init_ca(
    directory: Path | str, *, common_name: str = "seod fleet CA", days: int = 3650
) -> tuple[Path, Path]:
    """Create DIR/ca.pem and DIR/ca.key (refuses to replace an existing CA)."""
    d = Path(directory)
    cert_path, key_path = d / f"{CA_NAME}.pem", d / f"{CA_NAME}.key"
    if cert_path.exists() or key_path.exists():
        raise PkiError(f"{d} already holds a CA ({cert_path.name}); not replacing it")
    if days < 1:
        raise PkiError("days must be >= 1")
    _prepare_dir(d)
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
    now = _now()
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=False, content_commitment=False, key_encipherment=False,
                data_encipherment=False, key_agreement=False, key_cert_sign=True, crl_sign=True,
                encipher_only=False, decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    _write_private(key_path, _key_pem(key))
    _write_public(cert_path, cert.public_bytes(serialization.Encoding.PEM))
    return cert_path, key_path


def _load_ca(d: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    cert_path, key_path = d / f"{CA_NAME}.pem", d / f"{CA_NAME}.key"
    try:
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
    except FileNotFoundError as exc:
        raise PkiError(f"{d}: no CA ({exc.filename} missing); run `seo-pki init {d}` first") from None
    except ValueError as exc:
        raise PkiError(f"{d}: the CA files do not load: {exc}") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise PkiError(f"{key_path}: not an EC private key")
    return cert, key


def _san(entries: Iterable[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for entry in dict.fromkeys(entries):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(entry)))
        except ValueError:
            names.append(x509.DNSName(entry))
    return x509.SubjectAlternativeName(names)


def issue(
    directory: Path | str,
    name: str,
    *,
    role: Role,
    days: int = 365,
    sans: Sequence[str] = (),
    not_before: dt.datetime | None = None,
) -> Identity:
    """Issue DIR/NAME.pem (CN = NAME) and DIR/NAME.key signed by DIR's CA.

    `not_before` moves the validity window (tests: an expired certificate); default: now.
    """
    d = Path(directory)
    try:
        check_name(name, "certificate name")
    except ValueError as exc:
        raise PkiError(str(exc)) from None
    if name == CA_NAME:
        raise PkiError(f"{name!r} is the CA's file name; pick another")
    if role not in ROLES:
        raise PkiError(f"role {role!r}: expected one of {', '.join(ROLES)}")
    if days < 1:
        raise PkiError("days must be >= 1")
    identity = Identity.of(d, name)
    if identity.certificate.exists() or identity.private_key.exists():
        raise PkiError(f"{identity.certificate} exists: not re-issuing {name!r}")
    ca_cert, ca_key = _load_ca(d)
    key = ec.generate_private_key(ec.SECP256R1())
    start = not_before if not_before is not None else _now() - dt.timedelta(minutes=5)
    subject = x509.Name(
        [
            x509.NameAttribute(NameOID.COMMON_NAME, name),
            x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, role),
        ]
    )
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(start + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True, content_commitment=False, key_encipherment=False,
                data_encipherment=False, key_agreement=False, key_cert_sign=False, crl_sign=False,
                encipher_only=False, decipher_only=False,
            ),
            critical=True,
        )
        # Every node both dials and (edge, plant, router) listens: both usages.
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
            critical=False,
        )
        .add_extension(_san([*LOOPBACK_SANS, *sans]), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
        .sign(ca_key, hashes.SHA256())
    )
    _write_private(identity.private_key, _key_pem(key))
    _write_public(identity.certificate, cert.public_bytes(serialization.Encoding.PEM))
    return identity


@dataclass(frozen=True)
class CertInfo:
    name: str
    role: str | None
    not_before: dt.datetime
    not_after: dt.datetime
    issuer: str

    @property
    def expired(self) -> bool:
        return _now() > self.not_after


def inspect(path: Path | str) -> CertInfo:
    cert = x509.load_pem_x509_certificate(Path(path).read_bytes())

    def attr(name: x509.Name, oid: x509.ObjectIdentifier) -> str | None:
        values = name.get_attributes_for_oid(oid)
        return str(values[0].value) if values else None

    return CertInfo(
        name=attr(cert.subject, NameOID.COMMON_NAME) or "",
        role=attr(cert.subject, NameOID.ORGANIZATIONAL_UNIT_NAME),
        not_before=cert.not_valid_before_utc,
        not_after=cert.not_valid_after_utc,
        issuer=attr(cert.issuer, NameOID.COMMON_NAME) or "",
    )


def ensure(directory: Path | str, nodes: Mapping[str, Role]) -> list[str]:
    """A development PKI: the CA if missing, and a certificate for each node that has none.

    Returns the names issued now (empty when everything was there). For `make run` / `seo-run`.
    """
    d = Path(directory)
    if not (d / f"{CA_NAME}.pem").exists():
        init_ca(d)
    issued = []
    for name, role in nodes.items():
        if not Identity.of(d, name).certificate.exists():
            issue(d, name, role=role)
            issued.append(name)
    return issued
