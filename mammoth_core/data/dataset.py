"""The in-memory data set every trainer consumes: a training set and a distinct, same-shaped test set.

Inputs are one matrix per split, ``(exemplars, inputs)``; named *modalities* describe which
column block came from which sensor (range image, red/green/blue, ...), so a FeNN can take just
its modality. A data set is identified by the content hash of its arrays, so many nets share one
copy and a checkpoint can say which data it belongs to.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
from mammoth_core.data.modality import Modality, decimate
from mammoth_core.exceptions import DataError

__all__ = ["Modality", "Dataset"]


@dataclass(frozen=True, eq=False)
class Dataset:
    """Training and test exemplars. Validated on construction; raise :class:`DataError` if unusable.

    Arrays are float32 tensors: ``train_inputs`` ``(n_train, inputs)``, ``train_targets``
    ``(n_train, outputs)``, and the same for test. ``source`` names where the data came from (a
    file or a generator) so errors can say so.
    """

    train_inputs: torch.Tensor
    train_targets: torch.Tensor
    test_inputs: torch.Tensor
    test_targets: torch.Tensor
    name: str = "dataset"
    source: str = "<memory>"
    modalities: tuple[Modality, ...] = ()
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        arrays = {}
        for key in ("train_inputs", "train_targets", "test_inputs", "test_targets"):
            arrays[key] = _as_matrix(getattr(self, key), self.source, key)
            object.__setattr__(self, key, arrays[key])
        ti, tt, vi, vt = (arrays[k] for k in ("train_inputs", "train_targets", "test_inputs", "test_targets"))
        if ti.shape[0] != tt.shape[0]:
            raise DataError(
                f"{ti.shape[0]} training inputs but {tt.shape[0]} training targets",
                source=self.source, array="train_targets",
            )
        if vi.shape[0] != vt.shape[0]:
            raise DataError(
                f"{vi.shape[0]} test inputs but {vt.shape[0]} test targets",
                source=self.source, array="test_targets",
            )
        if ti.shape[1] != vi.shape[1]:
            raise DataError(
                f"test inputs have {vi.shape[1]} columns, training inputs {ti.shape[1]}",
                source=self.source, array="test_inputs",
            )
        if tt.shape[1] != vt.shape[1]:
            raise DataError(
                f"test targets have {vt.shape[1]} columns, training targets {tt.shape[1]}",
                source=self.source, array="test_targets",
            )
        mods = self.modalities or (Modality("input", ti.shape[1]),)
        if sum(m.width for m in mods) != ti.shape[1]:
            raise DataError(
                f"modalities {[(m.name, m.width) for m in mods]} cover "
                f"{sum(m.width for m in mods)} columns, inputs have {ti.shape[1]}",
                source=self.source, array="train_inputs",
            )
        object.__setattr__(self, "modalities", tuple(mods))
        _check_distinct(ti, vi, self.source)

    # -- shape -----------------------------------------------------------------------------
    @property
    def n_inputs(self) -> int:
        return int(self.train_inputs.shape[1])

    @property
    def n_outputs(self) -> int:
        return int(self.train_targets.shape[1])

    @property
    def n_train(self) -> int:
        return int(self.train_inputs.shape[0])

    @property
    def n_test(self) -> int:
        return int(self.test_inputs.shape[0])

    def modality_slice(self, name: str) -> slice:
        """Column range of one modality."""
        start = 0
        for m in self.modalities:
            if m.name == name:
                return slice(start, start + m.width)
            start += m.width
        known = ", ".join(m.name for m in self.modalities)
        raise DataError(f"no modality {name!r}; this data set has {known}", source=self.source)

    def select(self, modalities: list[str] | tuple[str, ...]) -> Dataset:
        """A data set of just these modalities' input columns (same targets)."""
        slices = [self.modality_slice(n) for n in modalities]

        def pick(x: torch.Tensor) -> torch.Tensor:
            return torch.cat([x[:, s] for s in slices], dim=1).contiguous()

        return Dataset(
            pick(self.train_inputs), self.train_targets, pick(self.test_inputs), self.test_targets,
            name=f"{self.name}[{'+'.join(modalities)}]", source=self.source,
            modalities=tuple(m for n in modalities for m in self.modalities if m.name == n),
            metadata=dict(self.metadata),
        )

    def at_resolution(self, factor: int) -> Dataset:
        """Every modality at ``1/factor`` of its resolution (:func:`~mammoth_core.data.modality.decimate`:
        block means), same targets. Raises :class:`DataError` for a modality without an image shape."""
        if factor == 1:
            return self
        try:
            mods = tuple(m.at(factor) for m in self.modalities)
        except ValueError as e:
            raise DataError(str(e), source=self.source) from None

        def reduce(x: torch.Tensor) -> torch.Tensor:
            blocks, start = [], 0
            for m in self.modalities:
                blocks.append(decimate(x[:, start : start + m.width].numpy(), m, factor))
                start += m.width
            return torch.from_numpy(np.concatenate(blocks, axis=1))

        return Dataset(
            reduce(self.train_inputs), self.train_targets, reduce(self.test_inputs), self.test_targets,
            name=f"{self.name}@1/{factor}", source=self.source, modalities=mods,
            metadata={**self.metadata, "resolution": factor},
        )

    # -- identity --------------------------------------------------------------------------
    def content_hash(self) -> str:
        """SHA-256 over the arrays (shape, dtype, bytes) and modality layout; the data's identity."""
        cached = self.__dict__.get("_hash")
        if cached is not None:
            return str(cached)
        h = hashlib.sha256()
        h.update(json.dumps([(m.name, m.width) for m in self.modalities]).encode())
        for key in ("train_inputs", "train_targets", "test_inputs", "test_targets"):
            a = getattr(self, key).numpy()
            h.update(f"{key}:{a.shape}:{a.dtype}".encode())
            h.update(np.ascontiguousarray(a).tobytes())
        digest = h.hexdigest()
        object.__setattr__(self, "_hash", digest)
        return digest


def _as_matrix(value: Any, source: str, name: str) -> torch.Tensor:
    if isinstance(value, np.ndarray):
        value = torch.from_numpy(np.ascontiguousarray(value))
    if not isinstance(value, torch.Tensor):
        raise DataError(f"expected an array, got {type(value).__name__}", source=source, array=name)
    x: torch.Tensor = value
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise DataError(
            f"expected a 2-D array (exemplars, columns), got shape {tuple(x.shape)}",
            source=source, array=name,
        )
    if x.shape[0] == 0 or x.shape[1] == 0:
        raise DataError(f"empty array of shape {tuple(x.shape)}", source=source, array=name)
    if not (x.is_floating_point() or x.dtype in (torch.int8, torch.int16, torch.int32, torch.int64, torch.uint8)):
        raise DataError(f"expected numbers, got dtype {x.dtype}", source=source, array=name)
    x = x.detach().to("cpu", torch.float32).contiguous()
    bad = ~torch.isfinite(x)
    if bool(bad.any()):
        row, col = (int(v) for v in bad.nonzero()[0])
        count = int(bad.sum())
        raise DataError(
            f"{count} non-finite value(s) (NaN or Inf); first at exemplar {row}, column {col}",
            source=source, array=name,
        )
    return x


def _check_distinct(train: torch.Tensor, test: torch.Tensor, source: str) -> None:
    """The test set must be independent of the training set: no exemplar may appear in both."""
    def rows(x: torch.Tensor) -> dict[bytes, int]:
        a = x.numpy()
        return {a[i].tobytes(): i for i in range(a.shape[0])}

    train_rows = rows(train)
    shared = [(train_rows[k], j) for k, j in rows(test).items() if k in train_rows]
    if shared:
        i, j = shared[0]
        raise DataError(
            f"{len(shared)} test exemplar(s) also appear in the training set "
            f"(e.g. training exemplar {i} = test exemplar {j}); the test set must be distinct",
            source=source, array="test_inputs",
        )
