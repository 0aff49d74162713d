"""Security over real zenoh sessions on 127.0.0.1: TLS with client certificates, user/password, and
the router's access-control list, enforced by a real router (``angel.bus.open_router`` with
``router_config``) against separate client sessions — messages inside one session bypass ACL, so
every party here has a session of its own. One test runs the router as its own process
(``python -m angel.router --config-json``), as ``angel up`` does.
"""

from __future__ import annotations

import json
import shutil
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from pydantic import SecretStr

pytest.importorskip("cryptography", reason="angel certs needs the cryptography package")

from angel import protocol as P
from angel import security as S
from angel.bus import Bus, BusConfig, BusError, Message, open_router
from angel.router import reachable
from tests.system.conftest import Procs, free_port, wait_for

pytestmark = [pytest.mark.system, pytest.mark.timeout(120)]

DENIED_WAIT = 1.0  # a query the router drops gets no reply: wait this long for none


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Certificates only: the coordinator, workers w1 and evil, operator alice; mallory issued, then revoked."""
    d = tmp_path_factory.mktemp("seclab") / "certs"
    S.init_lab(d, ["coordinator.lab.example"])
    for wid in ("w1", "evil"):
        S.issue_worker(d, wid)
    S.issue_user(d, "alice")
    S.issue_user(d, "mallory")
    shutil.copytree(d / "users" / "mallory", d.parent / "mallory")  # what she took home
    S.revoke(d, "user-mallory")  # her certificate still passes TLS; the ACL gives it nothing
    # a copy of the lab (same CA) issues w9, who is therefore never on the original's roster
    shutil.copytree(d, d.parent / "copy")
    S.issue_worker(d.parent / "copy", "w9")
    return d


@pytest.fixture(scope="module")
def stranger(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Another lab: its certificates are well formed but signed by a CA our router does not trust."""
    d = tmp_path_factory.mktemp("otherlab") / "certs"
    S.init_lab(d, ["coordinator.lab.example"])
    S.issue_worker(d, "w1")
    return d


@dataclass
class Farm:
    endpoint: str
    router: Bus
    buses: list[Bus] = field(default_factory=list)

    def client(self, extra: dict[str, object], endpoint: str | None = None) -> Bus:
        b = Bus(BusConfig(connect=(endpoint or self.endpoint,), connect_timeout_ms=0, extra=extra))
        self.buses.append(b)
        return b

    def close(self) -> None:
        for b in reversed(self.buses):
            b.close()
        self.router.close()


def _farm(settings: S.SecuritySettings) -> Iterator[Farm]:
    port = free_port()
    listen = S.secure_endpoints([f"tcp/127.0.0.1:{port}"], settings)
    router = open_router(listen, extra=S.router_config(settings, listen))
    scheme = listen[0].partition("/")[0]
    farm = Farm(f"{scheme}/localhost:{port}", router)  # a name in the router certificate's SAN
    try:
        yield farm
    finally:
        farm.close()


@pytest.fixture
def tls_farm(lab: Path) -> Iterator[Farm]:
    yield from _farm(S.SecuritySettings(tls=lab))


def worker_extra(bundle: Path, wid: str) -> dict[str, object]:
    return S.client_config(S.SecuritySettings(tls=bundle), "worker", wid)


class Coordinator:
    """Stands in for the coordinator: serves its keys, records what reaches it."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.got: list[Message] = []
        self.alive: dict[str, bool] = {}
        self.lock = threading.Lock()
        bus.subscribe(P.K_WORKER_STATUS, self._on)
        bus.subscribe(P.K_JOB_FITNESS, self._on)
        bus.watch("angel/alive/**", lambda k, a: self.alive.__setitem__(k, a))
        for key in (P.K_COORD_RPC, P.K_COORD_REPORT, P.K_COORD_CKPT):
            bus.serve(key, lambda r: b"from-coordinator")
        bus.announce(P.K_ALIVE_COORDINATOR)

    def _on(self, m: Message) -> None:
        with self.lock:
            self.got.append(m)

    def received(self, payload: bytes) -> list[str]:
        with self.lock:
            return [m.key for m in self.got if m.payload == payload]


def ok_payloads(replies: list) -> list[bytes]:  # type: ignore[type-arg]
    return [r.payload for r in replies if r.ok]


# ----------------------------------------------------------------------------------------------
# TLS and client certificates
# ----------------------------------------------------------------------------------------------
def test_mtls_lets_a_certified_worker_in_and_refuses_others(tls_farm: Farm, lab: Path, stranger: Path) -> None:
    coord = Coordinator(tls_farm.client(S.client_config(S.SecuritySettings(tls=lab), "coordinator")))
    w1 = tls_farm.client(worker_extra(lab / "workers" / "w1", "w1"))
    w1.serve(P.worker_rpc("w1"), lambda r: b"w1")
    time.sleep(0.2)
    w1.put(P.worker_status("w1"), b"hello")
    wait_for(lambda: coord.received(b"hello"), 10, what="w1's status at the coordinator")
    assert ok_payloads(coord.bus.query(P.worker_rpc("w1"), timeout=5)) == [b"w1"]
    # data sets are the NetMaker's to serve (its own identity), not the Monitor's
    netmaker = tls_farm.client(S.client_config(S.SecuritySettings(tls=lab), "netmaker"))
    netmaker.serve(P.K_COORD_DATA, lambda r: b"from-netmaker")
    coord.bus.serve(P.K_COORD_DATA, lambda r: b"from-coordinator")  # refused by the router
    time.sleep(0.2)
    assert ok_payloads(w1.query(P.coord_data("ab" * 32), timeout=5)) == [b"from-netmaker"]
    # also by IP address: 127.0.0.1 is in the router certificate
    w1b = tls_farm.client(worker_extra(lab / "workers" / "w1", "w1"), endpoint=tls_farm.endpoint.replace(
        "localhost", "127.0.0.1"))
    assert ok_payloads(w1b.query(P.coord_report("w1"), timeout=5)) == [b"from-coordinator"]

    ca_only = S.client_config(S.SecuritySettings(tls=lab / "workers" / "w1", mtls=False), "worker", "w1")
    assert "transport/link/tls/connect_certificate" not in ca_only
    with pytest.raises(BusError, match="cannot open"):
        tls_farm.client(ca_only)  # TLS, but no client certificate
    with pytest.raises(BusError, match="cannot open"):
        tls_farm.client(worker_extra(stranger / "workers" / "w1", "w1"))  # a certificate from another CA
    with pytest.raises(BusError, match="cannot open"):
        tls_farm.client({}, endpoint=tls_farm.endpoint.replace("tls/", "tcp/"))  # plain TCP to the TLS port


# ----------------------------------------------------------------------------------------------
# the access-control list: an intruder with a valid certificate
# ----------------------------------------------------------------------------------------------
def test_acl_confines_a_valid_worker_to_its_own_keys(tls_farm: Farm, lab: Path) -> None:
    coord = Coordinator(tls_farm.client(S.client_config(S.SecuritySettings(tls=lab), "coordinator")))
    w1 = tls_farm.client(worker_extra(lab / "workers" / "w1", "w1"))
    w1.serve(P.worker_rpc("w1"), lambda r: b"w1")
    w1.announce(P.alive_worker("w1"))
    evil = tls_farm.client(worker_extra(lab / "workers" / "evil", "evil"))
    heard: list[bytes] = []
    evil.subscribe("angel/**", lambda m: heard.append(m.payload))
    evil.serve(P.worker_rpc("w1"), lambda r: b"evil")  # pose as w1's rpc ...
    evil.serve(P.K_WORKER_RPC, lambda r: b"evil")
    evil.serve(P.K_COORD_RPC, lambda r: b"evil")  # ... and as the coordinator
    evil.announce(P.alive_worker("w2"))
    evil.announce(P.alive_trainer("w1", "fake-job"))
    time.sleep(0.3)

    for key in (P.worker_status("w1"), P.job_fitness("w1", "x"), "angel/fitness/w1/x", P.worker_status("w2")):
        evil.put(key, b"evil")
    evil.put(P.worker_status("evil"), b"evil-own")  # its own key: allowed (so the link itself works)
    w1.put(P.worker_status("w1"), b"w1-status")
    w1.put(P.job_fitness("w1", "job7"), b"w1-fitness")

    wait_for(lambda: coord.received(b"w1-status") and coord.received(b"w1-fitness")
             and coord.received(b"evil-own"), 10, what="the legitimate puts")
    assert coord.received(b"w1-status") == [P.worker_status("w1")]
    assert coord.received(b"evil-own") == [P.worker_status("evil")]
    # the coordinator asks w1 by name — only w1 answers. (A wildcard ask, angel/worker/*/rpc, reaches
    # no worker at all: each worker's egress rule covers its own key only, not the wildcard.)
    assert ok_payloads(coord.bus.query(P.worker_rpc("w1"), timeout=3)) == [b"w1"]
    assert ok_payloads(coord.bus.query(P.K_WORKER_RPC, timeout=DENIED_WAIT)) == []
    # the intruder may not ask the coordinator's rpc (submit/kill/restart), nor w1; w1 may not ask
    # the rpc either. (The intruder does hear its own queryables: same-session delivery, no router.)
    assert ok_payloads(evil.query(P.K_COORD_RPC, timeout=DENIED_WAIT)) == [b"evil"]
    assert set(ok_payloads(evil.query(P.worker_rpc("w1"), timeout=DENIED_WAIT))) == {b"evil"}
    assert w1.query(P.K_COORD_RPC, timeout=DENIED_WAIT) == []
    # an operator reaches the real coordinator only, and sees who is alive
    alice = tls_farm.client(S.client_config(S.SecuritySettings(tls=lab / "users" / "alice"), "operator"))
    assert ok_payloads(alice.query(P.K_COORD_RPC, timeout=5)) == [b"from-coordinator"]
    assert alice.alive("angel/alive/**") == [P.K_ALIVE_COORDINATOR, P.alive_worker("w1")]
    assert alice.query(P.coord_ckpt("run-1", "ab" * 32), timeout=DENIED_WAIT) == []  # checkpoints are for workers

    time.sleep(0.3)
    assert coord.received(b"evil") == []
    assert P.alive_worker("w2") not in coord.alive and P.alive_trainer("w1", "fake-job") not in coord.alive
    assert coord.alive.get(P.alive_worker("w1")) is True
    assert set(heard) <= {b"evil", b"evil-own"}  # the intruder heard nothing of the farm (only itself)
    # it sees no one alive but (sometimes: same-session, racy) its own tokens
    assert set(evil.alive("angel/alive/**")) <= {P.alive_trainer("w1", "fake-job"), P.alive_worker("w2")}


def test_acl_gives_a_revoked_or_unknown_identity_nothing(tls_farm: Farm, lab: Path) -> None:
    Coordinator(tls_farm.client(S.client_config(S.SecuritySettings(tls=lab), "coordinator")))
    mallory = tls_farm.client(S.client_config(S.SecuritySettings(tls=lab.parent / "mallory"), "operator"))
    assert mallory.query(P.K_COORD_RPC, timeout=DENIED_WAIT) == []  # revoked
    assert mallory.alive(P.K_ALIVE_COORDINATOR) == []
    w9 = tls_farm.client(worker_extra(lab.parent / "copy" / "workers" / "w9", "w9"))  # not on the roster
    assert w9.query(P.coord_report("w9"), timeout=DENIED_WAIT) == []
    alice = tls_farm.client(S.client_config(S.SecuritySettings(tls=lab / "users" / "alice"), "operator"))
    assert ok_payloads(alice.query(P.K_COORD_RPC, timeout=5)) == [b"from-coordinator"]


# ----------------------------------------------------------------------------------------------
# user/password
# ----------------------------------------------------------------------------------------------
def test_passwords_wrong_one_refused_at_open_and_acl_by_user_name(tmp_path: Path) -> None:
    users = tmp_path / "users.txt"
    users.write_text("coordinator:c-pass\nworker-w1:w1-pass\nuser-alice:a-pass\nuser-bob:b-pass\n")
    router = S.SecuritySettings(users_file=users, workers=("w1",), operators=("alice",))  # bob: no operator

    def extra(role: S.Role, password: str, wid: str | None = None, user: str | None = None) -> dict[str, object]:
        return S.client_config(S.SecuritySettings(username=user, password=SecretStr(password)), role, wid)

    for farm in _farm(router):
        Coordinator(farm.client(extra("coordinator", "c-pass")))
        with pytest.raises(BusError, match="cannot open"):
            farm.client(extra("worker", "guess", "w1"))  # wrong password
        with pytest.raises(BusError, match="cannot open"):
            farm.client(extra("operator", "c-pass", user="user-alice"))  # someone else's password
        with pytest.raises(BusError, match="cannot open"):
            farm.client({})  # no user at all
        w1 = farm.client(extra("worker", "w1-pass", "w1"))
        assert ok_payloads(w1.query(P.coord_report("w1"), timeout=5)) == [b"from-coordinator"]
        alice = farm.client(extra("operator", "a-pass", user="user-alice"))
        assert ok_payloads(alice.query(P.K_COORD_RPC, timeout=5)) == [b"from-coordinator"]
        bob = farm.client(extra("operator", "b-pass", user="user-bob"))  # authenticated, not an operator
        assert bob.query(P.K_COORD_RPC, timeout=DENIED_WAIT) == []


def test_certificates_and_passwords_together(tmp_path: Path) -> None:
    lab = tmp_path / "certs"
    S.init_lab(lab, ["farm.example"], password=True)
    S.issue_worker(lab, "w1")
    for farm in _farm(S.SecuritySettings(tls=lab)):
        coord = Coordinator(farm.client(S.client_config(S.SecuritySettings(tls=lab), "coordinator")))
        w1 = farm.client(worker_extra(lab / "workers" / "w1", "w1"))  # the bundle's password is used
        w1.put(P.worker_status("w1"), b"both")
        wait_for(lambda c=coord: c.received(b"both"), 10, what="w1's status")
        no_pw = worker_extra(lab / "workers" / "w1", "w1")
        no_pw["transport/auth/usrpwd/password"] = "wrong"
        with pytest.raises(BusError, match="cannot open"):
            farm.client(no_pw)


# ----------------------------------------------------------------------------------------------
# the router as its own process, configured the way angel up passes it (--config-json)
# ----------------------------------------------------------------------------------------------
def test_router_process_with_tls_and_acl(procs: Procs, lab: Path) -> None:
    settings = S.SecuritySettings(tls=lab)
    listen = S.secure_endpoints([f"tcp/127.0.0.1:{free_port()}"], settings)
    procs.start("router", "-m", "angel.router", "--listen", listen[0],
                "--config-json", json.dumps(S.router_config(settings, listen)))
    wait_for(lambda: reachable(listen[0]), 20, what="the router")
    endpoint = listen[0].replace("127.0.0.1", "localhost")
    with Bus(BusConfig(connect=(endpoint,), connect_timeout_ms=5000,
                       extra=S.client_config(settings, "coordinator"))) as cb:
        coord = Coordinator(cb)
        with Bus(BusConfig(connect=(endpoint,), connect_timeout_ms=5000,
                           extra=worker_extra(lab / "workers" / "evil", "evil"))) as evil, \
                Bus(BusConfig(connect=(endpoint,), connect_timeout_ms=5000,
                              extra=worker_extra(lab, "w1"))) as w1:
            evil.put(P.job_fitness("w1", "x"), b"evil")
            w1.put(P.job_fitness("w1", "x"), b"w1")
            wait_for(lambda: coord.received(b"w1"), 10, what="w1's fitness")
            time.sleep(0.3)
            assert coord.received(b"evil") == []
