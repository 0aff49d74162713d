"""The one atomic-write helper (mammoth_core.atomic): its contract, failures, concurrency."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import pytest

from mammoth_core import atomic
from mammoth_core.atomic import TEMP_MARKER, atomic_write, is_temp_name

ROOT = Path(__file__).resolve().parents[2]


def mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def leftovers(d: Path) -> list[str]:
    return sorted(n for n in os.listdir(d) if is_temp_name(n))


@pytest.fixture
def umask() -> Iterator[None]:
    """Restore the process umask after a test that changes it."""
    old = os.umask(0o022)
    os.umask(old)
    yield
    os.umask(old)


def test_bytes_and_str_content_default_mode(tmp_path: Path) -> None:
    p = tmp_path / "a.bin"
    assert atomic_write(p, b"\x00\x01data") == p
    assert p.read_bytes() == b"\x00\x01data"
    assert mode(p) == 0o644
    q = atomic_write(str(tmp_path / "b.txt"), "héllo\n")  # a str path too; str data as UTF-8
    assert isinstance(q, Path) and q.read_bytes() == "héllo\n".encode()
    assert sorted(os.listdir(tmp_path)) == ["a.bin", "b.txt"]


def test_replaces_an_existing_file(tmp_path: Path) -> None:
    p = tmp_path / "f"
    p.write_bytes(b"old and longer")
    atomic_write(p, b"new")
    assert p.read_bytes() == b"new"
    assert os.listdir(tmp_path) == ["f"]


@pytest.mark.usefixtures("umask")
@pytest.mark.parametrize("umask_value", [0o000, 0o022, 0o077])
def test_mode_is_exact_whatever_the_umask(tmp_path: Path, umask_value: int) -> None:
    os.umask(umask_value)
    atomic_write(tmp_path / "pub", b"x")
    atomic_write(tmp_path / "key", b"secret", mode=0o600)
    assert mode(tmp_path / "pub") == 0o644
    assert mode(tmp_path / "key") == 0o600


@pytest.mark.usefixtures("umask")
def test_a_private_file_is_private_from_its_creation(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    os.umask(0)
    seen: list[int] = []
    real_fchmod = os.fchmod

    def fchmod(fd: int, mode: int) -> None:  # the mode it was created with, before it is set exactly
        seen.append(stat.S_IMODE(os.fstat(fd).st_mode))
        real_fchmod(fd, mode)

    monkeypatch.setattr(os, "fchmod", fchmod)

    def write(f: IO[bytes]) -> None:  # while the secret is being written, before the rename
        (tmp,) = leftovers(tmp_path)
        seen.append(stat.S_IMODE((tmp_path / tmp).stat().st_mode))
        seen.append(stat.S_IMODE(os.fstat(f.fileno()).st_mode))
        f.write(b"secret")

    atomic_write(tmp_path / "key.pem", write, mode=0o600)
    assert seen == [0o600, 0o600, 0o600]
    assert (tmp_path / "key.pem").read_bytes() == b"secret"


def test_callback_streams_into_a_hidden_temp_file_beside_the_target(tmp_path: Path) -> None:
    p = tmp_path / "data.npz"
    names: list[str] = []

    def write(f: IO[bytes]) -> str:
        names.extend(os.listdir(tmp_path))
        for i in range(100):
            f.write(b"%d," % i)
        return "ignored"

    atomic_write(p, write)
    assert p.read_bytes() == b"".join(b"%d," % i for i in range(100))
    (tmp,) = names
    assert tmp.startswith(".data.npz" + TEMP_MARKER) and is_temp_name(tmp)
    assert str(os.getpid()) in tmp and str(threading.get_native_id()) in tmp
    assert os.listdir(tmp_path) == ["data.npz"]


def test_temp_names_differ_between_calls() -> None:
    assert len({atomic._temp_name("x") for _ in range(100)}) == 100


def test_is_temp_name() -> None:
    assert is_temp_name(".nets.jsonl.tmp-12-34-abcd")
    for name in ("nets.jsonl", "events-0001.mcap", ".hidden", "x.tmp-1", "report.tmp", "a.tmp"):
        assert not is_temp_name(name)


def test_data_and_directory_are_fsynced_around_the_rename(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        calls.append("fsync dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "fsync file")
        real_fsync(fd)

    def replace(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> None:
        calls.append("replace")
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    atomic_write(tmp_path / "f", b"x")
    assert calls == ["fsync file", "replace", "fsync dir"]


@pytest.mark.parametrize("existing", [True, False])
def test_a_failing_callback_leaves_the_target_and_no_temp_file(tmp_path: Path, existing: bool) -> None:
    p = tmp_path / "table.bin"
    if existing:
        p.write_bytes(b"the old version")

    def write(f: IO[bytes]) -> None:
        f.write(b"half of the new ")
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError, match="disk on fire"):
        atomic_write(p, write)
    assert leftovers(tmp_path) == []
    if existing:
        assert p.read_bytes() == b"the old version"
    else:
        assert not p.exists()


def test_an_interrupt_is_cleaned_up_too(tmp_path: Path) -> None:
    def write(f: IO[bytes]) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(tmp_path / "f", write)
    assert os.listdir(tmp_path) == []


def test_a_failing_rename_leaves_no_temp_file(tmp_path: Path) -> None:
    target = tmp_path / "d"
    (target / "inside").mkdir(parents=True)  # a non-empty directory cannot be replaced by a file
    with pytest.raises(OSError):
        atomic_write(target, b"x")
    assert leftovers(tmp_path) == [] and (target / "inside").is_dir()


def test_a_missing_directory_raises(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        atomic_write(tmp_path / "no" / "f", b"x")


def test_concurrent_writers_leave_one_complete_version(tmp_path: Path) -> None:
    p = tmp_path / "shared.bin"
    size, writers, rounds = 64 * 1024, 8, 15
    errors: list[BaseException] = []
    torn: list[bytes] = []
    done = threading.Event()
    start = threading.Barrier(writers + 1)

    def writer(k: int) -> None:
        chunk = bytes([k]) * 4096

        def write(f: IO[bytes]) -> None:  # streamed in pieces so that threads interleave
            for _ in range(size // len(chunk)):
                f.write(chunk)
                f.flush()

        try:
            start.wait()
            for _ in range(rounds):
                atomic_write(p, write)
        except BaseException as e:  # noqa: BLE001 - reported below
            errors.append(e)

    def reader() -> None:
        start.wait()
        while not done.is_set():
            try:
                blob = p.read_bytes()
            except FileNotFoundError:
                continue
            if len(blob) != size or blob.count(blob[:1]) != size:
                torn.append(blob[:16])

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(1, writers + 1)]
    r = threading.Thread(target=reader)
    for t in [*threads, r]:
        t.start()
    for t in threads:
        t.join()
    done.set()
    r.join()
    assert errors == [] and torn == []
    blob = p.read_bytes()
    assert len(blob) == size and blob[0] in range(1, writers + 1) and blob.count(blob[:1]) == size
    assert os.listdir(tmp_path) == ["shared.bin"]


_KILLED_WRITER = """
import os, signal, sys
from mammoth_core.atomic import atomic_write

def write(f):
    f.write(b"half")
    f.flush()
    os.kill(os.getpid(), signal.SIGKILL)

atomic_write(sys.argv[1], write)
"""


def test_a_writer_killed_before_its_rename_leaves_a_temp_file_the_store_removes(tmp_path: Path) -> None:
    """A ``kill -9`` cannot clean up: the run store recognises the helper's leftovers on open."""
    from angel.store import FileRunStore

    store = FileRunStore(tmp_path / "runs")
    store.create("r1", "x").close()
    run_dir = store.path("r1")
    before = sorted(os.listdir(run_dir))
    for target in (run_dir / "nets.jsonl", run_dir / "checkpoints" / "b-e000001-snapshot-0.safetensors"):
        proc = subprocess.run([sys.executable, "-c", _KILLED_WRITER, str(target)], cwd=ROOT, timeout=60)
        assert proc.returncode == -9
        assert len(leftovers(target.parent)) == 1
    (run_dir / ".events-0001.mcap.repair-123").write_bytes(b"from an older version")
    store.open("r1").close()
    assert leftovers(run_dir) == [] and leftovers(run_dir / "checkpoints") == []
    assert not (run_dir / ".events-0001.mcap.repair-123").exists()
    assert set(before) <= set(os.listdir(run_dir))
