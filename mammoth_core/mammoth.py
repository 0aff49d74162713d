"""MAMMOTH: feature nets (FeNNs) whose frozen hidden units feed a Task Net (thesis section 3.1).

::

    raw inputs ──┬─ range (1024) ──► range FeNN 1024-7-11 ──► 7 hidden units ──┐
                 ├─ colour (900) ──► colour FeNN 900-5-11 ──► 5 hidden units ──┼─► Task Net 12-10-11 ──► steering
                 └─ (additional raw inputs, "connectionist glue") ─────────────┘

* A FeNN is trained on its own task first, then **frozen**: :class:`FrozenNet` holds copies of
  its weights, and nothing in MAMMOTH ever writes to them. What matters is the FeNN's hidden
  representation, not its outputs: a FeNN's own output may be irrelevant or even opposite to the
  task (the thesis's colour FeNN learns to *avoid* vegetation, the Task Net to drive over it).
* **Harvest.** Running the data set through the FeNNs once and keeping their hidden activations
  makes a plain data set for the Task Net (:func:`task_dataset`); Task Net sweeps then never
  recompute FeNNs. :class:`ActivationCache` keys harvests by the FeNN's and the data's content
  hashes, so every Task Net of a sweep (and every later run on the same data) shares one harvest,
  and it counts the FeNN forward passes that saved.
* **Inference** always runs from raw inputs (:class:`MammothNet`), so a deployed MAMMOTH net is
  the FeNNs plus the Task Net, exactly as on the vehicle.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file
from safetensors.torch import save as st_save

import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
from mammoth_core.atomic import atomic_write
from mammoth_core.data.dataset import Dataset, Modality
from mammoth_core.data.modality import decimate
from mammoth_core.exceptions import DataError, SpecError
from mammoth_core.mlp import hidden_activations
from mammoth_core.spec import MLPSpec
from mammoth_core.state import NetState

__all__ = ["FrozenNet", "ActivationCache", "HarvestStats", "harvest", "task_dataset", "MammothNet",
           "forward_passes_avoided"]


@dataclass(frozen=True, eq=False)
class FrozenNet:
    """A trained net whose weights never change again, the input modalities it reads, and the
    resolution it reads them at (``resolution`` f: each image modality's f x f blocks averaged,
    :func:`~mammoth_core.data.modality.decimate`), so it always runs from full-resolution raw rows."""

    name: str
    spec: MLPSpec
    weights: tuple[torch.Tensor, ...]
    biases: tuple[torch.Tensor, ...]
    modalities: tuple[str, ...]
    resolution: int = 1

    def __post_init__(self) -> None:
        if len(self.weights) != self.spec.depth or len(self.biases) != self.spec.depth:
            raise SpecError(f"{self.name}: {self.spec.depth} weight layers expected")
        for l, (w, b) in enumerate(zip(self.weights, self.biases)):
            want = (self.spec.layers[l + 1], self.spec.layers[l])
            if tuple(w.shape) != want or tuple(b.shape) != want[:1]:
                raise SpecError(f"{self.name}: layer {l} is {tuple(w.shape)}, spec {self.spec} needs {want}")
        # private, read-only-by-convention copies: the caller's tensors can change, these cannot
        object.__setattr__(self, "weights", tuple(w.detach().clone().requires_grad_(False) for w in self.weights))
        object.__setattr__(self, "biases", tuple(b.detach().clone().requires_grad_(False) for b in self.biases))

    @classmethod
    def from_state(cls, state: NetState, modalities: Sequence[str], name: str | None = None,
                   best: bool = True, resolution: int = 1) -> FrozenNet:
        """Freeze a trained net at its best epoch (or its current weights with ``best=False``)."""
        w, b = state.best_model() if best else (state.weights, state.biases)
        return cls(name or state.net_id, state.spec, tuple(w), tuple(b), tuple(modalities), resolution)

    @property
    def hidden_units(self) -> int:
        """Width of the last hidden layer: what this FeNN contributes to a Task Net."""
        if self.spec.depth < 2:
            raise SpecError(f"{self.name} ({self.spec}) has no hidden layer to feed a Task Net")
        return self.spec.layers[-2]

    def content_hash(self) -> str:
        """SHA-256 of the architecture, activations, modalities and exact weight bytes."""
        cached = self.__dict__.get("_hash")
        if cached is not None:
            return str(cached)
        text = f"{self.spec}|{','.join(self.spec.activations)}|{','.join(self.modalities)}"
        h = hashlib.sha256((text + (f"|1/{self.resolution}" if self.resolution != 1 else "")).encode())
        for t in (*self.weights, *self.biases):
            h.update(str(t.dtype).encode())
            h.update(t.contiguous().numpy().tobytes())
        digest = h.hexdigest()
        object.__setattr__(self, "_hash", digest)
        return digest

    def inputs_of(self, x: torch.Tensor, layout: Sequence[Modality]) -> torch.Tensor:
        """This net's input columns out of raw rows laid out as ``layout`` (modality blocks)."""
        starts, start = {}, 0
        for m in layout:
            starts[m.name] = (start, m)
            start += m.width
        try:
            blocks = [starts[n] for n in self.modalities]
        except KeyError as e:
            raise DataError(f"{self.name} reads modality {e.args[0]!r}, which the inputs do not have "
                            f"(they have {', '.join(starts)})") from None
        if self.resolution == 1:
            cols = [x[:, s : s + m.width] for s, m in blocks]
        else:
            try:
                cols = [torch.from_numpy(decimate(x[:, s : s + m.width].numpy(), m, self.resolution)) for s, m in blocks]
            except ValueError as e:
                raise DataError(f"{self.name} reads at 1/{self.resolution} resolution: {e}") from None
        out = torch.cat(cols, dim=1) if len(cols) > 1 else cols[0]
        if out.shape[1] != self.spec.inputs:
            raise DataError(f"{self.name} takes {self.spec.inputs} inputs, its modalities give {out.shape[1]}")
        return out

    def hidden(self, x: torch.Tensor) -> torch.Tensor:
        """Last hidden layer's activations for this net's own inputs ``x`` (exemplars, inputs)."""
        return hidden_activations(self.weights, self.biases, self.spec.activations, x)[-2]

    def outputs(self, x: torch.Tensor) -> torch.Tensor:
        return hidden_activations(self.weights, self.biases, self.spec.activations, x)[-1]


@dataclass
class HarvestStats:
    """What harvesting did and saved."""

    harvests: int = 0  # (FeNN, data set) pairs computed
    hits: int = 0  # requests answered from the cache
    forward_passes: int = 0  # FeNN forward passes (one exemplar through one FeNN) performed


@dataclass
class ActivationCache:
    """FeNN hidden activations per (FeNN content hash, data content hash), in memory and optionally on disk."""

    root: Path | None = None
    stats: HarvestStats = field(default_factory=HarvestStats)
    _mem: dict[tuple[str, str], dict[str, torch.Tensor]] = field(default_factory=dict)

    def _path(self, key: tuple[str, str]) -> Path | None:
        return None if self.root is None else self.root / f"harvest-{key[0][:20]}-{key[1][:20]}.safetensors"

    def get(self, fenn: FrozenNet, data: Dataset) -> dict[str, torch.Tensor]:
        """Hidden activations of ``fenn`` on each split of ``data`` (raw rows with its modalities):
        ``train``, ``test`` and, where the data has one, ``validation``."""
        key = (fenn.content_hash(), data.content_hash())
        if key in self._mem:
            self.stats.hits += 1
            return self._mem[key]
        want = {name: (x.shape[0], fenn.hidden_units) for name, x, _ in data.splits()}
        path = self._path(key)
        if path is not None and path.exists():
            try:
                t = load_file(str(path))
                if set(t) == set(want) and all(t[k].shape == shape for k, shape in want.items()):
                    self._mem[key] = t
                    self.stats.hits += 1
                    return t
            except (SafetensorError, KeyError, OSError):
                pass  # damaged entry: recompute and overwrite
        acts = {name: fenn.hidden(fenn.inputs_of(x, data.modalities)) for name, x, _ in data.splits()}
        self.stats.harvests += 1
        self.stats.forward_passes += sum(shape[0] for shape in want.values())
        self._mem[key] = acts
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(path, st_save({k: v.contiguous() for k, v in acts.items()}))
        return acts


def harvest(fenns: Sequence[FrozenNet], data: Dataset, cache: ActivationCache | None = None
            ) -> list[dict[str, torch.Tensor]]:
    """Every FeNN's hidden activations on each split of ``data`` (see :meth:`ActivationCache.get`)."""
    cache = cache or ActivationCache()
    return [cache.get(f, data) for f in fenns]


def task_dataset(fenns: Sequence[FrozenNet], data: Dataset, additional: Sequence[str] = (),
                 cache: ActivationCache | None = None) -> Dataset:
    """The Task Net's data set: FeNN hidden activations (+ additional raw modalities), same targets.

    Columns are the FeNNs' hidden units in order, each FeNN a modality named after it, then the
    additional raw modalities.
    """
    if not fenns:
        raise SpecError("a Task Net needs at least one FeNN")
    names = [f.name for f in fenns]
    if len(set(names)) != len(names):
        raise SpecError(f"FeNN names must be unique, got {names}")
    acts = harvest(fenns, data, cache)
    raw = data.select(list(additional)) if additional else None
    extra = {name: x for name, x, _ in raw.splits()} if raw else {}

    def inputs(split: str) -> torch.Tensor:
        return torch.cat([a[split] for a in acts] + ([extra[split]] if raw else []), dim=1)

    mods = tuple(Modality(f.name, f.hidden_units) for f in fenns) + (raw.modalities if raw else ())
    return Dataset(
        inputs("train"), data.train_targets, inputs("test"), data.test_targets,
        name=f"{data.name}→[{'+'.join(names)}]", source=data.source, modalities=mods,
        metadata={"harvested_from": data.content_hash(), "fenns": {f.name: f.content_hash() for f in fenns},
                  "additional": list(additional)},
        validation_inputs=inputs("validation") if data.has_validation else None,
        validation_targets=data.validation_targets,
    )


@dataclass(frozen=True, eq=False)
class MammothNet:
    """FeNNs + Task Net, run from raw inputs."""

    fenns: tuple[FrozenNet, ...]
    task: FrozenNet  # its modalities: the FeNN names, then any additional raw modalities
    additional: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        want = sum(f.hidden_units for f in self.fenns)
        raw = self.task.spec.inputs - want
        if raw < 0 or (raw > 0 and not self.additional):
            raise SpecError(f"Task Net {self.task.spec} has {self.task.spec.inputs} inputs but the FeNNs give "
                            + " + ".join(str(f.hidden_units) for f in self.fenns) + f" = {want} hidden units "
                            f"(+{len(self.additional)} additional modalities)")

    @property
    def connections(self) -> int:
        return sum(f.spec.connections for f in self.fenns) + self.task.spec.connections

    def forward(self, x: torch.Tensor, layout: Sequence[Modality]) -> torch.Tensor:
        """Outputs for raw input rows ``x`` laid out as ``layout`` (e.g. range then colour)."""
        parts = [f.hidden(f.inputs_of(x, layout)) for f in self.fenns]
        if self.additional:
            starts, start = {}, 0
            for m in layout:
                starts[m.name] = (start, m.width)
                start += m.width
            parts += [x[:, s : s + w] for s, w in (starts[n] for n in self.additional)]
        return self.task.outputs(torch.cat(parts, dim=1))


def forward_passes_avoided(task_states: Sequence[NetState], fenns: Sequence[FrozenNet], data: Dataset) -> int:
    """FeNN forward passes that training these Task Nets from raw inputs would have needed.

    Without a harvest every epoch would push each training exemplar through every FeNN, and every
    test evaluation each test exemplar: ``sum over Task Nets of (epochs evaluated on the training
    set x n_train + test evaluations x n_test) x FeNNs``.
    """
    total = 0
    for s in task_states:
        train_evals = len(s.train_error)
        test_evals = sum(1 for v in s.test_error if v == v)  # not NaN
        total += (train_evals * data.n_train + test_evals * data.n_test) * len(fenns)
    return total
