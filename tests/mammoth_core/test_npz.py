"""The on-disk data format: round trip, header-only inspection, and clear errors for bad files."""

from __future__ import annotations

import json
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
    np.savez(path, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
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
    np.savez(p, meta=np.frombuffer(json.dumps(META).encode(), dtype=np.uint8), **arrays)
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
