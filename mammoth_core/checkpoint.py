"""Checkpoints: a net's full training state as tensors and JSON text, never as code.

A checkpoint holds everything :class:`~mammoth_core.state.NetState` holds — weights, momentum
buffers, the generator state, best-so-far weights and error, the fitness history and (for the
dual engine) the exemplar coordinates — so a net resumed from it, in any process, continues
exactly as if never interrupted. The format is `safetensors <https://huggingface.co/docs/safetensors>`_:
a JSON header and raw tensor bytes, so loading one cannot execute anything. Many nets may share
one file (``save_states``), so a bundle of a thousand tiny nets is one file, not a thousand.

Every loaded state is checked against its own spec (shapes, dtypes, finite best weights: the rules
of :mod:`mammoth_core.summary`, which reads the same without torch) and a
problem raises :class:`~mammoth_core.exceptions.CheckpointError` naming the file and the net.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load as st_load

import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
from mammoth_core.atomic import atomic_write
from mammoth_core.exceptions import CheckpointError
from mammoth_core.job import config_record
from mammoth_core.summary import ADAM_LISTS, CODES, DUAL, FORMAT, LISTS, NetSummary, read_header, summaries_from_bytes
from mammoth_core.state import Bf16Sum, DualState, NetJob, NetState

__all__ = ["FORMAT", "save_states", "load_states", "states_to_bytes", "states_from_bytes"]




def _job_dict(job: NetJob) -> dict[str, Any]:
    out = {
        "net_id": job.net_id,
        "layers": list(job.spec.layers),
        "activations": list(job.spec.activations),
        "seed": job.seed,
        "config": config_record(job.config),  # a net of the thesis's rules written as before
    }
    if job.spec.fields:  # receptive fields; absent for a dense first layer (files from before read the same)
        out["fields"] = [[list(r) for r in f] for f in job.spec.fields]
    return out


_CODE = {torch.float64: "F64", torch.float32: "F32", torch.float16: "F16", torch.bfloat16: "BF16",
         torch.uint8: "U8", torch.int8: "I8", torch.int16: "I16", torch.int32: "I32", torch.int64: "I64",
         torch.bool: "BOOL"}
_NUMPY_CODE = {dt: code for code, dt in CODES.items() if code != "BF16"}  # BF16 is read as uint16 bits only


def _raw(t: torch.Tensor | np.ndarray[Any, Any]) -> tuple[str, tuple[int, ...], bytes]:
    """A tensor's safetensors dtype code, shape and little-endian bytes."""
    if isinstance(t, np.ndarray):
        return _NUMPY_CODE[t.dtype], t.shape, t.tobytes()
    t = t.detach().cpu()
    code = _CODE.get(t.dtype)
    if code is None:
        raise CheckpointError(f"a tensor of dtype {t.dtype} cannot be checkpointed")
    a = t.contiguous().view(torch.int16).numpy() if code == "BF16" else t.numpy()  # numpy has no bfloat16: its bits
    return code, a.shape, a.tobytes()  # C order, whatever the tensor's strides


def _safetensors(tensors: dict[str, torch.Tensor | np.ndarray[Any, Any]], meta: dict[str, str]) -> bytes:
    """The safetensors layout, written directly: a JSON header padded to 8 bytes, then the tensors
    back to back, widest dtypes first so each is aligned to its width (the library's per-tensor
    overhead was most of a bundle's checkpoint time; its readers read this, tested)."""
    raw = {k: _raw(t) for k, t in tensors.items()}
    header: dict[str, Any] = {"__metadata__": meta}
    parts: list[bytes] = []
    at = 0
    for name in sorted(raw, key=lambda k: -CODES[raw[k][0]].itemsize):  # stable: insertion order within a width
        code, shape, data = raw[name]
        header[name] = {"dtype": code, "shape": list(shape), "data_offsets": [at, at + len(data)]}
        parts.append(data)
        at += len(data)
    head = json.dumps(header, separators=(",", ":")).encode()
    head += b" " * (-len(head) % 8)
    return b"".join([len(head).to_bytes(8, "little"), head, *parts])


def states_to_bytes(states: Sequence[NetState]) -> bytes:
    """Serialise net states into one safetensors blob."""
    tensors: dict[str, torch.Tensor | np.ndarray[Any, Any]] = {}
    nets: list[dict[str, Any]] = []
    for i, s in enumerate(states):
        p = f"{i}."
        for name in (*LISTS, *ADAM_LISTS):  # (an sgd net has no second moments: empty lists)
            for l, t in enumerate(getattr(s, name)):
                tensors[f"{p}{name}.{l}"] = t
        tensors[f"{p}rng_state"] = s.rng_state
        tensors[f"{p}train_error"] = np.asarray(s.train_error, dtype=np.float64)
        tensors[f"{p}test_error"] = np.asarray(s.test_error, dtype=np.float64)
        if s.validation_error:  # only where its data had a validation split
            tensors[f"{p}validation_error"] = np.asarray(s.validation_error, dtype=np.float64)
        for key, values in s.curves.items():  # fitness routines' curves, where it followed any
            tensors[f"{p}curve.{key}"] = np.asarray(values, dtype=np.float64)
        if s.dual is not None:
            for name in DUAL:
                tensors[f"{p}dual.{name}"] = getattr(s.dual, name)
        if s.input_offset is not None:
            tensors[f"{p}input_offset"] = s.input_offset
        if s.bf16_sum is not None:
            tensors[f"{p}bf16_sum"] = s.bf16_sum.z
        nets.append({
            "job": _job_dict(s.job),
            "epoch": s.epoch,
            "best_epoch": s.best_epoch,
            # repr of a float round-trips exactly; inf/nan are spelled out
            "best_test_error": repr(s.best_test_error),
            "best_validation_error": repr(s.best_validation_error),
            "status": s.status.value,
            "diverged_epoch": s.diverged_epoch,
            "dual_data_hash": s.dual.data_hash if s.dual is not None else None,
            "bf16_sum_data_hash": s.bf16_sum.data_hash if s.bf16_sum is not None else None,
        })
    return _safetensors(tensors, {"format": FORMAT, "nets": json.dumps(nets)})


def states_from_bytes(blob: bytes, source: str = "<bytes>") -> list[NetState]:
    """Deserialise and validate net states: checked as :func:`mammoth_core.summary.summaries_from_bytes`
    checks them, then its tensors made by safetensors."""
    h = read_header(blob, source)
    summaries = summaries_from_bytes(blob, source, h)
    # the library makes the tensors, each of its own bytes. Tensors made otherwise (numpy views
    # into one copy of the blob, or clones of them) held the same bits, yet a saved winner's
    # drive came out different in the last bits (test_saved_winners_replay_the_same_drive): the
    # memory layout seems to pick another SIMD path through a matmul; the cause is not pinned down
    try:
        tensors = st_load(blob)
    except SafetensorError as e:
        raise CheckpointError(f"{source}: not a readable checkpoint ({e})") from None
    return [_state(i, r, n, tensors) for i, (r, n) in enumerate(zip(summaries, h.nets))]


def _state(i: int, r: NetSummary, n: dict[str, Any], tensors: dict[str, torch.Tensor]) -> NetState:
    p = f"{i}."
    dual = None
    if n.get("dual_data_hash") is not None:
        dual = DualState(n["dual_data_hash"], *(tensors[f"{p}dual.{name}"] for name in DUAL))
    bf16_sum = None
    if n.get("bf16_sum_data_hash") is not None:
        bf16_sum = Bf16Sum(n["bf16_sum_data_hash"], tensors[f"{p}bf16_sum"])
    return NetState(
        job=r.job, epoch=r.epoch, rng_state=tensors[f"{p}rng_state"], best_epoch=r.best_epoch,
        best_test_error=r.best_test_error, status=r.status, diverged_epoch=r.diverged_epoch,
        train_error=r.train_error, test_error=r.test_error, dual=dual, input_offset=tensors.get(f"{p}input_offset"),
        bf16_sum=bf16_sum, validation_error=r.validation_error, best_validation_error=r.best_validation_error,
        curves=r.curves,
        **{name: [tensors[f"{p}{name}.{l}"] for l in range(r.spec.depth)] for name in LISTS},
        **{name: [tensors[f"{p}{name}.{l}"] for l in range(r.spec.depth)] for name in ADAM_LISTS
           if f"{p}{name}.0" in tensors},
    )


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
