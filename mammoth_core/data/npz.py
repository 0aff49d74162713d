"""The on-disk data set format: one ``.npz`` file with named inputs per modality.

Layout (all arrays float32, rows are exemplars)::

    train/<modality>   (n_train, width)   one array per input modality, in the order of `meta`
    test/<modality>    (n_test,  width)
    train/targets      (n_train, outputs)
    test/targets       (n_test,  outputs)
    validation/...     optional, the same arrays for a validation split (n_validation rows): it then
                       picks each net's best epoch and the winners, the test set only measures them
    meta               uint8 bytes of a UTF-8 JSON object:
                       {"format": "angel-dataset/1", "name": ..., "modalities": [[name, width], ...],
                        "metadata": {...}}

A modality may give its image shape as a third element, ``[name, width, [rows, cols]]`` or
``[name, width, [channels, rows, cols]]`` (row-major, product ``width``); a stage may then read it
at a lower ``resolution``.

A net's inputs are its modalities' columns concatenated in that order (a monolith takes all of
them; a range FeNN takes ``range`` only). Files are read with ``allow_pickle=False``: nothing in a
data file can execute. Three readers, each doing all the checks of the one before:

* :func:`inspect_npz` reads only the headers, so a descriptor can be checked against a large file
  without loading it: shapes agree, dtypes are plain numbers, each array's zip member holds exactly
  the bytes its header promises, and the data set fits in ``max_bytes`` as float32 -- so no header
  can make a reader allocate what the file does not hold.
* :func:`verify_npz` also streams every value through in bounded chunks: all there, all finite.
* :func:`load_npz` reads the arrays in chunks straight into float32 tensors.

Only regular files are opened: a FIFO would block a reader forever, ``/dev/zero`` never ends.
Every problem raises :class:`~mammoth_core.exceptions.DataError` naming the file, the array and
what is wrong.
"""

from __future__ import annotations

import fcntl
import json
import lzma
import math
import os
import stat
import time
import zipfile
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from mammoth_core.atomic import atomic_write
from mammoth_core.data.modality import Modality
from mammoth_core.exceptions import DataError

if TYPE_CHECKING:  # reading headers and checking values needs no torch: a descriptor check stays light
    import torch

    from mammoth_core.data.dataset import Dataset

__all__ = ["FORMAT", "MAX_DATA_BYTES", "NpzInfo", "balance_summary", "inspect_npz", "load_npz", "save_npz",
           "verify_npz"]

FORMAT = "angel-dataset/1"
STRAIGHT = 0.2  # |direction| below this counts as straight in balance summaries
MAX_DATA_BYTES = 4 << 30  # a data set's size as float32 in memory: what a coordinator or Trainer will hold
_MAX_META_BYTES = 1 << 20  # the JSON in `meta`, which inspect_npz reads whole
_CHUNK_BYTES = 16 << 20  # verify_npz and load_npz hold at most this much of a file's data at a time
# What reading a zip member can raise besides ValueError: a short or damaged stream, a bad CRC, an
# encrypted member (RuntimeError) or an unknown compression method (NotImplementedError).
_READ_ERRORS = (OSError, EOFError, zipfile.BadZipFile, zlib.error, lzma.LZMAError, RuntimeError)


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
    n_validation: int = 0  # 0: no validation split
    # every split's targets are class probabilities (each row >= 0 and summing to 1, e.g. one-hot):
    # what cross-entropy needs. None: not known (headers only; verify_npz reads the values)
    class_targets: bool | None = None

    @property
    def splits(self) -> tuple[str, ...]:
        return ("train", "validation", "test") if self.n_validation else ("train", "test")

    @property
    def n_inputs(self) -> int:
        return sum(m.width for m in self.modalities)


def save_npz(dataset: Dataset, path: str | os.PathLike[str], compress: bool = False) -> Path:
    """Write a data set in the documented format (atomically: :func:`mammoth_core.atomic.atomic_write`)."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {}
    for split, x, t in dataset.splits():
        start = 0
        for m in dataset.modalities:
            arrays[f"{split}/{m.name}"] = x[:, start : start + m.width].numpy()
            start += m.width
        arrays[f"{split}/targets"] = t.numpy()
    meta = {"format": FORMAT, "name": dataset.name, "modalities": [[m.name, m.width, *([list(m.shape)] if m.shape else [])]
                                                         for m in dataset.modalities],
            "metadata": dataset.metadata}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    save = np.savez_compressed if compress else np.savez
    return atomic_write(path, lambda f: save(f, **arrays))  # type: ignore[arg-type]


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
            or not all(isinstance(m, list) and len(m) in (2, 3) and isinstance(m[0], str) and _count(m[1])
                       and (len(m) == 2 or (isinstance(m[2], list) and all(_count(d) for d in m[2])))
                       for m in mods)):
        raise DataError("meta.modalities must be a non-empty list of [name, width] or [name, width, image shape]",
                        source=source, array="meta")
    if len({m[0] for m in mods}) != len(mods) or any(m[0] == "targets" for m in mods):
        raise DataError("modality names must be unique and not 'targets'", source=source, array="meta")
    for m in mods:
        try:
            Modality(*m)
        except ValueError as e:
            raise DataError(f"meta.modalities: {e}", source=source, array="meta") from None
    return meta


def _count(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v > 0


def inspect_npz(path: str | os.PathLike[str], *, max_bytes: int = MAX_DATA_BYTES) -> NpzInfo:
    """Read the headers of a data file: names, shapes, metadata; loads no data, whatever its size.

    Checks the shapes agree, every array is plain numbers, every array's zip member holds exactly
    the bytes its header promises (a file cut short, or a header claiming rows the file lacks, is
    refused here) and the data set fits in ``max_bytes`` as float32.
    """
    src = str(path)
    with _open_zip(path, src) as zf:
        return _inspect(zf, src, max_bytes)[0]


def verify_npz(path: str | os.PathLike[str], *, max_bytes: int = MAX_DATA_BYTES,
               time_limit_s: float = 600.0) -> NpzInfo:
    """Everything :func:`inspect_npz` checks, then every value: all there, and finite as float32;
    and whether the targets are class probabilities (:attr:`NpzInfo.class_targets`).

    Streams each array at most ~16 MiB at a time, so memory stays bounded whatever the file's size.
    The first bad value is reported with its array, exemplar and column, and how many there are in
    that array. Stops with a DataError once checking has run ``time_limit_s`` seconds (checked
    between chunks).
    """
    src = str(path)
    deadline = time.monotonic() + time_limit_s
    with _open_zip(path, src) as zf:
        info, arrays = _inspect(zf, src, max_bytes)
        total = sum(a.nbytes for a in arrays.values())
        done = 0
        classes = True
        for arr in arrays.values():
            kept: list[np.ndarray[Any, Any]] | None = [] if arr.key.endswith("/targets") else None
            bad = 0
            first: tuple[int, float] | None = None  # (row-major index, value) of the first bad value
            for start, values in _stream(zf, src, arr):
                if arr.dtype.kind == "f":  # integers are finite as float32, always
                    found = _non_finite(arr, start, values)
                    if found is not None:
                        count, index, value = found
                        bad += count
                        if first is None or index < first[0]:  # Fortran order: a later chunk may hold it
                            first = (index, value)
                if kept is not None:
                    kept.append(np.asarray(values, dtype=np.float64).ravel())
                done += values.nbytes
                if time.monotonic() > deadline:
                    raise DataError(f"checking its values took longer than {time_limit_s:g} s; stopped after "
                                    f"{_size(done)} of {_size(total)}", source=src, array=arr.key)
            if first is not None:
                row, col = (int(i) for i in np.unravel_index(first[0], arr.shape))
                raise DataError(f"{bad:,} non-finite value{'s' * (bad != 1)} (NaN or Inf); first at exemplar "
                                f"{row}, column {col}: {_describe(first[1])}", source=src, array=arr.key)
            if kept is not None and classes:
                t = (np.concatenate(kept) if kept else np.zeros(0)).reshape(
                    arr.shape, order="F" if arr.fortran else "C")
                classes = bool((t >= 0).all() and np.allclose(t.sum(1, dtype=np.float64), 1.0, rtol=0, atol=1e-6))
    return replace(info, class_targets=classes)


def load_npz(
    path: str | os.PathLike[str],
    *,
    modalities: list[str] | tuple[str, ...] | None = None,
    expect_inputs: int | None = None,
    expect_outputs: int | None = None,
    max_bytes: int = MAX_DATA_BYTES,
) -> Dataset:
    """Load and validate a data file; optionally only some modalities, checked against expected shapes.

    Goes through :func:`inspect_npz`'s checks first, so it never allocates more than the file holds
    or than ``max_bytes``; arrays are read in chunks straight into float32.
    """
    import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
    import torch

    from mammoth_core.data.dataset import Dataset

    src = str(path)
    with _open_zip(path, src) as zf:
        info, arrays = _inspect(zf, src, max_bytes)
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
        xs: dict[str, torch.Tensor] = {}
        ts: dict[str, torch.Tensor] = {}
        counts = {"train": info.n_train, "validation": info.n_validation, "test": info.n_test}
        for s in info.splits:
            rows = counts[s]
            x = np.empty((rows, width), dtype=np.float32)
            col = 0
            for n in chosen:  # each modality's columns go straight into their place in the inputs
                _read_into(zf, src, arrays[f"{s}/{n}"], x[:, col : col + known[n].width])
                col += known[n].width
            t = np.empty((rows, info.n_outputs), dtype=np.float32)
            _read_into(zf, src, arrays[f"{s}/targets"], t)
            xs[s], ts[s] = torch.from_numpy(x), torch.from_numpy(t)
    for s in info.splits:
        for key, arr in ((f"{s}/inputs[{'+'.join(chosen)}]", xs[s]), (f"{s}/targets", ts[s])):
            bad = ~torch.isfinite(arr)
            if bool(bad.any()):
                row, col = (int(v) for v in bad.nonzero()[0])
                raise DataError(f"{int(bad.sum())} non-finite value(s) (NaN or Inf); first at exemplar {row}, "
                                f"column {col}", source=src, array=key)
    return Dataset(xs["train"], ts["train"], xs["test"], ts["test"], name=info.name, source=src,
                   modalities=tuple(known[n] for n in chosen), metadata=info.metadata,
                   validation_inputs=xs.get("validation"), validation_targets=ts.get("validation"))


# ------------------------------------------------------------------------------------------------
# Opening: regular files only, one open
# ------------------------------------------------------------------------------------------------
_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def _not_regular(mode: int) -> str | None:
    """What a file is when it is not a regular file ("a FIFO (named pipe)"); None when it is one."""
    if stat.S_ISREG(mode):
        return None
    return next((what for test, what in _KINDS if test(mode)), "a special file")


def _reason(e: BaseException) -> str:
    return e.strerror if isinstance(e, OSError) and e.strerror else str(e)


def _open_regular(path: str | os.PathLike[str], src: str) -> IO[bytes]:
    """Open a regular file for reading; anything else is refused before a byte of it is read.

    The path is stat'ed first, so a device is normally not even opened (opening some has effects
    of its own); the open descriptor is then fstat'ed, so a file swapped for a FIFO in between is
    still caught, and O_NONBLOCK keeps that open from waiting forever for a writer. The caller
    reads through this one descriptor: what was checked is what is read.
    """
    try:
        what = _not_regular(os.stat(path).st_mode)
        if what is not None:
            raise DataError(f"is {what}, not a regular file", source=src)
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
    except FileNotFoundError:
        raise DataError("no such file", source=src) from None
    except DataError:
        raise
    except (OSError, ValueError) as e:  # permission, a NUL byte in the path, a name too long, ...
        raise DataError(f"cannot open ({_reason(e)})", source=src) from None
    try:
        what = _not_regular(os.fstat(fd).st_mode)
        if what is None:  # back to blocking reads: zipfile does not expect a short read
            fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~os.O_NONBLOCK)
    except OSError as e:
        os.close(fd)
        raise DataError(f"cannot open ({_reason(e)})", source=src) from None
    if what is not None:
        os.close(fd)
        raise DataError(f"is {what}, not a regular file", source=src)
    return os.fdopen(fd, "rb")


@contextmanager
def _open_zip(path: str | os.PathLike[str], src: str) -> Iterator[zipfile.ZipFile]:
    with _open_regular(path, src) as f:
        try:
            zf = zipfile.ZipFile(f)
        except (OSError, EOFError, zipfile.BadZipFile, RuntimeError) as e:  # RuntimeError: "zip file version 6.3"
            raise DataError(f"not a readable .npz file ({e})", source=src) from None
        with zf:
            yield zf


# ------------------------------------------------------------------------------------------------
# Headers
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Array:
    """One array's header, and where its data starts in its zip member."""

    key: str
    member: str
    shape: tuple[int, ...]
    dtype: np.dtype[Any]
    fortran: bool
    offset: int  # the .npy header's length

    @property
    def count(self) -> int:
        return math.prod(self.shape)

    @property
    def nbytes(self) -> int:
        return self.count * self.dtype.itemsize


def _read_header(zf: zipfile.ZipFile, key: str, member: str, src: str) -> _Array:
    """An array's header, checked against its zip member's size: reads the header, no data."""
    entry = zf.getinfo(member)
    try:
        with zf.open(entry) as f:
            major, _ = np.lib.format.read_magic(f)
            read = np.lib.format.read_array_header_1_0 if major == 1 else np.lib.format.read_array_header_2_0
            shape, fortran, dtype = read(f)
            offset = f.tell()
    except ValueError as e:
        raise DataError(f"damaged array header ({e})", source=src, array=key) from None
    except _READ_ERRORS as e:
        raise DataError(f"cannot read ({e})", source=src, array=key) from None
    # Structured, object, bool, complex, string dtypes: none of them is a column of numbers.
    if dtype.kind not in "fiu":
        raise DataError(f"dtype {dtype} is not numeric (float, int or uint)", source=src, array=key)
    if any(d < 0 for d in shape):
        raise DataError(f"damaged array header (shape {tuple(shape)})", source=src, array=key)
    arr = _Array(key, member, tuple(shape), dtype, bool(fortran), offset)
    # The zip entry's size is known without reading, so a header cannot promise rows the file
    # lacks; the streaming readers then check the bytes really come (the entry can lie too).
    held = max(0, entry.file_size - offset)
    if held != arr.nbytes:
        raise DataError(_mismatch(arr, held), source=src, array=key)
    return arr


def _mismatch(arr: _Array, held: int) -> str:
    said = f"its header says shape {arr.shape} of {arr.dtype}, {arr.nbytes:,} bytes"
    if held > arr.nbytes:
        return f"holds {held - arr.nbytes:,} bytes more than {said}"
    row = arr.nbytes // arr.shape[0] if len(arr.shape) == 2 and arr.shape[0] and not arr.fortran else 0
    rows = f" ({held // row:,} of {arr.shape[0]:,} exemplars)" if row else ""
    return f"cut short: holds {held:,} bytes of data{rows}; {said}"


def _inspect(zf: zipfile.ZipFile, src: str, max_bytes: int) -> tuple[NpzInfo, dict[str, _Array]]:
    """The file's description and the headers of the arrays the data set is made of, in order."""
    members = {n[:-4]: n for n in zf.namelist() if n.endswith(".npy")}
    if "meta" not in members:
        raise DataError("missing array 'meta' (is this an ANGEL data set?)", source=src)
    headers = {key: _read_header(zf, key, member, src) for key, member in members.items()}
    meta = _meta(_read_meta(zf, headers["meta"], src), src)
    mods = tuple(Modality(*m) for m in meta["modalities"])
    splits = ("train", "validation", "test") if any(k.startswith("validation/") for k in headers) else ("train", "test")
    keys = [f"{split}/{name}" for split in splits for name in [*(m.name for m in mods), "targets"]]
    shapes = {k: a.shape for k, a in headers.items() if k != "meta"}
    for split in splits:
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
    for split in splits[1:]:
        if shapes["train/targets"][1] != shapes[f"{split}/targets"][1]:
            raise DataError(f"{split} targets have {shapes[f'{split}/targets'][1]} columns, training targets "
                            f"{shapes['train/targets'][1]}", source=src, array=f"{split}/targets")
    # What a reader will hold: the arrays as float32, whatever dtype the file stores them in.
    size = 4 * sum(headers[k].count for k in keys)
    if size > max_bytes:
        counts = " + ".join(f"{shapes[f'{split}/targets'][0]:,}" for split in splits)
        columns = sum(m.width for m in mods) + shapes["train/targets"][1]
        raise DataError(f"{_size(size)} as float32 in memory ({counts} exemplars x {columns:,} "
                        f"columns); at most {_size(max_bytes)}", source=src)
    info = NpzInfo(src, str(meta.get("name", Path(src).stem)), mods, shapes["train/targets"][0],
                   shapes["test/targets"][0], shapes["train/targets"][1], dict(meta.get("metadata") or {}),
                   shapes["validation/targets"][0] if "validation" in splits else 0)
    return info, {k: headers[k] for k in keys}


def _read_meta(zf: zipfile.ZipFile, arr: _Array, src: str) -> bytes:
    if arr.dtype != np.uint8:
        raise DataError(f"expected uint8 bytes of JSON, got dtype {arr.dtype}", source=src, array="meta")
    if len(arr.shape) != 1:
        raise DataError(f"expected 1-D uint8 bytes of JSON, got shape {arr.shape}", source=src, array="meta")
    if arr.nbytes > _MAX_META_BYTES:
        raise DataError(f"{_size(arr.nbytes)} of JSON; at most {_size(_MAX_META_BYTES)}", source=src, array="meta")
    return b"".join(values.tobytes() for _, values in _stream(zf, src, arr))


# ------------------------------------------------------------------------------------------------
# Data: streamed in bounded chunks
# ------------------------------------------------------------------------------------------------
def _stream(zf: zipfile.ZipFile, src: str, arr: _Array) -> Iterator[tuple[int, np.ndarray[Any, Any]]]:
    """An array's values in file order, as ``(index of the first, values)``, ~16 MiB at a time.

    Reads exactly the bytes the header promises, then expects the member's end (where zipfile
    checks its CRC): a member that ends early, runs on, or is damaged is a DataError.
    """
    step = max(1, _CHUNK_BYTES // arr.dtype.itemsize)
    done = 0
    try:
        with zf.open(arr.member) as f:
            f.read(arr.offset)  # the header, read and checked already
            while done < arr.count:
                n = min(step, arr.count - done)
                raw = f.read(n * arr.dtype.itemsize)
                if len(raw) != n * arr.dtype.itemsize:
                    raise DataError(_mismatch(arr, done * arr.dtype.itemsize + len(raw)), source=src, array=arr.key)
                yield done, np.frombuffer(raw, dtype=arr.dtype)
                done += n
            if f.read(1):
                raise DataError(f"more data than its header says (shape {arr.shape} of {arr.dtype})",
                                source=src, array=arr.key)
    except DataError:
        raise
    except (*_READ_ERRORS, ValueError) as e:
        raise DataError(f"cannot read its data after {done:,} of {arr.count:,} values ({e})",
                        source=src, array=arr.key) from None


def _non_finite(arr: _Array, start: int, values: np.ndarray[Any, Any]) -> tuple[int, int, float] | None:
    """How many of a chunk's values are NaN or Inf as float32, and the first: row-major index, value."""
    with np.errstate(over="ignore"):  # 1e300 in a float64 file becomes Inf as float32: bad too
        ok = np.isfinite(values.astype(np.float32, copy=False))
    if bool(ok.all()):
        return None
    where = np.flatnonzero(~ok)
    # A Fortran-order array streams column by column: its first bad value in file order need not
    # be the first by exemplar.
    index = start + where
    if arr.fortran:
        index = np.ravel_multi_index(np.unravel_index(index, arr.shape, order="F"), arr.shape)
    i = int(np.argmin(index))
    return len(where), int(index[i]), float(values[where[i]])


def _describe(value: float) -> str:
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "+Inf" if value > 0 else "-Inf"
    return f"{value:g}, too large for float32"


def _read_into(zf: zipfile.ZipFile, src: str, arr: _Array, dest: np.ndarray[Any, Any]) -> None:
    """Stream an array into ``dest`` (a float32 view of its shape), converting as it comes."""
    target = dest.T if arr.fortran else dest  # in file order: a Fortran-order file holds columns first
    with np.errstate(over="ignore", invalid="ignore"):  # out-of-range values become Inf: reported after
        for start, values in _stream(zf, src, arr):
            _put(target, start, values)


def _put(target: np.ndarray[Any, Any], start: int, values: np.ndarray[Any, Any]) -> None:
    """``target.flat[start : start + len(values)] = values`` for a 2-D view that need not be contiguous."""
    cols = target.shape[1]
    row, col = divmod(start, cols)
    if col:  # finish a row begun by the previous chunk
        n = min(cols - col, len(values))
        target[row, col : col + n] = values[:n]
        values = values[n:]
        row += 1
    full = len(values) // cols
    if full:
        target[row : row + full] = values[: full * cols].reshape(full, cols)
        values = values[full * cols :]
        row += full
    if len(values):
        target[row, : len(values)] = values


def _size(n: int) -> str:
    """``58.2 TiB``: binary units, as the limits are."""
    units = ("bytes", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB")
    x, i = float(n), 0
    while x >= 1024 and i < len(units) - 1:
        x /= 1024
        i += 1
    return f"{n:,} bytes" if i == 0 else f"{x:.1f} {units[i]}"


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
