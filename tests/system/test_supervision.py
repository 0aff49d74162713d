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

from angel import protocol as P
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


def _stop_all(runs: Path, *procs: subprocess.Popen[bytes] | None) -> None:
    """Stop what a test started, then the router its store names (by pid), if one is left."""
    for p in procs:
        if p is not None:
            _stop(p)
    router = _router_pid(runs)
    if router is not None and alive(router):
        os.kill(router, signal.SIGKILL)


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
        _stop_all(runs, first, second, third)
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


def _three_modules(client: Client) -> P.StatusReply:
    """The status once every module is heard from."""
    def three() -> P.StatusReply | None:
        s = client.status()
        return s if len(s.modules) == 3 else None

    return wait_for(three, timeout=60, what="three modules in the status")  # type: ignore[no-any-return]


def _finished_once(runs: Path, run_id: str) -> dict[str, int]:
    from angel import events as E
    from angel.store import FileRunStore

    count: dict[str, int] = {}
    for ev in FileRunStore(runs / "runs").replay(run_id):
        if isinstance(ev, E.NetFinished):
            for r in ev.results:
                count[r.net_id] = count.get(r.net_id, 0) + 1
    return count


def test_the_executor_is_a_process_of_its_own_restarted_when_killed_with_one_copy_serving(tmp_path: Path) -> None:
    desc = _descriptor(tmp_path)
    desc.write_text(desc.read_text().replace("hidden: [2, 3]", "hidden: [2, 3, 4, 5]\n    repeats: 2")
                    .replace("max_epochs: 300", "max_epochs: 3000") + "max_bundle: 2\n")
    with local_farm(tmp_path / "farm", 2, threads=1) as farm:
        client = farm.client()
        spare: subprocess.Popen[bytes] | None = None
        try:
            farm.wait_for_workers(client)
            st = _three_modules(client)
            rows = {m.name: m for m in st.modules}
            assert [m.name for m in st.modules] == ["netmaker", "executor", "monitor"]
            first = rows["executor"].pid
            assert len({m.pid for m in st.modules}) == 3 and rows["monitor"].pid == st.coordinator["pid"]
            assert all(m.heartbeat_age < 10 for m in st.modules)
            run = client.submit(desc)
            assert run.ok and run.run_id is not None, run
            wait_for(lambda: any(n.state == "running" for n in client.status().nets), timeout=60, what="a net running")
            os.kill(first, signal.SIGKILL)  # mid-run: angel up starts another, which rebuilds from the Monitor

            def executor_pid() -> int | None:
                mods = {m.name: m for m in client.status().modules}
                return mods["executor"].pid if "executor" in mods else None

            second = wait_for(lambda: (p := executor_pid()) not in (None, first) and p, timeout=30,
                              what="a new executor")
            # a copy started by mistake stands by while the other serves ...
            log = tmp_path / "spare.log"
            with open(log, "ab") as out:
                spare = subprocess.Popen([sys.executable, "-m", "angel.executor_server", "--connect", farm.endpoint],
                                         stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
            wait_for(lambda: "stands by" in log.read_text(), timeout=30, what="the copy to stand by")
            assert executor_pid() == second
            # ... and serves once the other is gone (angel up's new one is younger: it stands by)
            os.kill(second, signal.SIGKILL)
            wait_for(lambda: executor_pid() == spare.pid, timeout=30, what="the copy to serve")  # type: ignore[union-attr]
            final = client.wait(run.run_id, timeout=300)
            assert [r.state for r in final.runs if r.run_id == run.run_id] == ["finished"]
            once = _finished_once(farm.runs, run.run_id)
            assert len(once) == 8 and set(once.values()) == {1}, once
        finally:
            client.close()
            if spare is not None and spare.poll() is None:
                os.killpg(spare.pid, signal.SIGKILL)
                spare.wait(10)
        text = (farm.log_dir / "coordinator.log").read_text()
        assert f"the executor (pid {first}) exited with signal 9" in text


def _curves(runs: Path, run_id: str) -> dict[str, list[str]]:
    from angel.store import FileRunStore

    store = FileRunStore(runs / "runs")
    table = store.fitness(run_id)
    return {n.net_id: [repr(float(x)) for x in (*table.curve(n.net_id).train_error, *table.curve(n.net_id).test_error)]
            for n in store.nets(run_id)}


def test_the_netmaker_killed_mid_run_is_restarted_and_chooses_each_net_once(tmp_path: Path) -> None:
    """The NetMaker is asked for two nets at a time; SIGKILLed after the first are chosen, a new
    one is told the run from the Monitor's record and goes on: every net chosen and finished once,
    curves as a run without the fault has them."""
    from angel import events as E
    from angel.store import FileRunStore

    desc = _descriptor(tmp_path)
    desc.write_text(desc.read_text().replace("hidden: [2, 3]", "hidden: [2, 3, 4, 5]\n    repeats: 2")
                    .replace("max_epochs: 300", "max_epochs: 2000") + "max_bundle: 1\nconcurrency: 2\n")
    with local_farm(tmp_path / "farm", 2, threads=1) as farm:
        client = farm.client()
        try:
            farm.wait_for_workers(client)
            st = _three_modules(client)
            first = {m.name: m for m in st.modules}["netmaker"].pid
            run = client.submit(desc)
            assert run.ok and run.run_id is not None, run
            wait_for(lambda: any(n.state == "running" for n in client.status().nets), timeout=60, what="a net running")
            os.kill(first, signal.SIGKILL)

            def netmaker_pid() -> int | None:
                mods = {m.name: m for m in client.status().modules}
                return mods["netmaker"].pid if "netmaker" in mods else None

            wait_for(lambda: netmaker_pid() not in (None, first), timeout=60, what="a new netmaker")
            final = client.wait(run.run_id, timeout=300)
            assert [r.state for r in final.runs if r.run_id == run.run_id] == ["finished"]
            chosen = [n.net_id for ev in FileRunStore(farm.runs / "runs").replay(run.run_id)
                      if isinstance(ev, E.NetsChosen) for n in ev.nets]
            assert len(chosen) == 8 and len(set(chosen)) == 8, chosen
            once = _finished_once(farm.runs, run.run_id)
            assert len(once) == 8 and set(once.values()) == {1}, once
            again = client.submit(desc)  # the same descriptor, no fault
            assert again.ok and again.run_id is not None
            client.wait(again.run_id, timeout=300)
            assert _curves(farm.runs, run.run_id) == _curves(farm.runs, again.run_id)
        finally:
            client.close()
        text = (farm.log_dir / "coordinator.log").read_text()
        assert f"the netmaker (pid {first}) exited with signal 9" in text


def test_each_module_runs_on_its_own_at_a_site_router(tmp_path: Path) -> None:
    """A site that puts its modules on different machines starts each by hand at its router:
    ``angel monitor``, ``angel netmaker``, ``angel executor`` and a worker. A run finishes, and
    ``angel status`` shows the three modules, each the process that was started for it."""
    from angel.local import stop_processes

    ep, runs = free_endpoint(), tmp_path / "runs"
    runs.mkdir()
    desc = _descriptor(tmp_path)
    procs: dict[str, subprocess.Popen[bytes]] = {}
    client = None
    try:
        with open(tmp_path / "router.log", "ab") as out:  # the site's router
            procs["router"] = subprocess.Popen([sys.executable, "-m", "angel.router", "--listen", ep], stdout=out,
                                               stderr=subprocess.STDOUT, start_new_session=True)
        wait_for(lambda: reachable(ep), timeout=30, what="the router")
        for name, args in (("monitor", ["monitor", "--connect", ep, "--runs", str(runs)]),
                           ("netmaker", ["netmaker", "--connect", ep, "--data-dir", str(tmp_path / "netmaker")]),
                           ("executor", ["executor", "--connect", ep]),
                           ("worker", ["worker", "--connect", ep, "--id", "w1", "--threads", "1",
                                       "--cache-dir", str(tmp_path / "cache")])):
            with open(tmp_path / f"{name}.log", "ab") as out:
                procs[name] = subprocess.Popen([sys.executable, "-m", "angel.cli", *args], stdout=out,
                                               stderr=subprocess.STDOUT, start_new_session=True,
                                               env={**os.environ, "PYTHONUNBUFFERED": "1"})
        client = Client((ep,), timeout=60)
        client.wait_for_coordinator(60)

        st = _three_modules(client)
        assert {m.name: m.pid for m in st.modules} == {n: procs[n].pid for n in ("netmaker", "executor", "monitor")}
        run = client.submit(desc)
        assert run.ok and run.run_id is not None, run
        final = client.wait(run.run_id, timeout=300)
        assert [r.state for r in final.runs if r.run_id == run.run_id] == ["finished"]
        assert set(_finished_once(runs, run.run_id).values()) == {1}
    finally:
        if client is not None:
            client.close()
        stop_processes([procs[n] for n in ("worker", "executor", "netmaker", "monitor", "router") if n in procs],
                       timeout=30.0)
    assert all(p.returncode is not None for p in procs.values())


def test_a_lock_file_deleted_lets_a_second_angel_up_in_and_the_first_steps_down_for_it(tmp_path: Path) -> None:
    """The flock alone is not the lease: with its file deleted (a "stale lock" cleaned by hand; a
    network file system that does not enforce flock) a second `angel up` takes the store. The
    lease file's fencing token decides: the first stops writing and serving at once, leaves the
    router the second adopted, and the second resumes the run: every net finished once."""
    import json

    from angel.store import iter_log

    runs, endpoint = tmp_path / "farm", free_endpoint()
    runs.mkdir()
    desc = _descriptor(tmp_path)
    # long enough to be running still when the second takes over (about 6 s after the first net
    # runs): at 4,000 epochs warm Trainers finished it first in CI, and the second had no open run
    desc.write_text(desc.read_text().replace("max_epochs: 300", "max_epochs: 40000")
                    .replace("checkpoint_every: 50", "checkpoint_every: 500"))
    first = _up(runs, endpoint, tmp_path / "first.log")
    second: subprocess.Popen[bytes] | None = None
    worker: subprocess.Popen[bytes] | None = None
    client = Client((endpoint,), timeout=60)
    try:
        client.wait_for_coordinator(60)
        with open(tmp_path / "worker.log", "ab") as out:
            worker = subprocess.Popen([sys.executable, "-m", "angel.cli", "worker", "--connect", endpoint,
                                       "--threads", "1", "--cache-dir", str(tmp_path / "cache")],
                                      stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        run = client.submit(desc)
        assert run.ok and run.run_id is not None, run
        wait_for(lambda: any(n.state == "running" for n in client.status().nets), timeout=90, what="a net running")
        router = _router_pid(runs)
        (runs / "coordinator.lock").unlink()
        second = _up(runs, endpoint, tmp_path / "second.log")
        try:
            first.wait(90)  # it steps down by itself
        except subprocess.TimeoutExpired:  # say why: this failed once in six local runs, uncaught
            raise AssertionError("the first angel up did not step down within 90 s\n--- first:\n"
                                 + (tmp_path / "first.log").read_text()[-4000:] + "\n--- second:\n"
                                 + (tmp_path / "second.log").read_text()[-4000:]) from None
        text = (tmp_path / "first.log").read_text()
        assert first.returncode != 0 and "took the run store" in text and "stopped serving" in text, text[-3000:]
        lease = json.loads((runs / "coordinator.json").read_text())
        assert lease["pid"] == second.pid and lease["token"] == 2
        assert router is not None and alive(router) and reachable(endpoint)  # the second's router now

        last: list[str] = ["nothing asked yet"]

        def answered_by_second() -> bool:
            try:
                st = client.status()
            except Exception as e:
                last[0] = f"status failed: {type(e).__name__}: {e}"
                return False
            last[0] = f"answered by pid {st.coordinator['pid']}, runs {[(r.run_id, r.state) for r in st.runs]}"
            return st.coordinator["pid"] == second.pid and [r.run_id for r in st.runs] == [run.run_id]  # type: ignore[union-attr]

        try:
            wait_for(answered_by_second, timeout=90, what="the second to serve the run")
        except AssertionError as e:  # say why: this failed twice in the full suite, never alone
            raise AssertionError(f"{e}; last: {last[0]} (second pid {second.pid})\n--- first:\n"
                                 + (tmp_path / "first.log").read_text()[-3000:] + "\n--- second:\n"
                                 + (tmp_path / "second.log").read_text()[-6000:]) from None
        final = client.wait(run.run_id, timeout=300)
        assert [r.state for r in final.runs if r.run_id == run.run_id] == ["finished"]
        once = _finished_once(runs, run.run_id)
        assert len(once) == 2 and set(once.values()) == {1}, once
        # nothing the first wrote is later than the second's lease (a batch checked just before it
        # may land a moment after)
        writer: dict[int, int] = {}
        late = []
        for rec in iter_log(runs / "runs" / run.run_id):
            pid = getattr(rec.event, "pid", None)
            if rec.event.kind in ("run_created", "run_resumed") and isinstance(pid, int):
                writer[rec.segment] = pid
            if writer.get(rec.segment) == first.pid and rec.log_time > lease["since"] * 1e9 + 0.1e9:
                late.append(rec.event.kind)
        assert not late, f"the first wrote {len(late)} events after it lost the lease: {late[:5]}"
        assert writer and second.pid in writer.values()
    finally:
        client.close()
        _stop_all(runs, worker, first, second)
