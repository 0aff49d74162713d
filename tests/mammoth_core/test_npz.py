"""The on-disk data format: round trip, header-only inspection, and clear errors for bad files."""

from __future__ import annotations

from dataclasses import replace

import json
import os
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from mammoth_core.data.dataset import Dataset, Modality
from mammoth_core.data.npz import balance_summary, inspect_npz, load_npz, save_npz
from mammoth_core.exceptions import DataError
from mammoth_core.steering import encode


def _data() -> Dataset:
    g = torch.Generator().manual_seed(0)
    x = torch.rand(60, 7, generator=g)
    d = torch.linspace(-1, 1, 60)
    t = torch.from_numpy(encode(d.numpy()))
    return Dataset(x[:30], t[:30], x[30:], t[30:], name="toy", modalities=(Modality("range", 4), Modality("colour", 3)),
                   metadata={"seed": 3})


def _write(path: Path, arrays: dict[str, np.ndarray], meta: object) -> Path:
    np.savez(path, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)  # type: ignore[arg-type]
    return path


def test_round_trip_and_modalities(tmp_path: Path) -> None:
    ds = _data()
    p = save_npz(ds, tmp_path / "toy.npz")
    info = inspect_npz(p)
    assert (info.n_train, info.n_test, info.n_inputs, info.n_outputs) == (30, 30, 7, 11)
    assert [m.name for m in info.modalities] == ["range", "colour"]
    back = load_npz(p)
    assert back.content_hash() == ds.content_hash()
    assert back.metadata == {"seed": 3}
    colour = load_npz(p, modalities=["colour"], expect_inputs=3)
    assert torch.equal(colour.train_inputs, ds.train_inputs[:, 4:])


def test_compressed_files_load_too(tmp_path: Path) -> None:
    p = save_npz(_data(), tmp_path / "c.npz", compress=True)
    assert load_npz(p).n_train == 30


def test_balance_summary_counts_turns() -> None:
    b = balance_summary(_data())
    assert b is not None and sum(b["train"].values()) == 30
    assert b["train"]["left"] > 0 and b["test"]["right"] > 0


def _arrays(ds: Dataset) -> dict[str, np.ndarray]:
    return {"train/range": ds.train_inputs[:, :4].numpy(), "train/colour": ds.train_inputs[:, 4:].numpy(),
            "test/range": ds.test_inputs[:, :4].numpy(), "test/colour": ds.test_inputs[:, 4:].numpy(),
            "train/targets": ds.train_targets.numpy(), "test/targets": ds.test_targets.numpy()}


META = {"format": "angel-dataset/1", "name": "toy", "modalities": [["range", 4], ["colour", 3]], "metadata": {}}


@pytest.mark.parametrize("mutate, where, message", [
    (lambda a: a.pop("test/targets"), "test/targets", "missing array"),
    (lambda a: a.__setitem__("train/range", a["train/range"][:, :3]), "train/range", "3 columns but meta says"),
    (lambda a: a.__setitem__("test/colour", a["test/colour"][:10]), "test", "disagree on the number of exemplars"),
    (lambda a: a["train/colour"].__setitem__((5, 1), np.nan), "train/inputs", "non-finite value(s) (NaN or Inf); first at exemplar 5, column 5"),
    (lambda a: a["test/targets"].__setitem__((2, 0), np.inf), "test/targets", "first at exemplar 2, column 0"),
    (lambda a: a.__setitem__("train/targets", a["train/targets"][:, :5]), "targets", "columns"),
    (lambda a: a.__setitem__("test/range", a["train/range"]) or a.__setitem__("test/colour", a["train/colour"]),
     "test_inputs", "also appear in the training set"),
])
def test_bad_files_name_file_array_and_problem(tmp_path: Path, mutate, where: str, message: str) -> None:  # type: ignore[no-untyped-def]
    arrays = _arrays(_data())
    mutate(arrays)
    p = _write(tmp_path / "bad.npz", arrays, META)
    with pytest.raises(DataError) as e:
        load_npz(p)
    text = str(e.value)
    assert "bad.npz" in text and where in text and message in text


def test_not_a_data_set(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="no such file"):
        inspect_npz(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"hello")
    with pytest.raises(DataError, match="not a readable .npz"):
        inspect_npz(tmp_path / "junk.npz")
    np.savez(tmp_path / "plain.npz", x=np.zeros(3))
    with pytest.raises(DataError, match="missing array 'meta'"):
        inspect_npz(tmp_path / "plain.npz")
    _write(tmp_path / "other.npz", _arrays(_data()), {"format": "something-else"})
    with pytest.raises(DataError, match="not an ANGEL data set"):
        inspect_npz(tmp_path / "other.npz")


def test_pickles_are_refused(tmp_path: Path) -> None:
    arrays = _arrays(_data())
    arrays["train/range"] = np.array([{"evil": 1}] * 30, dtype=object)
    p = tmp_path / "pickle.npz"
    np.savez(p, meta=np.frombuffer(json.dumps(META).encode(), dtype=np.uint8), **arrays)  # type: ignore[arg-type]
    with pytest.raises(DataError, match="not numeric"):
        load_npz(p)


def test_expected_shapes(tmp_path: Path) -> None:
    p = save_npz(_data(), tmp_path / "toy.npz")
    with pytest.raises(DataError, match="give 7 inputs, the net expects 1924"):
        load_npz(p, expect_inputs=1924)
    with pytest.raises(DataError, match="11 columns, the net has 1 outputs"):
        load_npz(p, expect_outputs=1)
    with pytest.raises(DataError, match="no modality 'lidar'"):
        load_npz(p, modalities=["lidar"])
    assert zipfile.is_zipfile(p)


# ------------------------------------------------------------------------------------------------
# Bad data the headers alone cannot show, and files that are not files: verify_npz and the limits.
# `npz.verify_npz` is looked up per test, so the tests above still run where it does not exist.
# ------------------------------------------------------------------------------------------------
def _rewrite(src: Path, dst: Path, member: str, change) -> Path:  # type: ignore[no-untyped-def]
    """Copy a zip, passing one member's bytes through ``change`` (zipfile records the new size)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            zout.writestr(info, change(data) if info.filename == member else data)
    return dst


def _npy(shape: tuple[int, ...], data: bytes, descr: str = "<f4") -> bytes:
    """A .npy member with a hand-written header: it may claim what ``data`` does not hold."""
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False, "shape": shape})
    return buf.getvalue() + data


def _with(tmp_path: Path, change) -> Path:  # type: ignore[no-untyped-def]
    """A data file written with np.savez after ``change`` edits its arrays."""
    arrays = _arrays(_data())
    change(arrays)
    return _write(tmp_path / "bad.npz", arrays, META)


def _fails(fn, p: Path, *needles: str, **kw) -> str:  # type: ignore[no-untyped-def]
    with pytest.raises(DataError) as e:
        fn(p, **kw)
    text = str(e.value)
    assert str(p) in text and all(n in text for n in needles), text
    return text


def test_verify_passes_good_files_plain_compressed_and_chunked(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from mammoth_core.data import npz

    for compress in (False, True):
        p = save_npz(_data(), tmp_path / f"ok-{compress}.npz", compress=compress)
        verified = npz.verify_npz(p)
        assert verified == replace(inspect_npz(p), class_targets=False)  # its targets are no class labels
        assert inspect_npz(p).class_targets is None  # the headers alone cannot say
    monkeypatch.setattr(npz, "_CHUNK_BYTES", 12)  # 3 values a chunk: rows split across chunks
    assert npz.verify_npz(p).n_train == 30
    d = _data()
    for split in ("train", "test"):  # one-hot labels, in C and in Fortran order, read chunk by chunk
        t = torch.nn.functional.one_hot(torch.arange(getattr(d, f"n_{split}")) % d.n_outputs, d.n_outputs).float()
        d = replace(d, **{f"{split}_targets": t if split == "train" else t.t().contiguous().t()})
    labels = save_npz(d, tmp_path / "labels.npz")
    assert npz.verify_npz(labels).class_targets is True
    assert load_npz(p).content_hash() == _data().content_hash()


def test_verify_finds_nan_with_array_exemplar_column_and_count(tmp_path: Path) -> None:
    from mammoth_core.data import npz

    def nans(a: dict[str, np.ndarray]) -> None:
        a["train/colour"][5, 1] = np.nan
        a["train/colour"][9, 0] = np.nan
        a["train/colour"][29, 2] = np.nan

    p = _with(tmp_path, nans)
    assert inspect_npz(p).n_train == 30  # the headers are fine
    _fails(npz.verify_npz, p, "train/colour", "3 non-finite values (NaN or Inf); first at exemplar 5, column 1: NaN")


@pytest.mark.parametrize("value, shown", [(np.inf, "+Inf"), (-np.inf, "-Inf"), (1e300, "1e+300, too large for float32")])
def test_verify_finds_infinities_and_values_too_large_for_float32(tmp_path: Path, value: float, shown: str) -> None:
    from mammoth_core.data import npz

    def change(a: dict[str, np.ndarray]) -> None:
        a["test/targets"] = a["test/targets"].astype(np.float64)
        a["test/targets"][2, 7] = value

    p = _with(tmp_path, change)
    _fails(npz.verify_npz, p, "test/targets", "1 non-finite value (NaN or Inf); first at exemplar 2, column 7: "
           + shown)
    _fails(load_npz, p, "test/targets", "first at exemplar 2, column 7")


def test_fortran_order_files_load_and_report_the_first_bad_value_by_exemplar(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from mammoth_core.data import npz

    monkeypatch.setattr(npz, "_CHUNK_BYTES", 8)
    arrays = {k: np.asfortranarray(v) for k, v in _arrays(_data()).items()}
    good = _write(tmp_path / "f.npz", arrays, META)
    assert load_npz(good).content_hash() == _data().content_hash()
    arrays["train/range"][4, 1] = np.nan  # first in the file (column 1 streams before column 3) ...
    arrays["train/range"][2, 3] = np.nan  # ... but this is the first exemplar
    bad = _write(tmp_path / "bad.npz", arrays, META)
    _fails(npz.verify_npz, bad, "train/range", "2 non-finite values", "first at exemplar 2, column 3")


def test_an_array_cut_short_is_found_from_the_headers(tmp_path: Path) -> None:
    from mammoth_core.data import npz

    good = save_npz(_data(), tmp_path / "good.npz")
    p = _rewrite(good, tmp_path / "short.npz", "train/range.npy", lambda b: b[: len(b) - 5 * 4 * 4 - 2])
    for fn in (inspect_npz, npz.verify_npz, load_npz):
        _fails(fn, p, "train/range", "cut short: holds 398 bytes of data (24 of 30 exemplars)",
               "shape (30, 4) of float32, 480 bytes")


def test_a_header_claiming_a_trillion_rows_is_refused_without_reading_data(tmp_path: Path) -> None:
    from mammoth_core.data import npz

    good = save_npz(_data(), tmp_path / "good.npz")
    data = np.zeros((30, 4), np.float32).tobytes()
    p = _rewrite(good, tmp_path / "huge.npz", "train/range.npy", lambda _: _npy((10**12, 4), data))
    for fn in (inspect_npz, npz.verify_npz, load_npz):  # load_npz would otherwise allocate 14.6 TiB
        _fails(fn, p, "train/range", "cut short", "(30 of 1,000,000,000,000 exemplars)")


def test_trailing_bytes_after_an_array_are_refused(tmp_path: Path) -> None:
    good = save_npz(_data(), tmp_path / "good.npz")
    p = _rewrite(good, tmp_path / "long.npz", "test/targets.npy", lambda b: b + b"\0" * 8)
    _fails(inspect_npz, p, "test/targets", "holds 8 bytes more than its header says")


def test_data_sets_above_the_size_limit_are_refused(tmp_path: Path) -> None:
    from mammoth_core.data import npz

    assert npz.MAX_DATA_BYTES == 4 << 30 and "MAX_DATA_BYTES" in npz.__all__ and "verify_npz" in npz.__all__
    p = save_npz(_data(), tmp_path / "toy.npz")  # 60 exemplars x 18 columns x 4 bytes
    for fn in (inspect_npz, npz.verify_npz, load_npz):
        _fails(fn, p, "4.2 KiB as float32 in memory (30 + 30 exemplars x 18 columns); at most 1,000 bytes",
               max_bytes=1000)
    assert inspect_npz(p, max_bytes=4320).n_train == 30


def test_meta_too_large_is_refused(tmp_path: Path) -> None:
    p = _write(tmp_path / "big.npz", _arrays(_data()), {**META, "metadata": {"x": "y" * (2 << 20)}})
    _fails(inspect_npz, p, "meta", "of JSON; at most 1.0 MiB")


def test_damaged_data_is_found_by_verify(tmp_path: Path) -> None:
    from mammoth_core.data import npz

    g = torch.Generator().manual_seed(1)
    x, t = torch.rand(4000, 7, generator=g), torch.from_numpy(encode(np.linspace(-1, 1, 4000)))
    ds = Dataset(x[:2000], t[:2000], x[2000:], t[2000:], name="big", modalities=(Modality("range", 4),
                 Modality("colour", 3)))
    p = save_npz(ds, tmp_path / "big.npz")
    raw = bytearray(p.read_bytes())
    at = raw.find(ds.train_inputs[:, :4].numpy().tobytes()) + 20_000  # past what reading the header reads
    raw[at] ^= 0x01  # a finite value becomes another finite value: only the CRC tells
    p.write_bytes(bytes(raw))
    assert inspect_npz(p).n_train == 2000
    _fails(npz.verify_npz, p, "train/range", "cannot read its data", "Bad CRC-32")


def test_verify_stops_at_its_time_limit(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from mammoth_core.data import npz

    monkeypatch.setattr(npz, "_CHUNK_BYTES", 4)
    p = save_npz(_data(), tmp_path / "toy.npz")
    _fails(npz.verify_npz, p, "checking its values took longer than 0 s; stopped after", time_limit_s=0.0)


def test_a_directory_is_refused(tmp_path: Path) -> None:
    from mammoth_core.data import npz

    (tmp_path / "d.npz").mkdir()
    for fn in (inspect_npz, npz.verify_npz, load_npz):
        _fails(fn, tmp_path / "d.npz", "is a directory, not a regular file")


@pytest.mark.timeout(20)
def test_a_fifo_is_refused_without_blocking(tmp_path: Path) -> None:
    from mammoth_core.data import npz

    fifo = tmp_path / "pipe.npz"
    os.mkfifo(fifo)
    for fn in (inspect_npz, npz.verify_npz, load_npz):
        _fails(fn, fifo, "is a FIFO (named pipe), not a regular file")


@pytest.mark.timeout(20)
def test_a_file_swapped_for_a_fifo_after_the_stat_does_not_block_the_open(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    fifo, regular = tmp_path / "pipe.npz", save_npz(_data(), tmp_path / "toy.npz")
    os.mkfifo(fifo)
    real_stat = os.stat
    # the path looks regular when stat'ed, and is a FIFO by the time it is opened
    monkeypatch.setattr(os, "stat", lambda p, *a, **k: real_stat(regular if Path(p) == fifo else p, *a, **k))
    _fails(inspect_npz, fifo, "is a FIFO (named pipe), not a regular file")


@pytest.mark.timeout(20)
@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="no /dev/zero here")
def test_dev_zero_is_refused() -> None:
    from mammoth_core.data import npz

    for fn in (inspect_npz, npz.verify_npz, load_npz):
        _fails(fn, Path("/dev/zero"), "is a character device, not a regular file")
