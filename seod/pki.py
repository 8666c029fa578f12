"""A small PKI for the fleet (the `cryptography` package): one CA, one certificate per node.

    init_ca(DIR)                          → DIR/ca.pem (public), DIR/ca/ca.key (DIR/ca/ 0700, key 0600)
    issue(DIR, "ego1", role="vehicle")    → DIR/ego1/{ca.pem, ego1.pem, ego1.key} (DIR/ego1/ 0700)

Each node's files are in a directory of their own (what a unit hands to one service with
`LoadCredential=`), and the CA key is in none of them; it can be encrypted (`passphrase`). Every Zenoh
link is mutual TLS against this CA (seod.offload.session); the certificate's common name is the node's
id, which the access-control rules name (`cert_common_names`), and its role is bound into the
certificate as the SAN URI ``seod:<role>:<id>`` (`role_uri`): the loader refuses to start a node on
a certificate whose URI is not its role and id (`check_identity`), and `seo-pki issue` refuses a role
other than the roster's. Validity is bounded (`MAX_NODE_DAYS`, `MAX_CA_DAYS`, and never past the
CA). Revocation is by name in the roster (`revoked:`, seod.roster): a revoked id is in no access rule.
Keys are ECDSA P-256, written 0600 and never overwritten; an existing directory that others can enter
is refused, never chmod-ed. Every certificate carries the loopback SANs (`localhost`, 127.0.0.1, ::1)
— what clients dial on a single machine or bench — plus `--san` extras for a real deployment.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import stat
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from seod.names import check_name

Role = Literal["vehicle", "edge", "plant", "router"]
ROLES: tuple[Role, ...] = ("vehicle", "edge", "plant", "router")
CA_NAME = "ca"
LOOPBACK_SANS = ("localhost", "127.0.0.1", "::1")
MAX_NODE_DAYS = 397  # the CA/Browser Forum's bound for a TLS certificate: re-issue at least yearly
MAX_CA_DAYS = 3650
URI_SCHEME = "seod"


def role_uri(role: str, name: str) -> str:
    """The SAN URI that binds `role` to node `name` in its certificate."""
    return f"{URI_SCHEME}:{role}:{name}"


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
        """Node `name`'s files in PKI directory DIR (DIR/NAME/), or in DIR itself when it is one node's
        directory (DIR/NAME.pem: what `LoadCredential=` hands a service, or DIR/NAME/ named directly)."""
        d = Path(directory)
        d = d if (d / f"{name}.pem").is_file() else d / name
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


def _key_pem(key: ec.EllipticCurvePrivateKey, passphrase: bytes | None = None) -> bytes:
    encryption: serialization.KeySerializationEncryption = (
        serialization.BestAvailableEncryption(passphrase) if passphrase else serialization.NoEncryption()
    )
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, encryption)


def _private_dir(directory: Path) -> Path:
    """`directory`, created 0700; an existing one must already be ours and closed to others."""
    try:
        directory.mkdir(mode=0o700, parents=True)
        return directory
    except FileExistsError:
        pass
    info = directory.lstat()
    if not stat.S_ISDIR(info.st_mode) or info.st_uid != os.getuid() or info.st_mode & 0o077:
        raise PkiError(
            f"{directory}: mode {stat.S_IMODE(info.st_mode):04o}, owner uid {info.st_uid}; a PKI directory must be"
            f" ours with mode 0700 (not changing it: `chmod 700 {directory}` if that is what you want)"
        )
    return directory


def _check_days(days: int, limit: int, what: str) -> None:
    if not 1 <= days <= limit:
        raise PkiError(f"{what} validity of {days} days: expected 1 to {limit}")


def init_ca(
    directory: Path | str, *, common_name: str = "seod fleet CA", days: int = MAX_CA_DAYS,
    passphrase: bytes | None = None,
) -> tuple[Path, Path]:  # fmt: skip
    """Create DIR/ca.pem and DIR/ca/ca.key (refuses to replace an existing CA)."""
    d = Path(directory)
    cert_path, key_path = d / f"{CA_NAME}.pem", d / CA_NAME / f"{CA_NAME}.key"
    if cert_path.exists() or key_path.exists() or (d / f"{CA_NAME}.key").exists():
        raise PkiError(f"{d} already holds a CA ({cert_path.name}); not replacing it")
    _check_days(days, MAX_CA_DAYS, "CA")
    _private_dir(d)
    _private_dir(d / CA_NAME)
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
                digital_signature=False,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    _write_private(key_path, _key_pem(key, passphrase))
    _write_public(cert_path, cert.public_bytes(serialization.Encoding.PEM))
    return cert_path, key_path


def _load_ca(d: Path, passphrase: bytes | None = None) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    cert_path, key_path = d / f"{CA_NAME}.pem", d / CA_NAME / f"{CA_NAME}.key"
    if (d / f"{CA_NAME}.key").exists():
        raise PkiError(
            f"{d}: the old layout (the CA key beside the node keys); issue a new PKI in a fresh directory (a development PKI: delete {d}, seo-run re-creates it)"
        )
    try:
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        key = serialization.load_pem_private_key(key_path.read_bytes(), password=passphrase)
    except FileNotFoundError as exc:
        raise PkiError(f"{d}: no CA ({exc.filename} missing); run `seo-pki init {d}` first") from None
    except (ValueError, TypeError) as exc:  # TypeError: encrypted and no passphrase, or the reverse
        raise PkiError(f"{d}: the CA files do not load: {exc}") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise PkiError(f"{key_path}: not an EC private key")
    return cert, key


def _san(uri: str, entries: Iterable[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = [x509.UniformResourceIdentifier(uri)]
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
    passphrase: bytes | None = None,
) -> Identity:
    """Issue DIR/NAME/NAME.pem (CN = NAME, SAN URI seod:ROLE:NAME) and its key, signed by DIR's CA.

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
    _check_days(days, MAX_NODE_DAYS, "certificate")
    identity = Identity.of(d, name)
    if identity.certificate.exists() or identity.private_key.exists():
        raise PkiError(f"{identity.certificate} exists: not re-issuing {name!r}")
    ca_cert, ca_key = _load_ca(d, passphrase)
    key = ec.generate_private_key(ec.SECP256R1())
    start = not_before if not_before is not None else _now() - dt.timedelta(minutes=5)
    if start + dt.timedelta(days=days) > ca_cert.not_valid_after_utc:
        raise PkiError(
            f"{name}: {days} days would outlive the CA (valid until {ca_cert.not_valid_after_utc:%Y-%m-%d})"
        )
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
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=False,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        # Every node both dials and (edge, plant, router) listens: both usages.
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
            critical=False,
        )
        .add_extension(_san(role_uri(role, name), [*LOOPBACK_SANS, *sans]), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
        .sign(ca_key, hashes.SHA256())
    )
    _private_dir(identity.certificate.parent)
    _write_private(identity.private_key, _key_pem(key))
    _write_public(identity.certificate, cert.public_bytes(serialization.Encoding.PEM))
    if not identity.ca.exists():
        _write_public(identity.ca, ca_cert.public_bytes(serialization.Encoding.PEM))
    return identity


@dataclass(frozen=True)
class CertInfo:
    name: str
    role: str | None  # from the SAN URI seod:ROLE:NAME (None: the certificate binds no role)
    not_before: dt.datetime
    not_after: dt.datetime
    issuer: str
    uris: tuple[str, ...] = ()

    @property
    def expired(self) -> bool:
        return _now() > self.not_after


def inspect(path: Path | str) -> CertInfo:
    cert = x509.load_pem_x509_certificate(Path(path).read_bytes())

    def attr(name: x509.Name, oid: x509.ObjectIdentifier) -> str | None:
        values = name.get_attributes_for_oid(oid)
        return str(values[0].value) if values else None

    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        uris = tuple(san.get_values_for_type(x509.UniformResourceIdentifier))
    except x509.ExtensionNotFound:
        uris = ()
    name = attr(cert.subject, NameOID.COMMON_NAME) or ""
    roles = [r for r in ROLES if role_uri(r, name) in uris]
    return CertInfo(
        name=name,
        role=roles[0] if len(roles) == 1 else None,
        not_before=cert.not_valid_before_utc,
        not_after=cert.not_valid_after_utc,
        issuer=attr(cert.issuer, NameOID.COMMON_NAME) or "",
        uris=uris,
    )


def check_identity(identity: Identity, role: str | None = None) -> CertInfo:
    """A node's own certificate before it is used: signed by the CA beside it, valid now, its CN the
    node's name and its SAN URI exactly one role (`role`, when given). PkiError says what is wrong."""
    try:
        cert = x509.load_pem_x509_certificate(identity.certificate.read_bytes())
        ca = x509.load_pem_x509_certificate(identity.ca.read_bytes())
        cert.verify_directly_issued_by(ca)
    except (OSError, ValueError, TypeError) as exc:
        raise PkiError(f"{identity.certificate}: not a certificate of the CA {identity.ca}: {exc}") from None
    except InvalidSignature:
        raise PkiError(f"{identity.certificate}: not signed by the CA {identity.ca}") from None
    info = inspect(identity.certificate)
    if info.name != identity.name:
        raise PkiError(f"{identity.certificate}: common name {info.name!r}, expected {identity.name!r}")
    if info.role is None:
        raise PkiError(
            f"{identity.certificate}: binds no role (SAN URI {role_uri('ROLE', identity.name)}); re-issue it with seo-pki"
        )
    if role is not None and info.role != role:
        raise PkiError(f"{identity.certificate}: a {info.role} certificate, used as a {role}")
    if not info.not_before <= _now() <= info.not_after:
        raise PkiError(
            f"{identity.certificate}: valid {info.not_before:%Y-%m-%d} to {info.not_after:%Y-%m-%d}, not now"
        )
    return info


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
