"""Services say what they do: `angel up` prints one line when it serves (where to connect, the
run store, TLS, its modules), `angel worker` one when it is ready (id, slots, threads, speed,
policy), the Monitor logs each worker that joins, and jobs' starts and ends are logged at INFO;
`--log-file` and `--log-json` put every process's lines, the modules' too, in one JSON file."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import pytest

from angel.client import Client
from tests.system.conftest import Procs, free_port, wait_for

pytestmark = [pytest.mark.system, pytest.mark.timeout(240)]


def _json_lines(path: Path) -> list[dict[str, object]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []


def test_up_and_worker_say_when_they_are_ready_and_log_what_happens(tmp_path: Path, procs: Procs) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    runs, log = tmp_path / "runs", tmp_path / "logs" / "farm.jsonl"
    procs.start("up", "up", "--listen", ep, "--runs", str(runs), "--log-file", str(log), "--log-json")
    ready = wait_for(lambda: next((ln for ln in procs.log("up").splitlines() if "angel up ready:" in ln), None),
                     timeout=90, what="angel up's ready line on the terminal")
    assert f"listening at {ep} (TLS off), run store {runs}" in ready and f"angel worker --connect {ep}" in ready
    assert "executor pid" in ready and "netmaker pid" in ready
    lines = _json_lines(log)
    assert all({"time", "level", "logger", "pid", "message"} <= set(x) for x in lines)
    assert {x["logger"] for x in lines} >= {"angel.up", "angel.coordinator", "angel.executor", "angel.netmaker"}
    assert len({x["pid"] for x in lines}) >= 3  # the modules log into the same file, as JSON
    procs.start("worker", "worker", "--connect", ep, "--id", "w1", "--threads", "1", "--cache-dir",
                str(tmp_path / "cache"))
    said = wait_for(lambda: next((ln for ln in procs.log("worker").splitlines() if "worker w1 ready" in ln), None),
                    timeout=90, what="the worker's ready line")
    assert f"at {ep}: 1 slot x 1 torch thread, speed" in said and "(measured), policy always" in said
    assert " INFO " in said  # the worker logs plain text at INFO by default
    wait_for(lambda: any("worker w1 joined" in str(x["message"]) for x in _json_lines(log)), timeout=30,
             what="the Monitor to log w1 joining")
    desc = tmp_path / "d.yaml"
    desc.write_text(textwrap.dedent("""\
        name: lines
        data: {edges: {generate: {scenario: edges, exemplars: 100, seed: 1}}}
        stages: {s: {kind: plain, data: edges, hidden: [2], train: {max_epochs: 50, learning_rate: 0.1}}}
        """))
    with Client((ep,), timeout=60) as client:
        assert [(w.worker_id, w.threads) for w in client.status(nets=False).workers] == [("w1", 1)]
        run = client.submit(desc)
        assert run.ok and run.run_id, run
        client.wait(run.run_id, timeout=120)
    def ended() -> str | None:
        t = procs.log("worker")
        return t if " done at epoch 50" in t else None

    text = wait_for(ended, timeout=30, what="the worker to log the job's end")
    assert f"of run {run.run_id} started: 1 net" in text
