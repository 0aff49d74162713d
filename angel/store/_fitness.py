"""The fitness table: net x epoch rows (train error, test error, validation error, weight
adjustments so far).

It is the fast query structure over the log's ``fitness`` events (it can always be rebuilt from
them: :meth:`angel.store.FileRunStore.rebuild_fitness`). On disk, one append-only binary segment per coordinator
start, ``fitness-NNNN.bin`` beside ``events-NNNN.mcap``; never a file per net or per epoch.

Segment layout (little-endian)::

    file header  8s magic b"ANGLFIT1" | u32 segment | u32 reserved                      16 bytes
    block        4s b"AFB1" | u8 kind | 3x | u32 seq | u32 count | u32 length | u32 crc32   24 bytes
                 payload of `length` bytes (a multiple of 8), crc32 over the payload

    kind 1, NAMES: `count` new net ids, JSON list, padded with spaces; they take the next indexes
    kind 2, ROWS:  `count` rows, one column after another:
                   train_error f64 | test_error f64 | weight_adjustments i64 | net i32 | epoch i32
                   (NaN: not evaluated / not finite); `seq` is the fitness event's MCAP sequence
    kind 3, ROWS_V: the same with a validation_error f64 column after test_error, for an event of
                   nets whose data has a validation set (kind 2 rows read with NaN there)
    kind 4, CURVE: one fitness routine's curve for the rows of the ROWS/ROWS_V block just before:
                   u32 name length | the name ("classification_error:test"), padded to 8 | `count`
                   f64 values (NaN: not evaluated); rows without one read NaN there

One ROWS block per fitness event (one bundle epoch), so reading is a few numpy ``frombuffer`` calls
per bundle epoch and one sort, not a parse per row. A reader stops at the first block that is
short, has a bad magic or a bad checksum: a torn tail loses only the block being written.
"""

from __future__ import annotations

import json
import os
import struct
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import numpy as np
import numpy.typing as npt

from angel.exceptions import StoreError

__all__ = ["FitnessSegment", "FitnessSegmentBuilder", "FitnessTable", "FitnessWriter", "NetCurve", "fitness_name",
           "read_fitness", "read_fitness_segment"]

FILE_MAGIC = b"ANGLFIT1"
_FILE_HEADER = struct.Struct("<8sII")
_BLOCK = struct.Struct("<4sB3xIIII")
_BLOCK_MAGIC = b"AFB1"
_NAMES, _ROWS, _ROWS_V, _CURVE = 1, 2, 3, 4
_ROW_BYTES = 8 + 8 + 8 + 4 + 4
_COLUMNS = ("train_error", "test_error", "validation_error", "weight_adjustments", "net", "epoch")
_DTYPES = ("<f8", "<f8", "<f8", "<i8", "<i4", "<i4")

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
I32 = npt.NDArray[np.int32]


def fitness_name(segment: int) -> str:
    return f"fitness-{segment:04d}.bin"


class FitnessWriter:
    """Appends blocks to one fitness segment. One thread owns it.

    It creates ``path``, or writes into ``file`` where given (an open binary file that
    :meth:`close` leaves open, e.g. :func:`mammoth_core.atomic.atomic_write`'s; ``path`` then only
    names it).
    """

    def __init__(self, path: Path, segment: int, *, file: IO[bytes] | None = None) -> None:
        self.path = path
        self._owned = file is None
        if file is None:
            try:
                fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                raise StoreError("fitness segment exists already", path=path) from None
            file = os.fdopen(fd, "wb")
        self._f: IO[bytes] = file
        self._f.write(_FILE_HEADER.pack(FILE_MAGIC, segment, 0))
        self._f.flush()
        self._index: dict[str, int] = {}  # net id -> index in this segment
        self.blocks = 0

    def append(
        self,
        seq: int,
        net_ids: Sequence[str],
        epochs: Sequence[int] | npt.ArrayLike,
        train_error: Sequence[float | None] | npt.ArrayLike,
        test_error: Sequence[float | None] | npt.ArrayLike,
        weight_adjustments: Sequence[int] | npt.ArrayLike,
        validation_error: Sequence[float | None] | npt.ArrayLike | None = None,
        curves: Mapping[str, Sequence[float | None]] | None = None,
    ) -> None:
        """Append one bundle epoch (a NAMES block first if it brings new nets) and flush; a ROWS_V
        block where the event has validation errors, then a CURVE block per fitness routine's curve."""
        index = self._index
        new = [n for n in net_ids if n not in index]
        if new:
            names = list(dict.fromkeys(new))
            for name in names:
                index[name] = len(index)
            self._write(_NAMES, 0, len(names), json.dumps(names).encode())
        n = len(net_ids)
        cols = (
            _floats(train_error, n),
            _floats(test_error, n),
            *(() if validation_error is None else (_floats(validation_error, n),)),
            np.asarray(weight_adjustments, dtype="<i8").reshape(n),
            np.fromiter((index[x] for x in net_ids), dtype="<i4", count=n),
            np.asarray(epochs, dtype="<i4").reshape(n),
        )
        self._write(_ROWS if validation_error is None else _ROWS_V, seq, n, b"".join(c.tobytes() for c in cols))
        for key, values in (curves or {}).items():
            raw = key.encode()
            head = struct.pack("<I", len(raw)) + raw
            self._write(_CURVE, seq, n, head + b" " * (-len(head) % 8) + _floats(values, n).tobytes())
        self.blocks += 1
        self._f.flush()

    def _write(self, kind: int, seq: int, count: int, payload: bytes) -> None:
        pad = -len(payload) % 8
        if pad:
            payload += b" " * pad
        self._f.write(_BLOCK.pack(_BLOCK_MAGIC, kind, seq, count, len(payload), zlib.crc32(payload)))
        self._f.write(payload)

    def sync(self) -> None:
        self._f.flush()
        os.fsync(self._f.fileno())

    def close(self) -> None:
        self._f.flush()
        if self._owned:
            self._f.close()


def _floats(values: Sequence[float | None] | npt.ArrayLike, n: int) -> F64:
    if isinstance(values, np.ndarray):
        return values.astype("<f8", copy=False).reshape(n)
    return np.array([np.nan if v is None else v for v in values], dtype="<f8")  # type: ignore[union-attr]


@dataclass(frozen=True)
class FitnessSegment:
    """One segment as read: its names, its row columns (segment-local net index), and extent."""

    path: Path
    names: list[str]
    seqs: list[int]  # the seq of each ROWS block, in order
    block_ends: list[int]  # file offset after each ROWS block
    net: I32
    epoch: I32
    train_error: F64
    test_error: F64
    validation_error: F64  # NaN where none (rows of nets without a validation set)
    weight_adjustments: I64
    valid_bytes: int
    size: int
    problem: str | None
    curves: dict[str, F64] = field(default_factory=dict)  # fitness routines' curves, NaN where a row has none


def read_fitness_segment(path: Path) -> FitnessSegment:
    """Read a segment up to its first bad block (no exception for a torn or garbage tail)."""
    try:
        blob = path.read_bytes()
    except OSError as e:
        raise StoreError(f"cannot read fitness segment ({e.strerror})", path=path) from None
    names: list[str] = []
    seqs: list[int] = []
    ends: list[int] = []
    cols: list[list[np.ndarray]] = [[] for _ in _COLUMNS]
    curves: dict[str, list[tuple[int, F64]]] = {}  # name -> (first row, values) per CURVE block
    rows = 0  # rows read so far
    last = (0, 0)  # (first row, count) of the last rows block
    problem: str | None = None
    pos = 0
    if len(blob) < _FILE_HEADER.size or blob[:8] != FILE_MAGIC:
        problem = "not a fitness segment (bad or missing file header)"
    else:
        pos = _FILE_HEADER.size
        mv = memoryview(blob)
        while pos < len(blob):
            if pos + _BLOCK.size > len(blob):
                problem = f"torn block header at byte {pos}"
                break
            magic, kind, seq, count, length, crc = _BLOCK.unpack_from(blob, pos)
            start = pos + _BLOCK.size
            end = start + length
            if magic != _BLOCK_MAGIC or kind not in (_NAMES, _ROWS, _ROWS_V, _CURVE):
                problem = f"bad block at byte {pos}"
                break
            if end > len(blob):
                problem = f"torn block at byte {pos}"
                break
            payload = mv[start:end]
            if zlib.crc32(payload) != crc:
                problem = f"checksum mismatch in block at byte {pos}"
                break
            if kind == _NAMES:
                try:
                    new = json.loads(bytes(payload))
                except ValueError:
                    problem = f"unreadable names in block at byte {pos}"
                    break
                names.extend(new)
            elif kind == _CURVE:
                size = int.from_bytes(payload[:4], "little") if length >= 4 else length
                o = 4 + size + (-(4 + size) % 8)
                if count != last[1] or o + 8 * count > length:
                    problem = f"bad curve block at byte {pos}"
                    break
                name = bytes(payload[4:4 + size]).decode(errors="replace")
                curves.setdefault(name, []).append((last[0], np.frombuffer(blob, dtype="<f8", count=count,
                                                                           offset=start + o)))
                ends[-1] = end  # an event's rows and its curves end together
            else:
                if length < count * (_ROW_BYTES + 8 * (kind == _ROWS_V)):
                    problem = f"short rows block at byte {pos}"
                    break
                o = start
                for i, dt in enumerate(_DTYPES):
                    if _COLUMNS[i] == "validation_error" and kind == _ROWS:
                        cols[i].append(np.full(count, np.nan))
                        continue
                    cols[i].append(np.frombuffer(blob, dtype=dt, count=count, offset=o))
                    o += count * np.dtype(dt).itemsize
                seqs.append(seq)
                ends.append(end)
                last = (rows, count)
                rows += count
            pos = end
    train, test, val, wadj, net, epoch = (np.concatenate(c) if c else np.empty(0, d) for c, d in zip(cols, _DTYPES))
    full = _spread(curves, rows)
    return FitnessSegment(
        path=path,
        names=names,
        seqs=seqs,
        block_ends=ends,
        net=net,
        epoch=epoch,
        train_error=train,
        test_error=test,
        validation_error=val,
        weight_adjustments=wadj,
        valid_bytes=pos,  # the end of the file, or the start of the first bad block
        size=len(blob),
        problem=problem,
        curves=full,
    )


def _spread(parts: Mapping[str, list[tuple[int, F64]]], rows: int) -> dict[str, F64]:
    """Each curve as one column over all ``rows``, from its (first row, values) pieces; NaN elsewhere."""
    out: dict[str, F64] = {}
    for name, pieces in parts.items():
        col = out[name] = np.full(rows, np.nan)
        for first, values in pieces:
            col[first:first + len(values)] = values
    return out


class FitnessSegmentBuilder:
    """A :class:`FitnessSegment` built in memory from fitness events, equal to what
    :class:`FitnessWriter` would write and :func:`read_fitness_segment` read back, with no file:
    for a reader whose segment on disk is damaged or disagrees with the log."""

    def __init__(self, path: Path) -> None:
        self.path = path  # the segment it stands for
        self._index: dict[str, int] = {}
        self._seqs: list[int] = []
        self._cols: list[list[np.ndarray]] = [[] for _ in _COLUMNS]
        self._curves: dict[str, list[tuple[int, F64]]] = {}
        self._rows = 0

    def append(
        self,
        seq: int,
        net_ids: Sequence[str],
        epochs: Sequence[int] | npt.ArrayLike,
        train_error: Sequence[float | None] | npt.ArrayLike,
        test_error: Sequence[float | None] | npt.ArrayLike,
        weight_adjustments: Sequence[int] | npt.ArrayLike,
        validation_error: Sequence[float | None] | npt.ArrayLike | None = None,
        curves: Mapping[str, Sequence[float | None]] | None = None,
    ) -> None:
        """One bundle epoch, as :meth:`FitnessWriter.append`."""
        n = len(net_ids)
        for key, values in (curves or {}).items():
            self._curves.setdefault(key, []).append((self._rows, _floats(values, n)))
        self._rows += n
        for name in net_ids:
            self._index.setdefault(name, len(self._index))
        cols = (
            _floats(train_error, n),
            _floats(test_error, n),
            np.full(n, np.nan) if validation_error is None else _floats(validation_error, n),
            np.asarray(weight_adjustments, dtype="<i8").reshape(n),
            np.fromiter((self._index[x] for x in net_ids), dtype="<i4", count=n),
            np.asarray(epochs, dtype="<i4").reshape(n),
        )
        for col, c in zip(self._cols, cols):
            col.append(c)
        self._seqs.append(seq)

    def segment(self) -> FitnessSegment:
        train, test, val, wadj, net, epoch = (np.concatenate(c) if c else np.empty(0, d)
                                              for c, d in zip(self._cols, _DTYPES))
        return FitnessSegment(
            path=self.path, names=list(self._index), seqs=list(self._seqs), block_ends=[], net=net, epoch=epoch,
            train_error=train, test_error=test, validation_error=val, weight_adjustments=wadj, valid_bytes=0,
            size=0, problem=None, curves=_spread(self._curves, self._rows),
        )


@dataclass(frozen=True)
class NetCurve:
    """One net's fitness curve, epochs ascending."""

    net_id: str
    epochs: I32
    train_error: F64
    test_error: F64
    weight_adjustments: I64
    validation_error: F64 | None = None  # None: its data had no validation set
    curves: dict[str, F64] = field(default_factory=dict)  # fitness routines' curves by "routine:split"

    def routine(self, name: str, split: str | None = None) -> F64 | None:
        """A fitness routine's curve on ``split`` (default: the one it is selected on), NaN where not
        evaluated; None where the net has none. ``sse`` is the error itself where no curve of it
        was kept (a stage whose loss is sse)."""
        split = split or self.selected_on
        got = self.curves.get(f"{name}:{split}")
        if got is None and name == "sse" and not any(k.startswith("sse:") for k in self.curves):
            return self.validation_error if split == "validation" else self.test_error
        return got

    def routine_at(self, name: str, split: str, epoch: int) -> float | None:
        """A fitness routine's value on ``split`` at ``epoch`` (:meth:`routine`); None where it has
        no curve, no row at that epoch, or a value that is not finite there."""
        values = self.routine(name, split)
        i = int(np.searchsorted(self.epochs, epoch))
        if values is None or i >= len(self.epochs) or self.epochs[i] != epoch or not np.isfinite(values[i]):
            return None
        return float(values[i])

    @property
    def selected_on(self) -> str:
        """The split that picks its best epoch: ``validation`` where its data had one, else ``test``."""
        return "validation" if self.validation_error is not None else "test"

    def selection(self) -> tuple[int, float] | None:
        """(epoch, error) of its lowest selection error (:func:`angel.ranking.selection_error`: on
        validation where there is a set, else on test), the first on a tie; None if never evaluated."""
        col = self.test_error if self.validation_error is None else self.validation_error
        if not len(col) or np.isnan(col).all():
            return None
        i = int(np.nanargmin(col))
        return int(self.epochs[i]), float(col[i])

    def best(self) -> tuple[int, float] | None:
        """(epoch, test error) at its best epoch (the one :meth:`selection` picks: the lowest test
        error itself where there is no validation set), or None if never evaluated."""
        picked = self.selection()
        if picked is None:
            return None
        i = int(np.searchsorted(self.epochs, picked[0]))
        return picked[0], float(self.test_error[i])


@dataclass(frozen=True)
class FitnessTable:
    """Every net's curve, as flat columns sorted by net then epoch (CSR-style ``offsets``).

    A (net, epoch) reported twice (a net resumed from an earlier checkpoint) keeps the last row.
    """

    net_ids: tuple[str, ...]  # in order of first report
    offsets: I64  # rows of net i are offsets[i]:offsets[i + 1]
    epoch: I32
    train_error: F64
    test_error: F64
    weight_adjustments: I64
    validation_error: F64 | None = None  # NaN where a net has none; None: no net of the run has one
    curves: dict[str, F64] = field(default_factory=dict)  # fitness routines' curves, NaN where a row has none

    def __len__(self) -> int:
        return len(self.net_ids)

    @property
    def rows(self) -> int:
        return len(self.epoch)

    def index(self, net_id: str) -> int:
        try:
            return self._positions()[net_id]
        except KeyError:
            raise StoreError(f"no fitness rows for net {net_id!r}") from None

    def _positions(self) -> dict[str, int]:
        pos: dict[str, int] | None = self.__dict__.get("_pos")
        if pos is None:
            pos = {n: i for i, n in enumerate(self.net_ids)}
            object.__setattr__(self, "_pos", pos)
        return pos

    def curve(self, net_id: str) -> NetCurve:
        i = self.index(net_id)
        s = slice(int(self.offsets[i]), int(self.offsets[i + 1]))
        val = None if self.validation_error is None else self.validation_error[s]
        if val is not None and np.isnan(val).all():
            val = None  # this net's data had no validation set
        curves = {k: v[s] for k, v in self.curves.items() if not np.isnan(v[s]).all()}
        return NetCurve(net_id, self.epoch[s], self.train_error[s], self.test_error[s], self.weight_adjustments[s], val,
                        curves)

    def matrix(self, column: str = "test_error") -> F64:
        """``(nets, max epoch + 1)`` array of a column (or of a routine's curve, ``"classification_error:test"``),
        NaN where a net has no row (surfaces)."""
        values = self.curves.get(column, np.full(self.rows, np.nan)) if ":" in column else getattr(self, column)
        if values is None:  # no validation set in this run
            values = np.full(self.rows, np.nan)
        out = np.full((len(self.net_ids), int(self.epoch.max()) + 1 if self.rows else 0), np.nan)
        rows = np.repeat(np.arange(len(self.net_ids)), np.diff(self.offsets))
        out[rows, self.epoch] = values
        return out

    @classmethod
    def empty(cls) -> FitnessTable:
        return cls((), np.zeros(1, np.int64), np.empty(0, np.int32), np.empty(0), np.empty(0), np.empty(0, np.int64))

    @classmethod
    def from_segments(cls, segs: Sequence[FitnessSegment]) -> FitnessTable:
        names: dict[str, int] = {}
        nets: list[I64] = [np.empty(0, np.int64)]
        epochs: list[I32] = [np.empty(0, np.int32)]
        train: list[F64] = [np.empty(0)]
        test: list[F64] = [np.empty(0)]
        val: list[F64] = [np.empty(0)]
        wadj: list[I64] = [np.empty(0, np.int64)]
        keys = list(dict.fromkeys(k for seg in segs for k in seg.curves))
        curves: dict[str, list[F64]] = {k: [np.empty(0)] for k in keys}
        for seg in segs:
            local = np.fromiter((names.setdefault(n, len(names)) for n in seg.names), np.int64, len(seg.names))
            ok = seg.net < len(local)  # rows beyond the segment's names were cut off by a tear
            nets.append(local[seg.net[ok]])
            epochs.append(seg.epoch[ok])
            train.append(seg.train_error[ok])
            test.append(seg.test_error[ok])
            val.append(seg.validation_error[ok])
            wadj.append(seg.weight_adjustments[ok])
            for k in keys:
                curves[k].append(seg.curves[k][ok] if k in seg.curves else np.full(int(ok.sum()), np.nan))
        return cls._build(
            list(names), np.concatenate(nets), np.concatenate(epochs), np.concatenate(train),
            np.concatenate(test), np.concatenate(wadj), np.concatenate(val),
            {k: np.concatenate(v) for k, v in curves.items()},
        )

    @classmethod
    def _build(cls, names: list[str], net: I64, epoch: I32, train: F64, test: F64, wadj: I64,
               val: F64 | None = None, curves: Mapping[str, F64] | None = None) -> FitnessTable:
        # stable sort by (net, epoch): among duplicates the later row comes last, and is kept
        order = np.lexsort((epoch, net))
        net, epoch = net[order], epoch[order]
        last = np.ones(len(net), dtype=bool)
        if len(net) > 1:
            last[:-1] = (net[1:] != net[:-1]) | (epoch[1:] != epoch[:-1])
        keep = order[last]
        net = net[last]
        counts = np.bincount(net, minlength=len(names)) if len(net) else np.zeros(len(names), np.int64)
        present = counts > 0
        # nets with no surviving rows (all cut off) are dropped so every listed net has a curve
        if not present.all():
            remap = np.cumsum(present) - 1
            names = [n for n, p in zip(names, present) if p]
            net = remap[net]
            counts = counts[present]
        offsets = np.zeros(len(names) + 1, np.int64)
        np.cumsum(counts, out=offsets[1:])
        kept = None if val is None or np.isnan(val).all() else val[keep]
        return cls(
            tuple(names), offsets, epoch[last].astype(np.int32), train[keep], test[keep], wadj[keep], kept,
            {k: v[keep] for k, v in (curves or {}).items() if not np.isnan(v[keep]).all()},
        )


def read_fitness(paths: Sequence[Path]) -> FitnessTable:
    """The table of a run from its fitness segments (in order)."""
    return FitnessTable.from_segments([read_fitness_segment(p) for p in paths])
