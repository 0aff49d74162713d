"""Checkpoints: a net's full training state as tensors and JSON text, never as code.

A checkpoint holds everything :class:`~mammoth_core.state.NetState` holds — weights, momentum
buffers, the generator state, best-so-far weights and error, the fitness history and (for the
dual engine) the exemplar coordinates — so a net resumed from it, in any process, continues
exactly as if never interrupted. The format is `safetensors <https://huggingface.co/docs/safetensors>`_:
a JSON header and raw tensor bytes, so loading one cannot execute anything. Many nets may share
one file (``save_states``), so a bundle of a thousand tiny nets is one file, not a thousand.

Every loaded state is checked against its own spec (shapes, dtypes, finite best weights) and a
problem raises :class:`~mammoth_core.exceptions.CheckpointError` naming the file and the net.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.numpy import save as np_save
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
from mammoth_core.atomic import atomic_write
from mammoth_core.exceptions import CheckpointError, SpecError
from mammoth_core.spec import MLPSpec
from mammoth_core.state import DualState, NetJob, NetState, NetStatus, TrainConfig

__all__ = ["FORMAT", "save_states", "load_states", "states_to_bytes", "states_from_bytes"]

FORMAT = "angel-netstate/1"
_LISTS = ("weights", "biases", "weight_velocity", "bias_velocity", "best_weights", "best_biases")
_DUAL = ("origin_w", "origin_b", "coeff", "velocity", "best_coeff")


def _job_dict(job: NetJob) -> dict[str, Any]:
    return {
        "net_id": job.net_id,
        "layers": list(job.spec.layers),
        "activations": list(job.spec.activations),
        "seed": job.seed,
        "config": asdict(job.config),
    }


# dtypes numpy holds exactly: through numpy, a blob of a bundle's few hundred small tensors is
# written ~4x and read ~2x faster than through safetensors.torch (its per-tensor overhead), and
# the bytes are the same; anything else (bfloat16) goes the torch way
_NUMPY_DTYPES = frozenset({torch.float64, torch.float32, torch.float16, torch.uint8, torch.int8, torch.int16,
                           torch.int32, torch.int64, torch.bool})
_NUMPY_CODES: dict[str, np.dtype[Any]] = {code: np.dtype(t) for code, t in (
    ("F64", "<f8"), ("F32", "<f4"), ("F16", "<f2"), ("U8", "u1"), ("I8", "i1"), ("I16", "<i2"), ("I32", "<i4"),
    ("I64", "<i8"), ("BOOL", "?"))}
_TORCH_OF = {"F64": torch.float64, "F32": torch.float32, "F16": torch.float16}


def _cpu(t: torch.Tensor) -> torch.Tensor:
    return t.detach().to("cpu").contiguous()


def states_to_bytes(states: Sequence[NetState]) -> bytes:
    """Serialise net states into one safetensors blob."""
    tensors: dict[str, torch.Tensor | np.ndarray] = {}
    nets: list[dict[str, Any]] = []
    for i, s in enumerate(states):
        p = f"{i}."
        for name in _LISTS:
            for l, t in enumerate(getattr(s, name)):
                tensors[f"{p}{name}.{l}"] = t
        tensors[f"{p}rng_state"] = s.rng_state
        tensors[f"{p}train_error"] = np.asarray(s.train_error, dtype=np.float64)
        tensors[f"{p}test_error"] = np.asarray(s.test_error, dtype=np.float64)
        if s.dual is not None:
            for name in _DUAL:
                tensors[f"{p}dual.{name}"] = getattr(s.dual, name)
        if s.input_offset is not None:
            tensors[f"{p}input_offset"] = s.input_offset
        nets.append({
            "job": _job_dict(s.job),
            "epoch": s.epoch,
            "best_epoch": s.best_epoch,
            # repr of a float round-trips exactly; inf/nan are spelled out
            "best_test_error": repr(s.best_test_error),
            "status": s.status.value,
            "diverged_epoch": s.diverged_epoch,
            "dual_data_hash": s.dual.data_hash if s.dual is not None else None,
        })
    meta = {"format": FORMAT, "nets": json.dumps(nets)}
    if all(isinstance(t, np.ndarray) or t.dtype in _NUMPY_DTYPES for t in tensors.values()):
        return bytes(np_save({k: t if isinstance(t, np.ndarray) else _cpu(t).numpy() for k, t in tensors.items()},
                             metadata=meta))
    return bytes(st_save({k: torch.from_numpy(t) if isinstance(t, np.ndarray) else _cpu(t)
                          for k, t in tensors.items()}, metadata=meta))


def _arrays(blob: bytes, header: dict[str, Any], header_len: int) -> tuple[dict[str, torch.Tensor], frozenset[torch.dtype]]:
    """The blob's tensors, each a view of one writable copy of its data (no copy per tensor), and
    the floating dtypes whose every value in the blob is finite (one check per dtype, not one per
    tensor: a bundle's blob holds hundreds of small tensors). Bounds are checked as safetensors does."""
    data = bytearray(blob[8 + header_len:])
    out: dict[str, torch.Tensor] = {}
    spans: dict[str, tuple[int, int]] = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        dt = _NUMPY_CODES[info["dtype"]]
        shape = tuple(int(d) for d in info["shape"])
        lo, hi = (int(o) for o in info["data_offsets"])
        count = math.prod(shape)
        if min(shape, default=0) < 0 or not 0 <= lo <= hi <= len(data) or hi - lo != count * dt.itemsize:
            raise ValueError(f"tensor {name!r}: offsets {lo}..{hi} do not fit its shape {shape} or the data")
        out[name] = torch.from_numpy(np.frombuffer(data, dt, count, lo).reshape(shape))
        a, b = spans.get(info["dtype"], (lo, hi))
        spans[info["dtype"]] = (min(a, lo), max(b, hi))
    finite = frozenset(_TORCH_OF[code] for code, (lo, hi) in spans.items() if code in _TORCH_OF and bool(
        np.isfinite(np.frombuffer(data, _NUMPY_CODES[code], (hi - lo) // _NUMPY_CODES[code].itemsize, lo)).all()))
    return out, finite


def states_from_bytes(blob: bytes, source: str = "<bytes>") -> list[NetState]:
    """Deserialise and validate net states."""
    finite: frozenset[torch.dtype] = frozenset()
    try:
        header_len = int.from_bytes(blob[:8], "little")
        if not 0 < header_len <= len(blob) - 8:
            raise ValueError(f"header length {header_len} does not fit a blob of {len(blob)} bytes")
        header = json.loads(blob[8 : 8 + header_len])
        if not isinstance(header, dict):
            raise ValueError("the header is not a JSON object")
        if all(isinstance(v, dict) and v.get("dtype") in _NUMPY_CODES for k, v in header.items() if k != "__metadata__"):
            tensors, finite = _arrays(blob, header, header_len)
        else:
            tensors = st_load(blob)
    except (SafetensorError, ValueError, UnicodeDecodeError, KeyError, TypeError) as e:
        raise CheckpointError(f"{source}: not a readable checkpoint ({e})") from None
    meta = header.get("__metadata__") or {}
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{source}: format {meta.get('format')!r}, expected {FORMAT!r}")
    try:
        nets = json.loads(meta["nets"])
    except (KeyError, ValueError) as e:
        raise CheckpointError(f"{source}: damaged metadata ({e})") from None
    return [_state(i, n, tensors, source, finite) for i, n in enumerate(nets)]


def _state(i: int, n: dict[str, Any], tensors: dict[str, torch.Tensor], source: str,
           finite: frozenset[torch.dtype] = frozenset()) -> NetState:
    where = f"{source}: net #{i}"
    try:
        j = n["job"]
        where = f"{source}: net {j['net_id']!r}"
        spec = MLPSpec(tuple(j["layers"]), tuple(j["activations"]))
        job = NetJob(j["net_id"], spec, int(j["seed"]), TrainConfig(**j["config"]))
        p = f"{i}."
        lists = {name: [tensors[f"{p}{name}.{l}"] for l in range(spec.depth)] for name in _LISTS}
        dual = None
        if n.get("dual_data_hash") is not None:
            dual = DualState(n["dual_data_hash"], *(tensors[f"{p}dual.{name}"] for name in _DUAL))
        state = NetState(
            job=job,
            epoch=int(n["epoch"]),
            rng_state=tensors[f"{p}rng_state"],
            best_epoch=None if n["best_epoch"] is None else int(n["best_epoch"]),
            best_test_error=float(n["best_test_error"]),
            status=NetStatus(n["status"]),
            diverged_epoch=n["diverged_epoch"],
            train_error=tensors[f"{p}train_error"].tolist(),
            test_error=tensors[f"{p}test_error"].tolist(),
            dual=dual,
            input_offset=tensors.get(f"{p}input_offset"),
            **lists,
        )
    except KeyError as e:
        raise CheckpointError(f"{where}: missing {e.args[0]!r}") from None
    except (SpecError, TypeError, ValueError) as e:
        raise CheckpointError(f"{where}: {e}") from None
    _validate(state, where, finite)
    return state


def _validate(s: NetState, where: str, finite: frozenset[torch.dtype] = frozenset()) -> None:
    """``finite``: dtypes known to hold no NaN or Inf anywhere in the blob (not checked again)."""
    layers = s.spec.layers
    for name in _LISTS:
        for l, t in enumerate(getattr(s, name)):
            want: tuple[int, ...] = (layers[l + 1], layers[l]) if "weight" in name else (layers[l + 1],)
            if tuple(t.shape) != want:
                raise CheckpointError(f"{where}: {name}[{l}] has shape {tuple(t.shape)}, expected {want}")
            if not t.is_floating_point():
                raise CheckpointError(f"{where}: {name}[{l}] has dtype {t.dtype}, expected floating point")
    for name in ("best_weights", "best_biases"):
        if not all(t.dtype in finite or bool(torch.isfinite(t).all()) for t in getattr(s, name)):
            raise CheckpointError(f"{where}: {name} contain NaN or Inf")
    if len(s.train_error) != len(s.test_error):
        raise CheckpointError(f"{where}: train and test histories differ in length")
    if s.epoch < 0 or (s.best_epoch is not None and not 0 <= s.best_epoch <= s.epoch):
        raise CheckpointError(f"{where}: epoch {s.epoch} / best epoch {s.best_epoch} are inconsistent")
    if s.input_offset is not None and tuple(s.input_offset.shape) != (layers[0],):
        raise CheckpointError(f"{where}: input_offset has shape {tuple(s.input_offset.shape)}, expected {(layers[0],)}")
    if math.isnan(s.best_test_error):
        raise CheckpointError(f"{where}: best test error is NaN")
    if s.dual is not None:
        h, n_in = layers[1], layers[0]
        d = s.dual
        shapes: dict[str, tuple[int, ...]] = {"origin_w": (h, n_in), "origin_b": (h,)}
        for name, want in shapes.items():
            if tuple(getattr(d, name).shape) != want:
                raise CheckpointError(f"{where}: dual.{name} has shape {tuple(getattr(d, name).shape)}, expected {want}")
        n_train = d.coeff.shape[1] if d.coeff.ndim == 2 else -1
        for name in ("coeff", "velocity", "best_coeff"):
            if tuple(getattr(d, name).shape) != (h, n_train):
                raise CheckpointError(f"{where}: dual.{name} has shape {tuple(getattr(d, name).shape)}, expected {(h, n_train)}")


def save_states(path: str | os.PathLike[str], states: Sequence[NetState]) -> Path:
    """Write states atomically (:func:`mammoth_core.atomic.atomic_write`): a reader never sees half a file."""
    return atomic_write(path, states_to_bytes(states))


def load_states(path: str | os.PathLike[str]) -> list[NetState]:
    """Read and validate the states in a checkpoint file."""
    path = Path(path)
    try:
        blob = path.read_bytes()
    except OSError as e:
        raise CheckpointError(f"{path}: cannot read ({e.strerror})") from None
    return states_from_bytes(blob, str(path))
