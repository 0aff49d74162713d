"""``angel up`` supervises what it depends on: the router it started is restarted when it dies, and
one `angel up` serves a run store while a second stands by (no split brain, no empty run table,
no router taken down under the one that serves)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from angel.client import Client
from angel.local import LocalFarm, _router_pid, free_endpoint, local_farm
from angel.router import alive, reachable
from tests.system.conftest import wait_for


def _descriptor(tmp: Path) -> Path:
    p = tmp / "small.yaml"
    p.write_text(textwrap.dedent("""\
        name: small
        data:
          edges:
            generate: {scenario: edges, exemplars: 100, seed: 3}
        stages:
          edges:
            kind: plain
            data: edges
            hidden: [2, 3]
            train: {max_epochs: 300, learning_rate: 0.1, checkpoint_every: 50}
        """))
    return p


def _up(runs: Path, endpoint: str, log: Path) -> subprocess.Popen[bytes]:
    with open(log, "ab") as out:
        return subprocess.Popen([sys.executable, "-m", "angel.cli", "up", "--listen", endpoint, "--runs", str(runs)],
                                stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})


def _stop(p: subprocess.Popen[bytes]) -> None:
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGINT)
        try:
            p.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(10)


def test_a_router_killed_is_restarted_and_the_run_finishes(tmp_path: Path) -> None:
    with local_farm(tmp_path / "farm", 1, threads=1) as farm:
        client = farm.client()
        try:
            farm.wait_for_workers(client)
            old = _router_pid(farm.runs)
            assert old is not None
            os.kill(old, signal.SIGKILL)
            new = wait_for(lambda: (p := _router_pid(farm.runs)) not in (None, old) and alive(p) and p, timeout=30,
                           what="a new router")
            assert new != old
        finally:
            client.close()
        client = farm.client()  # the coordinator and the worker are back on the new router
        try:
            farm.wait_for_workers(client)
            reply = client.submit(_descriptor(tmp_path))
            assert reply.ok and reply.run_id is not None, reply
            final = client.wait(reply.run_id, timeout=180)
            assert [r.state for r in final.runs if r.run_id == reply.run_id] == ["finished"]
        finally:
            client.close()
        log = (farm.log_dir / "coordinator.log").read_text()
        assert f"the router (pid {old}) is gone" in log and f"router restarted: pid {new}" in log


def test_a_second_angel_up_on_one_store_stands_by_and_takes_over(tmp_path: Path) -> None:
    runs, endpoint = tmp_path / "farm", free_endpoint()
    runs.mkdir()
    first = _up(runs, endpoint, tmp_path / "first.log")
    second: subprocess.Popen[bytes] | None = None
    third: subprocess.Popen[bytes] | None = None
    client = Client((endpoint,), timeout=60)
    try:
        client.wait_for_coordinator(60)
        run = client.submit(_descriptor(tmp_path))
        assert run.ok and run.run_id is not None
        router = _router_pid(runs)
        second = _up(runs, endpoint, tmp_path / "second.log")
        wait_for(lambda: "standing by" in (tmp_path / "second.log").read_text(), timeout=60, what="the second to stand by")
        # only the first answers, every time, with the run it holds
        for _ in range(5):
            st = client.status()
            assert st.coordinator["pid"] == first.pid and [r.run_id for r in st.runs] == [run.run_id]
        _stop(second)  # a stand-by stopped takes nothing down with it
        assert second.returncode == 0 and alive(router) and reachable(endpoint)
        assert client.status().coordinator["pid"] == first.pid
        third = _up(runs, endpoint, tmp_path / "third.log")
        wait_for(lambda: "standing by" in (tmp_path / "third.log").read_text(), timeout=60, what="the third to stand by")
        os.killpg(first.pid, signal.SIGKILL)  # the serving one dies: the stand-by takes over
        first.wait(10)

        def answered_by_third() -> bool:
            try:
                return client.status().coordinator["pid"] == third.pid  # type: ignore[union-attr]
            except Exception:
                return False

        wait_for(answered_by_third, timeout=90, what="the stand-by to take over")
        st = client.status()
        assert [r.run_id for r in st.runs] == [run.run_id]
        assert "taking over" in (tmp_path / "third.log").read_text()
    finally:
        client.close()
        for p in (first, second, third):
            if p is not None:
                _stop(p)
        router = _router_pid(runs)
        if router is not None and alive(router):
            os.kill(router, signal.SIGKILL)
        time.sleep(0.1)


def test_the_farm_fixture_is_unchanged(tmp_path: Path) -> None:
    """LocalFarm stops what it started, the router included (the lease is released with it)."""
    farm = LocalFarm(tmp_path / "farm", 0)
    farm.start()
    client = farm.client()
    client.close()
    router = _router_pid(farm.runs)
    farm.stop()
    assert router is not None and not alive(router)
    assert farm.procs["coordinator"].returncode == 0
