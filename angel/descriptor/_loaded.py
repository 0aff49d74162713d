"""A validated descriptor with its data sets' shapes resolved: what planning and the NetMaker read."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from angel.descriptor._models import (
    ChooserSpec,
    Descriptor,
    Generate,
    Reuse,
    InputChoice,
    ReuseEntry,
    Stage,
    TaskNetStage,
)
from mammoth_core.sim.names import STEERING_BINS  # not mammoth_core.steering: checking a descriptor needs no torch
from mammoth_core.data.modality import Modality

__all__ = ["DataInfo", "FennSource", "LoadedDescriptor", "generated_info", "SIMULATOR_MODALITIES",
           "EDGE_MODALITIES"]

SIMULATOR_MODALITIES: tuple[Modality, ...] = (Modality("range", 16 * 64, (16, 64)),
                                              Modality("colour", 3 * 15 * 20, (3, 15, 20)))
"""Every simulator scenario's inputs: a 16 x 64 range image and a 15 x 20 RGB image (thesis 7.4)."""
EDGE_MODALITIES: tuple[Modality, ...] = (Modality("retina", 7 * 7, (7, 7)),)
"""The edge images' inputs: one 7 x 7 retina (thesis 6.4.1.3)."""


@dataclass(frozen=True)
class DataInfo:
    """A data set's shape, from a generator's definition or an NPZ file's headers (no data loaded)."""

    name: str
    modalities: tuple[Modality, ...]
    n_outputs: int
    n_train: int
    n_test: int
    path: Path | None = None  # an NPZ file, resolved
    generate: Generate | None = None  # or a built-in generator
    n_validation: int = 0  # the file's own validation split (0: none)
    class_targets: bool | None = None  # targets are class probabilities (None: not read; generators' are not)

    @property
    def n_inputs(self) -> int:
        return sum(m.width for m in self.modalities)

    def modality(self, name: str) -> Modality | None:
        return next((m for m in self.modalities if m.name == name), None)

    def width(self, names: tuple[str, ...] | list[str]) -> int:
        """Columns of these modalities (each must exist)."""
        total = 0
        for n in names:
            m = self.modality(n)
            if m is None:
                raise KeyError(n)
            total += m.width
        return total

    def describe(self) -> str:
        src = f"{self.path}" if self.path is not None else (
            f"generate {self.generate.scenario} x{self.generate.exemplars} seed {self.generate.seed}"
            if self.generate is not None else "?")
        mods = " + ".join(f"{m.name} ({m.width})" for m in self.modalities)
        return f"{self.name}: {src}; {mods}; {self.n_outputs} outputs"


def generated_info(name: str, gen: Generate) -> DataInfo:
    """The shape a built-in generator gives: the edge images, or any simulator scenario."""
    if gen.scenario == "edges":
        return DataInfo(name, EDGE_MODALITIES, 1, gen.exemplars, gen.exemplars, generate=gen, class_targets=False)
    return DataInfo(name, SIMULATOR_MODALITIES, STEERING_BINS, gen.exemplars, gen.exemplars, generate=gen,
                    class_targets=False)


@dataclass(frozen=True)
class FennSource:
    """One entry of a Task Net's ``fenns``: a fenn stage of this descriptor, or a reused FeNN."""

    index: int
    stage: str | None
    reuse: Reuse | None
    modalities: tuple[str, ...]

    @property
    def label(self) -> str:
        if self.stage is not None:
            return self.stage
        assert self.reuse is not None
        return f"{self.reuse.run}:{self.reuse.net}"


@dataclass(frozen=True)
class LoadedDescriptor:
    """A descriptor that validated, where it came from, and its data sets' shapes."""

    descriptor: Descriptor
    file: str | None
    base_dir: Path
    data: Mapping[str, DataInfo]
    order: tuple[str, ...]  # stages, dependencies first, otherwise in the order written

    @property
    def name(self) -> str:
        if self.descriptor.name:
            return self.descriptor.name
        return Path(self.file).stem if self.file else "descriptor"

    def stage(self, name: str) -> Stage:
        return self.descriptor.stages[name]

    def chooser(self, name: str) -> ChooserSpec:
        """The stage's own chooser, else the descriptor's."""
        return self.stage(name).chooser or self.descriptor.chooser

    def stage_data(self, name: str) -> DataInfo:
        return self.data[self.stage(name).data]

    def input_sets(self, name: str) -> tuple[tuple[Modality, ...], ...]:
        """The raw-input alternatives the stage tries, in canonical order: one (a Task Net's additional
        inputs, else the stage's inputs, default all the data's) unless its ``inputs`` are a choice."""
        stage = self.stage(name)
        info = self.stage_data(name)
        if isinstance(stage, TaskNetStage):
            sets: tuple[tuple[str, ...], ...] = (tuple(stage.additional_inputs),)
        elif isinstance(stage.inputs, InputChoice):
            sets = stage.inputs.alternatives()
        elif stage.inputs is not None:
            sets = (tuple(stage.inputs),)
        else:
            return (info.modalities,)
        return tuple(tuple(m for m in (info.modality(n) for n in names) if m is not None) for names in sets)

    def raw_inputs(self, name: str) -> tuple[Modality, ...]:
        """Raw input modalities of a stage that reads one set of them (see :meth:`input_sets`); of
        one with alternatives, every modality any alternative reads."""
        sets = self.input_sets(name)
        if len(sets) == 1:
            return sets[0]
        return tuple({m.name: m for s in sets for m in s}.values())

    def outputs(self, name: str) -> int:
        stage = self.stage(name)
        return stage.outputs if stage.outputs is not None else self.stage_data(name).n_outputs

    def fenn_sources(self, name: str) -> tuple[FennSource, ...]:
        stage = self.stage(name)
        if not isinstance(stage, TaskNetStage):
            return ()
        out = []
        for i, ref in enumerate(stage.fenns):
            if isinstance(ref, ReuseEntry):
                out.append(FennSource(i, None, ref.reuse, tuple(ref.reuse.inputs)))
            else:
                mods = tuple(m.name for m in self.raw_inputs(ref))
                out.append(FennSource(i, ref, None, mods))
        return tuple(out)

    def feeding_stages(self) -> frozenset[str]:
        """Stages whose nets later stages read as FeNNs (their final states are needed after they end)."""
        return frozenset(src.stage for name in self.order for src in self.fenn_sources(name) if src.stage)

    def dependencies(self, name: str) -> tuple[str, ...]:
        """Stages that must finish first: a Task Net's fenn stages, then ``after``."""
        deps = [s.stage for s in self.fenn_sources(name) if s.stage is not None]
        deps += [a for a in self.stage(name).after if a not in deps]
        return tuple(deps)
