"""What a search will train, before anything runs: ``angel plan``.

Per stage: the nets (points x repeats, a point being hidden layers x learning rate x momentum x,
for a Task Net, FeNN-winner combination) and their weight adjustments if every net ran to its
max epochs (:mod:`mammoth_core.accounting`: connections x epochs, biases not counted). Choosers
plan exactly what they would choose without results (grid, random); a genetic search's cost
depends on what it breeds, so it is given as a range (its cheapest to its dearest points).

A Task Net's inputs are its FeNN winners' hidden units, unknown until the FeNN stages finish; its
plan is the range from the smallest to the largest winners its FeNN stages could give.

Totals: *total* is all the work; *sequential* is the longest chain of stages that wait for each
other (stages that do not wait run side by side), e.g. ``max(monolith, slowest FeNN stage +
Task Net)``. For each Task Net, the MAMMOTH figures: FeNN stages (trained in parallel) + Task
Net, sequential = slowest FeNN stage + Task Net stage (thesis 7.7); with a monolith stage on the
same data, its cost and the ratio. All figures are maxima: nets stopping early cost less. A
stage with a ``pruner`` also gets the least and the most it can spend under it
(:func:`angel.pruning.cost_bounds`).

Compute, then draw: :func:`make_plan` builds a :class:`Plan` (``to_dict`` for ``--json``);
:func:`render` draws it with rich.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from rich.console import RenderableType
from rich.table import Table
from rich.text import Text

from angel.descriptor import GeneticChooser, LoadedDescriptor, OptunaChooser, RandomChooser, TaskNetStage
from angel.netmaker import budget_split, make_chooser, stage_space, task_template
from angel.netmaker._base import fmt_number
from angel.pruning import cost_bounds
from angel.tables import ROLE_LABELS, count, percent
from mammoth_core.accounting import MammothCost, Role, mammoth_cost
from mammoth_core.engines import choose_engine
from mammoth_core.spec import MLPSpec

__all__ = ["Span", "StagePlan", "MammothPlan", "Plan", "make_plan", "render"]

_ROLES: dict[str, Role] = {"fenn": "fenn", "tasknet": "tasknet", "monolith": "monolith", "plain": "net"}


@dataclass(frozen=True)
class Span:
    """A number known exactly (``lo == hi``) or only within a range."""

    lo: int
    hi: int

    def __add__(self, other: Span) -> Span:
        return Span(self.lo + other.lo, self.hi + other.hi)

    @staticmethod
    def max(spans: Sequence[Span]) -> Span:
        return Span(max((s.lo for s in spans), default=0), max((s.hi for s in spans), default=0))

    @property
    def exact(self) -> bool:
        return self.lo == self.hi

    def __str__(self) -> str:
        return count(self.lo) if self.exact else f"{count(self.lo)} – {count(self.hi)}"

    def to_dict(self) -> dict[str, int]:
        return {"min": self.lo, "max": self.hi}


@dataclass(frozen=True)
class StagePlan:
    name: str
    kind: str
    data: str
    chooser: str
    depends_on: tuple[str, ...]
    inputs: Span
    outputs: int
    hidden: tuple[int, ...]
    extra_layers: tuple[tuple[int, ...], ...]
    learning_rates: tuple[float, ...]
    momenta: tuple[float, ...]
    combinations: int  # a Task Net's FeNN-winner combinations (1 otherwise)
    points: int  # the stage's whole space
    chosen_points: int  # what its chooser trains
    repeats: int
    nets: int
    max_epochs: int
    weight_adjustments: Span
    smallest: str
    largest: str
    budget: int | None  # its share of the descriptor's budget
    precision: str = "fp32"  # train.precision
    engine: str = "auto"  # train.engine
    engines: tuple[str, ...] = ("primal",)  # what ``auto`` comes to on this data (a Task Net: at either end of its range)
    pruner: str = "none"  # its pruner, in words
    pruned: Span | None = None  # the least and the most it can spend under its pruner (None: no pruner)
    input_sets: tuple[tuple[str, ...], ...] = ((),)  # raw-input alternatives, where the stage chooses them
    resolutions: tuple[int, ...] = (1,)  # reduction factors of its raw images
    connectivities: tuple[str, ...] = ("full",)  # first-layer connectivities tried
    selects_on: str = "test"  # what picks best epochs and winners: "validation (25% of training)", "test", ...
    optimizer: str = "sgd"  # train.optimizer
    rules: str = ""  # the training rules beyond the thesis's, in words ("" : none)
    updates_per_epoch: int = 1  # weight updates an epoch (mini-batches); weight adjustments count them

    @property
    def engine_text(self) -> str:
        if self.engine != "auto":
            return f"{self.engine} engine"
        return "auto engine: " + " or ".join(self.engines)

    @property
    def architecture(self) -> str:
        ins = str(self.inputs.lo) if self.inputs.exact else f"({self.inputs.lo}..{self.inputs.hi})"
        extra = "" if self.extra_layers == ((),) else "[" + " | ".join(
            "".join(f"-{n}" for n in e) or "-" for e in self.extra_layers) + "]"
        return f"{ins}-H{extra}-{self.outputs}, H {_compact(self.hidden)}"

    @property
    def formula(self) -> str:
        parts = []
        if self.combinations > 1:
            parts.append(f"{self.combinations} winner combinations")
        parts.append(f"{len(self.hidden) * len(self.extra_layers)} architectures")
        if len(self.input_sets) > 1:
            parts.append(f"{len(self.input_sets)} input sets")
        if len(self.resolutions) > 1:
            parts.append(f"{len(self.resolutions)} resolutions")
        if len(self.connectivities) > 1:
            parts.append(f"{len(self.connectivities)} connectivities")
        if len(self.learning_rates) > 1:
            parts.append(f"{len(self.learning_rates)} learning rates")
        if len(self.momenta) > 1:
            parts.append(f"{len(self.momenta)} momenta")
        space = " × ".join(parts)
        if self.chosen_points != self.points:
            space = f"{self.chosen_points} of {self.points} points ({space})"
        return f"{space} × {self.repeats} repeats"

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name, "kind": self.kind, "data": self.data, "chooser": self.chooser,
            "depends_on": list(self.depends_on), "inputs": self.inputs.to_dict(), "outputs": self.outputs,
            "architecture": self.architecture, "hidden": list(self.hidden),
            "extra_layers": [list(e) for e in self.extra_layers], "learning_rates": list(self.learning_rates),
            "momenta": list(self.momenta), "combinations": self.combinations, "points": self.points,
            "chosen_points": self.chosen_points, "repeats": self.repeats, "nets": self.nets,
            "max_epochs": self.max_epochs, "weight_adjustments": self.weight_adjustments.to_dict(),
            "smallest_net": self.smallest, "largest_net": self.largest, "budget": self.budget,
            "precision": self.precision, "engine": self.engine, "engines": list(self.engines),
            "input_sets": [list(s) for s in self.input_sets], "resolutions": list(self.resolutions),
            "connectivities": list(self.connectivities), "selects_on": self.selects_on, "optimizer": self.optimizer,
            "rules": self.rules, "updates_per_epoch": self.updates_per_epoch,
            "pruner": None if self.pruned is None else {"text": self.pruner,
                                                         "weight_adjustments": self.pruned.to_dict()},
        }


@dataclass(frozen=True)
class MammothPlan:
    """One Task Net stage with its FeNN stages, against a monolith stage when there is one."""

    task: str
    fenns: tuple[tuple[str, Span], ...]  # FeNN stages trained in this run
    reused: tuple[str, ...]  # FeNNs from earlier runs (no cost here)
    slowest_fenn: str | None
    task_cost: Span
    sequential: Span
    total: Span
    monolith: str | None
    monolith_cost: Span | None
    per_net: MammothCost | None  # the largest nets, one each, at max epochs

    @property
    def ratio(self) -> tuple[float, float] | None:
        """MAMMOTH sequential / monolith, least and most."""
        if self.monolith_cost is None or self.monolith_cost.lo == 0:
            return None
        return self.sequential.lo / self.monolith_cost.hi, self.sequential.hi / self.monolith_cost.lo

    def to_dict(self) -> dict[str, Any]:
        ratio = self.ratio
        return {
            "task": self.task, "fenns": {n: s.to_dict() for n, s in self.fenns}, "reused": list(self.reused),
            "slowest_fenn": self.slowest_fenn, "task_net": self.task_cost.to_dict(),
            "mammoth_sequential": self.sequential.to_dict(), "mammoth_total": self.total.to_dict(),
            "monolith": self.monolith,
            "monolith_weight_adjustments": None if self.monolith_cost is None else self.monolith_cost.to_dict(),
            "ratio": None if ratio is None else {"min": ratio[0], "max": ratio[1]},
            "largest_nets": None if self.per_net is None else self.per_net.to_dict(),
        }


@dataclass(frozen=True)
class Plan:
    name: str
    file: str | None
    seed: int
    concurrency: int
    max_bundle: int
    whole_bundle: int  # Header.whole_bundle: nets a bundle starts with while the stage has them
    budget: int | None
    stages: tuple[StagePlan, ...]
    mammoth: tuple[MammothPlan, ...]

    @property
    def nets(self) -> int:
        return sum(s.nets for s in self.stages)

    @property
    def total(self) -> Span:
        out = Span(0, 0)
        for s in self.stages:
            out = out + s.weight_adjustments
        return out

    @property
    def sequential(self) -> Span:
        """The longest chain of stages that wait for one another."""
        finish: dict[str, Span] = {}
        for s in self.stages:  # in dependency order
            start = Span.max([finish[d] for d in s.depends_on])
            finish[s.name] = start + s.weight_adjustments
        return Span.max(list(finish.values()))

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name, "file": self.file, "seed": self.seed, "concurrency": self.concurrency,
            "max_bundle": self.max_bundle, "whole_bundle": self.whole_bundle, "budget": self.budget, "nets": self.nets,
            "weight_adjustments": {"total": self.total.to_dict(), "sequential": self.sequential.to_dict()},
            "stages": [s.to_dict() for s in self.stages], "mammoth": [m.to_dict() for m in self.mammoth],
        }


def _compact(values: Sequence[int]) -> str:
    """``[1..12]`` for a run of consecutive values, else the list."""
    v = list(values)
    if len(v) > 2 and v == list(range(v[0], v[-1] + 1)):
        return f"{v[0]}..{v[-1]}"
    if len(v) > 2 and len({b - a for a, b in zip(v, v[1:])}) == 1:
        return f"{v[0]}..{v[-1]} step {v[1] - v[0]}"
    return ", ".join(str(x) for x in v)


def _chooser_text(loaded: LoadedDescriptor, name: str) -> str:
    spec = loaded.chooser(name)
    if isinstance(spec, RandomChooser):
        return f"random ({spec.samples} samples)"
    if isinstance(spec, GeneticChooser):
        return f"genetic ({spec.population} × {spec.generations} generations)"
    if isinstance(spec, OptunaChooser):
        return f"optuna {spec.sampler} ({spec.trials} trials, {spec.batch} at a time)"
    return "grid"


def _stage_plan(loaded: LoadedDescriptor, name: str, budget: int | None) -> StagePlan:
    stage = loaded.stage(name)
    seed = loaded.descriptor.seed
    spec = loaded.chooser(name)
    if isinstance(stage, TaskNetStage):
        lo_space, hi_space = task_template(loaded, name, "min"), task_template(loaded, name, "max")
    else:
        lo_space = hi_space = stage_space(loaded, name)
    nets, lo, _ = make_chooser(spec, lo_space, seed).planned()
    _, _, hi = make_chooser(spec, hi_space, seed).planned()
    lo_classes = [(conns, layers) for layers, _, conns in lo_space.classes()]
    hi_classes = [(conns, layers) for layers, _, conns in hi_space.classes()]
    lo_layers, hi_layers = [ls for _, ls in lo_classes], [ls for _, ls in hi_classes]
    smallest = min(lo_classes, default=(0, ()))[1]
    largest = max(hi_classes, default=(0, ()))[1]
    data = loaded.stage_data(name)
    ins = sorted({ls[0] for ls in lo_layers + hi_layers})
    engines = tuple(dict.fromkeys(choose_engine(i, data.n_train, data.n_test) for i in (ins[0], ins[-1]))) if ins \
        else ("primal",)
    chosen = nets // lo_space.repeats if lo_space.repeats else 0
    pruner, pruned = _pruned(stage, lo_space, hi_space, chosen, seed)
    t = stage.train
    n_train = data.n_train - (round(stage.validation * data.n_train) if stage.validation is not None else 0)
    updates = 1 if t.batch is None else max(1, -(-n_train // t.batch))
    if updates > 1:  # a mini-batch epoch adjusts each weight once per batch
        lo, hi = lo * updates, hi * updates
        pruned = None if pruned is None else Span(pruned.lo * updates, pruned.hi * updates)
    rules = ", ".join(x for x in (
        "cross-entropy" if t.loss == "cross_entropy" else "",
        f"batch {t.batch} ({updates} updates an epoch)" if t.batch is not None else "",
        f"weight decay {t.weight_decay:g}" if t.weight_decay else "",
        {"constant": "", "cosine": "cosine schedule",
         "step": f"rate × {t.step_gamma:g} every {t.step_every} epochs"}[t.schedule]) if x)
    return StagePlan(
        name=name, kind=stage.kind, data=stage.data, chooser=_chooser_text(loaded, name),
        depends_on=loaded.dependencies(name),
        inputs=Span(min((ls[0] for ls in lo_layers), default=0), max((ls[0] for ls in hi_layers), default=0)),
        outputs=loaded.outputs(name), hidden=lo_space.hidden, extra_layers=lo_space.extra,
        learning_rates=lo_space.learning_rates, momenta=lo_space.momenta, combinations=len(lo_space.combos),
        points=lo_space.size, chosen_points=chosen,
        repeats=lo_space.repeats, nets=nets, max_epochs=lo_space.max_epochs,
        weight_adjustments=Span(lo, hi), smallest="-".join(map(str, smallest)),
        largest="-".join(map(str, largest)), budget=budget, precision=stage.train.precision,
        engine=stage.train.engine,
        engines=("primal",) if t.optimizer == "adam" or t.batch is not None or t.weight_decay
        else engines if t.engine == "auto" else (t.engine,), optimizer=t.optimizer, rules=rules,
        updates_per_epoch=updates,
        pruner=pruner, pruned=pruned, input_sets=lo_space.input_sets, resolutions=lo_space.resolutions,
        connectivities=lo_space.connectivities,
        selects_on=(f"validation ({stage.validation:.0%} of training)" if stage.validation is not None
                    else f"validation (the data file's, {data.n_validation:,})" if data.n_validation
                    else "test (no validation set: optimistic)"),
    )


def _pruned(stage: Any, lo_space: Any, hi_space: Any, chosen: int, seed: int) -> tuple[str, Span | None]:
    """The stage's pruner in words, and the least and most it can spend under it: units are its
    points (winners by consistent: a point's repeats are judged together) or its nets; a chooser
    that trains some of the points spends least on the cheapest, most on the dearest."""
    p = stage.pruner
    if p.kind == "none":
        return "none", None
    cfg = stage.pruner_config(seed)
    together = stage.winners.by == "consistent"
    reps = lo_space.repeats

    def units(space: Any) -> list[int]:
        out = []
        for _, per, c in space.classes():
            out += [c * reps] * per if together else [c] * (per * reps)
        return sorted(out)

    take = chosen if together else chosen * reps
    lo, hi = units(lo_space)[:take], units(hi_space)[::-1][:take]
    words = f"{p.kind} from epoch {cfg.min_epochs}"
    words += f", every {cfg.every}" if p.kind == "median" else f", eta {cfg.eta}"
    words += ", points judged on their repeats' mean" if together and reps > 1 else ""
    if p.shadow:  # it judges, it ends nothing: every net costs what it would without it
        return words + "; shadow: judges every net and prunes none (angel report says what it would have)", None
    return words, Span(cost_bounds(cfg, lo)[0], cost_bounds(cfg, hi)[1])


def _mammoth(loaded: LoadedDescriptor, task: str, stages: dict[str, StagePlan]) -> MammothPlan:
    sources = loaded.fenn_sources(task)
    fenns = tuple((s.stage, stages[s.stage].weight_adjustments) for s in sources if s.stage is not None)
    reused = tuple(s.label for s in sources if s.reuse is not None)
    slowest = max(fenns, key=lambda f: (f[1].hi, f[1].lo))[0] if fenns else None
    fenn_seq = Span.max([c for _, c in fenns])
    task_cost = stages[task].weight_adjustments
    total = task_cost
    for _, c in fenns:
        total = total + c
    monoliths = [n for n in loaded.order if loaded.stage(n).kind == "monolith"]
    same_data = [n for n in monoliths if loaded.stage(n).data == loaded.stage(task).data]
    monolith = (same_data or monoliths)[0] if monoliths else None
    per_net = _largest_nets(loaded, task, stages, monolith)
    return MammothPlan(
        task=task, fenns=fenns, reused=reused, slowest_fenn=slowest, task_cost=task_cost,
        sequential=fenn_seq + task_cost, total=total, monolith=monolith,
        monolith_cost=None if monolith is None else stages[monolith].weight_adjustments, per_net=per_net,
    )


def _largest_nets(loaded: LoadedDescriptor, task: str, stages: dict[str, StagePlan],
                  monolith: str | None) -> MammothCost | None:
    """One MAMMOTH net of the largest FeNNs and Task Net, against the largest monolith, at max epochs."""
    fenns = []
    for src in loaded.fenn_sources(task):
        if src.stage is None:
            continue
        s = stages[src.stage]
        fenns.append((MLPSpec.parse(s.largest), s.max_epochs))
    if not fenns:
        return None
    t = stages[task]
    extra = sum(m.width for m in loaded.raw_inputs(task))
    extra += sum(src.reuse.layers[-2] for src in loaded.fenn_sources(task) if src.reuse is not None)
    layers = MLPSpec.parse(t.largest).layers
    task_spec = MLPSpec((sum(f.hidden[-1] for f, _ in fenns) + extra, *layers[1:]))
    mono = None
    if monolith is not None:
        m = stages[monolith]
        mono = (MLPSpec.parse(m.largest), m.max_epochs)
    return mammoth_cost(fenns, (task_spec, t.max_epochs), mono, additional_inputs=extra)


def make_plan(loaded: LoadedDescriptor) -> Plan:
    """Everything ``angel plan`` shows, computed from the descriptor alone."""
    budgets = budget_split(loaded, loaded.descriptor.seed)
    stages = {name: _stage_plan(loaded, name, budgets[name]) for name in loaded.order}
    mammoth = tuple(_mammoth(loaded, n, stages) for n in loaded.order if isinstance(loaded.stage(n), TaskNetStage))
    d = loaded.descriptor
    return Plan(name=loaded.name, file=loaded.file, seed=d.seed, concurrency=d.concurrency,
                max_bundle=d.max_bundle, whole_bundle=d.whole_bundle, budget=d.budget, stages=tuple(stages.values()),
                mammoth=mammoth)


# ------------------------------------------------------------------------------------------------
# Drawing
# ------------------------------------------------------------------------------------------------
def _rates(values: Sequence[float]) -> str:
    return ", ".join(fmt_number(v) for v in values)


def render(plan: Plan) -> list[RenderableType]:
    """The plan as rich renderables: a stage table, then one MAMMOTH table per Task Net."""
    head = Text.assemble(
        ("Plan ", "bold"), (plan.name, "bold cyan"),
        f"  ({plan.file})" if plan.file else "",
        f"\nseed {plan.seed}, up to {plan.concurrency} nets training at once, bundles of up to {plan.max_bundle}",
        "" if plan.budget is None else f", budget {count(plan.budget)} weight adjustments",
        f"\na stage's nets start {plan.whole_bundle} to a bundle while it has that many left (nets that share data, "
        "FeNN inputs and shape)",
    )
    out: list[RenderableType] = [head]
    table = Table(title="Nets to train", caption=(
        "Weight adjustments at max epochs (connections × epochs × updates an epoch, biases not counted): the most each stage "
        "can cost; nets that stop early cost less. A Task Net's inputs are its FeNN winners' hidden units, "
        "known once its FeNN stages are done: its range spans the smallest to the largest winners. "
        "Sequential: the longest chain of stages that wait for each other; the rest run side by side. "
        "Pruned: the least and the most a stage's pruner lets it spend."),
        caption_justify="left")
    table.add_column("Stage")
    table.add_column("Kind")
    table.add_column("Data")
    table.add_column("Architecture / chooser")
    table.add_column("Nets", justify="right")
    table.add_column("Epochs", justify="right")
    table.add_column("Weight adjustments", justify="right", no_wrap=True)
    for s in plan.stages:
        table.add_row(
            s.name, ROLE_LABELS[_ROLES[s.kind]], s.data,
            Text.assemble(s.architecture, (f"\n{s.chooser}; lr {_rates(s.learning_rates)}, "
                                           + (f"momentum {_rates(s.momenta)}" if s.optimizer == "sgd" else "adam")
                                           + (f", {s.rules}" if s.rules else "")
                                           + f"; {s.precision}, {s.engine_text}; "
                                           f"selects on {s.selects_on}"
                                           + ("" if s.pruned is None else f"\npruner {s.pruner}"), "dim")),
            Text.assemble(count(s.nets), (f"\n{s.formula}", "dim")), count(s.max_epochs),
            Text.assemble(str(s.weight_adjustments), ("" if s.pruned is None else
                                                       f"\n\npruned: {s.pruned}", "dim")),
        )
    table.add_section()
    table.add_row("Total", "", "", "", count(plan.nets), "", str(plan.total), style="bold")
    table.add_row("Sequential", "", "", "", "", "", str(plan.sequential))
    out.append(table)
    if plan.budget is not None:
        covered = plan.budget / plan.total.hi if plan.total.hi else 1.0
        shares = ", ".join(f"{s.name} {count(s.budget)}" for s in plan.stages)
        out.append(Text(f"Budget {count(plan.budget)}: covers {percent(min(covered, 1.0))} of the most the plan "
                        f"can cost. Shares, in stage order: {shares}."))
    for m in plan.mammoth:
        out.append(_mammoth_table(m))
    return out


def _mammoth_table(m: MammothPlan) -> Table:
    table = Table(title=f"MAMMOTH {m.task}: FeNN stages in parallel, then the Task Net", caption=(
        "Sequential = slowest FeNN stage + Task Net stage; total = all FeNN stages + Task Net stage "
        "(thesis 7.7). Whole stages, every net at max epochs."), caption_justify="left")
    table.add_column("Part", no_wrap=True)
    table.add_column("Weight adjustments", justify="right", no_wrap=True)
    for name, cost in m.fenns:
        mark = " (slowest)" if name == m.slowest_fenn and len(m.fenns) > 1 else ""
        table.add_row(f"FeNN stage {name}{mark}", str(cost))
    for r in m.reused:
        table.add_row(f"FeNN {r} (reused)", "0")
    table.add_row(f"Task Net stage {m.task}", str(m.task_cost))
    table.add_section()
    table.add_row("MAMMOTH sequential", str(m.sequential), style="bold")
    table.add_row("MAMMOTH total", str(m.total))
    if m.monolith is not None and m.monolith_cost is not None:
        table.add_row(f"Monolith stage {m.monolith}", str(m.monolith_cost))
        ratio = m.ratio
        if ratio is not None:
            text = percent(ratio[0]) if abs(ratio[0] - ratio[1]) < 5e-4 else f"{percent(ratio[0])} – {percent(ratio[1])}"
            table.add_row("Sequential / monolith", text, style="bold")
    if m.per_net is not None:
        p = m.per_net
        nets = " + ".join(f.net for f in p.fenns) + f" → {p.task_net.net}"
        table.add_section()
        table.add_row(f"Largest nets, one each: {nets}", count(p.mammoth_sequential))
        if p.monolith_net is not None:
            table.add_row(f"  vs monolith {p.monolith_net.net}: {percent(p.ratio)}", count(p.monolith))
    return table
