"""The on-disk data set format: one ``.npz`` file with named inputs per modality.

Layout (all arrays float32, rows are exemplars)::

    train/<modality>   (n_train, width)   one array per input modality, in the order of `meta`
    test/<modality>    (n_test,  width)
    train/targets      (n_train, outputs)
    test/targets       (n_test,  outputs)
    meta               uint8 bytes of a UTF-8 JSON object:
                       {"format": "angel-dataset/1", "name": ..., "modalities": [[name, width], ...],
                        "metadata": {...}}

A net's inputs are its modalities' columns concatenated in that order (a monolith takes all of
them; a range FeNN takes ``range`` only). Files are read with ``allow_pickle=False``: nothing in a
data file can execute. :func:`inspect_npz` reads only the array headers, so a descriptor can be
checked against a large file without loading it. Every problem raises
:class:`~mammoth_core.exceptions.DataError` naming the file, the array and what is wrong.
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mammoth_core.data.dataset import Dataset, Modality
from mammoth_core.exceptions import DataError

__all__ = ["FORMAT", "NpzInfo", "save_npz", "load_npz", "inspect_npz", "balance_summary"]

FORMAT = "angel-dataset/1"
STRAIGHT = 0.2  # |direction| below this counts as straight in balance summaries


@dataclass(frozen=True)
class NpzInfo:
    """What a data file holds, from its headers alone."""

    path: str
    name: str
    modalities: tuple[Modality, ...]
    n_train: int
    n_test: int
    n_outputs: int
    metadata: dict[str, Any]

    @property
    def n_inputs(self) -> int:
        return sum(m.width for m in self.modalities)


def save_npz(dataset: Dataset, path: str | os.PathLike[str], compress: bool = False) -> Path:
    """Write a data set in the documented format (atomically: temporary file, then rename)."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {}
    for split, x, t in (("train", dataset.train_inputs, dataset.train_targets),
                        ("test", dataset.test_inputs, dataset.test_targets)):
        start = 0
        for m in dataset.modalities:
            arrays[f"{split}/{m.name}"] = x[:, start : start + m.width].numpy()
            start += m.width
        arrays[f"{split}/targets"] = t.numpy()
    meta = {"format": FORMAT, "name": dataset.name, "modalities": [[m.name, m.width] for m in dataset.modalities],
            "metadata": dataset.metadata}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        (np.savez_compressed if compress else np.savez)(f, **arrays)  # type: ignore[arg-type]
    os.replace(tmp, path)
    return path


def _meta(raw: bytes, source: str) -> dict[str, Any]:
    try:
        meta = json.loads(raw.decode())
    except (UnicodeDecodeError, ValueError) as e:
        raise DataError(f"meta is not JSON ({e})", source=source, array="meta") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise DataError(f"not an ANGEL data set (format {meta.get('format') if isinstance(meta, dict) else None!r}, "
                        f"expected {FORMAT!r})", source=source, array="meta")
    mods = meta.get("modalities")
    if (not isinstance(mods, list) or not mods
            or not all(isinstance(m, list) and len(m) == 2 and isinstance(m[0], str) and isinstance(m[1], int)
                       and m[1] > 0 for m in mods)):
        raise DataError("meta.modalities must be a non-empty list of [name, width]", source=source, array="meta")
    if len({m[0] for m in mods}) != len(mods) or any(m[0] == "targets" for m in mods):
        raise DataError("modality names must be unique and not 'targets'", source=source, array="meta")
    return meta


def inspect_npz(path: str | os.PathLike[str]) -> NpzInfo:
    """Read the headers of a data file: names, shapes, metadata. Checks shapes agree; loads no data."""
    src = str(path)
    try:
        zf = zipfile.ZipFile(path)
    except FileNotFoundError:
        raise DataError("no such file", source=src) from None
    except (OSError, zipfile.BadZipFile) as e:
        raise DataError(f"not a readable .npz file ({e})", source=src) from None
    with zf:
        members = {n[:-4]: n for n in zf.namelist() if n.endswith(".npy")}
        if "meta" not in members:
            raise DataError("missing array 'meta' (is this an ANGEL data set?)", source=src)
        with zf.open(members["meta"]) as f:
            try:
                raw = np.lib.format.read_array(f, allow_pickle=False)
            except ValueError as e:
                raise DataError(f"cannot read ({e})", source=src, array="meta") from None
        if raw.dtype != np.uint8:
            raise DataError(f"expected uint8 bytes of JSON, got dtype {raw.dtype}", source=src, array="meta")
        meta = _meta(raw.tobytes(), src)
        shapes: dict[str, tuple[int, ...]] = {}
        for key, member in members.items():
            if key == "meta":
                continue
            with zf.open(member) as f:
                try:
                    major, _ = np.lib.format.read_magic(f)
                    read = np.lib.format.read_array_header_1_0 if major == 1 else np.lib.format.read_array_header_2_0
                    shape, _, dtype = read(f)
                except ValueError as e:
                    raise DataError(f"damaged array header ({e})", source=src, array=key) from None
            if dtype.kind not in "fiu":
                raise DataError(f"dtype {dtype} is not numeric", source=src, array=key)
            shapes[key] = tuple(shape)
    mods = tuple(Modality(n, w) for n, w in meta["modalities"])
    for split in ("train", "test"):
        for key in [f"{split}/{m.name}" for m in mods] + [f"{split}/targets"]:
            if key not in shapes:
                raise DataError("missing array", source=src, array=key)
            if len(shapes[key]) != 2:
                raise DataError(f"expected 2-D (exemplars, columns), got shape {shapes[key]}", source=src, array=key)
        rows = {shapes[f"{split}/{m.name}"][0] for m in mods} | {shapes[f"{split}/targets"][0]}
        if len(rows) != 1:
            raise DataError(f"{split} arrays disagree on the number of exemplars: "
                            + ", ".join(f"{k}={v[0]}" for k, v in shapes.items() if k.startswith(split)),
                            source=src, array=f"{split}/targets")
        for m in mods:
            width = shapes[f"{split}/{m.name}"][1]
            if width != m.width:
                raise DataError(f"has {width} columns but meta says modality {m.name!r} is {m.width} wide",
                                source=src, array=f"{split}/{m.name}")
    if shapes["train/targets"][1] != shapes["test/targets"][1]:
        raise DataError(f"test targets have {shapes['test/targets'][1]} columns, training targets "
                        f"{shapes['train/targets'][1]}", source=src, array="test/targets")
    return NpzInfo(src, str(meta.get("name", Path(src).stem)), mods, shapes["train/targets"][0],
                   shapes["test/targets"][0], shapes["train/targets"][1], dict(meta.get("metadata") or {}))


def load_npz(
    path: str | os.PathLike[str],
    *,
    modalities: list[str] | tuple[str, ...] | None = None,
    expect_inputs: int | None = None,
    expect_outputs: int | None = None,
) -> Dataset:
    """Load and validate a data file; optionally only some modalities, checked against expected shapes."""
    info = inspect_npz(path)
    src = info.path
    chosen = list(modalities) if modalities else [m.name for m in info.modalities]
    known = {m.name: m for m in info.modalities}
    for name in chosen:
        if name not in known:
            raise DataError(f"no modality {name!r}; the file has {', '.join(known)}", source=src)
    width = sum(known[n].width for n in chosen)
    if expect_inputs is not None and width != expect_inputs:
        raise DataError(f"modalities {chosen} give {width} inputs, the net expects {expect_inputs}", source=src)
    if expect_outputs is not None and info.n_outputs != expect_outputs:
        raise DataError(f"targets have {info.n_outputs} columns, the net has {expect_outputs} outputs",
                        source=src, array="train/targets")
    try:
        with np.load(path, allow_pickle=False) as z:
            def grab(key: str) -> torch.Tensor:
                return torch.from_numpy(np.ascontiguousarray(z[key], dtype=np.float32))

            xs = {s: torch.cat([grab(f"{s}/{n}") for n in chosen], dim=1) for s in ("train", "test")}
            ts = {s: grab(f"{s}/targets") for s in ("train", "test")}
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        raise DataError(f"cannot read arrays ({e})", source=src) from None
    for s in ("train", "test"):
        for key, arr in ((f"{s}/inputs[{'+'.join(chosen)}]", xs[s]), (f"{s}/targets", ts[s])):
            bad = ~torch.isfinite(arr)
            if bool(bad.any()):
                row, col = (int(v) for v in bad.nonzero()[0])
                raise DataError(f"{int(bad.sum())} non-finite value(s) (NaN or Inf); first at exemplar {row}, "
                                f"column {col}", source=src, array=key)
    return Dataset(xs["train"], ts["train"], xs["test"], ts["test"], name=info.name, source=src,
                   modalities=tuple(known[n] for n in chosen), metadata=info.metadata)


def balance_summary(dataset: Dataset) -> dict[str, dict[str, int]] | None:
    """Straight / left / right counts per split, when the targets are steering patterns."""
    from mammoth_core import steering

    if dataset.n_outputs != steering.BINS:
        return None
    out = {}
    for split, t in (("train", dataset.train_targets), ("test", dataset.test_targets)):
        d = np.asarray(steering.decode(t.numpy()), dtype=np.float64)
        out[split] = {"straight": int((np.abs(d) < STRAIGHT).sum()), "left": int((d <= -STRAIGHT).sum()),
                      "right": int((d >= STRAIGHT).sum())}
    return out
