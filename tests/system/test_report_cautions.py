"""A run that learns nothing is flagged: the NetMaker computes each data set's chance level (the
constant predictor's test SSE) when it makes it, the Monitor logs it in net_started, and
`angel report` says the stage's best net is no better than chance — in report.json, the HTML
and the terminal."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from angel import events as E
from angel.local import local_farm
from angel.store import FileRunStore
from tests.system.conftest import REPO

pytestmark = [pytest.mark.system, pytest.mark.timeout(240)]


def test_a_stage_at_chance_level_is_flagged_in_the_report(tmp_path: Path) -> None:
    desc = tmp_path / "stuck.yaml"
    desc.write_text(textwrap.dedent("""\
        name: stuck
        data: {edges: {generate: {scenario: edges, exemplars: 200, seed: 2}}}
        stages:
          s: {kind: plain, data: edges, hidden: [2, 3], train: {max_epochs: 60, learning_rate: 0.000001}}
        """))
    runs = tmp_path / "runs"
    with local_farm(runs, 1, threads=1) as farm:
        client = farm.client()
        try:
            farm.wait_for_workers(client)
            run = client.submit(desc)
            assert run.ok and run.run_id, run
            client.wait(run.run_id, timeout=180)
        finally:
            client.close()
    started = [ev for ev in FileRunStore(runs / "runs").replay(run.run_id) if isinstance(ev, E.NetStarted)]
    assert started and all(ev.constant_sse is not None and ev.constant_sse > 0 for ev in started)
    out = subprocess.run([sys.executable, "-m", "angel.cli", "report", run.run_id, "--runs", str(runs), "--out",
                          str(tmp_path / "report")], cwd=REPO, capture_output=True, text=True, timeout=180,
                         env={**os.environ, "COLUMNS": "200"})
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Before you trust the winners" in out.stdout and "no better than chance" in out.stdout
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    kinds = {c["kind"] for c in report["cautions"]}
    assert "chance_level" in kinds and "best_at_last_epoch" in kinds  # a rate this small: still creeping down
    assert 'id="cautions"' in (tmp_path / "report" / "report.html").read_text()
