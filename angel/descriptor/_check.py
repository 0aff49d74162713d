"""Checks across fields: references between stages and data sets, cycles, data files, shapes, sizes.

Each check reports through ``report(path, message)`` and carries on, so a descriptor's every
problem comes out in one pass. Checks only look at parts that validated on their own; a reference
to a stage or data set that exists but is itself invalid is not reported again.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path

from angel import fitness as fitness_routines
from angel.descriptor._loaded import DataInfo, generated_info
from angel.descriptor._models import (
    InputChoice,
    MAX_NETS,
    MAX_NETS_PER_STAGE,
    MAX_POINTS_PER_STAGE,
    ChooserSpec,
    DataSpec,
    FennStage,
    FileData,
    GeneticChooser,
    OptunaChooser,
    RandomChooser,
    ReuseEntry,
    Stage,
    TaskNetStage,
)
from angel.descriptor._yaml import Path as DocPath
from mammoth_core.data.modality import Modality
from mammoth_core.data.npz import inspect_npz, verify_npz
from mammoth_core.exceptions import DataError

__all__ = ["Report", "check_data", "check_stages", "chooser_points", "stage_order"]

Report = Callable[[DocPath, str], None]


def chooser_points(chooser: ChooserSpec, space: int) -> int:
    """How many distinct points of a space of ``space`` points the chooser trains (each x repeats)."""
    if isinstance(chooser, RandomChooser):
        return min(chooser.samples, space)
    if isinstance(chooser, GeneticChooser):
        return min(chooser.population * chooser.generations, space)
    if isinstance(chooser, OptunaChooser):
        return min(chooser.trials, space)
    return space


def _names(items: list[str]) -> str:
    return ", ".join(items) if items else "none"


def check_data(data: Mapping[str, DataSpec], base_dir: Path, report: Report,
               roots: tuple[Path, ...] | None = None, verify: bool = False) -> dict[str, DataInfo]:
    """Resolve every data set's shape: generators by definition, files from their NPZ headers.

    ``verify``: also read every value of every data file (bounded memory; see
    :func:`~mammoth_core.data.npz.verify_npz`), so NaN, Inf or a file cut short is found now, not
    after a search has started. Every problem with a file is reported at ``data.<name>.path``.

    ``roots``: when given (a coordinator reading files for a remote submitter), a data file must
    lie inside one of these folders (after resolving symbolic links and ``..``); anything else is
    refused *before it is opened*, so a descriptor cannot make the coordinator read, or even
    reveal the existence of, files outside them.
    """
    read = verify_npz if verify else inspect_npz
    out: dict[str, DataInfo] = {}
    for name, spec in data.items():
        if isinstance(spec, FileData):
            path = Path(spec.path).expanduser()
            path = path if path.is_absolute() else base_dir / path
            if roots is not None:
                real = Path(os.path.realpath(path))
                if not any(real.is_relative_to(Path(os.path.realpath(r))) for r in roots):
                    report(("data", name, "path"), f"{spec.path}: outside the folders this coordinator may read "
                           f"data from ({', '.join(str(r) for r in roots)}); start `angel up --data-root DIR`")
                    continue
            try:
                info = read(path)
            except DataError as e:
                what = f"{e.array}: {e.problem}" if e.array else e.problem
                report(("data", name, "path"), f"{path}: {what}")
                continue
            except (OSError, ValueError) as e:  # e.g. a path with a NUL byte, or too long
                report(("data", name, "path"), f"cannot open {spec.path!r}: {e}")
                continue
            except MemoryError:  # reading is bounded: a machine short of memory, still a problem
                report(("data", name, "path"), f"{path}: ran out of memory reading it")
                continue
            if info.n_train < 1 or info.n_test < 1:
                report(("data", name, "path"), f"{path}: needs at least one training and one test exemplar, "
                       f"has {info.n_train} and {info.n_test}")
                continue
            out[name] = DataInfo(name, info.modalities, info.n_outputs, info.n_train, info.n_test, path=path,
                                 n_validation=info.n_validation, class_targets=info.class_targets)
        else:
            out[name] = generated_info(name, spec.generate)
    return out


def _modalities_in(info: DataInfo, names: list[str], path: DocPath, report: Report) -> bool:
    ok = True
    for i, m in enumerate(names):
        if info.modality(m) is None:
            report((*path, i), f"data set {info.name!r} has no modality {m!r}; it has "
                   f"{_names([x.name for x in info.modalities])}")
            ok = False
    return ok


_SHAPE_HINT = "(an NPZ gives one as meta.modalities [name, width, [rows, cols]])"


def _images_read(name: str, stage: Stage, info: DataInfo, report: Report, key: str, why: str) -> list[Modality] | None:
    """The modalities a stage reads, for a gene that reads images (``key``: its field); None, and
    reported, for a Task Net, which reads FeNN hidden units."""
    if isinstance(stage, TaskNetStage):
        report(("stages", name, key), f"a Task Net reads its FeNNs' hidden units, not images: {why}")
        return None
    names = stage.input_names()
    mods = [info.modality(n) for n in names] if names is not None else list(info.modalities)
    return [m for m in mods if m is not None]


def _resolution_fits(name: str, stage: Stage, info: DataInfo, report: Report) -> None:
    """A stage reads its raw inputs at a lower resolution only where every one is an image."""
    mods = _images_read(name, stage, info, report, "resolution", "give resolution to its fenn stages "
                        "(a Task Net's additional raw inputs are read at full resolution)")
    flat = [m.name for m in mods or [] if not m.shape]
    if flat:
        report(("stages", name, "resolution"), f"modalit{'ies' if len(flat) > 1 else 'y'} {_names(flat)} of data set "
               f"{info.name!r} {'have' if len(flat) > 1 else 'has'} no image shape, so cannot be read at lower "
               f"resolution {_SHAPE_HINT}")


def _rows_fit(name: str, stage: Stage, info: DataInfo, report: Report) -> None:
    """Receptive fields over image rows need images to read."""
    mods = _images_read(name, stage, info, report, "connectivity", "connectivity rows is for stages that read raw images")
    if mods is not None and not any(m.shape for m in mods):
        report(("stages", name, "connectivity"), f"connectivity rows gives units bands of image rows, but no modality "
               f"the stage reads in data set {info.name!r} has an image shape {_SHAPE_HINT}")


def check_stages(
    stages: Mapping[str, Stage],
    stage_names: list[str],
    data: Mapping[str, DataInfo],
    data_names: list[str],
    default_chooser: ChooserSpec,
    report: Report,
    broken: Mapping[str, frozenset[str]] | None = None,
) -> None:
    """Every cross-reference and size check.

    ``*_names`` hold all names declared, valid or not; ``broken`` names, per stage that did not
    validate, the fields that failed (stood in for by defaults): checks that read them are skipped.
    """
    broken = broken or {}

    def ok(name: str, *fields: str) -> bool:
        return not broken.get(name, frozenset()).intersection(fields)

    known_fitness = set(fitness_routines.names())
    for name, stage in stages.items():
        here: DocPath = ("stages", name)
        info = data.get(stage.data) if ok(name, "data") else None
        if ok(name, "data") and stage.data not in data_names:
            report((*here, "data"), f"no data set {stage.data!r}; the descriptor defines {_names(data_names)}")
        outputs = stage.outputs if ok(name, "outputs") else None
        if info is not None:
            if not isinstance(stage, TaskNetStage) and stage.inputs is not None and ok(name, "inputs"):
                if isinstance(stage.inputs, InputChoice):
                    key = "any_of" if stage.inputs.any_of is not None else "one_of"
                    for i, names in enumerate(stage.inputs.alternatives() if key == "one_of" else [stage.inputs.names()]):
                        _modalities_in(info, list(names), (*here, "inputs", key, *((i,) if key == "one_of" else ())),
                                       report)
                else:
                    _modalities_in(info, stage.inputs, (*here, "inputs"), report)
            if ok(name, "resolution", "inputs", "additional_inputs") and max(stage.resolution) > 1:
                _resolution_fits(name, stage, info, report)
            if ok(name, "connectivity", "inputs") and "rows" in stage.connectivity:
                _rows_fit(name, stage, info, report)
            if stage.validation is not None and ok(name, "validation"):
                _validation_fits(name, stage.validation, info, report)
            if ok(name, "train") and stage.train.loss == "cross_entropy" and info.class_targets is False:
                report((*here, "train", "loss"), f"cross_entropy needs targets that are class probabilities (each "
                       f"exemplar's targets >= 0 summing to 1, e.g. one-hot); data set {info.name!r}'s are not "
                       "(use loss: sse)")
            if outputs is not None and outputs != info.n_outputs:
                report((*here, "outputs"), f"{outputs} outputs, but data set {info.name!r} has "
                       f"{info.n_outputs} target columns")
            outputs = info.n_outputs if ok(name, "outputs") else None
        if ok(name, "fitness"):
            for i, f in enumerate(stage.fitness):
                if f not in known_fitness:
                    report((*here, "fitness", i), f"unknown fitness routine {f!r}; known: "
                           f"{_names(sorted(known_fitness))}")
                elif f in fitness_routines.BUILTIN and outputs is not None:
                    need = fitness_routines.BUILTIN[f].min_outputs
                    if outputs < need:
                        report((*here, "fitness", i), f"{f} needs at least {need} outputs, the stage has {outputs}")
        if (ok(name, "winners", "fitness") and stage.winners.fitness is not None
                and stage.winners.fitness not in stage.fitness):
            report((*here, "winners", "fitness"), f"{stage.winners.fitness!r} is not one of the stage's fitness "
                   f"routines ({_names(stage.fitness)})")
        if ok(name, "after"):
            for i, dep in enumerate(stage.after):
                if dep not in stage_names:
                    report((*here, "after", i), f"no stage {dep!r}; the descriptor defines {_names(stage_names)}")
        if ok(name, "winners", "hidden", "extra_layers", "train", "chooser"):
            points = chooser_points(stage.chooser or default_chooser, stage.points())
            if stage.winners.count > points:
                report((*here, "winners", "count"), f"{stage.winners.count} winners, but the stage trains only "
                       f"{points} architecture/learning-parameter point{'s' * (points != 1)}")

    total = 0
    sized = True
    for name, stage in stages.items():
        combos: int | None = 1
        if isinstance(stage, TaskNetStage):
            combos = _check_task_net(name, stage, stages, stage_names, data if ok(name, "data") else {},
                                     report, ok) if ok(name, "fenns") else None
        if combos is None or not ok(name, "hidden", "extra_layers", "train", "chooser", "repeats"):
            sized = False
            continue
        space = stage.points() * combos
        if space > MAX_POINTS_PER_STAGE:
            report(("stages", name), f"its space has {space:,} points (hidden layers x learning rates x momenta"
                   f"{' x winner combinations' if combos > 1 else ''}); at most {MAX_POINTS_PER_STAGE:,}")
        points = chooser_points(stage.chooser or default_chooser, space)
        nets = points * stage.repeats
        total += nets
        if nets > MAX_NETS_PER_STAGE:
            report(("stages", name), f"{nets:,} nets ({points:,} points x {stage.repeats} repeats) is more "
                   f"than the {MAX_NETS_PER_STAGE:,} a stage may train")
    if sized and total > MAX_NETS:
        report(("stages",), f"{total:,} nets in all is more than the {MAX_NETS:,} a descriptor may train")

    usable = {n: s for n, s in stages.items() if ok(n, "fenns", "after")}
    for cycle in _cycles(usable, stage_names):
        first = cycle[0]
        report(("stages", first), "stages form a cycle: " + " -> ".join([*cycle, first])
               + "; a stage cannot wait for itself")


def _fraction(v: float | None) -> str:
    return "none" if v is None else f"{v:g}"


def _validation_fits(name: str, fraction: float, info: DataInfo, report: Report) -> None:
    """A stage's ``validation`` carves a set from data that has none, leaving some for training."""
    at: DocPath = ("stages", name, "validation")
    if info.n_validation:
        report(at, f"data set {info.name!r} has a validation split of its own ({info.n_validation:,} exemplars); "
               "drop `validation` to select on it")
        return
    carved = round(fraction * info.n_train)
    if carved < 1 or carved >= info.n_train:
        report(at, f"{fraction:g} of {info.n_train:,} training exemplars leaves {carved:,} for validation and "
               f"{info.n_train - carved:,} for training; both need some")


def _check_task_net(name: str, stage: TaskNetStage, stages: Mapping[str, Stage], stage_names: list[str],
                    data: Mapping[str, DataInfo], report: Report, ok: Callable[..., bool]) -> int | None:
    """Check a Task Net's FeNNs and additional inputs; return its number of winner combinations.

    None when that number cannot be known (a FeNN stage's winners did not validate).
    """
    here: DocPath = ("stages", name)
    info = data.get(stage.data)
    if info is not None and ok(name, "additional_inputs"):
        _modalities_in(info, stage.additional_inputs, (*here, "additional_inputs"), report)
    combos: int | None = 1
    seen: list[str] = []
    for i, ref in enumerate(stage.fenns):
        at: DocPath = (*here, "fenns", i)
        if isinstance(ref, ReuseEntry):
            reuse = ref.reuse
            key = f"{reuse.run}:{reuse.net}"
            if key in seen:
                report(at, f"FeNN {key} is listed twice")
            seen.append(key)
            if info is not None and _modalities_in(info, reuse.inputs, (*at, "reuse", "inputs"), report):
                try:
                    width = sum(m.at(reuse.resolution).width for m in (info.modality(n) for n in reuse.inputs) if m)
                except ValueError as e:
                    report((*at, "reuse", "resolution"), f"{e} (data set {info.name!r})")
                    continue
                if width != reuse.layers[0]:
                    report((*at, "reuse", "inputs"), f"modalities {'+'.join(reuse.inputs)} of data set "
                           f"{info.name!r} are {width} wide, but FeNN {reuse.net} takes {reuse.layers[0]} inputs")
            continue
        if ref in seen:
            report(at, f"FeNN stage {ref!r} is listed twice")
        seen.append(ref)
        if ref not in stage_names:
            report(at, f"no stage {ref!r}; the descriptor defines {_names(stage_names)}")
            continue
        fenn = stages.get(ref)
        if fenn is None:
            combos = None
            continue  # exists but invalid: reported already
        if not isinstance(fenn, FennStage):
            report(at, f"stage {ref!r} is a {fenn.kind} stage; a Task Net's inputs come from fenn stages "
                   "(or reuse: an earlier run's FeNN)")
            continue
        if combos is not None and ok(ref, "winners"):
            combos *= fenn.winners.count
        else:
            combos = None
        if ok(name, "validation") and ok(ref, "validation") and fenn.validation != stage.validation \
                and fenn.data == stage.data:
            # the same carve, or the Task Net would be picked on exemplars its FeNNs trained on
            report((*here, "validation"), f"validation {_fraction(stage.validation)}, but FeNN stage {ref!r} on the "
                   f"same data set carves {_fraction(fenn.validation)}: a Task Net selects on the exemplars its "
                   "FeNNs were selected on, so give both the same")
        fenn_data = data.get(fenn.data) if ok(ref, "data", "inputs") else None
        if info is None or fenn_data is None:
            continue
        # The FeNN runs on the Task Net's raw data to make its inputs: it needs the same modalities
        # (and, read at lower resolution, the same image shapes).
        wanted = fenn.input_names() or [m.name for m in fenn_data.modalities]
        for m in wanted:
            theirs = fenn_data.modality(m)
            ours = info.modality(m)
            if theirs is None:
                continue  # reported on the FeNN stage
            if ours is None:
                report(at, f"FeNN stage {ref!r} reads modality {m!r}, which the Task Net's data set "
                       f"{info.name!r} lacks (it has {_names([x.name for x in info.modalities])})")
            elif ours.width != theirs.width:
                report(at, f"modality {m!r} is {theirs.width} wide in {fenn_data.name!r} (FeNN stage {ref!r}) "
                       f"but {ours.width} in {info.name!r} (the Task Net's)")
            elif max(fenn.resolution) > 1 and ours.shape != theirs.shape:
                report(at, f"FeNN stage {ref!r} reads modality {m!r} at lower resolution as a {theirs.shape} image, "
                       f"but data set {info.name!r} (the Task Net's) gives it shape {ours.shape or 'none'}")
    return combos


def _edges(stages: Mapping[str, Stage], name: str) -> list[str]:
    stage = stages[name]
    deps = [r for r in stage.fenns if isinstance(r, str)] if isinstance(stage, TaskNetStage) else []
    return [d for d in [*deps, *stage.after] if d in stages]


def _cycles(stages: Mapping[str, Stage], order: list[str]) -> list[list[str]]:
    """Each distinct cycle among the valid stages once, starting from its first-declared stage."""
    found: list[list[str]] = []
    seen: set[frozenset[str]] = set()
    state: dict[str, int] = {}  # 1 on the stack, 2 done

    def visit(n: str, stack: list[str]) -> None:
        state[n] = 1
        stack.append(n)
        for d in _edges(stages, n):
            if state.get(d) == 1:
                cycle = stack[stack.index(d):]
                key = frozenset(cycle)
                if key not in seen:
                    seen.add(key)
                    start = min(cycle, key=order.index)
                    i = cycle.index(start)
                    found.append(cycle[i:] + cycle[:i])
            elif d not in state:
                visit(d, stack)
        stack.pop()
        state[n] = 2

    for n in order:
        if n in stages and n not in state:
            visit(n, [])
    return found


def stage_order(stages: Mapping[str, Stage], order: list[str]) -> tuple[str, ...]:
    """Dependencies first; otherwise in the order written (Kahn's algorithm, stable). No cycles."""
    placed: list[str] = []
    left = [n for n in order if n in stages]
    while left:
        ready = next(n for n in left if all(d in placed for d in _edges(stages, n)))
        placed.append(ready)
        left.remove(ready)
    return tuple(placed)
