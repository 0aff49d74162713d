"""What a checkpoint says of each of its nets, read and checked without torch.

A checkpoint (:mod:`mammoth_core.checkpoint`) is a safetensors blob: a JSON header that names
each tensor's dtype, shape and bytes, and whose metadata describes each net (its job, epoch,
best epoch and error, status). :func:`summaries_from_bytes` checks all of it — every tensor a net
needs is there with its spec's shape and a floating dtype, its best weights are finite, its
histories and epochs agree — from the header and the raw bytes, and returns one
:class:`NetSummary` per net: the net's bookkeeping and fitness history, no weights. It is the only
place these rules live: :func:`mammoth_core.checkpoint.states_from_bytes` calls it before it
builds tensors. Needing numpy only, it is cheap enough to run in a small helper process (the
Monitor decodes uploads that way, off its own interpreter lock).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mammoth_core.exceptions import CheckpointError, SpecError
from mammoth_core.fitness import at_best
from mammoth_core.job import NetJob, NetStatus, OfJob, TrainConfig
from mammoth_core.spec import MLPSpec

__all__ = ["FORMAT", "LISTS", "ADAM_LISTS", "DUAL", "CODES", "NetSummary", "Header", "read_header",
           "summaries_from_bytes"]

FORMAT = "angel-netstate/1"
LISTS = ("weights", "biases", "weight_velocity", "bias_velocity", "best_weights", "best_biases")
ADAM_LISTS = ("weight_sq", "bias_sq")  # an adam net's second moments (its first: the velocities)
DUAL = ("origin_w", "origin_b", "coeff", "velocity", "best_coeff")

# safetensors dtype codes -> how numpy reads them (BF16 is read as the top half of a float32)
CODES: dict[str, np.dtype[Any]] = {code: np.dtype(t) for code, t in (
    ("F64", "<f8"), ("F32", "<f4"), ("F16", "<f2"), ("BF16", "<u2"), ("U8", "u1"), ("I8", "i1"), ("I16", "<i2"),
    ("I32", "<i4"), ("I64", "<i8"), ("BOOL", "?"))}
FLOATS = frozenset({"F64", "F32", "F16", "BF16"})


@dataclass(frozen=True)
class NetSummary(OfJob):
    """One net of a checkpoint, without its tensors: what the Monitor records of an upload."""

    job: NetJob
    epoch: int
    best_epoch: int | None
    best_test_error: float
    status: NetStatus
    diverged_epoch: int | None
    train_error: list[float]
    test_error: list[float]  # NaN where the test set was not evaluated
    validation_error: list[float] = field(default_factory=list)  # likewise; empty: its data had no split
    best_validation_error: float = math.inf  # at best_epoch (inf: no split, or not evaluated yet)
    # fitness routines' curves on the held-out splits, by "routine:split" (NaN where not evaluated)
    curves: dict[str, list[float]] = field(default_factory=dict)

    def fitness_at_best(self) -> dict[str, float]:
        """Each routine's value at the best epoch on the split that selected it (validation where
        the data had one, else test): what choosers rank on. Empty before any evaluation."""
        return at_best(self.curves, self.best_epoch, bool(self.validation_error))


@dataclass(frozen=True)
class _Tensor:
    code: str
    shape: tuple[int, ...]
    lo: int
    hi: int


@dataclass(frozen=True)
class Header:
    """A blob's parsed header: where each tensor lies (offsets into ``data``), and its nets' metadata."""

    tensors: dict[str, _Tensor]
    nets: list[dict[str, Any]]
    data_start: int  # where the tensors' bytes begin in the blob

    def array(self, blob: bytes | bytearray, name: str, raw: bool = False) -> np.ndarray[Any, Any]:
        """Tensor ``name`` as a numpy view of ``blob``; BF16 as the float32 it widens to (``raw``:
        its bits, as uint16)."""
        t = self.tensors[name]
        dt = CODES[t.code]
        a = np.frombuffer(blob, dt, (t.hi - t.lo) // dt.itemsize, self.data_start + t.lo).reshape(t.shape)
        return (a.astype("<u4") << 16).view("<f4") if t.code == "BF16" and not raw else a


def read_header(blob: bytes, source: str = "<bytes>") -> Header:
    """Parse and check a blob's header (format, bounds, metadata); the tensors are not read."""
    try:
        header_len = int.from_bytes(blob[:8], "little")
        if not 0 < header_len <= len(blob) - 8:
            raise ValueError(f"header length {header_len} does not fit a blob of {len(blob)} bytes")
        header = json.loads(blob[8 : 8 + header_len])
        if not isinstance(header, dict):
            raise ValueError("the header is not a JSON object")
        size = len(blob) - 8 - header_len
        tensors: dict[str, _Tensor] = {}
        for name, info in header.items():
            if name == "__metadata__":
                continue
            code = info["dtype"]
            if code not in CODES:
                raise ValueError(f"tensor {name!r} has dtype {code!r}")
            shape = tuple(int(d) for d in info["shape"])
            lo, hi = (int(o) for o in info["data_offsets"])
            if min(shape, default=0) < 0 or not 0 <= lo <= hi <= size or hi - lo != math.prod(shape) * CODES[code].itemsize:
                raise ValueError(f"tensor {name!r}: offsets {lo}..{hi} do not fit its shape {shape} or the data")
            tensors[name] = _Tensor(code, shape, lo, hi)
    except (ValueError, UnicodeDecodeError, KeyError, TypeError) as e:
        raise CheckpointError(f"{source}: not a readable checkpoint ({e})") from None
    meta = header.get("__metadata__") or {}
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{source}: format {meta.get('format')!r}, expected {FORMAT!r}")
    try:
        nets = json.loads(meta["nets"])
        if not isinstance(nets, list) or not all(isinstance(n, dict) for n in nets):
            raise ValueError("nets is not a list of objects")
    except (KeyError, ValueError, TypeError) as e:
        raise CheckpointError(f"{source}: damaged metadata ({e})") from None
    return Header(tensors, nets, 8 + header_len)


def summaries_from_bytes(blob: bytes, source: str = "<bytes>", header: Header | None = None) -> list[NetSummary]:
    """Every net of a checkpoint blob, checked (see the module's docstring); raises
    :class:`~mammoth_core.exceptions.CheckpointError` naming the source and the net.
    ``header``: the blob's, when the caller has read it already."""
    h = header or read_header(blob, source)
    finite = _finite_codes(h, blob)
    return [_summary(i, n, h, blob, source, finite) for i, n in enumerate(h.nets)]


def _finite_codes(h: Header, blob: bytes) -> frozenset[str]:
    """The float dtypes whose bytes hold no NaN or Inf anywhere (one check each, not one per
    tensor: a bundle's blob holds hundreds of small ones). A dtype whose span is interleaved with
    another's may read as non-finite: its tensors are then checked one by one."""
    spans: dict[str, tuple[int, int]] = {}
    for t in h.tensors.values():
        a, b = spans.get(t.code, (t.lo, t.hi))
        spans[t.code] = (min(a, t.lo), max(b, t.hi))
    out = set()
    for code, (lo, hi) in spans.items():
        if code in FLOATS:
            span = Header({"span": _Tensor(code, ((hi - lo) // CODES[code].itemsize,), lo, hi)}, [], h.data_start)
            if bool(np.isfinite(span.array(blob, "span")).all()):
                out.add(code)
    return frozenset(out)


def _summary(i: int, n: dict[str, Any], h: Header, blob: bytes, source: str, finite: frozenset[str]) -> NetSummary:
    where = f"{source}: net #{i}"
    p = f"{i}."
    try:
        j = n["job"]
        where = f"{source}: net {j['net_id']!r}"
        spec = MLPSpec(tuple(j["layers"]), tuple(j["activations"]),
                       tuple(tuple((int(a), int(b)) for a, b in f) for f in j.get("fields", ())))
        job = NetJob(j["net_id"], spec, int(j["seed"]), TrainConfig(**j["config"]))
        absent = [name for name in (f"{p}rng_state", f"{p}train_error", f"{p}test_error") if name not in h.tensors]
        if absent:
            raise KeyError(absent[0])
        summary = NetSummary(
            job=job,
            epoch=int(n["epoch"]),
            best_epoch=None if n["best_epoch"] is None else int(n["best_epoch"]),
            best_test_error=float(n["best_test_error"]),
            status=NetStatus(n["status"]),
            diverged_epoch=n["diverged_epoch"],
            train_error=h.array(blob, f"{p}train_error").tolist(),
            test_error=h.array(blob, f"{p}test_error").tolist(),
            validation_error=h.array(blob, f"{p}validation_error").tolist() if f"{p}validation_error" in h.tensors else [],
            best_validation_error=float(n.get("best_validation_error", "inf")),
            curves={name[len(p) + 6:]: h.array(blob, name).tolist() for name in h.tensors
                    if name.startswith(f"{p}curve.")},
        )
        _check(where, summary, n, p, h.tensors, lambda name: h.tensors[name].code in finite or bool(
            np.isfinite(h.array(blob, name)).all()))
    except KeyError as e:
        raise CheckpointError(f"{where}: missing {e.args[0]!r}") from None
    except (SpecError, TypeError, ValueError) as e:
        raise CheckpointError(f"{where}: {e}") from None
    return summary


def _check(where: str, r: NetSummary, n: Mapping[str, Any], p: str, tensors: Mapping[str, _Tensor],
           is_finite: Callable[[str], bool]) -> None:
    layers = r.spec.layers
    adam = [name for name in ADAM_LISTS if f"{p}{name}.0" in tensors]
    if r.job.config.optimizer == "adam" and len(adam) != len(ADAM_LISTS):
        raise CheckpointError(f"{where}: an adam net without its second moments")
    for name in (*LISTS, *adam):
        for l in range(r.spec.depth):
            t = tensors[f"{p}{name}.{l}"]
            want: tuple[int, ...] = (layers[l + 1], layers[l]) if "weight" in name else (layers[l + 1],)
            if t.shape != want:
                raise CheckpointError(f"{where}: {name}[{l}] has shape {t.shape}, expected {want}")
            if t.code not in FLOATS:
                raise CheckpointError(f"{where}: {name}[{l}] has dtype {t.code}, expected floating point")
    for name in ("best_weights", "best_biases"):
        if not all(is_finite(f"{p}{name}.{l}") for l in range(r.spec.depth)):
            raise CheckpointError(f"{where}: {name} contain NaN or Inf")
    if len(r.train_error) != len(r.test_error):
        raise CheckpointError(f"{where}: train and test histories differ in length")
    if r.validation_error and len(r.validation_error) != len(r.train_error):
        raise CheckpointError(f"{where}: train and validation histories differ in length")
    for key, values in r.curves.items():
        if len(values) != len(r.train_error):
            raise CheckpointError(f"{where}: the {key} curve and the train history differ in length")
    if math.isnan(r.best_validation_error):
        raise CheckpointError(f"{where}: best validation error is NaN")
    if r.epoch < 0 or (r.best_epoch is not None and not 0 <= r.best_epoch <= r.epoch):
        raise CheckpointError(f"{where}: epoch {r.epoch} / best epoch {r.best_epoch} are inconsistent")
    offset = tensors.get(f"{p}input_offset")
    if offset is not None and offset.shape != (layers[0],):
        raise CheckpointError(f"{where}: input_offset has shape {offset.shape}, expected {(layers[0],)}")
    if math.isnan(r.best_test_error):
        raise CheckpointError(f"{where}: best test error is NaN")
    if n.get("bf16_sum_data_hash") is not None:
        z = tensors.get(f"{p}bf16_sum")
        if z is None or len(z.shape) != 2 or z.shape[0] != layers[1] or z.code not in FLOATS:
            raise CheckpointError(f"{where}: bf16_sum is missing or not a (hidden, exemplars) float matrix")
        if not is_finite(f"{p}bf16_sum"):
            raise CheckpointError(f"{where}: bf16_sum contains NaN or Inf")
    if n.get("dual_data_hash") is not None:
        d = {name: tensors[f"{p}dual.{name}"] for name in DUAL}
        h, n_in = layers[1], layers[0]
        for name, want in {"origin_w": (h, n_in), "origin_b": (h,)}.items():
            if d[name].shape != want:
                raise CheckpointError(f"{where}: dual.{name} has shape {d[name].shape}, expected {want}")
        n_train = d["coeff"].shape[1] if len(d["coeff"].shape) == 2 else -1
        for name in ("coeff", "velocity", "best_coeff"):
            if d[name].shape != (h, n_train):
                raise CheckpointError(f"{where}: dual.{name} has shape {d[name].shape}, expected {(h, n_train)}")
