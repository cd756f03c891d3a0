"""Swarm identities: a private CA and one certificate per process role (mutual TLS for Zenoh).

``swarm certs init DIR --robots N --swarm-id SID`` writes into DIR::

    ca.pem  ca.key                 the swarm's certificate authority (keep ca.key offline)
    robot-<i>.pem  robot-<i>.key   CN "robot-<i>", one per robot i in 0..N-1
    world.pem  world.key           CN "world"
    operator.pem  operator.key     CN "operator" (`swarm link`)
    router.pem  router.key         CN "router" (`swarm router`, optional infrastructure)
    acl.json5                      the access-control rules of swarm SID (protocol.acl)

Keys are EC P-256, PKCS#8 PEM, mode 0600. Re-running never overwrites an existing key: it stops with
an error unless ``--force`` is given (then every file is replaced). ``load_identity`` checks at
start-up everything a process needs and raises one ``CertError`` naming the file otherwise: missing,
unreadable or expired certificate, a certificate not signed by DIR's CA, a CN that is not the
expected identity, a key with group/other permissions or not matching its certificate, an ACL for
another swarm. Nothing falls back to plain TCP.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import stat
from dataclasses import dataclass
from pathlib import Path

from protocol.acl import AclError, acl_document, read_acl_document
from protocol.keys import check_swarm_id
from protocol.limits import MAX_ROBOTS

CA_NAME = "ca"
WORLD = "world"
OPERATOR = "operator"
ROUTER = "router"
ACL_FILE = "acl.json5"
DEFAULT_DAYS = 365


class CertError(ValueError):
    """A certificate directory that cannot be used: the message names the file and the fix."""


def robot_name(robot_id: int) -> str:
    return f"robot-{int(robot_id)}"


def identity_names(n_robots: int) -> list[str]:
    """Every identity a swarm of ``n_robots`` uses, in file order."""
    return [robot_name(i) for i in range(n_robots)] + [WORLD, OPERATOR, ROUTER]


@dataclass(frozen=True)
class Identity:
    """What one process needs for mutual TLS + access control (paths are absolute)."""

    name: str
    ca_path: Path
    cert_path: Path
    key_path: Path
    access_control: dict
    swarm_id: str
    n_robots: int

    def profile(self):
        """The zenoh secure profile of this identity."""
        # lazy import: loads zenoh only when needed
        from protocol.zenoh_config import SecureProfile

        return SecureProfile(self.ca_path, self.cert_path, self.key_path, self.access_control)


def cert_path(directory: Path, name: str) -> Path:
    return Path(directory) / f"{name}.pem"


def key_path(directory: Path, name: str) -> Path:
    return Path(directory) / f"{name}.key"


# ---- creation -------------------------------------------------------------------------------
def init_certs(
    directory: Path,
    n_robots: int,
    swarm_id: str,
    *,
    days: int = DEFAULT_DAYS,
    hosts: tuple[str, ...] = (),
    force: bool = False,
    now: dt.datetime | None = None,
) -> list[Path]:
    """Create the CA, every identity and the ACL in ``directory``; returns the files written.

    Refuses (CertError) if any key already exists, unless ``force``. ``hosts``: extra DNS names or
    IP addresses put in every certificate's subjectAltName (``localhost`` and ``127.0.0.1`` always
    are). ``now`` (tests): the certificates' start of validity.
    """

    check_swarm_id(swarm_id)
    if (
        isinstance(n_robots, bool)
        or not isinstance(n_robots, int)
        or not 1 <= n_robots <= MAX_ROBOTS
    ):
        raise CertError(f"--robots must be an int in [1, {MAX_ROBOTS}], got {n_robots!r}")
    if not 1 <= days <= 3650:
        raise CertError(f"--days must be in [1, 3650], got {days}")
    directory = Path(directory)
    names = [CA_NAME, *identity_names(n_robots)]
    existing = [key_path(directory, n) for n in names if key_path(directory, n).exists()]
    if existing and not force:
        raise CertError(
            f"{existing[0]} already exists ({len(existing)} key(s) in {directory}); refusing to "
            f"overwrite keys: choose another directory, or pass --force to replace every file"
        )
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    start = (now or dt.datetime.now(dt.UTC)) - dt.timedelta(minutes=5)
    end = start + dt.timedelta(days=days)
    ca_key = _new_key()
    ca_cert = _certificate(
        CA_NAME + f" {swarm_id}", ca_key.public_key(), ca_key, None, start, end, ca=True, hosts=()
    )
    written = _write_pair(directory, CA_NAME, ca_cert, ca_key)
    for name in names[1:]:
        key = _new_key()
        cert = _certificate(
            name, key.public_key(), ca_key, ca_cert, start, end, ca=False, hosts=hosts
        )
        written += _write_pair(directory, name, cert, key)
    acl = directory / ACL_FILE
    acl.write_text(acl_document(swarm_id, n_robots), encoding="utf-8")
    written.append(acl)
    return written


def _new_key():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _certificate(
    common_name: str, public_key, signing_key, issuer_cert, start, end, *, ca: bool, hosts
):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
    builder = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject if issuer_cert is None else issuer_cert.subject)
        .public_key(public_key)
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True)
    )
    if ca:
        builder = builder.add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
    else:
        names: list = [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
        for host in hosts:
            try:
                names.append(x509.IPAddress(ipaddress.ip_address(host)))
            except ValueError:
                names.append(x509.DNSName(host))
        builder = (
            builder.add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .add_extension(
                x509.KeyUsage(
                    digital_signature=True,
                    key_cert_sign=False,
                    crl_sign=False,
                    content_commitment=False,
                    key_encipherment=False,
                    data_encipherment=False,
                    key_agreement=True,
                    encipher_only=False,
                    decipher_only=False,
                ),
                critical=True,
            )
        )
    return builder.sign(signing_key, hashes.SHA256())


def _write_pair(directory: Path, name: str, cert, key) -> list[Path]:
    from cryptography.hazmat.primitives import serialization

    key_file = key_path(directory, name)
    key_bytes = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    if key_file.exists():
        key_file.unlink()  # only reached with force=True
    fd = os.open(key_file, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as handle:
        handle.write(key_bytes)
    cert_file = cert_path(directory, name)
    cert_file.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return [cert_file, key_file]


# ---- checks at start-up ---------------------------------------------------------------------
def load_identity(
    directory: Path,
    name: str,
    swarm_id: str | None = None,
    n_robots: int | None = None,
    now: dt.datetime | None = None,
) -> Identity:
    """Check ``directory``'s CA, ``name``'s certificate and key, and the ACL; CertError otherwise.

    ``swarm_id`` / ``n_robots``: what this run uses (None: take them from the ACL file).
    """

    directory = Path(directory)
    if not directory.is_dir():
        raise CertError(
            f"{directory}: certificate directory not found (make one with `swarm certs init`)"
        )
    now = now or dt.datetime.now(dt.UTC)
    acl_file = directory / ACL_FILE
    try:
        acl_swarm, acl_n, access_control = read_acl_document(acl_file)
    except AclError as error:
        raise CertError(str(error)) from None
    if swarm_id is not None and swarm_id != acl_swarm:
        raise CertError(
            f"{acl_file}: the ACL is for swarm {acl_swarm!r}, this run is swarm {swarm_id!r} "
            f"(pass --swarm-id {acl_swarm}, or regenerate: swarm certs acl {directory} "
            f"--swarm-id {swarm_id} --robots N --write)"
        )
    if n_robots is not None and n_robots != acl_n:
        raise CertError(
            f"{acl_file}: the ACL is for {acl_n} robots, this run has {n_robots} "
            f"(regenerate: swarm certs acl {directory} --robots {n_robots} --write, after "
            f"`swarm certs init` made their certificates)"
        )
    cert_file = cert_path(directory, name)
    cert = _read_cert(cert_file, now)
    ca = _read_cert(cert_path(directory, CA_NAME), now)
    _check_signed_by(cert, cert_file, ca, cert_path(directory, CA_NAME))
    common_name = _common_name(cert)
    if common_name != name:
        raise CertError(f"{cert_file}: certificate is for {common_name!r}, expected {name!r}")
    key_file = key_path(directory, name)
    _check_key(key_file, cert)
    return Identity(
        name=name,
        ca_path=cert_path(directory, CA_NAME).resolve(),
        cert_path=cert_file.resolve(),
        key_path=key_file.resolve(),
        access_control=access_control,
        swarm_id=acl_swarm,
        n_robots=acl_n,
    )


def read_swarm_of(directory: Path) -> tuple[str, int]:
    """(swarm id, number of robots) recorded in ``directory``'s ACL file; CertError if
    unreadable."""
    try:
        swarm_id, n_robots, _ = read_acl_document(Path(directory) / ACL_FILE)
    except AclError as error:
        raise CertError(str(error)) from None
    return swarm_id, n_robots


def _read_cert(path: Path, now: dt.datetime):
    from cryptography import x509

    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CertError(
            f"{path}: certificate not found (make it with `swarm certs init`)"
        ) from None
    except OSError as error:
        raise CertError(f"{path}: cannot read certificate ({error.strerror or error})") from None
    try:
        cert = x509.load_pem_x509_certificate(data)
    except ValueError:
        raise CertError(f"{path}: not a PEM X.509 certificate") from None
    if now < cert.not_valid_before_utc:
        raise CertError(
            f"{path}: certificate not valid before {cert.not_valid_before_utc:%Y-%m-%d %H:%M} UTC"
        )
    if now > cert.not_valid_after_utc:
        raise CertError(
            f"{path}: certificate expired on {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC "
            f"(make new ones with `swarm certs init --force`)"
        )
    return cert


def _check_signed_by(cert, cert_file: Path, ca, ca_file: Path) -> None:
    from cryptography.exceptions import InvalidSignature

    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise CertError(
            f"{cert_file}: certificate was not signed by the CA in {ca_file} "
            f"(a certificate of another swarm?)"
        ) from None


def _common_name(cert) -> str:
    from cryptography.x509.oid import NameOID

    values = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(values[0].value) if values else ""


def _check_key(path: Path, cert) -> None:
    from cryptography.hazmat.primitives import serialization

    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise CertError(f"{path}: private key not found") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise CertError(
            f"{path}: private key is readable by others (mode {stat.S_IMODE(mode):04o}); "
            f"run: chmod 600 {path}"
        )
    try:
        key = serialization.load_pem_private_key(path.read_bytes(), password=None)
    except OSError as error:
        raise CertError(f"{path}: cannot read private key ({error.strerror or error})") from None
    except (ValueError, TypeError):
        raise CertError(f"{path}: not an unencrypted PEM private key") from None
    public = serialization.PublicFormat.SubjectPublicKeyInfo
    if key.public_key().public_bytes(
        serialization.Encoding.PEM, public
    ) != cert.public_key().public_bytes(serialization.Encoding.PEM, public):
        raise CertError(
            f"{path}: private key does not belong to certificate {path.with_suffix('.pem')}"
        )


def describe(directory: Path) -> str:
    """One line per certificate: name, CN, validity (for `swarm certs init` output)."""
    lines = []
    for path in sorted(Path(directory).glob("*.pem")):
        try:
            cert = _read_cert(path, dt.datetime.now(dt.UTC))
            lines.append(
                f"{path.name:16s} CN={_common_name(cert):14s} valid until "
                f"{cert.not_valid_after_utc:%Y-%m-%d}"
            )
        except CertError as error:
            lines.append(f"{path.name:16s} {error}")
    return "\n".join(lines)


def acl_json(access_control: dict) -> str:
    return json.dumps(access_control)
