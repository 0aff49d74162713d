"""The in-memory data set every trainer consumes: a training set, a distinct, same-shaped test set
and, where given, a validation set distinct from both.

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
    """Training and test exemplars, and optionally validation ones. Validated on construction;
    raise :class:`DataError` if unusable.

    Arrays are float32 tensors: ``train_inputs`` ``(n_train, inputs)``, ``train_targets``
    ``(n_train, outputs)``, and the same for test. ``source`` names where the data came from (a
    file or a generator) so errors can say so.

    ``validation_inputs`` / ``validation_targets`` (both or neither): exemplars that pick a net's
    best epoch, and so the winners, while the test set only measures them. Without them the test
    set does both, as in the thesis, and a test error reported for a selected net is optimistic.
    :meth:`with_validation` carves a validation set out of the training set.
    """

    train_inputs: torch.Tensor
    train_targets: torch.Tensor
    test_inputs: torch.Tensor
    test_targets: torch.Tensor
    name: str = "dataset"
    source: str = "<memory>"
    modalities: tuple[Modality, ...] = ()
    metadata: dict[str, Any] = field(default_factory=dict)
    validation_inputs: torch.Tensor | None = None
    validation_targets: torch.Tensor | None = None

    def __post_init__(self) -> None:
        arrays = {}
        for key in ("train_inputs", "train_targets", "test_inputs", "test_targets"):
            arrays[key] = _as_matrix(getattr(self, key), self.source, key)
            object.__setattr__(self, key, arrays[key])
        if (self.validation_inputs is None) != (self.validation_targets is None):
            raise DataError("validation inputs and targets come together, or neither",
                            source=self.source, array="validation_targets")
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
        _check_distinct(ti, vi, self.source, "test", "the training")
        if self.validation_inputs is not None and self.validation_targets is not None:
            ui = _as_matrix(self.validation_inputs, self.source, "validation_inputs")
            ut = _as_matrix(self.validation_targets, self.source, "validation_targets")
            if ui.shape[0] != ut.shape[0]:
                raise DataError(f"{ui.shape[0]} validation inputs but {ut.shape[0]} validation targets",
                                source=self.source, array="validation_targets")
            if ui.shape[1] != ti.shape[1] or ut.shape[1] != tt.shape[1]:
                raise DataError(f"validation inputs and targets have {ui.shape[1]} and {ut.shape[1]} columns, "
                                f"training ones {ti.shape[1]} and {tt.shape[1]}",
                                source=self.source, array="validation_inputs")
            _check_distinct(ti, ui, self.source, "validation", "the training")
            _check_distinct(vi, ui, self.source, "validation", "the test")
            object.__setattr__(self, "validation_inputs", ui)
            object.__setattr__(self, "validation_targets", ut)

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

    @property
    def has_validation(self) -> bool:
        return self.validation_inputs is not None

    @property
    def n_validation(self) -> int:
        return 0 if self.validation_inputs is None else int(self.validation_inputs.shape[0])

    def splits(self) -> list[tuple[str, torch.Tensor, torch.Tensor]]:
        """``(name, inputs, targets)`` of each split it has: train, validation (if any), test."""
        out = [("train", self.train_inputs, self.train_targets)]
        if self.validation_inputs is not None and self.validation_targets is not None:
            out.append(("validation", self.validation_inputs, self.validation_targets))
        out.append(("test", self.test_inputs, self.test_targets))
        return out

    def with_validation(self, fraction: float, seed: int = 0) -> Dataset:
        """This data set with ``fraction`` of its training exemplars moved to a validation set.

        Chosen by ``seed``; stratified when the targets are one-hot (every row one 1, the rest 0):
        each class gives ``fraction`` of its exemplars, rounded, at least one where it has two or
        more. The order of the exemplars left in training is kept.
        """
        if self.has_validation:
            raise DataError("has a validation set already", source=self.source, array="validation_inputs")
        if not 0.0 < fraction < 1.0:
            raise DataError(f"a validation fraction is between 0 and 1 (exclusive), got {fraction:g}", source=self.source)
        t = self.train_targets
        gen = torch.Generator().manual_seed(seed)
        one_hot = bool(((t == 0) | (t == 1)).all()) and bool((t.sum(1) == 1).all()) and t.shape[1] > 1
        groups = [torch.nonzero(t.argmax(1) == c).flatten() for c in range(t.shape[1])] if one_hot \
            else [torch.arange(self.n_train)]
        picked = []
        for rows in groups:
            k = round(fraction * len(rows))
            if one_hot and k == 0 and len(rows) >= 2:
                k = 1
            k = min(k, len(rows) - 1) if one_hot else k
            picked.append(rows[torch.randperm(len(rows), generator=gen)[:k]])
        val = torch.cat(picked).sort().values
        keep = torch.ones(self.n_train, dtype=torch.bool)
        keep[val] = False
        if len(val) == 0 or int(keep.sum()) == 0:
            raise DataError(f"a validation fraction of {fraction:g} of {self.n_train} training exemplars leaves "
                            f"{len(val)} for validation and {int(keep.sum())} for training; both need some",
                            source=self.source)
        return Dataset(
            self.train_inputs[keep], t[keep], self.test_inputs, self.test_targets, name=self.name, source=self.source,
            modalities=self.modalities, metadata={**self.metadata, "validation": {"fraction": fraction, "seed": seed,
                                                                                "stratified": one_hot}},
            validation_inputs=self.train_inputs[val], validation_targets=t[val],
        )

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
            validation_inputs=None if self.validation_inputs is None else pick(self.validation_inputs),
            validation_targets=self.validation_targets,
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
            validation_inputs=None if self.validation_inputs is None else reduce(self.validation_inputs),
            validation_targets=self.validation_targets,
        )

    # -- identity --------------------------------------------------------------------------
    def content_hash(self) -> str:
        """SHA-256 over the arrays (shape, dtype, bytes) and modality layout; the data's identity
        (a data set without a validation set hashes as before validation sets existed)."""
        cached = self.__dict__.get("_hash")
        if cached is not None:
            return str(cached)
        h = hashlib.sha256()
        h.update(json.dumps([(m.name, m.width) for m in self.modalities]).encode())
        keys = ["train_inputs", "train_targets", "test_inputs", "test_targets"]
        if self.has_validation:
            keys += ["validation_inputs", "validation_targets"]
        for key in keys:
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


def _check_distinct(train: torch.Tensor, test: torch.Tensor, source: str, what: str = "test",
                    other: str = "the training") -> None:
    """A held-out set must be independent of another (``other``): no exemplar may appear in both."""
    def rows(x: torch.Tensor) -> dict[bytes, int]:
        a = x.numpy()
        return {a[i].tobytes(): i for i in range(a.shape[0])}

    train_rows = rows(train)
    shared = [(train_rows[k], j) for k, j in rows(test).items() if k in train_rows]
    if shared:
        i, j = shared[0]
        first = other.removeprefix("the ")
        raise DataError(
            f"{len(shared)} {what} exemplar(s) also appear in {other} set "
            f"(e.g. {first} exemplar {i} = {what} exemplar {j}); the {what} set must be distinct",
            source=source, array=f"{what}_inputs",
        )
