"""Security for a farm that leaves loopback: TLS, client certificates, passwords, access control.

Off by default: on ``127.0.0.1`` nothing here is used. For a real network one flag turns it on
(``--tls DIR``); this module turns :class:`SecuritySettings` into zenoh config entries for
:class:`angel.bus.BusConfig` ``extra`` — it never imports zenoh itself. Who is who (identities),
the roster and the certificates are :mod:`angel.lab`'s; their public names are re-exported here,
so ``angel.security`` is the one module callers import.

The router enforces a default-deny access-control list (zenoh's ``access_control``) generated
from a *roster* of known workers and operators (:func:`acl_config`): a worker may publish and
announce only under keys that name it, ask only the coordinator's report/data/checkpoint
queryables and serve only its own RPC key; operators may ask ``angel/coord/rpc`` and see who is
alive; each module may use exactly the keys of its part of the protocol (:data:`MODULE_KEYS`) —
a worker's certificate cannot speak as a module, nor one module as another; anyone else —
including a holder of a valid certificate that is not on the roster — may do nothing. zenoh's
ACL is static (no per-identity templates, no reload), so the roster is read when the router
starts: restart the router after adding or revoking an identity.

``--tls`` takes a bundle, or the lab directory itself on the machine that made it (the bundle
for the role is then found inside it: :func:`bundle_for`).

Settings files (:func:`load_settings`) are TOML or YAML, either flat or under a ``security``
table; relative paths are relative to the file::

    tls = "certs"                 # a bundle, or the lab directory
    mtls = true                   # client certificates (default; needs a bundle per client)
    username = "user-alice"       # user/password: default is the role's identity
    password_file = "alice.pw"    # or password = "..." (a file keeps it out of `ps`)
    users_file = "certs/users.txt"  # router: the dictionary (default: DIR/users.txt, init --password)
    acl = true                    # router: enforce the roster (default)
    acl_file = "acl.json5"        # router: your own access_control block instead
    workers = ["gpu-1"]           # router: workers besides those in issued.json
    operators = ["alice"]         # router: operators besides those in issued.json
"""

from __future__ import annotations

import ipaddress
import os
import tomllib
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    SecretStr,
    ValidationError,
    field_validator,
    model_validator,
)

from angel.acl import MODULE_KEYS, ModuleKeys, acl_config, module_rules, worker_keys
from angel.lab import (
    CA_CERT,
    CA_KEY,
    CERT,
    COORDINATOR,
    EXECUTOR,
    KEY,
    MODULES,
    NAME,
    NETMAKER,
    PASSWORD,
    ROSTER,
    USER_PREFIX,
    USERS,
    WORKER_PREFIX,
    Issued,
    ModuleRole,
    Role,
    Roster,
    SecurityError,
    certificate_expiry,
    certificate_identity,
    certificate_names,
    identity,
    init_lab,
    issue_modules,
    issue_user,
    issue_worker,
    lab_roster,
    revoke,
)

__all__ = [
    "CA_CERT",
    "CA_KEY",
    "CERT",
    "COORDINATOR",
    "DEFAULT_PORT",
    "EXECUTOR",
    "MODULES",
    "MODULE_KEYS",
    "NETMAKER",
    "KEY",
    "PASSWORD",
    "ROSTER",
    "USERS",
    "Issued",
    "ModuleKeys",
    "ModuleRole",
    "Role",
    "Roster",
    "SecurityError",
    "SecuritySettings",
    "acl_config",
    "bundle_for",
    "certificate_expiry",
    "certificate_identity",
    "certificate_names",
    "client_config",
    "identity",
    "init_lab",
    "issue_modules",
    "issue_user",
    "issue_worker",
    "lab_roster",
    "load_settings",
    "local_endpoint",
    "module_rules",
    "open_endpoints_warning",
    "read_roster",
    "revoke",
    "router_config",
    "secure_endpoints",
    "worker_id_from",
    "worker_keys",
]

DEFAULT_PORT = 7447


# ----------------------------------------------------------------------------------------------
# settings
# ----------------------------------------------------------------------------------------------
class SecuritySettings(BaseModel):
    """How one process secures its bus. All fields off by default (loopback needs nothing).

    Client side: ``tls`` (a bundle, or the lab directory), ``mtls``, ``username`` + ``password``
    or ``password_file``. Router side: ``tls`` too, plus ``users_file``, ``acl``, ``acl_file``,
    ``workers``, ``operators``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    tls: Path | None = None
    mtls: bool = True
    username: str | None = None
    password: SecretStr | None = None
    password_file: Path | None = None
    users_file: Path | None = None
    acl: bool = True
    acl_file: Path | None = None
    workers: tuple[str, ...] = ()
    operators: tuple[str, ...] = ()

    @field_validator("workers", "operators")
    @classmethod
    def _names(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        for name in v:
            if not NAME.match(name):
                raise ValueError(f"{name!r} must be 1-56 letters, digits, '.', '_' or '-', starting with a "
                                 "letter or digit")
        return v

    @model_validator(mode="after")
    def _one_password(self) -> SecuritySettings:
        if self.password is not None and self.password_file is not None:
            raise ValueError("give password or password_file, not both")
        return self

    @property
    def enabled(self) -> bool:
        """Is anything on (TLS or user/password, either side)?"""
        return (self.tls is not None or self.username is not None or self.password is not None
                or self.password_file is not None or self.users_file is not None)


def _read_table(file: Path) -> Any:
    """A TOML file (``.toml``) or a YAML/JSON one (anything else), parsed; SecurityError otherwise."""
    import yaml  # type: ignore[import-untyped]  # no stubs installed

    try:
        text = file.read_text()
    except OSError as e:
        raise SecurityError(f"cannot read ({e.strerror})", path=file) from None
    try:
        if file.suffix.lower() == ".toml":
            return tomllib.loads(text)
        return yaml.safe_load(text) or {}  # YAML is a superset of JSON
    except (tomllib.TOMLDecodeError, yaml.YAMLError) as e:
        kind = "TOML" if file.suffix.lower() == ".toml" else "YAML"
        raise SecurityError(f"not valid {kind}: {e}", path=file) from None


def _settings_error(e: ValidationError, path: Path | None) -> SecurityError:
    parts = []
    for err in e.errors():
        loc = ".".join(str(x) for x in err["loc"]) or "(settings)"
        parts.append(f"{loc}: {err['msg']}")
    return SecurityError("; ".join(parts), path=path)


_PATH_FIELDS = ("tls", "password_file", "users_file", "acl_file")


def load_settings(path: str | os.PathLike[str] | None = None, **overrides: object) -> SecuritySettings:
    """Settings from a TOML or YAML file (flat, or under a ``security`` table), then flag overrides.

    Overrides that are ``None`` are ignored (an unset flag); relative paths in the file are
    relative to the file, relative paths in overrides to the working directory. Unknown keys and
    bad values raise :class:`SecurityError` naming the file and field.
    """
    data: dict[str, Any] = {}
    file = Path(path) if path is not None else None
    if file is not None:
        raw = _read_table(file)
        if not isinstance(raw, dict):
            raise SecurityError("expected a table of settings", path=file)
        if set(raw) == {"security"} and isinstance(raw["security"], dict):
            raw = raw["security"]
        data = dict(raw)
        for key in _PATH_FIELDS:
            value = data.get(key)
            if isinstance(value, str):
                p = Path(value).expanduser()
                data[key] = p if p.is_absolute() else file.parent / p
    data.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return SecuritySettings.model_validate(data)
    except ValidationError as e:
        raise _settings_error(e, file) from None


# ----------------------------------------------------------------------------------------------
# finding files
# ----------------------------------------------------------------------------------------------
def bundle_for(tls: Path, role: Role, name: str | None = None) -> Path:
    """The bundle a process of ``role`` uses under ``--tls tls``.

    ``tls`` itself when it holds a ``cert.pem`` (a bundle copied to this machine); otherwise the
    lab directory's ``router/``, ``coordinator/``, ``netmaker/``, ``executor/``, ``workers/<wid>/``
    or ``users/<name>/``.
    """
    if (tls / CERT).is_file():
        return tls
    sub = Path(role) if role in ("router", *MODULES) else None
    if sub is None and name is not None:
        sub = Path("workers" if role == "worker" else "users") / name
    if sub is not None and (tls / sub / CERT).is_file():
        return tls / sub
    if not tls.is_dir():
        raise SecurityError("no such folder (give --tls a bundle made by `angel certs`, or the lab folder)",
                            path=tls)
    want = f"{CERT}, or {sub}/{CERT}" if sub is not None else CERT
    raise SecurityError(f"no {want} here: issue one with `angel certs {_certs_verb(role)}`", path=tls)


def _certs_verb(role: Role) -> str:
    return {"router": "init DIR --host HOST", "coordinator": "init DIR --host HOST",
            "netmaker": "modules DIR", "executor": "modules DIR",
            "worker": "worker DIR WID", "operator": "user DIR NAME"}[role]


def _need(path: Path) -> str:
    if not path.is_file():
        raise SecurityError("missing", path=path)
    return str(path.resolve())


def _lab_dir(settings: SecuritySettings) -> Path | None:
    """The lab directory (the one with the roster), if ``tls`` is it or a bundle directly in it."""
    if settings.tls is None:
        return None
    for d in (settings.tls, settings.tls.parent):
        if (d / ROSTER).is_file():
            return d
    return None


def _password(settings: SecuritySettings, bundle: Path | None) -> str | None:
    if settings.password is not None:
        return settings.password.get_secret_value()
    file = settings.password_file or (bundle / PASSWORD if bundle is not None and (bundle / PASSWORD).is_file()
                                      else None)
    if file is None:
        return None
    try:
        text = file.read_text().strip()
    except OSError as e:
        raise SecurityError(f"cannot read the password ({e.strerror})", path=file) from None
    if not text:
        raise SecurityError("the password file is empty", path=file)
    return text


# ----------------------------------------------------------------------------------------------
# endpoints
# ----------------------------------------------------------------------------------------------
_LOCAL_SCHEMES = {"unixsock-stream", "unixpipe", "vsock"}


def _split(endpoint: str) -> tuple[str, str, str]:
    """``tcp/host:port#opts`` → (scheme, host, port); host without brackets."""
    scheme, sep, rest = endpoint.partition("/")
    if not sep:
        raise SecurityError(f"{endpoint!r} is not an endpoint (expected e.g. tcp/127.0.0.1:7447)")
    addr = rest.split("?")[0].split("#")[0]
    host, _, port = addr.rpartition(":")
    return scheme, host.strip("[]"), port


def secure_endpoints(endpoints: Iterable[str], settings: SecuritySettings) -> tuple[str, ...]:
    """With TLS on, ``tcp/H:P`` becomes ``tls/H:P`` (the same port); other schemes are kept.

    A ``tls/`` endpoint without TLS settings is an error (it could only fail later, less clearly).
    """
    out = []
    for ep in endpoints:
        scheme = ep.partition("/")[0]
        if settings.tls is not None and scheme == "tcp":
            ep = "tls/" + ep.partition("/")[2]
        elif settings.tls is None and scheme in ("tls", "quic"):
            raise SecurityError(f"{ep} needs certificates: add --tls DIR (made by `angel certs init`)")
        out.append(ep)
    return tuple(out)


def local_endpoint(listen: str) -> str:
    """Where a process on the router's own machine connects to reach ``listen``.

    A wildcard listener (``tls/0.0.0.0:7447``, ``tls/[::]:7447``) is reached as ``localhost``,
    which every router certificate names (``0.0.0.0`` is no name a certificate can hold).
    """
    scheme, host, port = _split(listen)
    if _is_wildcard(host):
        return f"{scheme}/localhost:{port}"
    return listen


def worker_id_from(settings: SecuritySettings) -> str | None:
    """The worker id a bundle's certificate was issued for (``worker-<wid>``), or None.

    Lets ``angel worker --tls BUNDLE`` run without ``--id``: with certificates the id is not a choice.
    """
    if settings.tls is None or not settings.mtls or not (settings.tls / CERT).is_file():
        return None
    cn = certificate_identity(settings.tls / CERT)
    return cn[len(WORKER_PREFIX):] if cn.startswith(WORKER_PREFIX) else None


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _is_wildcard(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_unspecified
    except ValueError:
        return host == ""


def open_endpoints_warning(listen: str | Iterable[str], tls: bool) -> str | None:
    """What a listener without TLS exposes, in words — or None when it is loopback (or TLS is on).

    One line per exposed endpoint, saying who can connect and what they can do, and how to close it.
    """
    if tls:
        return None
    lines = []
    for ep in [listen] if isinstance(listen, str) else list(listen):
        scheme, host, port = _split(ep)
        if scheme in _LOCAL_SCHEMES or _is_loopback(host):
            continue
        who = (f"any host that can reach port {port}" if _is_wildcard(host)
               else f"any host that can reach {host}:{port}")
        lines.append(
            f"{ep} accepts unauthenticated, unencrypted connections from {who}: anyone there can submit, "
            f"kill and restart nets, pose as a worker, and read every data set and checkpoint — "
            f"add --tls DIR (make DIR with `angel certs init DIR --host THIS-HOST`), "
            f"or listen on tcp/127.0.0.1:{port or DEFAULT_PORT} only")
    return "\n".join(lines) or None


# ----------------------------------------------------------------------------------------------
# the access-control list
# ----------------------------------------------------------------------------------------------
def read_roster(settings: SecuritySettings) -> Roster:
    """The roster the router enforces: the lab's ``issued.json`` (if ``tls`` is in a lab) plus the
    settings' ``workers`` and ``operators``."""
    lab = _lab_dir(settings)
    base = lab_roster(lab) if lab is not None else Roster()
    return base.model_copy(update={"workers": tuple(base.workers) + settings.workers,
                                   "users": tuple(base.users) + settings.operators})


def _load_acl_file(path: Path) -> dict[str, object]:
    data = _read_table(path)
    if isinstance(data, dict) and set(data) == {"access_control"}:
        data = data["access_control"]
    if not isinstance(data, dict) or not {"rules", "subjects", "policies"} <= set(data):
        raise SecurityError("an access_control block needs rules, subjects and policies", path=path)
    return {"enabled": True, "default_permission": "deny", **data}


# ----------------------------------------------------------------------------------------------
# builders: settings → zenoh config entries (BusConfig.extra)
# ----------------------------------------------------------------------------------------------
def router_config(settings: SecuritySettings, listen: Iterable[str]) -> dict[str, object]:
    """Zenoh config entries for the router listening at ``listen`` (already :func:`secure_endpoints`).

    TLS: the router bundle's server certificate, the lab CA to check client certificates
    (``enable_mtls``; links close when a client certificate expires); user/password: the
    dictionary (``users_file``; default ``DIR/users.txt`` in a lab made with passwords); the access-control
    list from :func:`acl_config` (or ``acl_file``), which needs an identity to enforce: client
    certificates, passwords, or both. Reads only the settings' files. Empty when nothing is on.
    """
    listen = tuple(listen)
    for ep in listen:
        scheme = ep.partition("/")[0]
        if settings.tls is not None and scheme not in ("tls", "quic") and scheme not in _LOCAL_SCHEMES:
            raise SecurityError(f"{ep} would bypass TLS: listen on tls/{ep.partition('/')[2]} instead "
                                "(secure_endpoints does it)")
        if settings.tls is None and scheme in ("tls", "quic"):
            raise SecurityError(f"{ep} needs certificates: add --tls DIR (made by `angel certs init`)")
    out: dict[str, object] = {}
    if settings.tls is not None:
        b = bundle_for(settings.tls, "router")
        out.update({
            "transport/link/tls/listen_certificate": _need(b / CERT),
            "transport/link/tls/listen_private_key": _need(b / KEY),
            "transport/link/tls/root_ca_certificate": _need(b / CA_CERT),
            "transport/link/tls/enable_mtls": settings.mtls,
        })
        if settings.mtls:
            out["transport/link/tls/close_link_on_expiration"] = True
    users = settings.users_file
    lab = _lab_dir(settings)
    if users is None and lab is not None and lab_roster(lab).passwords:
        users = lab / USERS
    if users is not None:
        out["transport/auth/usrpwd/dictionary_file"] = _need(users)
    certs = settings.tls is not None and settings.mtls
    if not (certs or users is not None):
        if settings.tls is not None:
            raise SecurityError("TLS without client certificates or passwords lets anyone with the (public) CA "
                                "certificate in: keep mtls on, or add a users file")
        return out  # nothing on: loopback
    if settings.acl_file is not None:
        out["access_control"] = _load_acl_file(settings.acl_file)
    elif settings.acl:
        by: Literal["cert", "username", "both"] = "both" if certs and users is not None else (
            "cert" if certs else "username")
        out["access_control"] = acl_config(read_roster(settings), by)
    return out


def client_config(settings: SecuritySettings, role: Role, worker_id: str | None = None) -> dict[str, object]:
    """Zenoh config entries for a client of ``role`` (a Trainer uses its worker's, ``role="worker"``).

    TLS: the lab CA to check the router (the name in the connect endpoint must be in the router
    certificate), and with ``mtls`` this process's certificate and key from its bundle; a worker's
    certificate must be for ``worker-<worker_id>``. User/password: ``username`` (default: the
    role's identity, from the certificate for an operator) and the password (``password``,
    ``password_file``, or the bundle's ``password``). Empty when nothing is on.
    """
    if role == "router":
        raise SecurityError("the router is not a client: use router_config")
    if role == "worker" and worker_id is None:
        raise SecurityError("a worker's security settings need its worker id")
    me: str | None = identity(role, worker_id) if role != "operator" else (
        settings.username if settings.username is not None else None)
    out: dict[str, object] = {}
    bundle: Path | None = None
    if settings.tls is not None:
        name = worker_id if role == "worker" else (
            settings.username[len(USER_PREFIX):] if settings.username and settings.username.startswith(USER_PREFIX)
            else settings.username)
        bundle = bundle_for(settings.tls, role, name)
        out.update({"transport/link/tls/root_ca_certificate": _need(bundle / CA_CERT),
                    "transport/link/tls/enable_mtls": settings.mtls})
        if settings.mtls:
            cert = _need(bundle / CERT)
            out.update({"transport/link/tls/connect_certificate": cert,
                        "transport/link/tls/connect_private_key": _need(bundle / KEY)})
            cn = certificate_identity(Path(cert))
            if role == "operator" and me is None:
                me = cn
            elif cn != me:
                raise SecurityError(f"this certificate is for {cn}, but this {role} is {me}"
                                    + (" (start it with --id matching the certificate)" if role == "worker" else ""),
                                    path=cert)
    password = _password(settings, bundle)
    if password is not None or settings.username is not None:
        user = settings.username or me
        if user is None:
            raise SecurityError("user/password authentication needs a user name (--user user-NAME)")
        if role != "operator" and user != me:
            raise SecurityError(f"the router knows this {role} by the user name {me}, not {user}")
        if role == "operator" and not user.startswith(USER_PREFIX):
            raise SecurityError(f"operators are known to the router as {USER_PREFIX}<name>, not {user}")
        if password is None:
            raise SecurityError(f"user {user} needs a password (--password-file FILE)")
        out.update({"transport/auth/usrpwd/user": user, "transport/auth/usrpwd/password": password})
    return out
