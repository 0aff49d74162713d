"""The coordinator's disk fills up mid-run (simulated without root by lowering the coordinator
process's file-size limit, RLIMIT_FSIZE, so every write that grows a file fails as a full disk's
does): the run pauses with a clear reason, its Trainers keep what they cannot upload, nothing on
disk is corrupted, and when space returns the run resumes and finishes with every net exactly once.
"""

from __future__ import annotations

import resource
import time
from pathlib import Path

import pytest

from tests.system.conftest import wait_for
from tests.system.test_farm import Farm, _assert_complete, _descriptor, _running_net, farms  # noqa: F401

pytestmark = [pytest.mark.system, pytest.mark.timeout(300)]


def test_a_full_disk_pauses_the_run_and_it_resumes_when_space_returns(tmp_path: Path, farms: list[Farm]) -> None:
    desc = _descriptor(tmp_path, "disk", hidden="[2, 3, 4]", repeats=2, epochs=20000, exemplars=300,
                       checkpoint_every=1000, eval_every=50, max_bundle=2)
    farm = Farm(tmp_path / "farm", 2)
    farms.append(farm)
    run = farm.submit(desc)
    _running_net(farm, run, 1500)
    coordinator = farm.f.procs["coordinator"].pid
    _, hard = resource.prlimit(coordinator, resource.RLIMIT_FSIZE)
    resource.prlimit(coordinator, resource.RLIMIT_FSIZE, (1, hard))  # "no space left"
    try:
        row = wait_for(lambda: next((r for r in farm.client.status(run, nets=False).runs
                                     if r.state == "paused"), None), timeout=60, what="the run paused")
        assert "File too large" in row.message and run in row.message, row
        time.sleep(4)  # Trainers go on; their snapshots and results are refused and kept
        assert farm.client.status(run, nets=False).runs[0].state == "paused"
    finally:
        resource.prlimit(coordinator, resource.RLIMIT_FSIZE, (hard, hard))  # space returns
    farm.wait(run, timeout=200)
    _assert_complete(farm.store, run, 6)
    log = (farm.f.log_dir / "coordinator.log").read_text()
    assert f"run {run} resumed" in log  # (the line saying it paused could not be written: same disk)
    state = farm.store.state(run)
    assert state.segments >= 2  # reopened as after a restart: a new segment, the old one repaired
    assert all(n.best_test_error is not None for n in state.nets.values())


def test_an_unusable_run_store_at_start_is_a_clear_error(tmp_path: Path) -> None:
    """``angel up`` on a runs directory that is a file: a one-line error, no traceback."""
    import subprocess
    import sys

    from tests.system.conftest import REPO

    bad = tmp_path / "runs"
    bad.write_text("not a directory")
    out = subprocess.run([sys.executable, "-m", "angel.cli", "up", "--listen", "tcp/127.0.0.1:0", "--runs", str(bad)],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode != 0
    assert "Traceback" not in out.stderr and str(bad) in out.stderr, out.stderr
