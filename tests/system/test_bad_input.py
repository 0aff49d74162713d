"""Bad input at a real coordinator (``angel up``): data files that lie, reuse of runs that do not
exist, data that turns bad between a submit and a restart, and work heavy enough to freeze an
event loop. Each is refused with its reason before a run exists, or fails only its own run with
its reason; the coordinator keeps answering and the other runs go on.
"""

from __future__ import annotations

import io
import os
import textwrap
import threading
import zipfile
from pathlib import Path

import numpy as np
import pytest

from angel import protocol as P
from angel.local import LocalFarm
from angel.store import FileRunStore
from mammoth_core.data.edges import make_edges
from mammoth_core.data.npz import save_npz
from tests.system.conftest import wait_for

pytestmark = [pytest.mark.system, pytest.mark.timeout(240)]


def _good(path: Path) -> Path:
    return save_npz(make_edges(40, 40, seed=1), path)


def _nan(path: Path) -> Path:
    """A data set with one NaN among its training inputs (its headers are all in order)."""
    _good(path)
    with np.load(path) as z:
        arrays = {k: z[k].copy() for k in z.files}
    key = next(k for k in arrays if k.startswith("train/") and k != "train/targets")
    arrays[key][3, 2] = np.nan
    with open(path, "wb") as f:
        np.savez(f, **arrays)  # type: ignore[arg-type]
    return path


def _trillion(path: Path) -> Path:
    """A data set whose training-input header claims 10^12 rows (a 58 TiB allocation)."""
    tmp = _good(path.with_name("src-" + path.name))
    with zipfile.ZipFile(tmp) as zin, zipfile.ZipFile(path, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename.startswith("train/") and "targets" not in info.filename:
                buf = io.BytesIO()
                np.lib.format.write_array_header_1_0(buf, {"descr": "<f4", "fortran_order": False,
                                                           "shape": (10**12, 49)})
                data = buf.getvalue() + data[128:]
            zout.writestr(info, data)
    tmp.unlink()
    return path


def _descriptor(tmp: Path, name: str, data: str, epochs: int = 50) -> Path:
    p = tmp / f"{name}.yaml"
    p.write_text(textwrap.dedent(f"""\
        name: {name}
        data:
          d: {data}
        stages:
          s: {{kind: plain, data: d, hidden: [2], train: {{max_epochs: {epochs}, learning_rate: 0.1}}}}
        """))
    return p


@pytest.fixture
def farm(tmp_path: Path) -> LocalFarm:
    f = LocalFarm(tmp_path / "farm", 0, data_roots=(tmp_path,))
    f.start()
    yield f  # type: ignore[misc]
    f.stop()


def test_bad_data_and_missing_reuse_are_refused_before_a_run_exists(tmp_path: Path, farm: LocalFarm) -> None:
    fifo = tmp_path / "fifo.npz"
    os.mkfifo(fifo)
    cases = {
        "nan": (f"{{path: {_nan(tmp_path / 'nan.npz')}}}", "non-finite"),
        "trillion": (f"{{path: {_trillion(tmp_path / 'trillion.npz')}}}", "1,000,000,000,000"),
        "fifo": (f"{{path: {fifo}}}", "FIFO"),
    }
    client = farm.client()
    try:
        for name, (data, needle) in cases.items():
            reply = client.submit(_descriptor(tmp_path, name, data))
            assert not reply.ok, name
            text = "\n".join(reply.errors)
            assert "data.d.path" in text and needle in text, (name, text)
        reuse = tmp_path / "reuse.yaml"
        reuse.write_text(textwrap.dedent("""\
            name: reuse
            data: {edges: {generate: {scenario: edges, exemplars: 100, seed: 3}}}
            stages:
              t:
                kind: tasknet
                data: edges
                fenns: [{reuse: {run: no-such-run, net: f/49-3-1/lr0.1/r0, inputs: [retina]}}]
                hidden: [2]
            """))
        reply = client.submit(reuse)
        assert not reply.ok and any("no run no-such-run" in e for e in reply.errors), reply.errors
        assert FileRunStore(farm.runs / "runs").runs() == []
        assert client.status().coordinator["pid"]
    finally:
        client.close()
    assert "Traceback" not in (farm.log_dir / "coordinator.log").read_text()


def test_a_restart_never_dies_on_one_run(tmp_path: Path) -> None:
    """Runs are submitted with no worker, the coordinator stopped, and two runs' data files then
    damaged: one's header now claims 10^12 rows (the coordinator crashed at every start), the
    other holds a NaN. After a restart the first is shown failed with its reason, the second fails
    with its reason once its data is read, and the third resumes as if nothing happened."""
    files = {"big": _good(tmp_path / "big.npz"), "nan": _good(tmp_path / "nan.npz"), "ok": _good(tmp_path / "ok.npz")}
    runs = tmp_path / "farm"
    first = LocalFarm(runs, 0, data_roots=(tmp_path,))
    first.start()
    client = first.client()
    ids = {}
    try:
        for name, path in files.items():
            reply = client.submit(_descriptor(tmp_path, name, f"{{path: {path}}}"))
            assert reply.ok and reply.run_id, reply.errors
            ids[name] = reply.run_id
    finally:
        client.close()
        first.stop()
    _trillion(files["big"])
    _nan(files["nan"])
    for attempt in range(2):  # and a second restart after that
        farm = LocalFarm(runs, 0, data_roots=(tmp_path,))
        farm.start()
        client = farm.client()
        try:
            def states() -> dict[str, P.RunRow]:
                return {r.run_id: r for r in client.status(nets=False).runs}

            wait_for(lambda: states().get(ids["nan"], None) is not None and states()[ids["nan"]].state == "failed"
                     if attempt == 0 else ids["nan"] not in states(), timeout=60, what="the NaN run failed")
            if attempt == 0:  # waiting for a run that fails ends with it (it used to wait on forever)
                final = client.wait(ids["nan"], timeout=30)
                assert [r.state for r in final.runs if r.run_id == ids["nan"]] == ["failed"]
            rows = states()
            assert rows[ids["big"]].state == "failed" and "cannot resume" in rows[ids["big"]].message
            assert "1,000,000,000,000" in rows[ids["big"]].message
            assert rows[ids["ok"]].state == "running" and rows[ids["ok"]].queued == 1
            if attempt == 0:
                assert "non-finite" in rows[ids["nan"]].message
        finally:
            client.close()
            farm.stop()
        log = (farm.log_dir / "coordinator.log").read_text()
        assert "Traceback" not in log
    state = FileRunStore(runs / "runs").state(ids["nan"])
    assert state.status.value == "failed" and "non-finite" in state.reason
    assert all(r.phase.value == "failed" for r in state.nets.values())


def test_status_answers_while_data_is_prepared_and_descriptors_are_checked(tmp_path: Path, farm: LocalFarm) -> None:
    """Generating 100,000 exemplars takes seconds, and so does checking a huge descriptor: both
    happen off the coordinator's event loop, so `angel status` is answered meanwhile."""
    client = farm.client()
    try:
        big = client.submit(_descriptor(tmp_path, "big", "{generate: {scenario: edges, exemplars: 100000, seed: 1}}"))
        assert big.ok and big.run_id
        # its net arrives from the NetMaker a round trip after the submission; then its data is
        # generated for seconds, and the status is answered meanwhile
        def made() -> P.StatusReply | None:
            s = client.status(big.run_id)
            return s if s.runs[0].queued == 1 else None

        st = wait_for(made, timeout=30, what="the run's net made")
        assert st.coordinator["preparing_jobs"] == 1
        wait_for(lambda: client.status(nets=False).coordinator["preparing_jobs"] == 0, timeout=120,
                 what="the data prepared")

        huge = tmp_path / "huge.yaml"
        huge.write_text(_descriptor(tmp_path, "h", "{generate: {scenario: edges, exemplars: 100, seed: 1}}")
                        .read_text().replace("hidden: [2]", "hidden: [" + ", ".join(["2"] * 300_000) + "]"))
        replies: list[P.SubmitReply] = []
        t = threading.Thread(target=lambda: replies.append(client.submit(huge)), daemon=True)
        t.start()
        wait_for(lambda: client.status(nets=False) is not None and not replies and t.is_alive(), timeout=5,
                 what="a status answered while the descriptor is checked")
        t.join(60)
        assert replies and not replies[0].ok
    finally:
        client.close()
