"""The dashboard (the UI module) as its own process over Zenoh, beside a real farm: its JSON API
and event stream, its actions and their token, and the page itself in headless Chromium with the
network cut off (only the dashboard on 127.0.0.1 is reachable): a run submitted from the page
appears, its surface grows while it trains, a net killed from the page is ``killed`` in the
Monitor's status (once its bundle's result is in: the Monitor records a killed net's end with
it), and a malformed descriptor shows its error with line and field."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from angel.local import LocalFarm
from tests.system.conftest import REPO, wait_for

pytestmark = [pytest.mark.system, pytest.mark.timeout(300)]

TOKEN = "test-token-1"
GOOD = textwrap.dedent("""\
    name: from_the_page
    data:
      e: {generate: {scenario: edges, exemplars: 300, seed: 2}}
    stages:
      s:
        kind: plain
        data: e
        hidden: [2, 3, 4]
        repeats: 2
        train: {max_epochs: 80000, learning_rate: 0.1, eval_every: 20, checkpoint_every: 80000}
    """)
BAD = GOOD.replace("max_epochs: 80000", "max_epochs: -3")


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Dash:
    def __init__(self, farm: LocalFarm, log: Path) -> None:
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}/"
        self.log = log
        with open(log, "w") as err:  # the child holds its own copy of the file
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "angel.cli", "dashboard", "--connect", farm.endpoint, "--listen",
                 f"127.0.0.1:{self.port}", "--token", TOKEN],
                cwd=REPO, stdout=subprocess.DEVNULL, stderr=err, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        wait_for(lambda: "ready" in log.read_text(), timeout=60, what="the dashboard's ready line")
        line = log.read_text()
        assert f"{self.url}?token={TOKEN}" in line, line

    def get(self, path: str) -> Any:
        with urllib.request.urlopen(self.url.rstrip("/") + path, timeout=30) as r:
            return json.loads(r.read())

    def post(self, action: str, body: dict[str, Any], token: str | None = TOKEN) -> tuple[int, Any]:
        headers = {"content-type": "application/json", **({"x-angel-token": token} if token else {})}
        req = urllib.request.Request(f"{self.url}api/{action}", data=json.dumps(body).encode(), headers=headers,
                                     method="POST")
        try:
            with urllib.request.urlopen(req, timeout=60) as r:
                return r.status, json.loads(r.read())
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read())

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()


@pytest.fixture
def dash(tmp_path: Path) -> Iterator[tuple[LocalFarm, Dash]]:
    farm = LocalFarm(tmp_path / "farm", 1, threads=1)
    farm.start()
    client = farm.client()
    d = None
    try:
        farm.wait_for_workers(client, timeout=90)
        d = Dash(farm, tmp_path / "dashboard.log")
        yield farm, d
    finally:
        client.close()
        if d is not None:
            d.stop()
        farm.stop()


def _run_state(farm: LocalFarm, run_id: str, net_id: str) -> str | None:
    client = farm.client()
    try:
        for n in client.status(run_id).nets:
            if n.net_id == net_id:
                return n.state
        return None
    finally:
        client.close()


def test_the_api_serves_the_farm_and_carries_out_actions_with_the_token(dash: tuple[LocalFarm, Dash]) -> None:
    farm, d = dash
    page = urllib.request.urlopen(d.url, timeout=30).read().decode()
    assert not re.search(r"""(src|href)=["']?(https?:)?//""", page), "the page loads something from outside"
    st = wait_for(lambda: (s := d.get("/api/status"))["workers"] and s, timeout=30, what="the workers in the status")
    assert {m["name"] for m in st["modules"]} == {"netmaker", "executor", "monitor"}
    code, got = d.post("submit", {"descriptor": BAD, "filename": "bad.yaml"})
    assert code == 422 and got["errors"][0]["line"] == 10 and got["errors"][0]["field"] == "stages.s.train.max_epochs"
    code, got = d.post("submit", {"descriptor": GOOD, "filename": "good.yaml"}, token=None)
    assert code == 403 and not d.get("/api/status")["runs"]  # no token: nothing submitted
    code, got = d.post("submit", {"descriptor": GOOD, "filename": "good.yaml"})
    assert code == 200 and got["ok"], got
    run = got["run_id"]
    rows = wait_for(lambda: [r for r in d.get(f"/api/nets?run={run}&sort=net_id&desc=0&limit=4")["rows"]
                             if r["state"] == "running"], timeout=60, what="running nets")
    page1 = d.get(f"/api/nets?run={run}&sort=net_id&desc=0&limit=4")
    assert page1["total"] == 6 and [r["net_id"] for r in page1["rows"]] == sorted(r["net_id"] for r in page1["rows"])
    assert d.get(f"/api/nets?run={run}&q=49-3-1")["total"] == 2
    first = wait_for(lambda: (s := d.get(f"/api/surface?run={run}&stage=s"))["nets"] == 6 and s, timeout=60,
                     what="every net on the surface")
    assert first["hidden"] == [2, 3, 4]
    wait_for(lambda: d.get(f"/api/surface?run={run}&stage=s")["epochs"][-1] > first["epochs"][-1], timeout=60,
             what="the surface growing")
    victim = rows[0]["net_id"]
    code, got = d.post("kill", {"net": victim, "run": run}, token="wrong")
    assert code == 403
    code, got = d.post("kill", {"net": victim, "run": run})
    assert code == 200 and got["ok"], got
    # the Monitor records a killed net's end with its bundle's result (the others train on meanwhile)
    wait_for(lambda: _run_state(farm, run, victim) == "killed", timeout=90, what=f"{victim} killed")
    with urllib.request.urlopen(d.url + "api/events", timeout=30) as r:  # the stream says something at once
        head = r.read(200).decode()
    assert "event: update" in head


def test_the_page_submits_shows_errors_grows_its_surface_and_kills(dash: tuple[LocalFarm, Dash], tmp_path: Path) -> None:
    from tests.browser import Page

    farm, d = dash
    page = Page(tmp_path / "profile", "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
                "--proxy-server=127.0.0.1:9", "--proxy-bypass-list=127.0.0.1")  # only the dashboard is reachable
    try:
        page.goto(f"{d.url}?token={TOKEN}")
        page.wait("document.body.dataset.ready === '1'", what="the page's first load")
        page.wait("document.body.dataset.plots === '1'", what="plotly.js, served by the dashboard itself")
        assert page.eval("typeof Plotly") == "object"
        page.eval(f"document.getElementById('descriptor').value = {json.dumps(BAD)}; "
                  "document.getElementById('submit').click(); true")
        errors = page.wait("document.getElementById('submit-errors').textContent", what="the descriptor's error")
        assert "line 10" in errors and "stages.s.train.max_epochs" in errors, errors
        page.eval(f"document.getElementById('descriptor').value = {json.dumps(GOOD)}; "
                  "document.getElementById('submit').click(); true")
        result = page.wait("(/run (\\S+)/.exec(document.getElementById('submit-result').textContent) || [])[1]",
                           what="the submitted run's id")
        page.wait(f"document.querySelector('#runs tr[data-run=\"{result}\"]') !== null", what="the run's row")
        page.wait("Number(document.getElementById('surface').dataset.nets || 0) === 6", timeout=60,
                  what="the surface with every net")
        first = page.eval("document.getElementById('surface').data[0].x.slice(-1)[0]")
        page.wait(f"document.getElementById('surface').data[0].x.slice(-1)[0] > {first}", timeout=60,
                  what="the surface growing as epochs arrive")
        victim = page.wait("(document.querySelector('#nets button[data-kill]') || {}).dataset?.kill",
                           what="a kill button")
        page.eval(f"document.querySelector('#nets button[data-kill=\"{victim}\"]').click(); true")
        wait_for(lambda: _run_state(farm, result, victim) == "killed", timeout=90, what=f"{victim} killed")
        page.wait(f"(document.querySelector('#nets tr[data-net=\"{victim}\"]') || {{dataset: {{}}}}).dataset.state "
                  "=== 'killed'", timeout=30, what="the page showing it killed")
        shot = page.screenshot(tmp_path / "dashboard.png")
        print(f"screenshot: {shot}")
        assert shot.stat().st_size > 20_000
        assert not page.errors, page.errors
    finally:
        page.close()
