"""Bad data files are descriptor problems at ``data.<name>.path``, found by ``angel validate``/``plan``.

Values (NaN, Inf) are read only when data is verified: ``load`` (the CLI) does, ``loads`` does on
request. Files cut short, headers that lie and things that are not files are caught either way.
"""

from __future__ import annotations

import io
import os
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from angel.cli import app
from angel.descriptor import load, loads
from angel.exceptions import DescriptorError
from mammoth_core.data.edges import make_edges
from mammoth_core.data.npz import save_npz

runner = CliRunner()

TEXT = "data:\n  d: {path: PATH}\nstages:\n  s: {kind: plain, data: d, hidden: [2]}\n"


def _good(folder: Path) -> Path:
    return save_npz(make_edges(20, 20), folder / "good.npz")  # one modality, retina (49), one target


def _edited(folder: Path, change: Callable[[dict[str, np.ndarray]], None]) -> Path:
    with np.load(_good(folder)) as z:
        arrays = {k: z[k].copy() for k in z.files}
    change(arrays)
    np.savez(folder / "bad.npz", **arrays)
    return folder / "bad.npz"


def _member(folder: Path, member: str, change: Callable[[bytes], bytes]) -> Path:
    """The good file with one zip member's bytes replaced (zipfile records the new size)."""
    with zipfile.ZipFile(_good(folder)) as zin, zipfile.ZipFile(folder / "bad.npz", "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            zout.writestr(info, change(data) if info.filename == member else data)
    return folder / "bad.npz"


def _claims(shape: tuple[int, ...]) -> Callable[[bytes], bytes]:
    """A .npy member whose header claims ``shape`` while keeping the original, smaller, data."""
    def change(member: bytes) -> bytes:
        buf = io.BytesIO()
        np.lib.format.write_array_header_1_0(buf, {"descr": "<f4", "fortran_order": False, "shape": shape})
        return buf.getvalue() + member[128:]  # np.savez's version 1.0 headers are 128 bytes
    return change


def _nan(a: dict[str, np.ndarray]) -> None:
    a["train/retina"][3, 5] = np.nan


def _inf(a: dict[str, np.ndarray]) -> None:
    a["test/targets"][1, 0] = np.inf


def _fifo(folder: Path) -> Path:
    os.mkfifo(folder / "pipe.npz")
    return folder / "pipe.npz"


def _dir(folder: Path) -> Path:
    (folder / "d.npz").mkdir()
    return folder / "d.npz"


def _dev_zero(folder: Path) -> Path:
    if not os.path.exists("/dev/zero"):
        pytest.skip("no /dev/zero here")
    return Path("/dev/zero")


BAD: dict[str, tuple[Callable[[Path], Path], str]] = {
    "nan": (lambda f: _edited(f, _nan),
            "train/retina: 1 non-finite value (NaN or Inf); first at exemplar 3, column 5: NaN"),
    "inf": (lambda f: _edited(f, _inf),
            "test/targets: 1 non-finite value (NaN or Inf); first at exemplar 1, column 0: +Inf"),
    "cut short": (lambda f: _member(f, "train/retina.npy", lambda b: b[:-49 * 4 * 5]),
                  "train/retina: cut short: holds 2,940 bytes of data (15 of 20 exemplars)"),
    "a trillion rows": (lambda f: _member(f, "train/retina.npy", _claims((10**12, 49))),
                        "train/retina: cut short: holds 3,920 bytes of data (20 of 1,000,000,000,000 exemplars)"),
    "directory": (_dir, "is a directory, not a regular file"),
    "fifo": (_fifo, "is a FIFO (named pipe), not a regular file"),
    "/dev/zero": (_dev_zero, "is a character device, not a regular file"),
}


def _descriptor(tmp_path: Path, case: str) -> tuple[Path, Path, str]:
    make, message = BAD[case]
    data = make(tmp_path)
    desc = tmp_path / "d.yaml"
    desc.write_text(TEXT.replace("PATH", str(data)))
    return desc, data, message


@pytest.mark.timeout(30)
@pytest.mark.parametrize("case", list(BAD))
def test_load_reports_bad_data_at_its_field(tmp_path: Path, case: str) -> None:
    desc, data, message = _descriptor(tmp_path, case)
    with pytest.raises(DescriptorError) as e:
        load(desc)
    (p,) = e.value.problems
    assert (p.file, p.line, p.path) == (str(desc), 2, "data.d.path")
    assert p.message.startswith(f"{data}: {message}"), p.message


@pytest.mark.timeout(30)
@pytest.mark.parametrize("command", ["validate", "plan"])
@pytest.mark.parametrize("case", list(BAD))
def test_cli_reports_bad_data_without_a_traceback(tmp_path: Path, case: str, command: str) -> None:
    desc, data, message = _descriptor(tmp_path, case)
    result = runner.invoke(app, [command, str(desc)])
    assert result.exit_code == 2, result.output  # the CLI's exit status for an invalid descriptor
    assert isinstance(result.exception, SystemExit)
    assert f"error: {desc}:2: data.d.path: {data}: {message}" in result.stderr
    assert "Traceback" not in result.output and result.stdout == ""


def test_loads_reads_headers_only_unless_asked(tmp_path: Path) -> None:
    good, bad = _good(tmp_path), _edited(tmp_path, _nan)
    assert loads(TEXT.replace("PATH", str(bad))).data["d"].n_train == 20  # the headers are fine
    assert loads(TEXT.replace("PATH", str(good)), verify_data=True).data["d"].n_train == 20
    with pytest.raises(DescriptorError, match="non-finite"):
        loads(TEXT.replace("PATH", str(bad)), verify_data=True)
    compressed = save_npz(make_edges(20, 20), tmp_path / "c.npz", compress=True)
    desc = tmp_path / "c.yaml"
    desc.write_text(TEXT.replace("PATH", "c.npz"))
    assert load(desc).data["d"].n_test == 20 and load(desc, verify_data=False).data["d"].n_test == 20
    short = _member(tmp_path, "train/retina.npy", lambda b: b[:-10])  # caught from the headers alone
    with pytest.raises(DescriptorError, match="cut short"):
        loads(TEXT.replace("PATH", str(short)))
    assert compressed.exists()


@pytest.mark.timeout(20)
def test_the_roots_are_checked_before_anything_is_opened(tmp_path: Path) -> None:
    root, outside = tmp_path / "data", tmp_path / "secret"
    root.mkdir()
    outside.mkdir()
    fifo = _fifo(outside)  # opening it for reading would wait for a writer
    with pytest.raises(DescriptorError) as e:
        loads(TEXT.replace("PATH", str(fifo)), base_dir=root, data_roots=(root,), verify_data=True)
    (p,) = e.value.problems
    assert p.path == "data.d.path" and "outside the folders" in p.message


@pytest.mark.parametrize("error, shown", [(MemoryError(), "ran out of memory reading it"),
                                          (PermissionError(13, "Permission denied"), "Permission denied")])
def test_errors_while_checking_are_problems_too(tmp_path: Path, monkeypatch, error: BaseException,  # type: ignore[no-untyped-def]
                                                shown: str) -> None:
    import angel.descriptor._check as check

    def fail(path: object, **_: object) -> None:
        raise error

    monkeypatch.setattr(check, "verify_npz", fail)
    with pytest.raises(DescriptorError) as e:
        loads(TEXT.replace("PATH", str(_good(tmp_path))), verify_data=True)
    (p,) = e.value.problems
    assert p.path == "data.d.path" and shown in p.message
