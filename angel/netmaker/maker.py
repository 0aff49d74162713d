"""The Maker: a Chooser's choice -> a concrete net to train, and nets -> bundles for the fused engine.

"The Maker takes the basic description from the Chooser and turns that description into all of
the relevant files. One goal is to conserve storage space by using symbolic links to all of the
large data files" (appendix B 2.1.1). Here, a made net refers to its data -- never copies it --
by the NPZ file's content hash, or by the descriptor's data name and generator parameters.

* **Net id**: stable and readable, ``range_fenn/1024-9-11/lr0.002/r2`` (:meth:`StageSpace.net_id`).
* **Spec**: :class:`~mammoth_core.spec.MLPSpec` with the stage's activations; a Task Net's
  inputs are its FeNN winners' last-hidden-layer units (in ``fenns`` order), then its
  additional raw inputs.
* **Seed**: derived from (run seed, stage, architecture, repeat) only, so it never depends on
  scheduling; nets differing only in learning parameters start from the same weights.
* **Config**: :class:`~mammoth_core.state.TrainConfig` from the stage's ``train`` block.
* **Bundles**: nets sharing a data set, FeNN inputs, :func:`~mammoth_core.state.bundle_key`,
  precision and engine are grouped, at most ``max_bundle`` per bundle, in the order given.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

from angel.descriptor import LoadedDescriptor, StageKind, TaskNetStage
from angel.exceptions import UsageError
from angel.netmaker._base import NetChoice, StageSpace, Winner, derive_seed
from angel.netmaker._staged import stage_space
from angel.pruning import judged_epochs
from mammoth_core.data.modality import layout_at
from mammoth_core.exceptions import SpecError
from mammoth_core.spec import Fields, Layout, MLPSpec, fields_for
from mammoth_core.job import EngineMode, NetJob, Precision, TrainConfig, bundle_key

__all__ = ["DataSource", "FennInput", "MadeNet", "BundlePlan", "Maker", "file_sha256"]


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class DataSource:
    """Where a net's exemplars come from, and which raw input columns (modalities) it reads."""

    name: str
    source: Literal["npz", "generate"]
    modalities: tuple[str, ...]
    path: str | None = None
    sha256: str | None = None  # of the NPZ file's bytes
    scenario: str | None = None
    exemplars: int | None = None  # per split
    seed: int | None = None
    resolution: int = 1  # the modalities' images reduced by this factor
    validation: float | None = None  # this fraction of the training exemplars carved out to validate on

    @property
    def key(self) -> str:
        """The data's identity: its content hash, or its generator and parameters; plus the columns,
        the resolution they are read at and any validation carve."""
        base = f"npz:{self.sha256}" if self.source == "npz" else f"generate:{self.scenario}:{self.exemplars}:{self.seed}"
        return (f"{base}[{'+'.join(self.modalities)}]" + (f"@1/{self.resolution}" if self.resolution != 1 else "")
                + (f"~v{self.validation!r}" if self.validation is not None else ""))


@dataclass(frozen=True)
class FennInput:
    """A block of a Task Net's inputs: the last hidden layer of a frozen FeNN, run on the raw data."""

    source: str  # the fenn stage, or run:RUN_ID
    net_id: str
    layers: tuple[int, ...]
    modalities: tuple[str, ...]  # what the FeNN reads from the Task Net's data
    resolution: int = 1  # and the factor it reduces their images by

    @property
    def units(self) -> int:
        return self.layers[-2]


@dataclass(frozen=True)
class MadeNet:
    """A net ready to train."""

    net_id: str
    stage: str
    stage_index: int
    kind: StageKind
    job: NetJob
    data: DataSource
    features: tuple[FennInput, ...]  # a Task Net's FeNN inputs, first; then data.modalities raw
    fitness: tuple[str, ...]
    choice: NetChoice
    precision: Precision = "fp32"  # the stage's train.precision and train.engine: one per bundle
    engine: EngineMode = "auto"

    @property
    def spec(self) -> MLPSpec:
        return self.job.spec


@dataclass(frozen=True)
class BundlePlan:
    """Nets that train together in one fused computation: same data, same FeNN inputs, same key."""

    bundle_id: str
    data: DataSource
    features: tuple[FennInput, ...]
    nets: tuple[MadeNet, ...]


class Maker:
    """Turns choices into :class:`MadeNet`\\ s for one run of one descriptor."""

    def __init__(self, loaded: LoadedDescriptor, *, seed: int | None = None, max_bundle: int | None = None) -> None:
        self.loaded = loaded
        self.seed = loaded.descriptor.seed if seed is None else seed
        self.max_bundle = max_bundle or loaded.descriptor.max_bundle
        self._spaces: dict[str, StageSpace] = {}
        self._hashes: dict[Path, str] = {}

    def _space(self, stage: str, choice: NetChoice) -> StageSpace:
        # Net ids depend only on which axes vary; a Task Net's combinations count comes from its
        # FeNN stages' winner counts, known from the descriptor.
        if stage not in self._spaces:
            space = stage_space(self.loaded, stage)
            if isinstance(self.loaded.stage(stage), TaskNetStage):
                n = 1
                for src in self.loaded.fenn_sources(stage):
                    if src.stage is not None:
                        n *= self.loaded.stage(src.stage).winners.count
                space = replace(space, combos=((),) * n)
            self._spaces[stage] = space
        return self._spaces[stage]

    def _judged(self, stage: str) -> tuple[int, ...]:
        return judged_epochs(self.loaded.stage(stage).pruner_config(self.loaded.descriptor.seed))

    def net_id(self, choice: NetChoice) -> str:
        return self._space(choice.stage, choice).net_id(choice)

    def seed_of(self, choice: NetChoice) -> int:
        """The net's initial-weights seed: (run seed, stage, architecture, repeat) -> 63 bits."""
        return derive_seed(self.seed, choice.stage, choice.architecture, choice.repeat)

    def data_source(self, stage: str, choice: NetChoice | None = None) -> DataSource:
        """Where a stage's nets' raw inputs come from; a choice's own inputs and resolution where its
        stage chooses them."""
        loaded = self.loaded
        info = loaded.stage_data(stage)
        if choice is not None and choice.inputs:
            mods = choice.inputs
        else:
            mods = tuple(m.name for m in loaded.input_sets(stage)[0])
        res = choice.resolution if choice is not None else 1
        val = loaded.stage(stage).validation
        if info.path is not None:
            path = info.path.resolve()
            if path not in self._hashes:
                try:
                    self._hashes[path] = file_sha256(path)
                except OSError as e:
                    raise UsageError(f"data set {info.name!r}: cannot read {path}: {e}") from None
            return DataSource(info.name, "npz", mods, path=str(path), sha256=self._hashes[path], resolution=res,
                              validation=val)
        gen = info.generate
        assert gen is not None
        return DataSource(info.name, "generate", mods, scenario=gen.scenario, exemplars=gen.exemplars, seed=gen.seed,
                          resolution=res, validation=val)

    def _raw_layout(self, source: DataSource, stage: str) -> Layout:
        """The net's raw inputs as blocks (width, image shape), at its resolution."""
        info = self.loaded.stage_data(stage)
        try:
            return layout_at((m for m in (info.modality(n) for n in source.modalities) if m is not None),
                             source.resolution)
        except ValueError as e:
            raise UsageError(f"stage {stage!r}: {e}") from None

    def _fields(self, choice: NetChoice, layout: Layout) -> Fields:
        if choice.connectivity != "full" and len(choice.layers) < 3:
            raise UsageError(f"choice {choice.architecture} of stage {choice.stage!r} has no hidden layer for "
                             f"connectivity {choice.connectivity!r}")
        try:
            return fields_for(choice.connectivity, layout, choice.layers[1])
        except SpecError as e:
            raise UsageError(f"choice {choice.architecture} of stage {choice.stage!r}: {e}") from None

    def _features(self, stage: str, winners: tuple[Winner, ...]) -> tuple[FennInput, ...]:
        sources = self.loaded.fenn_sources(stage)
        if len(sources) != len(winners):
            raise UsageError(f"Task Net stage {stage!r} reads {len(sources)} FeNNs, the choice names {len(winners)}")
        return tuple(FennInput(w.source, w.net_id, w.layers, w.inputs or src.modalities, w.resolution)
                     for src, w in zip(sources, winners))

    def make(self, choice: NetChoice) -> MadeNet:
        """The concrete net for one choice. Raises :class:`UsageError` for a choice not of this descriptor."""
        loaded = self.loaded
        if choice.stage not in loaded.descriptor.stages:
            raise UsageError(f"no stage {choice.stage!r} in descriptor {loaded.name!r}")
        stage = loaded.stage(choice.stage)
        features = self._features(choice.stage, choice.winners) if isinstance(stage, TaskNetStage) else ()
        data = self.data_source(choice.stage, choice)
        layout = self._raw_layout(data, choice.stage)
        expected = sum(w for w, _ in layout) + sum(f.units for f in features)
        if choice.layers[0] != expected or choice.layers[-1] != loaded.outputs(choice.stage):
            raise UsageError(f"choice {choice.architecture} does not fit stage {choice.stage!r}: it takes "
                             f"{expected} inputs and gives {loaded.outputs(choice.stage)} outputs")
        acts = (stage.activations.hidden,) * (len(choice.layers) - 2) + (stage.activations.output,)
        spec = MLPSpec(choice.layers, acts, self._fields(choice, layout))
        if spec.connections != choice.connections:
            raise UsageError(f"choice {choice.architecture} of stage {choice.stage!r} says {choice.connections} "
                             f"weights; its receptive fields give {spec.connections}")
        t = stage.train
        config = TrainConfig(
            max_epochs=t.max_epochs, learning_rate=choice.learning_rate, momentum=choice.momentum,
            lr_scale=t.lr_scale, eval_every=t.eval_every, checkpoint_every=t.checkpoint_every,
            patience=t.patience, init_scale=t.init_scale, optimizer=t.optimizer, beta1=t.betas[0], beta2=t.betas[1],
            eps=t.eps, loss=t.loss, batch=t.batch, shuffle_seed=t.shuffle_seed, weight_decay=t.weight_decay,
            schedule=t.schedule, step_every=t.step_every or 0, step_gamma=t.step_gamma,
            fitness_every=t.fitness_every or 0,
        )
        net_id = self.net_id(choice)
        return MadeNet(
            net_id=net_id,
            stage=choice.stage,
            stage_index=loaded.order.index(choice.stage),
            kind=stage.kind,
            job=NetJob(net_id, spec, self.seed_of(choice), config),
            data=data,
            features=features,
            fitness=tuple(stage.fitness),
            choice=choice,
            precision=t.precision,
            engine=t.engine,
        )

    def make_all(self, choices: Iterable[NetChoice]) -> list[MadeNet]:
        return [self.make(c) for c in choices]

    def remake(self, choices: Sequence[NetChoice], batches: Iterable[Sequence[str]]
               ) -> tuple[list[MadeNet], dict[str, BundlePlan]]:
        """A run's nets re-made from its record: ``choices`` in the order chosen, ``batches`` the net
        ids of each ``nets_chosen`` event. Returns the nets and each net's bundle as first made
        (bundles are made batch by batch, as the NetMaker made them)."""
        made = self.make_all(choices)
        by_id = {m.net_id: m for m in made}
        original: dict[str, BundlePlan] = {}
        for ids in batches:
            for b in self.bundles([by_id[i] for i in ids if i in by_id]):
                for m in b.nets:
                    original[m.net_id] = b
        return made, original

    def bundles(self, nets: Sequence[MadeNet]) -> list[BundlePlan]:
        """Group nets for the fused engine: same data, FeNN inputs, ``bundle_key``, precision, engine and
        pruner's judged epochs (a Trainer reports one set of them), at most ``max_bundle`` each; groups
        in order of first appearance.

        A group too big for one bundle is split into bundles of balanced cost (connections x max
        epochs), so bundles running side by side on different machines finish together: nets are
        dealt, dearest first, in snake order; each bundle keeps the nets in the order given.
        """
        groups: dict[tuple[object, ...], list[MadeNet]] = {}
        for net in nets:
            key = (net.data.key, tuple((f.net_id, f.modalities, f.resolution) for f in net.features), bundle_key(net.job),
                   net.precision, net.engine, self._judged(net.stage))
            groups.setdefault(key, []).append(net)
        out: list[BundlePlan] = []
        for members in groups.values():
            k = -(-len(members) // self.max_bundle)
            order = sorted(range(len(members)),
                           key=lambda i: (-members[i].spec.connections * members[i].job.config.max_epochs, i))
            bins: list[list[int]] = [[] for _ in range(k)]
            for rank, i in enumerate(order):
                lap, pos = divmod(rank, k)
                bins[pos if lap % 2 == 0 else k - 1 - pos].append(i)
            for b in bins:
                chunk = tuple(members[i] for i in sorted(b))
                digest = hashlib.sha1("\n".join(n.net_id for n in chunk).encode()).hexdigest()[:12]
                out.append(BundlePlan(f"{chunk[0].data.name}-{digest}", chunk[0].data, chunk[0].features, chunk))
        return out
