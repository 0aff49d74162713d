"""The router's access-control list (zenoh's ``access_control``), generated from the roster.

Default deny. Each module may use exactly the keys of its part of the protocol
(:data:`MODULE_KEYS`); each worker on the roster only keys that name it (:func:`worker_keys`);
operators the coordinator's RPC and presence; anyone else nothing. :func:`acl_config` builds the
block; :func:`angel.security.router_config` puts it into the router's config. Why this shape,
and what zenoh's ACL cannot express: ``docs/security.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from angel import protocol as P
from angel.lab import COORDINATOR, EXECUTOR, NETMAKER, Roster, identity

__all__ = ["WORKER_QUERIES", "ModuleKeys", "MODULE_KEYS", "module_rules", "worker_keys", "acl_config"]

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
        asks=(P.K_WORKER_PROBE,),  # status requests (never Assign or Control: those keys are the Monitor's)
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
      declare_queryable and reply on ``angel/worker/w/rpc`` and ``angel/worker/w/probe``, egress query
      there; ingress query on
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
            _rule(f"{me}-serves", "ingress", ["declare_queryable", "reply"], [P.worker_rpc(wid), P.worker_probe(wid)]),
            _rule(f"{me}-asked", "egress", ["query"], [P.worker_rpc(wid), P.worker_probe(wid)]),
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
