"""Security for a farm that leaves loopback: TLS, client certificates, passwords, access control.

Off by default: on ``127.0.0.1`` nothing here is used. For a real network one flag turns it on
(``--tls DIR``); this module turns :class:`SecuritySettings` into zenoh config entries for
:class:`angel.bus.BusConfig` ``extra`` — it never imports zenoh itself.

Who is who. Every process has an *identity*, one name used both as its certificate's common name
(CN) and as its user name for user/password authentication::

    coordinator        the Monitor (the coordinator: the run store's writer, a client of its router
                       like everyone else)
    netmaker           the NetMaker module (chooses and makes nets, serves data sets)
    executor           the Executor module (places bundles on workers)
    worker-<wid>       the worker daemon <wid> and its Trainer children
    user-<name>        an operator at the command line (angel submit/status/kill/restart)

The router enforces a default-deny access-control list (zenoh's ``access_control``) generated
from a *roster* of known workers and operators (:func:`acl_config`): a worker may publish and
announce only under keys that name it, ask only the coordinator's report/data/checkpoint
queryables and serve only its own RPC key; operators may ask ``angel/coord/rpc`` and see who is
alive; each module may use exactly the keys of its part of the protocol (:data:`MODULE_KEYS`) —
a worker's certificate cannot speak as a module, nor one module as another; anyone else —
including a holder of a valid certificate that is not on the roster — may do nothing. zenoh's ACL is static (no
per-identity templates, no reload), so the roster is read when the router starts: restart the
router after adding or revoking an identity.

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
when a password was issued, ``password`` (0600): the one thing to copy to a machine. ``--tls``
takes a bundle, or the lab directory itself on the machine that made it (the bundle for the
role is then found inside it: :func:`bundle_for`).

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

import datetime as _dt
import ipaddress
import os
import re
import secrets
import tomllib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    SecretStr,
    ValidationError,
    field_validator,
    model_validator,
)

from angel import protocol as P
from angel.exceptions import AngelError
from mammoth_core.atomic import atomic_write

if TYPE_CHECKING:
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec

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
]

Role = Literal["router", "coordinator", "netmaker", "executor", "worker", "operator"]
ModuleRole = Literal["coordinator", "netmaker", "executor"]

CA_CERT, CA_KEY, CERT, KEY, PASSWORD = "ca.pem", "ca-key.pem", "cert.pem", "key.pem", "password"
ROSTER, USERS = "issued.json", "users.txt"
COORDINATOR: Final = "coordinator"
NETMAKER: Final = "netmaker"
EXECUTOR: Final = "executor"
MODULES: tuple[ModuleRole, ...] = (COORDINATOR, NETMAKER, EXECUTOR)  # the Monitor's identity is "coordinator"
DEFAULT_PORT = 7447
WORKER_PREFIX, USER_PREFIX = "worker-", "user-"
# a name becomes one key-expression chunk (angel/worker/<wid>/...) and part of a 64-char CN
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,55}$")


class SecurityError(AngelError):
    """Security settings or certificates that cannot work as given.

    ``path``: the file or folder concerned (it prefixes the message), ``reason``: the problem alone.
    """

    def __init__(self, reason: str, *, path: str | os.PathLike[str] | None = None) -> None:
        self.reason = reason
        self.path = None if path is None else os.fspath(path)
        super().__init__(f"{self.path}: {reason}" if self.path else reason)


def _check_name(kind: str, name: str) -> str:
    if not _NAME.match(name):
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
    return (WORKER_PREFIX if role == "worker" else USER_PREFIX) + _check_name(
        "worker id" if role == "worker" else "user name", name)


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
            if not _NAME.match(name):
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
# the roster and the access-control list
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


def read_roster(settings: SecuritySettings) -> Roster:
    """The roster the router enforces: the lab's ``issued.json`` (if ``tls`` is in a lab) plus the
    settings' ``workers`` and ``operators``."""
    lab = _lab_dir(settings)
    base = lab_roster(lab) if lab is not None else Roster()
    return base.model_copy(update={"workers": tuple(base.workers) + settings.workers,
                                   "users": tuple(base.users) + settings.operators})


# what workers and Trainers ask the coordinator (protocol.py): acknowledged reports, blobs by hash
WORKER_QUERIES = [P.K_COORD_DATA, P.K_COORD_CKPT]


def _rule(rid: str, flow: str, messages: list[str], keys: list[str]) -> dict[str, object]:
    return {"id": rid, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": keys}


@dataclass(frozen=True)
class ModuleKeys:
    """The keys one module uses, by what it does with them (each becomes ACL rules, :func:`module_rules`)."""

    publishes: tuple[str, ...] = ()  # put
    announces: tuple[str, ...] = ()  # liveliness tokens
    hears: tuple[str, ...] = ()  # subscriptions
    serves: tuple[str, ...] = ()  # queryables
    asks: tuple[str, ...] = ()  # queries
    watches: tuple[str, ...] = ()  # liveliness subscribers and queries


def _module_alive(name: str) -> str:
    return f"angel/alive/module/{name}/*"


# Who says what (docs/protocol.md): each module's part of the protocol, and nothing more.
MODULE_KEYS: dict[str, ModuleKeys] = {
    COORDINATOR: ModuleKeys(  # the Monitor
        publishes=(P.K_EXECUTOR_ORDERS, P.K_NETMAKER_ASKS),
        announces=(P.K_ALIVE_COORDINATOR,),
        hears=(P.K_WORKER_STATUS, P.K_JOB_FITNESS, P.K_EXECUTOR_DECISIONS, P.K_MODULE_STATUS, P.K_NETMAKER_MADE),
        serves=(P.K_COORD_RPC, P.K_COORD_REPORT, P.K_COORD_FINAL, P.K_COORD_CKPT),
        asks=(P.K_WORKER_RPC,),  # assignments and controls
        watches=("angel/alive/**",)),
    NETMAKER: ModuleKeys(
        publishes=(P.K_NETMAKER_MADE, P.module_status(NETMAKER)),
        announces=(_module_alive(NETMAKER),),
        hears=(P.K_NETMAKER_ASKS,),
        serves=(P.K_COORD_DATA,),  # data sets by content hash, for Trainers
        asks=(P.K_COORD_FINAL,),  # FeNNs' final states, from the Monitor
        watches=(_module_alive(NETMAKER),)),  # its other instances (one serves)
    EXECUTOR: ModuleKeys(
        publishes=(P.K_EXECUTOR_DECISIONS, P.module_status(EXECUTOR)),
        announces=(_module_alive(EXECUTOR),),
        hears=(P.K_EXECUTOR_ORDERS, P.K_WORKER_STATUS),
        asks=(P.K_WORKER_RPC,),  # status requests
        watches=(_module_alive(EXECUTOR), P.K_ALIVE_WORKER)),
}


def module_rules(name: str, keys: ModuleKeys) -> list[dict[str, object]]:
    """ACL rules (ids ``<name>-...``) letting module ``name`` do what :data:`MODULE_KEYS` says."""
    rules: list[dict[str, object]] = []

    def add(what: str, flow: str, messages: list[str], ks: tuple[str, ...]) -> None:
        if ks:
            rules.append(_rule(f"{name}-{what}", flow, messages, list(ks)))

    add("publishes", "ingress", ["put"], keys.publishes)
    add("announces", "ingress", ["liveliness_token"], keys.announces)
    add("hears", "ingress", ["declare_subscriber"], keys.hears)
    add("heard", "egress", ["put"], keys.hears)
    add("serves", "ingress", ["declare_queryable", "reply"], keys.serves)
    add("asked", "egress", ["query"], keys.serves)
    add("asks", "ingress", ["query"], keys.asks)
    add("answered", "egress", ["reply"], keys.asks)
    add("watches", "ingress", ["liveliness_query", "declare_liveliness_subscriber"], keys.watches)
    add("sees", "egress", ["liveliness_token", "reply"], keys.watches)
    return rules


def worker_keys(wid: str) -> list[str]:
    """The keys worker ``wid`` (daemon and Trainers) may publish and announce on."""
    return [f"angel/worker/{wid}/**", P.alive_worker(wid), f"angel/alive/trainer/{wid}/**", f"angel/fitness/{wid}/**"]


def acl_config(roster: Roster, by: Literal["cert", "username", "both"]) -> dict[str, Any]:
    """zenoh's ``access_control`` block for ``roster``, default deny.

    ``by`` is how the router knows a client: its certificate CN, its user name, or both (a
    subject then needs the right certificate *and* the right user name). Rules, per flow
    (ingress: client → router, egress: router → client):

    * each module (the Monitor as ``coordinator``, ``netmaker``, ``executor``): the keys of its
      part of the protocol, :data:`MODULE_KEYS` (:func:`module_rules`);
    * worker ``w``: ingress put/delete/liveliness token on :func:`worker_keys`; ingress
      declare_queryable and reply on ``angel/worker/w/rpc``, egress query there; ingress query on
      its own report key ``angel/coord/report/w`` and the coordinator's data/ckpt keys, egress
      reply there;
    * operators: ingress query on ``angel/coord/rpc``, egress reply there; presence
      (liveliness query/subscriber in, tokens and replies out) under ``angel/alive/**``;
    * anyone else: nothing (no subject matches, so the default ``deny`` applies).
    """

    def subject(sid: str, names: list[str]) -> dict[str, object]:
        s: dict[str, object] = {"id": sid}
        if by in ("cert", "both"):
            s["cert_common_names"] = names
        if by in ("username", "both"):
            s["usernames"] = names
        return s

    rules: list[dict[str, object]] = [
        _rule("worker-asks", "ingress", ["query"], WORKER_QUERIES),
        _rule("worker-hears", "egress", ["reply"], WORKER_QUERIES),
        _rule("operator-asks", "ingress", ["query"], [P.K_COORD_RPC]),
        _rule("operator-hears", "egress", ["reply"], [P.K_COORD_RPC]),
        _rule("presence-asks", "ingress", ["liveliness_query", "declare_liveliness_subscriber"], ["angel/alive/**"]),
        _rule("presence-sees", "egress", ["liveliness_token", "reply"], ["angel/alive/**"]),
    ]
    subjects: list[dict[str, object]] = []
    policies: list[dict[str, object]] = []
    for name, keys in MODULE_KEYS.items():
        own = module_rules(name, keys)
        rules += own
        subjects.append(subject(name, [name]))
        policies.append({"id": name, "rules": [r["id"] for r in own], "subjects": [name]})
    for wid in roster.active_workers():
        me = identity("worker", wid)
        rules += [
            _rule(f"{me}-own", "ingress", ["put", "delete", "liveliness_token"], worker_keys(wid)),
            _rule(f"{me}-serves", "ingress", ["declare_queryable", "reply"], [P.worker_rpc(wid)]),
            _rule(f"{me}-asked", "egress", ["query"], [P.worker_rpc(wid)]),
            _rule(f"{me}-reports", "ingress", ["query"], [P.coord_report(wid)]),
            _rule(f"{me}-acked", "egress", ["reply"], [P.coord_report(wid)]),
        ]
        subjects.append(subject(me, [me]))
        policies.append({"id": me, "subjects": [me],
                         "rules": [f"{me}-own", f"{me}-serves", f"{me}-asked", f"{me}-reports", f"{me}-acked",
                                   "worker-asks", "worker-hears"]})
    users = [identity("operator", u) for u in roster.active_users()]
    if users:
        subjects.append(subject("operators", users))
        policies.append({"id": "operators", "subjects": ["operators"],
                         "rules": ["operator-asks", "operator-hears", "presence-asks", "presence-sees"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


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
    _check_name("name", name)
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
