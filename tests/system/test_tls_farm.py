"""A whole farm over mutual TLS with the access list on: `angel certs`, `angel up --tls`,
`angel worker --tls`, `angel submit --tls`, as real processes; an operator without a certificate
of this lab is refused, and a run trains to the end."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from angel.store import FileRunStore
from tests.system.conftest import REPO, free_port, wait_for

pytestmark = [pytest.mark.system, pytest.mark.timeout(240)]
pytest.importorskip("cryptography")


def _angel(*args: str, timeout: float = 90) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "angel.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


def _labs(lab: Path, other: Path) -> None:
    """This lab (a worker w1 and an operator alice) and another lab (its operator mallory)."""
    for cmd in (["certs", "init", str(lab), "--host", "localhost"], ["certs", "worker", str(lab), "w1"],
                ["certs", "user", str(lab), "alice"], ["certs", "init", str(other), "--host", "localhost"],
                ["certs", "user", str(other), "mallory"]):
        out = _angel(*cmd)
        assert out.returncode == 0, out.stderr


def _spawn(logs: Path, name: str, *args: str) -> subprocess.Popen[bytes]:
    """An `angel` verb as a process of its own group, its output in ``logs/<name>.log``."""
    with open(logs / f"{name}.log", "wb") as f:
        return subprocess.Popen([sys.executable, "-m", "angel.cli", *args], cwd=REPO, stdout=f,
                                stderr=subprocess.STDOUT, start_new_session=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})


def test_a_tls_farm_trains_and_refuses_strangers(tmp_path: Path) -> None:
    lab, other = tmp_path / "lab", tmp_path / "other-lab"
    _labs(lab, other)
    port = free_port()
    runs = tmp_path / "runs"
    logs = tmp_path / "logs"
    logs.mkdir()
    procs: list[subprocess.Popen[bytes]] = []

    def spawn(name: str, *args: str) -> None:
        procs.append(_spawn(logs, name, *args))

    try:
        spawn("up", "up", "--tls", str(lab), "--listen", f"tls/127.0.0.1:{port}", "--runs", str(runs),
              "--data-root", str(tmp_path))
        spawn("worker", "worker", "--tls", str(lab / "workers" / "w1"), "--connect", f"tls/localhost:{port}",
              "--threads", "1", "--cache-dir", str(tmp_path / "cache"))
        desc = tmp_path / "d.yaml"
        desc.write_text(textwrap.dedent("""\
            name: tls
            data: {edges: {generate: {scenario: edges, exemplars: 200, seed: 4}}}
            stages: {s: {kind: plain, data: edges, hidden: [2, 3], train: {max_epochs: 100, learning_rate: 0.1}}}
            """))
        alice = ["--tls", str(lab / "users" / "alice"), "--connect", f"tls/localhost:{port}"]

        def worker_up() -> bool:
            out = _angel("status", "--json", *alice, timeout=60)
            return out.returncode == 0 and '"worker_id":"w1"' in out.stdout.replace(" ", "")

        wait_for(worker_up, timeout=90, every=1.0, what="worker w1 in `angel status` over TLS")
        out = _angel("submit", str(desc), "--wait", "--json", *alice, timeout=180)
        assert out.returncode == 0, out.stderr
        run_ids = FileRunStore(runs / "runs").runs()
        assert len(run_ids) == 1 and len(FileRunStore(runs / "runs").state(run_ids[0]).finished()) == 2
        # a stranger: a certificate from another lab, and no certificate at all
        stranger = _angel("status", "--tls", str(other / "users" / "mallory"), "--connect", f"tls/localhost:{port}",
                          timeout=60)
        assert stranger.returncode != 0 and "Traceback" not in stranger.stderr
        plain = _angel("status", "--connect", f"tcp/127.0.0.1:{port}", timeout=60)
        assert plain.returncode != 0
        # a non-loopback listen endpoint without TLS gets the warning that says what is open
        warn = subprocess.run([sys.executable, "-c", "from angel.security import open_endpoints_warning as w; "
                               "print(w(['tcp/0.0.0.0:7447'], tls=False))"], cwd=REPO, capture_output=True,
                              text=True)
        assert "unauthenticated" in warn.stdout and "7447" in warn.stdout
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        for p in procs:
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
        time.sleep(0.2)


def test_the_dashboard_acts_under_an_operator_s_identity_over_tls(tmp_path: Path) -> None:
    """With TLS on, the dashboard is a client like `angel status`: under an operator's certificate
    it sees the farm and submits and kills (with its own token); under another lab's certificate
    it reaches nothing, and says so on its page."""
    import json
    import urllib.error
    import urllib.request

    lab, other = tmp_path / "lab", tmp_path / "other-lab"
    _labs(lab, other)
    port, web, stranger_web = free_port(), free_port(), free_port()  # the router, the dashboards
    logs = tmp_path / "logs"
    logs.mkdir()
    procs: list[subprocess.Popen[bytes]] = []

    def spawn(name: str, *args: str) -> None:
        procs.append(_spawn(logs, name, *args))

    def get(port_: int, path: str) -> dict:  # type: ignore[type-arg]
        with urllib.request.urlopen(f"http://127.0.0.1:{port_}{path}", timeout=30) as r:
            return json.loads(r.read())  # type: ignore[no-any-return]

    def post(action: str, body: dict) -> tuple[int, dict]:  # type: ignore[type-arg]
        req = urllib.request.Request(f"http://127.0.0.1:{web}/api/{action}", data=json.dumps(body).encode(),
                                     headers={"content-type": "application/json", "x-angel-token": "tls-token"},
                                     method="POST")
        try:
            with urllib.request.urlopen(req, timeout=60) as r:
                return r.status, json.loads(r.read())
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read())

    try:
        spawn("up", "up", "--tls", str(lab), "--listen", f"tls/127.0.0.1:{port}", "--runs", str(tmp_path / "runs"))
        spawn("worker", "worker", "--tls", str(lab / "workers" / "w1"), "--connect", f"tls/localhost:{port}",
              "--threads", "1", "--cache-dir", str(tmp_path / "cache"))
        spawn("dashboard", "dashboard", "--tls", str(lab / "users" / "alice"), "--connect", f"tls/localhost:{port}",
              "--listen", f"127.0.0.1:{web}", "--token", "tls-token")
        spawn("stranger", "dashboard", "--tls", str(other / "users" / "mallory"), "--connect",
              f"tls/localhost:{port}", "--listen", f"127.0.0.1:{stranger_web}")

        def seen() -> bool:
            try:
                return any(w["worker_id"] == "w1" for w in get(web, "/api/status")["workers"] or [])
            except (OSError, ValueError):
                return False

        wait_for(seen, timeout=120, every=1.0, what="worker w1 on the dashboard over TLS")
        desc = textwrap.dedent("""\
            name: tls_dash
            data: {edges: {generate: {scenario: edges, exemplars: 200, seed: 4}}}
            stages: {s: {kind: plain, data: edges, hidden: [2, 3], train: {max_epochs: 100, learning_rate: 0.1}}}
            """)
        code, got = post("submit", {"descriptor": desc, "filename": "tls.yaml"})
        assert code == 200 and got["ok"], got
        wait_for(lambda: [r["state"] for r in get(web, "/api/status")["runs"]] == ["finished"], timeout=120,
                 every=1.0, what="the run submitted from the dashboard finished")

        stranger = procs[3]  # another lab's certificate: no session, and the dashboard says so and ends
        wait_for(lambda: stranger.poll() is not None, timeout=120, every=1.0, what="the stranger's dashboard to end")
        text = (logs / "stranger.log").read_text()
        assert stranger.returncode == 2 and "error:" in text and "Traceback" not in text, text[-2000:]
    finally:
        for p in procs:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        for p in procs:
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(10)
