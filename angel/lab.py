"""The lab: who is who on a secured farm, the roster, and the certificates ``angel certs`` makes.

Every process has an *identity*, one name used both as its certificate's common name (CN) and
as its user name for user/password authentication::

    coordinator        the Monitor (the coordinator: the run store's writer)
    netmaker           the NetMaker module (chooses and makes nets, serves data sets)
    executor           the Executor module (places bundles on workers)
    worker-<wid>       the worker daemon <wid> and its Trainer children
    user-<name>        an operator at the command line (angel submit/status/kill/restart)

The lab directory made by ``angel certs init DIR`` (:func:`init_lab`)::

    DIR/ca.pem  DIR/ca-key.pem        the lab CA (the key never leaves this machine)
    DIR/issued.json                   the roster: workers, users, revoked identities, host names
    DIR/users.txt                     zenoh user/password dictionary (only with --password)
    DIR/router/                       the router's server certificate     (bundle)
    DIR/coordinator/                  the Monitor's (coordinator's) client certificate (bundle)
    DIR/netmaker/  DIR/executor/      the other modules' client certificates (angel certs modules DIR
                                      adds them to a lab made before they had their own)
    DIR/workers/<wid>/                one per worker   (angel certs worker DIR WID)
    DIR/users/<name>/                 one per operator (angel certs user DIR NAME)

A *bundle* is a folder with ``ca.pem``, ``cert.pem``, ``key.pem`` (PKCS#8, mode 0600) and,
when a password was issued, ``password`` (0600): the one thing to copy to a machine.

How a process uses these on the bus (settings, endpoints, the access list, zenoh config) is
:mod:`angel.security`, which re-exports everything public here. The ``cryptography`` package is
imported only in the functions that need it.
"""

from __future__ import annotations

import datetime as _dt
import ipaddress
import os
import re
import secrets
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Final, Literal

from pydantic import BaseModel, ConfigDict

from angel.exceptions import AngelError
from mammoth_core.atomic import atomic_write

if TYPE_CHECKING:
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec

__all__ = [
    "CA_CERT", "CA_KEY", "CERT", "KEY", "PASSWORD", "ROSTER", "USERS", "COORDINATOR", "NETMAKER", "EXECUTOR",
    "MODULES", "WORKER_PREFIX", "USER_PREFIX", "NAME", "Role", "ModuleRole", "SecurityError", "check_name",
    "identity", "Roster", "lab_roster", "Issued", "certificate_identity", "certificate_expiry", "certificate_names",
    "init_lab", "issue_modules", "issue_worker", "issue_user", "revoke",
]

Role = Literal["router", "coordinator", "netmaker", "executor", "worker", "operator"]
ModuleRole = Literal["coordinator", "netmaker", "executor"]

CA_CERT, CA_KEY, CERT, KEY, PASSWORD = "ca.pem", "ca-key.pem", "cert.pem", "key.pem", "password"
ROSTER, USERS = "issued.json", "users.txt"
COORDINATOR: Final = "coordinator"
NETMAKER: Final = "netmaker"
EXECUTOR: Final = "executor"
MODULES: tuple[ModuleRole, ...] = (COORDINATOR, NETMAKER, EXECUTOR)  # the Monitor's identity is "coordinator"
WORKER_PREFIX, USER_PREFIX = "worker-", "user-"
# a name becomes one key-expression chunk (angel/worker/<wid>/...) and part of a 64-char CN
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,55}$")


class SecurityError(AngelError):
    """Security settings or certificates that cannot work as given.

    ``path``: the file or folder concerned (it prefixes the message), ``reason``: the problem alone.
    """

    def __init__(self, reason: str, *, path: str | os.PathLike[str] | None = None) -> None:
        self.reason = reason
        self.path = None if path is None else os.fspath(path)
        super().__init__(f"{self.path}: {reason}" if self.path else reason)


def check_name(kind: str, name: str) -> str:
    if not NAME.match(name):
        raise SecurityError(f"{kind} {name!r} must be 1-56 letters, digits, '.', '_' or '-', "
                            "starting with a letter or digit (it becomes a bus key and a certificate name)")
    return name


def identity(role: Role, name: str | None = None) -> str:
    """The identity (certificate CN and user name) of a process: ``coordinator`` (the Monitor),
    ``netmaker``, ``executor``, ``worker-<wid>``, ``user-<name>``."""
    if role in ("router", *MODULES):
        return role
    if name is None:
        raise SecurityError(f"a {role} identity needs a {'worker id' if role == 'worker' else 'user name'}")
    return (WORKER_PREFIX if role == "worker" else USER_PREFIX) + check_name(
        "worker id" if role == "worker" else "user name", name)




# ----------------------------------------------------------------------------------------------
# the roster
# ----------------------------------------------------------------------------------------------
class Roster(BaseModel):
    """Who the router lets in: worker ids and operator names (``DIR/issued.json`` plus settings).

    ``revoked`` identities are refused even when listed; ``hosts`` are the router's certificate
    names (for the hints ``angel certs`` prints); ``passwords``: every identity of this lab also
    gets a password (decided at ``init``: with a users file the router asks everyone for one).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    workers: tuple[str, ...] = ()
    users: tuple[str, ...] = ()
    revoked: tuple[str, ...] = ()
    hosts: tuple[str, ...] = ()
    passwords: bool = False  # the lab issues a password with every certificate (init --password)

    def active_workers(self) -> tuple[str, ...]:
        return tuple(sorted({w for w in self.workers if identity("worker", w) not in self.revoked}))

    def active_users(self) -> tuple[str, ...]:
        return tuple(sorted({u for u in self.users if identity("operator", u) not in self.revoked}))


def lab_roster(lab: Path) -> Roster:
    """The roster ``angel certs`` keeps in ``lab/issued.json`` (empty when there is none)."""
    try:
        return Roster.model_validate_json((lab / ROSTER).read_text())
    except FileNotFoundError:
        return Roster()
    except (OSError, ValueError) as e:
        raise SecurityError(f"unreadable roster: {e}", path=lab / ROSTER) from None


# ----------------------------------------------------------------------------------------------
# certificates (the `cryptography` package, imported only here)
# ----------------------------------------------------------------------------------------------
def _load_cert(path: Path) -> x509.Certificate:
    from cryptography import x509

    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except OSError as e:
        raise SecurityError(f"cannot read ({e.strerror})", path=path) from None
    except ValueError as e:
        raise SecurityError(f"not a PEM certificate ({e})", path=path) from None


def certificate_identity(path: Path) -> str:
    """The common name (CN) of the certificate in ``path``: the identity the router sees."""
    from cryptography.x509.oid import NameOID

    names = _load_cert(path).subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    if not names:
        raise SecurityError("the certificate has no common name", path=path)
    value = names[0].value
    return value if isinstance(value, str) else value.decode()


def certificate_expiry(path: Path) -> _dt.datetime:
    """When the certificate in ``path`` stops being valid (UTC)."""
    return _load_cert(path).not_valid_after_utc


def certificate_names(path: Path) -> tuple[str, ...]:
    """The DNS names and IP addresses a (server) certificate is valid for (its SAN)."""
    from cryptography import x509

    try:
        san = _load_cert(path).extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return ()
    return tuple(san.get_values_for_type(x509.DNSName)) + tuple(
        str(ip) for ip in san.get_values_for_type(x509.IPAddress))


@dataclass(frozen=True)
class Issued:
    """What ``angel certs`` made: the identity, its bundle folder, its files and expiry."""

    identity: str
    bundle: Path
    files: tuple[Path, ...]
    not_after: _dt.datetime
    password: Path | None = None


def _write(path: Path, data: bytes, private: bool) -> None:
    """Write atomically; private files are created 0600 (never readable by others, not even briefly)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, data, mode=0o600 if private else 0o644)


def _private_key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    from cryptography.hazmat.primitives import serialization

    # PKCS#8, unencrypted: zenoh reads the key without a passphrase; the file mode protects it
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _new_key() -> ec.EllipticCurvePrivateKey:
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _now() -> _dt.datetime:
    return _dt.datetime.now(_dt.UTC).replace(microsecond=0)


def _load_ca(lab: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    if not (lab / CA_KEY).is_file():
        raise SecurityError(f"no lab CA here ({CA_KEY} missing): run `angel certs init {lab} --host HOST` "
                            "first, on the machine that keeps the CA", path=lab)
    cert = _load_cert(lab / CA_CERT)
    try:
        key = serialization.load_pem_private_key((lab / CA_KEY).read_bytes(), password=None)
    except (OSError, ValueError, TypeError) as e:
        raise SecurityError(f"cannot load the CA key ({e})", path=lab / CA_KEY) from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise SecurityError("the CA key is not an EC key made by `angel certs init`", path=lab / CA_KEY)
    return cert, key


def _issue(lab: Path, ca: tuple[x509.Certificate, ec.EllipticCurvePrivateKey], cn: str, bundle: Path,
           days: int, server_names: Sequence[str] = ()) -> Issued:
    """A leaf certificate for ``cn`` signed by the lab CA, written as a bundle."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    ca_cert, ca_key = ca
    key = _new_key()
    start = _now() - _dt.timedelta(minutes=5)  # tolerate small clock skew between machines
    end = min(start + _dt.timedelta(days=days), ca_cert.not_valid_after_utc)
    b = (x509.CertificateBuilder()
         .subject_name(x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "ANGEL lab"),
                                  x509.NameAttribute(NameOID.COMMON_NAME, cn)]))
         .issuer_name(ca_cert.subject)
         .public_key(key.public_key())
         .serial_number(x509.random_serial_number())
         .not_valid_before(start).not_valid_after(end)
         .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
         .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False, key_encipherment=False,
                                      data_encipherment=False, key_agreement=False, key_cert_sign=False,
                                      crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
         .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH] if server_names
                                              else [ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
         .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
         .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False))
    if server_names:
        b = b.add_extension(x509.SubjectAlternativeName([_general_name(n) for n in server_names]), critical=False)
    cert = b.sign(ca_key, hashes.SHA256())
    from cryptography.hazmat.primitives import serialization

    _write(bundle / KEY, _private_key_pem(key), private=True)
    _write(bundle / CERT, cert.public_bytes(serialization.Encoding.PEM), private=False)
    _write(bundle / CA_CERT, (lab / CA_CERT).read_bytes(), private=False)
    os.chmod(bundle, 0o700)
    return Issued(cn, bundle, (bundle / CA_CERT, bundle / CERT, bundle / KEY), end)


def _general_name(name: str) -> x509.GeneralName:
    from cryptography import x509

    try:
        return x509.IPAddress(ipaddress.ip_address(name))
    except ValueError:
        return x509.DNSName(name)


def _check_host(host: str) -> str:
    host = host.strip().strip("[]")
    try:
        return str(ipaddress.ip_address(host))
    except ValueError:
        pass
    if not re.match(r"^(?=.{1,253}$)(\*\.)?([A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)(\.[A-Za-z0-9]([A-Za-z0-9-]"
                    r"{0,61}[A-Za-z0-9])?)*$", host):
        raise SecurityError(f"{host!r} is neither a host name nor an IP address")
    return host.lower()


def _save_roster(lab: Path, roster: Roster) -> None:
    _write(lab / ROSTER, (roster.model_dump_json(indent=2) + "\n").encode(), private=False)


def _add_password(lab: Path, ident: str, bundle: Path) -> Path:
    """A random password for ``ident``: in the router's dictionary and in the bundle (both 0600)."""
    pw = secrets.token_urlsafe(24)  # no ':' (the dictionary's separator) and no newline
    users = lab / USERS
    lines = [ln for ln in (users.read_text().splitlines() if users.is_file() else [])
             if ln.strip() and ln.split(":", 1)[0] != ident]
    _write(users, ("\n".join([*lines, f"{ident}:{pw}"]) + "\n").encode(), private=True)
    _write(bundle / PASSWORD, (pw + "\n").encode(), private=True)
    return bundle / PASSWORD


def init_lab(lab: Path, hosts: Sequence[str], days: int = 825, ca_days: int = 3650,
             password: bool = False) -> tuple[Issued, Issued]:
    """``angel certs init``: a lab CA, the router's server certificate and the modules' client
    certificates (:func:`issue_modules`; the Monitor's, ``coordinator``, is returned). The router certificate's SAN is ``hosts`` plus localhost, 127.0.0.1 and ::1 —
    clients must connect by one of those names. Refuses to overwrite an existing CA.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.x509.oid import NameOID

    names = list(dict.fromkeys([_check_host(h) for h in hosts] + ["localhost", "127.0.0.1", "::1"]))
    if (lab / CA_KEY).exists() or (lab / CA_CERT).exists():
        raise SecurityError("a lab CA exists here already; remove the folder to start over (every certificate "
                            "it issued then stops working), or issue more with `angel certs worker/user`", path=lab)
    if days < 1 or ca_days < days:
        raise SecurityError("certificates must be valid at least 1 day, and the CA at least as long")
    if lab.exists() and (not lab.is_dir() or any(lab.iterdir())):
        raise SecurityError("init makes a new lab in a new or empty folder; this one has other files", path=lab)
    lab.mkdir(parents=True, exist_ok=True)
    os.chmod(lab, 0o700)
    key = _new_key()
    start = _now() - _dt.timedelta(minutes=5)
    subject = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "ANGEL lab"),
                         x509.NameAttribute(NameOID.COMMON_NAME, f"ANGEL lab CA ({names[0]})")])
    ca_cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(subject)
               .public_key(key.public_key()).serial_number(x509.random_serial_number())
               .not_valid_before(start).not_valid_after(start + _dt.timedelta(days=ca_days))
               .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                            key_encipherment=False, data_encipherment=False, key_agreement=False,
                                            key_cert_sign=True, crl_sign=True, encipher_only=False,
                                            decipher_only=False), critical=True)
               .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
               .sign(key, hashes.SHA256()))
    _write(lab / CA_KEY, _private_key_pem(key), private=True)
    _write(lab / CA_CERT, ca_cert.public_bytes(serialization.Encoding.PEM), private=False)
    ca = (ca_cert, key)
    router = _issue(lab, ca, "router", lab / "router", days, server_names=names)
    _save_roster(lab, Roster(hosts=tuple(names), passwords=password))
    coord = issue_modules(lab, days=days)[0]
    return router, coord


def issue_modules(lab: Path, days: int = 825, force: bool = False) -> list[Issued]:
    """Client certificates for the modules (``coordinator`` — the Monitor — ``netmaker``,
    ``executor``), each in ``lab/<identity>/``, with a password when the lab has passwords.

    ``init`` makes them all; ``angel certs modules`` adds those a lab made before lacks (or, with
    ``force``, issues all three again). Returns what it issued, in :data:`MODULES` order.
    """
    roster = lab_roster(lab)
    ca = _load_ca(lab)
    out: list[Issued] = []
    for name in MODULES:
        bundle = lab / name
        if (bundle / CERT).is_file() and not force:
            continue
        issued = _issue(lab, ca, name, bundle, days)
        if roster.passwords:
            issued = Issued(issued.identity, issued.bundle, issued.files, issued.not_after,
                            _add_password(lab, name, bundle))
        out.append(issued)
    return out


def _issue_member(lab: Path, role: Literal["worker", "operator"], name: str, days: int, password: bool | None,
                  force: bool) -> Issued:
    ident = identity(role, name)
    roster = lab_roster(lab)
    if password is None:
        password = roster.passwords
    elif password != roster.passwords:
        raise SecurityError("this lab was made " + ("with" if roster.passwords else "without")
                            + " passwords (`angel certs init --password`), and all its identities must match: "
                            "with a users file the router asks everyone for a password", path=lab)
    if ident in roster.revoked:
        raise SecurityError(f"{ident} was revoked: its old certificate still carries that name, so pick another "
                            f"{'worker id' if role == 'worker' else 'user name'}", path=lab)
    bundle = lab / ("workers" if role == "worker" else "users") / name
    if (bundle / CERT).exists() and not force:
        raise SecurityError(f"{ident} has a certificate already ({bundle / CERT}); pass --force to issue a new one "
                            "(the old one stays valid until it expires)", path=lab)
    ca = _load_ca(lab)
    issued = _issue(lab, ca, ident, bundle, days)
    if password:
        issued = Issued(issued.identity, issued.bundle, issued.files, issued.not_after,
                        _add_password(lab, ident, bundle))
    field = "workers" if role == "worker" else "users"
    members = tuple(sorted({*getattr(roster, field), name}))
    _save_roster(lab, roster.model_copy(update={field: members}))
    return issued


def issue_worker(lab: Path, worker_id: str, days: int = 825, password: bool | None = None,
                 force: bool = False) -> Issued:
    """``angel certs worker``: a client certificate with CN ``worker-<wid>`` (and a password when the
    lab has passwords); adds ``wid`` to the roster."""
    return _issue_member(lab, "worker", worker_id, days, password, force)


def issue_user(lab: Path, name: str, days: int = 825, password: bool | None = None, force: bool = False) -> Issued:
    """``angel certs user``: an operator's client certificate with CN ``user-<name>`` (and a password
    when the lab has passwords); adds them to the roster."""
    return _issue_member(lab, "operator", name, days, password, force)


def revoke(lab: Path, ident: str) -> Roster:
    """Take ``worker-<wid>`` or ``user-<name>`` off the roster for good and delete its bundle here.

    zenoh has no certificate revocation list: the certificate still passes TLS until it expires,
    but a restarted router's ACL gives it no rights at all; the name can never be issued again.
    """
    roster = lab_roster(lab)
    if ident.startswith(WORKER_PREFIX):
        field, name, sub = "workers", ident[len(WORKER_PREFIX):], "workers"
    elif ident.startswith(USER_PREFIX):
        field, name, sub = "users", ident[len(USER_PREFIX):], "users"
    else:
        raise SecurityError(f"{ident!r}: revoke worker-<wid> or user-<name> (to replace a module's certificate, "
                            "`angel certs modules DIR --force`; the router's: make a new lab)")
    check_name("name", name)
    if name not in getattr(roster, field) and ident not in roster.revoked:
        raise SecurityError(f"{ident} was never issued here", path=lab)
    bundle = lab / sub / name
    for f in (KEY, CERT, CA_CERT, PASSWORD):
        (bundle / f).unlink(missing_ok=True)
    if bundle.is_dir() and not any(bundle.iterdir()):
        bundle.rmdir()
    users = lab / USERS
    if users.is_file():
        kept = [ln for ln in users.read_text().splitlines() if ln.strip() and ln.split(":", 1)[0] != ident]
        _write(users, ("\n".join(kept) + "\n").encode(), private=True)
    new = roster.model_copy(update={field: tuple(n for n in getattr(roster, field) if n != name),
                                    "revoked": tuple(sorted({*roster.revoked, ident}))})
    _save_roster(lab, new)
    return new
