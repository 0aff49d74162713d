"""angel.security without a bus: settings, config builders, the ACL's decisions, certificates,
``angel certs`` and the open-listener warning."""

from __future__ import annotations

import datetime as dt
import json
import re
import stat
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("cryptography", reason="angel certs needs the cryptography package")

import typer
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
from pydantic import SecretStr, ValidationError
from typer.testing import CliRunner

from angel import protocol as P
from angel import security as S
from angel.cli_security import certs_command


# ----------------------------------------------------------------------------------------------
# fixtures: one lab with certificates only, one with passwords too (made once: EC keys are fast)
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("sec") / "lab"
    S.init_lab(d, ["coordinator.lab.example", "10.1.2.3"])
    S.issue_worker(d, "w1")
    S.issue_worker(d, "w2")
    S.issue_user(d, "alice")
    return d


@pytest.fixture(scope="module")
def pwlab(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("sec") / "pwlab"
    S.init_lab(d, ["farm.example"], password=True)
    S.issue_worker(d, "w1")
    S.issue_user(d, "alice")
    return d


def cert(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


# ----------------------------------------------------------------------------------------------
# an oracle for zenoh's ACL decision (authorization.rs policy_decision_point, default deny):
# allowed iff some rule of a policy whose subject matches the identity, for that flow and
# message, has a key expression that includes the message's key expression
# ----------------------------------------------------------------------------------------------
def _includes(pattern: str, key: str) -> bool:
    """Does key expression ``pattern`` include ``key`` (chunks; ``*`` one chunk, ``**`` any number)?"""

    def match(p: list[str], k: list[str]) -> bool:
        if not p:
            return not k
        if p[0] == "**":
            return any(match(p[1:], k[i:]) for i in range(len(k) + 1))
        if not k:
            return False
        ok = p[0] == "*" and k[0] != "**" or p[0] == k[0]
        return ok and match(p[1:], k[1:])

    return match(pattern.split("/"), key.split("/"))


def allowed(acl: dict[str, Any], ident: str, flow: str, message: str, key: str, by: str = "cert_common_names") -> bool:
    assert acl["default_permission"] == "deny"
    subjects = {s["id"] for s in acl["subjects"] if ident in s.get(by, [])}
    rules = {r["id"]: r for r in acl["rules"]}
    for pol in acl["policies"]:
        if not subjects & set(pol["subjects"]):
            continue
        for rid in pol["rules"]:
            r = rules[rid]
            assert r["permission"] == "allow"
            if flow in r["flows"] and message in r["messages"] and any(_includes(k, key) for k in r["key_exprs"]):
                return True
    return False


def test_includes_oracle() -> None:
    assert _includes("angel/worker/w1/**", "angel/worker/w1/status")
    assert _includes("angel/alive/trainer/w1/**", "angel/alive/trainer/w1/j")
    assert _includes("angel/coord/data/*", "angel/coord/data/ab")
    assert _includes("angel/coord/data/*", "angel/coord/data/*")
    assert not _includes("angel/coord/data/*", "angel/coord/**")
    assert not _includes("angel/worker/w1/**", "angel/worker/*/status")
    assert not _includes("angel/worker/w1/**", "angel/worker/w10/status")


ROSTER = S.Roster(workers=("w1", "w2", "gone"), users=("alice",), revoked=("worker-gone",))


@pytest.mark.parametrize("ident, flow, message, key, ok", [
    # a worker: its own keys only
    ("worker-w1", "ingress", "put", P.worker_status("w1"), True),
    ("worker-w1", "ingress", "put", P.job_fitness("w1", "job7"), True),
    ("worker-w1", "ingress", "liveliness_token", P.alive_worker("w1"), True),
    ("worker-w1", "ingress", "liveliness_token", P.alive_trainer("w1", "job7"), True),
    ("worker-w1", "ingress", "put", P.worker_status("w2"), False),
    ("worker-w1", "ingress", "put", P.job_fitness("w2", "job7"), False),
    ("worker-w1", "ingress", "put", "angel/fitness/*/x", False),
    ("worker-w1", "ingress", "liveliness_token", P.alive_worker("w2"), False),
    ("worker-w1", "ingress", "liveliness_token", P.K_ALIVE_COORDINATOR, False),
    ("worker-w1", "ingress", "put", P.K_COORD_RPC, False),
    # ... asks only the coordinator's report/data/ckpt, hears only those replies
    ("worker-w1", "ingress", "query", P.coord_report("w1"), True),
    ("worker-w1", "ingress", "query", P.coord_data("ab" * 32), True),
    ("worker-w1", "ingress", "query", P.coord_ckpt("run-1", "ab" * 32), True),
    ("worker-w1", "egress", "reply", P.coord_ckpt("run-1", "ab" * 32), True),
    ("worker-w1", "ingress", "query", P.K_COORD_RPC, False),
    ("worker-w1", "ingress", "query", "angel/coord/**", False),
    ("worker-w1", "ingress", "query", P.worker_rpc("w2"), False),
    # ... serves only its own rpc
    ("worker-w1", "ingress", "declare_queryable", P.worker_rpc("w1"), True),
    ("worker-w1", "egress", "query", P.worker_rpc("w1"), True),
    ("worker-w1", "ingress", "reply", P.worker_rpc("w1"), True),
    ("worker-w1", "ingress", "declare_queryable", P.worker_probe("w1"), True),
    ("worker-w1", "egress", "query", P.worker_probe("w1"), True),
    ("worker-w1", "ingress", "declare_queryable", P.worker_rpc("w2"), False),
    ("worker-w1", "ingress", "declare_queryable", P.worker_probe("w2"), False),
    ("worker-w1", "ingress", "declare_queryable", P.K_WORKER_RPC, False),
    ("worker-w1", "ingress", "declare_queryable", P.K_COORD_RPC, False),
    ("worker-w1", "egress", "query", P.worker_rpc("w2"), False),
    # ... and listens to nothing
    ("worker-w1", "ingress", "declare_subscriber", "angel/**", False),
    ("worker-w1", "ingress", "declare_subscriber", P.worker_status("w1"), False),
    ("worker-w1", "egress", "put", P.worker_status("w2"), False),
    ("worker-w1", "ingress", "liveliness_query", "angel/alive/**", False),
    # the coordinator does what it needs
    ("coordinator", "ingress", "declare_queryable", P.K_COORD_RPC, True),
    ("coordinator", "ingress", "declare_subscriber", P.K_JOB_FITNESS, True),
    ("coordinator", "egress", "put", P.job_fitness("w1", "j"), True),
    ("coordinator", "ingress", "query", P.worker_rpc("w2"), True),
    ("coordinator", "ingress", "query", P.worker_probe("w2"), False),
    ("coordinator", "ingress", "declare_liveliness_subscriber", P.K_ALIVE_WORKER, True),
    ("coordinator", "egress", "liveliness_token", P.alive_trainer("w1", "j"), True),
    ("coordinator", "ingress", "put", "elsewhere/x", False),
    ("coordinator", "ingress", "put", P.K_EXECUTOR_ORDERS, True),
    ("coordinator", "ingress", "put", P.K_NETMAKER_ASKS, True),
    ("coordinator", "ingress", "declare_queryable", P.K_COORD_FINAL, True),
    ("coordinator", "ingress", "declare_subscriber", P.K_NETMAKER_MADE, True),
    # ... but speaks as no other module and serves no data sets (the NetMaker does)
    ("coordinator", "ingress", "put", P.K_NETMAKER_MADE, False),
    ("coordinator", "ingress", "put", P.K_EXECUTOR_DECISIONS, False),
    ("coordinator", "ingress", "put", P.module_status("executor"), False),
    ("coordinator", "ingress", "declare_queryable", P.K_COORD_DATA, False),
    ("coordinator", "ingress", "liveliness_token", P.alive_module("executor", "0"), False),
    ("coordinator", "ingress", "liveliness_token", P.alive_worker("w1"), False),
    # the NetMaker: hears asks, tells what it made, serves data, asks the Monitor for final states
    ("netmaker", "ingress", "declare_subscriber", P.K_NETMAKER_ASKS, True),
    ("netmaker", "egress", "put", P.K_NETMAKER_ASKS, True),
    ("netmaker", "ingress", "put", P.K_NETMAKER_MADE, True),
    ("netmaker", "ingress", "put", P.module_status("netmaker"), True),
    ("netmaker", "ingress", "declare_queryable", P.K_COORD_DATA, True),
    ("netmaker", "egress", "query", P.coord_data("ab" * 32), True),
    ("netmaker", "ingress", "reply", P.coord_data("ab" * 32), True),
    ("netmaker", "ingress", "query", P.coord_final("run-1"), True),
    ("netmaker", "egress", "reply", P.coord_final("run-1"), True),
    ("netmaker", "ingress", "liveliness_token", P.alive_module("netmaker", "7"), True),
    ("netmaker", "egress", "liveliness_token", P.alive_module("netmaker", "3"), True),
    ("netmaker", "ingress", "put", P.K_EXECUTOR_ORDERS, False),
    ("netmaker", "ingress", "put", P.K_EXECUTOR_DECISIONS, False),
    ("netmaker", "ingress", "put", P.module_status("executor"), False),
    ("netmaker", "ingress", "liveliness_token", P.alive_module("executor", "0"), False),
    ("netmaker", "ingress", "liveliness_token", P.K_ALIVE_COORDINATOR, False),
    ("netmaker", "ingress", "declare_queryable", P.K_COORD_RPC, False),
    ("netmaker", "ingress", "query", P.worker_rpc("w1"), False),
    ("netmaker", "ingress", "declare_subscriber", P.K_JOB_FITNESS, False),
    ("netmaker", "ingress", "query", P.coord_ckpt("run-1", "ab" * 32), False),
    # the Executor: hears orders and worker status, asks workers for their status, tells its decisions
    ("executor", "ingress", "declare_subscriber", P.K_EXECUTOR_ORDERS, True),
    ("executor", "egress", "put", P.K_EXECUTOR_ORDERS, True),
    ("executor", "egress", "put", P.worker_status("w2"), True),
    ("executor", "ingress", "put", P.K_EXECUTOR_DECISIONS, True),
    ("executor", "ingress", "query", P.worker_probe("w2"), True),
    ("executor", "egress", "reply", P.worker_probe("w2"), True),
    # ... but never assigns or controls work: that key is the Monitor's
    ("executor", "ingress", "query", P.worker_rpc("w2"), False),
    ("executor", "ingress", "declare_liveliness_subscriber", P.K_ALIVE_WORKER, True),
    ("executor", "egress", "liveliness_token", P.alive_worker("w1"), True),
    ("executor", "ingress", "put", P.K_NETMAKER_MADE, False),
    ("executor", "ingress", "put", P.K_NETMAKER_ASKS, False),
    ("executor", "ingress", "put", P.K_EXECUTOR_ORDERS, False),
    ("executor", "ingress", "declare_queryable", P.K_COORD_DATA, False),
    ("executor", "ingress", "declare_queryable", P.K_COORD_RPC, False),
    ("executor", "ingress", "declare_subscriber", P.K_JOB_FITNESS, False),
    ("executor", "ingress", "liveliness_token", P.alive_module("netmaker", "0"), False),
    # a worker speaks as no module
    ("worker-w1", "ingress", "put", P.K_EXECUTOR_ORDERS, False),
    ("worker-w1", "ingress", "put", P.K_EXECUTOR_DECISIONS, False),
    ("worker-w1", "ingress", "put", P.K_NETMAKER_MADE, False),
    ("worker-w1", "ingress", "put", P.K_NETMAKER_ASKS, False),
    ("worker-w1", "ingress", "put", P.module_status("executor"), False),
    ("worker-w1", "ingress", "liveliness_token", P.alive_module("executor", "0"), False),
    ("worker-w1", "ingress", "declare_queryable", P.K_COORD_DATA, False),
    ("worker-w1", "ingress", "declare_queryable", P.K_COORD_FINAL, False),
    ("worker-w1", "ingress", "query", P.coord_final("run-1"), False),
    # operators: the coordinator's rpc and presence, nothing else
    ("user-alice", "ingress", "query", P.K_COORD_RPC, True),
    ("user-alice", "egress", "reply", P.K_COORD_RPC, True),
    ("user-alice", "ingress", "liveliness_query", P.K_ALIVE_COORDINATOR, True),
    ("user-alice", "egress", "liveliness_token", P.alive_worker("w1"), True),
    ("user-alice", "ingress", "query", P.coord_ckpt("run-1", "ab" * 32), False),
    ("user-alice", "ingress", "declare_queryable", P.K_COORD_RPC, False),
    ("user-alice", "ingress", "put", P.worker_status("w1"), False),
    ("user-alice", "ingress", "declare_subscriber", P.K_JOB_FITNESS, False),
    # anyone else, and the revoked, get nothing
    ("user-mallory", "ingress", "query", P.K_COORD_RPC, False),
    ("worker-evil", "ingress", "put", P.worker_status("evil"), False),
    ("worker-gone", "ingress", "put", P.worker_status("gone"), False),
    ("worker-gone", "ingress", "declare_queryable", P.worker_rpc("gone"), False),
])
def test_acl_decisions(ident: str, flow: str, message: str, key: str, ok: bool) -> None:
    acl = S.acl_config(ROSTER, "cert")
    assert allowed(acl, ident, flow, message, key) is ok


def test_acl_shape_by_username_and_both() -> None:
    by_name = S.acl_config(ROSTER, "username")
    assert all("cert_common_names" not in s for s in by_name["subjects"])
    assert allowed(by_name, "worker-w2", "ingress", "put", P.worker_status("w2"), by="usernames")
    both = S.acl_config(ROSTER, "both")
    w1 = next(s for s in both["subjects"] if s["id"] == "worker-w1")
    assert w1 == {"id": "worker-w1", "cert_common_names": ["worker-w1"], "usernames": ["worker-w1"]}
    for part in ("rules", "subjects", "policies"):  # zenoh requires unique ids in each list
        ids = [x["id"] for x in both[part]]
        assert len(ids) == len(set(ids)), part
    json.dumps(both)  # travels as --config-json


def test_acl_without_operators_has_no_empty_subject() -> None:
    acl = S.acl_config(S.Roster(workers=("w1",)), "cert")
    assert {s["id"] for s in acl["subjects"]} == {"coordinator", "netmaker", "executor", "worker-w1"}
    for s in acl["subjects"]:
        assert all(v for k, v in s.items() if k != "id")  # zenoh rejects empty subject lists


# ----------------------------------------------------------------------------------------------
# builders
# ----------------------------------------------------------------------------------------------
def test_nothing_on_means_no_entries() -> None:
    s = S.SecuritySettings()
    assert not s.enabled
    assert S.router_config(s, ["tcp/127.0.0.1:7447"]) == {}
    assert S.client_config(s, "worker", "w1") == {}
    assert S.client_config(s, "operator") == {}
    assert S.secure_endpoints(["tcp/127.0.0.1:7447"], s) == ("tcp/127.0.0.1:7447",)


def test_router_config_with_certificates(lab: Path) -> None:
    s = S.SecuritySettings(tls=lab, workers=("w9",), operators=("bob",))
    listen = S.secure_endpoints(["tcp/0.0.0.0:7447"], s)
    assert listen == ("tls/0.0.0.0:7447",)
    c = S.router_config(s, listen)
    assert c["transport/link/tls/listen_certificate"] == str((lab / "router" / "cert.pem").resolve())
    assert c["transport/link/tls/listen_private_key"] == str((lab / "router" / "key.pem").resolve())
    assert c["transport/link/tls/root_ca_certificate"] == str((lab / "router" / "ca.pem").resolve())
    assert c["transport/link/tls/enable_mtls"] is True
    assert c["transport/link/tls/close_link_on_expiration"] is True
    assert "transport/auth/usrpwd/dictionary_file" not in c
    acl = c["access_control"]
    assert isinstance(acl, dict) and acl["enabled"] is True and acl["default_permission"] == "deny"
    names = {n for sub in acl["subjects"] for n in sub.get("cert_common_names", [])}
    assert names == {"coordinator", "netmaker", "executor", "worker-w1", "worker-w2", "worker-w9", "user-alice",
                     "user-bob"}
    assert all("usernames" not in sub for sub in acl["subjects"])
    json.dumps(c)


def test_router_config_with_passwords(pwlab: Path) -> None:
    c = S.router_config(S.SecuritySettings(tls=pwlab), ["tls/127.0.0.1:7447"])
    assert c["transport/auth/usrpwd/dictionary_file"] == str((pwlab / "users.txt").resolve())
    acl = c["access_control"]
    assert isinstance(acl, dict)
    w1 = next(sub for sub in acl["subjects"] if sub["id"] == "worker-w1")
    assert w1["cert_common_names"] == w1["usernames"] == ["worker-w1"]


def test_router_config_passwords_without_tls(tmp_path: Path) -> None:
    users = tmp_path / "users.txt"
    users.write_text("coordinator:a\nworker-w1:b\nuser-alice:c\n")
    s = S.SecuritySettings(users_file=users, workers=("w1",), operators=("alice",))
    c = S.router_config(s, ["tcp/127.0.0.1:7447"])
    assert not any(k.startswith("transport/link/tls") for k in c)
    acl = c["access_control"]
    assert isinstance(acl, dict)
    assert all("cert_common_names" not in sub for sub in acl["subjects"])
    assert S.router_config(s.model_copy(update={"acl": False}), ["tcp/127.0.0.1:7447"]).keys() == {
        "transport/auth/usrpwd/dictionary_file"}


def test_router_config_refuses_what_cannot_be_safe(lab: Path, tmp_path: Path) -> None:
    s = S.SecuritySettings(tls=lab)
    with pytest.raises(S.SecurityError, match="bypass TLS"):
        S.router_config(s, ["tls/0.0.0.0:7447", "tcp/0.0.0.0:7448"])
    with pytest.raises(S.SecurityError, match="needs certificates"):
        S.router_config(S.SecuritySettings(), ["tls/0.0.0.0:7447"])
    with pytest.raises(S.SecurityError, match="needs certificates"):
        S.secure_endpoints(["tls/h:1"], S.SecuritySettings())
    with pytest.raises(S.SecurityError, match="lets anyone"):
        S.router_config(S.SecuritySettings(tls=lab, mtls=False), ["tls/0.0.0.0:7447"])
    with pytest.raises(S.SecurityError, match="no such folder"):
        S.router_config(S.SecuritySettings(tls=tmp_path / "nope"), ["tls/0.0.0.0:7447"])


def test_router_config_with_own_acl_file(lab: Path, tmp_path: Path) -> None:
    f = tmp_path / "acl.yaml"
    f.write_text("access_control:\n  rules: [{id: r, permission: allow, messages: [put], key_exprs: ['x/**']}]\n"
                 "  subjects: [{id: s, usernames: [u]}]\n  policies: [{rules: [r], subjects: [s]}]\n")
    c = S.router_config(S.SecuritySettings(tls=lab, acl_file=f), ["tls/0.0.0.0:7447"])
    assert c["access_control"] == {"enabled": True, "default_permission": "deny",
                                   "rules": [{"id": "r", "permission": "allow", "messages": ["put"],
                                              "key_exprs": ["x/**"]}],
                                   "subjects": [{"id": "s", "usernames": ["u"]}],
                                   "policies": [{"rules": ["r"], "subjects": ["s"]}]}
    f.write_text("rules: []\n")
    with pytest.raises(S.SecurityError, match="needs rules, subjects and policies"):
        S.router_config(S.SecuritySettings(tls=lab, acl_file=f), ["tls/0.0.0.0:7447"])


def test_client_config_worker_from_lab_and_from_a_bundle(lab: Path) -> None:
    for tls in (lab, lab / "workers" / "w1"):
        c = S.client_config(S.SecuritySettings(tls=tls), "worker", "w1")
        b = (lab / "workers" / "w1").resolve()
        assert c == {"transport/link/tls/root_ca_certificate": str(b / "ca.pem"),
                     "transport/link/tls/enable_mtls": True,
                     "transport/link/tls/connect_certificate": str(b / "cert.pem"),
                     "transport/link/tls/connect_private_key": str(b / "key.pem")}
    coord = S.client_config(S.SecuritySettings(tls=lab), "coordinator")
    assert coord["transport/link/tls/connect_certificate"] == str((lab / "coordinator" / "cert.pem").resolve())


def test_local_endpoint_and_worker_id_from_a_bundle(lab: Path) -> None:
    assert S.local_endpoint("tls/0.0.0.0:7447") == "tls/localhost:7447"
    assert S.local_endpoint("tls/[::]:7447") == "tls/localhost:7447"
    assert S.local_endpoint("tls/10.1.2.3:7447") == "tls/10.1.2.3:7447"
    assert S.worker_id_from(S.SecuritySettings(tls=lab / "workers" / "w2")) == "w2"
    assert S.worker_id_from(S.SecuritySettings(tls=lab / "users" / "alice")) is None
    assert S.worker_id_from(S.SecuritySettings(tls=lab)) is None  # the lab: which worker? say --id
    assert S.worker_id_from(S.SecuritySettings()) is None


def test_client_config_catches_the_wrong_identity(lab: Path) -> None:
    with pytest.raises(S.SecurityError, match="is for worker-w1, but this worker is worker-w2"):
        S.client_config(S.SecuritySettings(tls=lab / "workers" / "w1"), "worker", "w2")
    with pytest.raises(S.SecurityError, match="worker id"):
        S.client_config(S.SecuritySettings(tls=lab), "worker")
    with pytest.raises(S.SecurityError, match="not a client"):
        S.client_config(S.SecuritySettings(tls=lab), "router")
    with pytest.raises(S.SecurityError, match=r"no cert\.pem"):
        S.client_config(S.SecuritySettings(tls=lab), "operator")  # which user? give a bundle
    with pytest.raises(S.SecurityError, match="bad/id"):
        S.client_config(S.SecuritySettings(tls=lab), "worker", "bad/id")


def test_each_module_has_its_own_certificate_and_password(lab: Path, pwlab: Path) -> None:
    for m in ("coordinator", "netmaker", "executor"):
        assert S.certificate_identity(lab / m / "cert.pem") == m
        extra = S.client_config(S.SecuritySettings(tls=lab), m)
        assert extra["transport/link/tls/connect_certificate"] == str((lab / m / "cert.pem").resolve())
        pw = S.client_config(S.SecuritySettings(tls=pwlab), m)
        assert pw["transport/auth/usrpwd/user"] == m
        assert pw["transport/auth/usrpwd/password"] == (pwlab / m / "password").read_text().strip()
    # a module started with another's bundle (copied to its machine) is told, before it connects
    with pytest.raises(S.SecurityError, match="is for coordinator, but this netmaker is netmaker"):
        S.client_config(S.SecuritySettings(tls=lab / "coordinator"), "netmaker")
    with pytest.raises(S.SecurityError, match="is for worker-w1, but this executor is executor"):
        S.client_config(S.SecuritySettings(tls=lab / "workers" / "w1"), "executor")


def test_a_lab_made_before_modules_had_certificates_is_told_how_to_add_them(tmp_path: Path) -> None:
    d = tmp_path / "old"
    S.init_lab(d, ["farm.example"])
    for m in ("netmaker", "executor"):  # what an older `angel certs init` made had neither
        for f in (d / m).iterdir():
            f.unlink()
        (d / m).rmdir()
    with pytest.raises(S.SecurityError, match=r"netmaker/cert\.pem.*angel certs modules DIR"):
        S.client_config(S.SecuritySettings(tls=d), "netmaker")
    coord = (d / "coordinator" / "cert.pem").read_bytes()
    made = S.issue_modules(d)
    assert [i.identity for i in made] == ["netmaker", "executor"]  # the Monitor's is kept
    assert (d / "coordinator" / "cert.pem").read_bytes() == coord
    assert S.issue_modules(d) == []
    assert [i.identity for i in S.issue_modules(d, force=True)] == ["coordinator", "netmaker", "executor"]
    assert mode(d / "executor" / "key.pem") == 0o600
    with pytest.raises(S.SecurityError, match="certs modules DIR --force"):
        S.revoke(d, "netmaker")


def test_client_config_operator_and_passwords(pwlab: Path, tmp_path: Path) -> None:
    alice = pwlab / "users" / "alice"
    c = S.client_config(S.SecuritySettings(tls=alice), "operator")
    assert c["transport/auth/usrpwd/user"] == "user-alice"  # from the certificate
    assert c["transport/auth/usrpwd/password"] == (alice / "password").read_text().strip()
    w = S.client_config(S.SecuritySettings(tls=pwlab), "worker", "w1")
    assert w["transport/auth/usrpwd/user"] == "worker-w1"
    pw = tmp_path / "pw"
    pw.write_text("s3cret\n")
    plain = S.client_config(S.SecuritySettings(username="user-bob", password_file=pw), "operator")
    assert plain == {"transport/auth/usrpwd/user": "user-bob", "transport/auth/usrpwd/password": "s3cret"}
    assert S.client_config(S.SecuritySettings(password=SecretStr(pw.read_text().strip())), "worker", "w3") == {
        "transport/auth/usrpwd/user": "worker-w3", "transport/auth/usrpwd/password": "s3cret"}
    with pytest.raises(S.SecurityError, match="known to the router as user-<name>"):
        S.client_config(S.SecuritySettings(username="bob", password_file=pw), "operator")
    with pytest.raises(S.SecurityError, match="by the user name worker-w1, not bob"):
        S.client_config(S.SecuritySettings(username="bob", password_file=pw), "worker", "w1")
    with pytest.raises(S.SecurityError, match="needs a password"):
        S.client_config(S.SecuritySettings(username="user-bob"), "operator")
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(S.SecurityError, match="empty"):
        S.client_config(S.SecuritySettings(username="user-bob", password_file=tmp_path / "empty"), "operator")


# ----------------------------------------------------------------------------------------------
# settings files
# ----------------------------------------------------------------------------------------------
def test_load_settings_toml_yaml_and_overrides(tmp_path: Path) -> None:
    (tmp_path / "a.toml").write_text('[security]\ntls = "certs"\nusername = "user-a"\npassword_file = "/abs/pw"\n'
                                     'workers = ["w1", "w2"]\n')
    s = S.load_settings(tmp_path / "a.toml")
    assert s.tls == tmp_path / "certs"  # relative to the file
    assert s.password_file == Path("/abs/pw")
    assert s.workers == ("w1", "w2") and s.mtls is True and s.acl is True
    o = S.load_settings(tmp_path / "a.toml", tls=Path("elsewhere"), username=None, mtls=False)
    assert o.tls == Path("elsewhere") and o.username == "user-a" and o.mtls is False
    (tmp_path / "b.yaml").write_text("tls: certs  # the lab\noperators: [alice]\nusers_file: users.txt\n")
    y = S.load_settings(tmp_path / "b.yaml")
    assert y.tls == tmp_path / "certs" and y.operators == ("alice",) and y.users_file == tmp_path / "users.txt"
    assert S.load_settings(None, tls="x") == S.SecuritySettings(tls=Path("x"))
    with pytest.raises(ValidationError, match="frozen"):
        s.tls = None


def test_load_settings_errors_name_file_and_field(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text('tls = "x"\ntsl = "y"\n')
    with pytest.raises(S.SecurityError, match=r"s\.toml: tsl: Extra inputs are not permitted"):
        S.load_settings(f)
    f.write_text("tls = \n")
    with pytest.raises(S.SecurityError, match="not valid TOML"):
        S.load_settings(f)
    g = tmp_path / "s.yaml"
    g.write_text("tls: [unclosed\n")
    with pytest.raises(S.SecurityError, match="not valid YAML"):
        S.load_settings(g)
    g.write_text("- a\n")
    with pytest.raises(S.SecurityError, match="expected a table"):
        S.load_settings(g)
    g.write_text("password: a\npassword_file: b\n")
    with pytest.raises(S.SecurityError, match="not both"):
        S.load_settings(g)
    g.write_text("workers: ['w/1']\n")
    with pytest.raises(S.SecurityError, match="workers"):
        S.load_settings(g)
    with pytest.raises(S.SecurityError, match="cannot read"):
        S.load_settings(tmp_path / "missing.toml")


def test_password_is_not_printed() -> None:
    s = S.SecuritySettings(username="user-a", password=SecretStr("hunter2"))
    assert "hunter2" not in repr(s) and "hunter2" not in str(s)


# ----------------------------------------------------------------------------------------------
# certificates
# ----------------------------------------------------------------------------------------------
def test_ca_and_router_certificate(lab: Path) -> None:
    ca = cert(lab / "ca.pem")
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca is True
    ku = ca.extensions.get_extension_for_class(x509.KeyUsage).value
    assert ku.key_cert_sign and ku.crl_sign
    assert ca.not_valid_after_utc - ca.not_valid_before_utc > dt.timedelta(days=3649)
    r = cert(lab / "router" / "cert.pem")
    r.verify_directly_issued_by(ca)
    assert S.certificate_identity(lab / "router" / "cert.pem") == "router"
    assert set(S.certificate_names(lab / "router" / "cert.pem")) == {
        "coordinator.lab.example", "localhost", "10.1.2.3", "127.0.0.1", "::1"}
    assert r.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value == x509.ExtendedKeyUsage(
        [ExtendedKeyUsageOID.SERVER_AUTH])
    assert r.extensions.get_extension_for_class(x509.BasicConstraints).value.ca is False
    assert r.extensions.get_extension_for_class(x509.KeyUsage).value.digital_signature
    now = dt.datetime.now(dt.UTC)
    assert r.not_valid_before_utc <= now < r.not_valid_after_utc
    assert dt.timedelta(days=824) < r.not_valid_after_utc - r.not_valid_before_utc <= dt.timedelta(days=826)
    assert (lab / "router" / "ca.pem").read_bytes() == (lab / "ca.pem").read_bytes()


def test_worker_and_user_certificates(lab: Path) -> None:
    ca = cert(lab / "ca.pem")
    for sub, cn in (("workers/w1", "worker-w1"), ("users/alice", "user-alice"), ("coordinator", "coordinator")):
        c = cert(lab / sub / "cert.pem")
        c.verify_directly_issued_by(ca)
        assert c.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == cn
        assert c.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value == x509.ExtendedKeyUsage(
            [ExtendedKeyUsageOID.CLIENT_AUTH])
        with pytest.raises(x509.ExtensionNotFound):
            c.extensions.get_extension_for_class(x509.SubjectAlternativeName)
        key_pem = (lab / sub / "key.pem").read_bytes()
        assert key_pem.startswith(b"-----BEGIN PRIVATE KEY-----")  # PKCS#8, unencrypted
        from cryptography.hazmat.primitives.serialization import load_pem_private_key

        key = load_pem_private_key(key_pem, None)
        assert isinstance(key, ec.EllipticCurvePrivateKey)
        assert key.public_key() == c.public_key()


def test_file_permissions(lab: Path, pwlab: Path) -> None:
    assert mode(lab) == 0o700
    assert mode(lab / "ca-key.pem") == 0o600
    assert mode(lab / "ca.pem") == 0o644
    for b in ("router", "coordinator", "workers/w1", "users/alice"):
        assert mode(lab / b) == 0o700
        assert mode(lab / b / "key.pem") == 0o600
        assert mode(lab / b / "cert.pem") == 0o644
    assert mode(pwlab / "users.txt") == 0o600
    assert mode(pwlab / "workers" / "w1" / "password") == 0o600
    assert not list(lab.rglob(".*.tmp-*"))


def test_roster_and_passwords(lab: Path, pwlab: Path) -> None:
    r = S.lab_roster(lab)
    assert r.workers == ("w1", "w2") and r.users == ("alice",) and not r.passwords
    assert r.hosts[:2] == ("coordinator.lab.example", "10.1.2.3")
    users = dict(line.split(":", 1) for line in (pwlab / "users.txt").read_text().splitlines())
    assert set(users) == {"coordinator", "netmaker", "executor", "worker-w1", "user-alice"}
    assert users["worker-w1"] == (pwlab / "workers" / "w1" / "password").read_text().strip()
    assert len(set(users.values())) == 5 and all(len(p) >= 32 for p in users.values())
    with pytest.raises(S.SecurityError, match="made without passwords"):
        S.issue_worker(lab, "w3", password=True)


def test_issue_refusals_and_revoke(tmp_path: Path) -> None:
    d = tmp_path / "lab"
    with pytest.raises(S.SecurityError, match="no lab CA here"):
        S.issue_worker(d, "w1")
    S.init_lab(d, ["h.example"], days=30)
    with pytest.raises(S.SecurityError, match="exists here already"):
        S.init_lab(d, ["h.example"])
    (tmp_path / "home").mkdir()
    (tmp_path / "home" / "notes.txt").write_text("mine")
    with pytest.raises(S.SecurityError, match="new or empty folder"):
        S.init_lab(tmp_path / "home", ["h.example"])
    with pytest.raises(S.SecurityError, match="neither a host name"):
        S.init_lab(tmp_path / "x", ["bad host!"])
    with pytest.raises(S.SecurityError, match="must be 1-56 letters"):
        S.issue_worker(d, "w*1")
    first = S.issue_worker(d, "w1", days=10)
    assert first.not_after - dt.datetime.now(dt.UTC) < dt.timedelta(days=10)
    serial = cert(first.bundle / "cert.pem").serial_number
    with pytest.raises(S.SecurityError, match="pass --force"):
        S.issue_worker(d, "w1")
    again = S.issue_worker(d, "w1", force=True)
    assert cert(again.bundle / "cert.pem").serial_number != serial
    roster = S.revoke(d, "worker-w1")
    assert roster.workers == () and roster.revoked == ("worker-w1",)
    assert not (d / "workers" / "w1").exists()
    with pytest.raises(S.SecurityError, match="was revoked"):
        S.issue_worker(d, "w1")
    with pytest.raises(S.SecurityError, match="never issued"):
        S.revoke(d, "user-nobody")
    with pytest.raises(S.SecurityError, match="revoke worker-<wid> or user-<name>"):
        S.revoke(d, "coordinator")
    # the router's roster skips revoked identities even when the settings list them
    acl = S.acl_config(S.read_roster(S.SecuritySettings(tls=d, workers=("w1",))), "cert")
    assert "worker-w1" not in {s["id"] for s in acl["subjects"]}


def test_certificates_leave_no_key_readable_under_a_loose_umask(tmp_path: Path) -> None:
    import os

    old = os.umask(0)
    try:
        S.init_lab(tmp_path / "lab", ["h.example"])
    finally:
        os.umask(old)
    assert mode(tmp_path / "lab" / "ca-key.pem") == 0o600
    assert mode(tmp_path / "lab" / "router" / "key.pem") == 0o600


# ----------------------------------------------------------------------------------------------
# angel certs (through a Typer app that registers it as angel.cli does)
# ----------------------------------------------------------------------------------------------
app = typer.Typer()


@app.callback()
def _root() -> None:
    """Test shell."""


app.command("certs")(certs_command)
runner = CliRunner()


def test_cli_init_worker_user_list_revoke(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, ["certs", "init", "certs", "--host", "coord.lab.example,192.168.1.10"])
    assert r.exit_code == 0, r.output
    assert "certs/ca-key.pem" in r.output and "keep it on this machine only" in r.output
    assert "angel up --tls certs --listen tls/0.0.0.0:7447" in r.output
    assert "--connect tls/coord.lab.example:7447" in r.output
    assert "192.168.1.10" in r.output and "127.0.0.1" in r.output
    r = runner.invoke(app, ["certs", "worker", "certs", "gpu-1"])
    assert r.exit_code == 0, r.output
    assert "certs/workers/gpu-1/" in r.output and "worker-gpu-1" in r.output
    assert "angel worker --tls angel-tls --id gpu-1 --connect tls/coord.lab.example:7447" in r.output
    assert "restart `angel up`" in r.output
    r = runner.invoke(app, ["certs", "user", "certs", "alice", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    assert out["identity"] == "user-alice" and out["password"] is None
    r = runner.invoke(app, ["certs", "list", "certs"])
    assert r.exit_code == 0 and "worker-gpu-1" in r.output and "user-alice" in r.output
    assert all(m in r.output for m in ("certs/netmaker", "certs/executor", "certs/coordinator"))
    r = runner.invoke(app, ["certs", "modules", "certs"])
    assert r.exit_code == 0 and "has its certificate already" in r.output
    r = runner.invoke(app, ["certs", "modules", "certs", "--force", "--json"])
    assert r.exit_code == 0 and [i["identity"] for i in json.loads(r.output)["issued"]] == [
        "coordinator", "netmaker", "executor"]
    r = runner.invoke(app, ["certs", "revoke", "certs", "worker-gpu-1"])
    assert r.exit_code == 0 and "Restart `angel up` now" in r.output
    r = runner.invoke(app, ["certs", "list", "certs", "--json"])
    assert json.loads(r.output)["revoked"] == ["worker-gpu-1"]


@pytest.mark.parametrize("args, message", [
    (["init", "d"], "init needs --host NAME"),
    (["worker", "d"], "worker needs a NAME"),
    (["worker", "d", "w1"], "no lab CA here"),
    (["revoke", "d"], "revoke needs the identity"),
    (["list", "d"], "no lab here"),
])
def test_cli_errors_are_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, args: list[str],
                                 message: str) -> None:
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, ["certs", *args])
    assert r.exit_code == 2, r.output
    assert r.stdout == ""
    assert re.fullmatch(r"error: .*\n", r.stderr) and message in r.stderr, r.stderr


# ----------------------------------------------------------------------------------------------
# the warning
# ----------------------------------------------------------------------------------------------
def test_open_endpoints_warning() -> None:
    assert S.open_endpoints_warning("tcp/127.0.0.1:7447", tls=False) is None
    assert S.open_endpoints_warning(["tcp/localhost:7447", "tcp/[::1]:7447"], tls=False) is None
    assert S.open_endpoints_warning("tcp/0.0.0.0:7447", tls=True) is None
    assert S.open_endpoints_warning("unixsock-stream//tmp/angel.sock", tls=False) is None
    w = S.open_endpoints_warning("tcp/0.0.0.0:7447", tls=False)
    assert w == ("tcp/0.0.0.0:7447 accepts unauthenticated, unencrypted connections from any host that can reach "
                 "port 7447: anyone there can submit, kill and restart nets, pose as a worker, and read every "
                 "data set and checkpoint — add --tls DIR (make DIR with `angel certs init DIR --host THIS-HOST`), "
                 "or listen on tcp/127.0.0.1:7447 only")
    w2 = S.open_endpoints_warning(["tcp/127.0.0.1:7447", "tcp/10.0.0.5:7448", "tcp/[::]:7449"], tls=False)
    assert w2 is not None
    lines = w2.splitlines()
    assert len(lines) == 2
    assert lines[0].startswith("tcp/10.0.0.5:7448 accepts unauthenticated, unencrypted connections from any host "
                               "that can reach 10.0.0.5:7448:")
    assert lines[1].startswith("tcp/[::]:7449 accepts") and "any host that can reach port 7449" in lines[1]
    assert S.open_endpoints_warning("tcp/lab-router.example:7447", tls=False) is not None
