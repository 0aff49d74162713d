"""The thesis's own figures for its experiments, and its arithmetic checked against its architectures.

A run made from one of ``descriptors/thesis/*.yaml`` (matched on the descriptor's ``name``) is
reported beside what the thesis printed: the nets it settled on (hidden units, epochs to peak),
their weight adjustments (sections 7.5.2.1, 7.6.1.5, 7.6.2.7, 7.6.2.9.1), its row of Figure 46
("Time savings with MAMMOTH", 7.7) and, for the conflicting-obstacle experiments, its closed-loop
figures (7.6.2.7, 7.6.2.9.2).

Every printed number is recomputed here from the architecture the thesis states, with
:mod:`mammoth_core.accounting` (connections between layers, biases not counted; one weight
adjustment per weight per epoch; MAMMOTH = slowest FeNN + Task Net). A claim that does not follow
is a :class:`ThesisCheck` with ``holds=False``, the computed value, the printed one, and why.
What this finds (each is tested):

* 7.6.1.5: the monolith 1924-7-11 x 750 epochs is 10,158,750, not 10,587,500 (10,587,500 / 750 is
  not a whole number of connections); the Task Net on two 7-hidden-unit FeNNs is 14-7-11 = 175
  connections, x 750 = 131,250, not 120,750 (= 161 x 750: the 12-7-11 Task Net of 7.5.2.1), so
  MAMMOTH is 3,753,750, not 3,743,250.
* 7.6.2.7: MAMMOTH is 1,811,250 + 115,000 = 1,926,250: not "under 1.85 million".
* 7.6.2.9.1: the monolith 1924-6-11 x 2000 is 23,220,000, not 22,320,000; the Task Net on 6 + 9
  FeNN hidden units is 15-10-11 = 260 connections, x 2300 = 598,000, not 621,000 (= 270 x 2300, a
  16-input Task Net); so MAMMOTH is 3,877,600, not 3,900,600.
* Figure 46: row 2's "> 10.5 million" (and "> 26.25 hours", "> 14.25 hours") rest on 7.6.1.5's
  misprinted monolith; rows 3 and 4 leave out the 2 h data-gathering overhead that rows 1 and 2
  subtract (50 - 5 - 2 = 43 h, 86%, not "90% (> 45 hours)"; 55 - 10 - 2 = 43 h, 78%, not "82%").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

from angel.report._common import NETWORKS, ReportModel, Savings, time_savings
from mammoth_core.accounting import MammothCost, Role, connections, mammoth_cost, weight_adjustments
from mammoth_core.spec import MLPSpec
from mammoth_core.stats import z_value

__all__ = [
    "THESIS_THROUGHPUT", "THESIS_OVERHEAD_HOURS", "Relation", "ThesisCheck", "ThesisNet", "Figure46Row",
    "ThesisExperiment", "ThesisStage", "ThesisDriveRow", "ThesisDrive", "thesis_experiment",
    "thesis_experiments", "thesis_stages", "thesis_drive",
]

THESIS_THROUGHPUT = 10_000_000.0
"""Weight adjustments an hour: "5 million weight updates per hour for a very fast workstation. If
we have two workstations for training, we have a throughput of 10 million" (7.7)."""
THESIS_OVERHEAD_HOURS = 2.0
""""using a MAMMOTH network *adds 2 hours to the data gathering time*" (7.7)."""

Relation = Literal["=", ">", "<", ">=", "%", "~", "is"]
"""How a printed figure relates to the computed one: equal; a bound ("over", "under"); a bound
derived from other bounds (may be met exactly); a percentage (rounded or truncated); equal to the
printed precision; the same net."""

Layers = tuple[int, ...]


# ------------------------------------------------------------------------------------------------
# the output models
# ------------------------------------------------------------------------------------------------
class ThesisCheck(ReportModel):
    """One printed figure against the figure computed from the thesis's own architectures."""

    section: str
    what: str
    printed: str  # as the thesis prints it
    relation: Relation
    printed_value: float | str
    computed: float | str
    computed_text: str  # the arithmetic, e.g. "1924-7-11: 13,545 connections x 750 epochs = 10,158,750"
    holds: bool
    note: str | None = None  # why it does not hold (None when it does)


class ThesisNet(ReportModel):
    """A net the thesis settled on: its stage in the descriptor, its layers and epochs to peak."""

    role: Role
    stage: str
    label: str
    net: str
    hidden: int
    epochs: int
    connections: int
    weight_adjustments: int


class Figure46Row(ReportModel):
    """One row of Figure 46 as printed, and the same row computed from the architectures."""

    experiment: str
    monolith_printed: str
    modular_printed: str
    monolith_hours_printed: str
    modular_hours_printed: str
    savings_printed: str
    computed: Savings  # from the architectures, at 10 million an hour, with the 2 h overhead
    checks: list[ThesisCheck]


class ThesisExperiment(ReportModel):
    """What the thesis printed for one experiment, recomputed, with its discrepancies."""

    key: str
    title: str  # Figure 46's name for it
    section: str
    descriptor_names: list[str]
    nets: list[ThesisNet]
    monolith: int
    mammoth_sequential: int
    mammoth_total: int
    slowest_fenn: str  # its stage
    ratio: float | None
    checks: list[ThesisCheck]
    figure46: Figure46Row | None

    @property
    def discrepancies(self) -> list[ThesisCheck]:
        """Every printed figure that does not follow from the architectures (Figure 46's too)."""
        rows = self.figure46.checks if self.figure46 is not None else []
        return [c for c in [*self.checks, *rows] if not c.holds]

    def net(self, stage: str) -> ThesisNet | None:
        return next((n for n in self.nets if n.stage == stage), None)


class ThesisStage(ReportModel):
    """The net the thesis chose for one stage of a descriptor: hidden units and epochs to peak."""

    stage: str
    section: str
    hidden: int
    epochs: int
    text: str


class ThesisDriveRow(ReportModel):
    driver: str
    mean_deviation: float | None  # % of the steering range, against the IODA
    mean_min_distance: float | None  # m
    collisions: int | None
    cycles: int | None


class ThesisDrive(ReportModel):
    """The thesis's closed-loop table for a scenario (7.6.2.9.2; 7.6.2.7 gives deviations only)."""

    section: str
    scenario: str
    rows: list[ThesisDriveRow]
    z: float | None  # printed, monolith minus MAMMOTH
    checks: list[ThesisCheck]


# ------------------------------------------------------------------------------------------------
# the thesis's figures, as printed
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Net:
    role: Role
    stage: str
    label: str
    layers: Layers
    epochs: int


@dataclass(frozen=True)
class _Q:
    """A quantity to compute: ``connections`` / ``wa`` of ``layers`` (x ``epochs``); the
    experiment's ``monolith``, ``mammoth`` (sequential), ``ratio`` or ``slowest`` FeNN; or the
    ``sum`` of weight adjustments of ``terms``."""

    kind: Literal["connections", "wa", "monolith", "mammoth", "ratio", "slowest", "sum"]
    layers: Layers = ()
    epochs: int = 0
    terms: tuple[tuple[Layers, int], ...] = ()


@dataclass(frozen=True)
class _Claim:
    what: str
    printed: str
    relation: Relation
    value: float | str
    quantity: _Q
    note: str = ""  # the likely cause, shown only when the claim does not hold


@dataclass(frozen=True)
class _Fig46:
    monolith: str
    monolith_bound: float
    modular: str
    modular_bound: float
    monolith_hours: str
    monolith_hours_bound: float
    modular_hours: str
    modular_hours_bound: float
    savings: str
    savings_percent: float
    savings_hours: float


@dataclass(frozen=True)
class _Experiment:
    key: str
    title: str
    section: str
    names: tuple[str, ...]
    nets: tuple[_Net, ...]
    claims: tuple[_Claim, ...]
    figure46: _Fig46 | None = None
    stage_text: dict[str, str] = field(default_factory=dict)


_MONO7 = (1924, 7, 11)
_RANGE7 = (1024, 7, 11)

_EXPERIMENTS: tuple[_Experiment, ...] = (
    _Experiment(
        key="road", title="Road-obstacles", section="7.5.2.1", names=("road_obstacles", "road_coloured"),
        nets=(
            _Net("monolith", "monolith", "monolith", _MONO7, 500),
            _Net("fenn", "colour_fenn", "colour FeNN", (900, 5, 11), 400),
            _Net("fenn", "range_fenn", "range FeNN", _RANGE7, 600),
            _Net("tasknet", "task", "Task Net", (12, 7, 11), 500),
        ),
        claims=(
            _Claim("monolith connections", "13545", "=", 13545, _Q("connections", _MONO7)),
            _Claim("monolith weight adjustments", "6,772,500", "=", 6_772_500, _Q("wa", _MONO7, 500)),
            _Claim("the slower FeNN", "the range FeNN", "is", "range_fenn", _Q("slowest")),
            _Claim("range FeNN connections", "7245", "=", 7245, _Q("connections", _RANGE7)),
            _Claim("range FeNN weight adjustments", "4,347,000", "=", 4_347_000, _Q("wa", _RANGE7, 600)),
            _Claim("Task Net connections", "161", "=", 161, _Q("connections", (12, 7, 11))),
            _Claim("Task Net weight adjustments", "80,500", "=", 80_500, _Q("wa", (12, 7, 11), 500)),
            _Claim("MAMMOTH weight adjustments", "4,427,500", "=", 4_427_500, _Q("mammoth")),
            _Claim("MAMMOTH / monolith", "65%", "%", 65, _Q("ratio")),
        ),
        figure46=_Fig46("> 6.5 million", 6.5e6, "< 4.5 million", 4.5e6, "> 16.25 hours", 16.25,
                        "< 11.25 hours", 11.25, "18% (> 3 hours)", 18, 3),
        stage_text={"": "typical training times (7.5.2.1); hidden units chosen empirically (7.5.1)"},
    ),
    _Experiment(
        key="additive", title="Real World Additive Obstacle", section="7.6.1.5", names=("additive",),
        nets=(
            _Net("monolith", "monolith", "monolith", _MONO7, 750),
            _Net("fenn", "obstacle_fenn", "obstacle (range) FeNN", _RANGE7, 500),
            _Net("fenn", "vegetation_fenn", "vegetation (colour) FeNN", (900, 7, 11), 500),
            _Net("tasknet", "task", "Task Net", (14, 7, 11), 750),  # 7 + 7 FeNN hidden units (7.6.1)
        ),
        claims=(
            _Claim("monolith weight adjustments", "10,587,500", "=", 10_587_500, _Q("wa", _MONO7, 750),
                   note="10,587,500 / 750 epochs = 14,116.67 is not a whole number of connections, so no "
                        "net trained 750 epochs gives it; 7.6.1 says 7 hidden units, and 1924-7-11 has "
                        "13,545 connections"),
            _Claim("the slower FeNN", "3,622,500 for the slower FeNN", "is", "obstacle_fenn", _Q("slowest")),
            _Claim("slower FeNN weight adjustments", "3,622,500", "=", 3_622_500, _Q("wa", _RANGE7, 500)),
            _Claim("Task Net weight adjustments", "120,750", "=", 120_750, _Q("wa", (14, 7, 11), 750),
                   note="120,750 = 161 x 750: the 12-7-11 Task Net of 7.5.2.1 (FeNNs of 5 + 7 hidden "
                        "units); 7.6.1's FeNNs have 7 + 7 = 14 hidden units, and 14-7-11 has 175 connections"),
            _Claim("MAMMOTH weight adjustments", "3,743,250", "=", 3_743_250, _Q("mammoth"),
                   note="the printed 3,622,500 + 120,750; with the 14-7-11 Task Net it is 3,622,500 + 131,250"),
        ),
        figure46=_Fig46("> 10.5 million", 10.5e6, "< 4 million", 4e6, "> 26.25 hours", 26.25,
                        "< 10 hours", 10, "54% (> 14.25 hours)", 54, 14.25),
        stage_text={"": "7.6.1.5: 500 epochs for the FeNNs, 750 for the monolith and Task Net, 7 hidden "
                        "units everywhere (chosen in the field, not searched)"},
    ),
    _Experiment(
        key="conflicting_site2", title="1st Simulated Conflicting Obstacle", section="7.6.2.7",
        names=("conflicting_site2",),
        nets=(
            _Net("monolith", "monolith", "monolith", (1924, 5, 11), 2150),
            _Net("fenn", "range_fenn", "range FeNN", _RANGE7, 250),
            _Net("fenn", "colour_fenn", "colour FeNN", (900, 5, 11), 250),
            _Net("tasknet", "task", "Task Net", (12, 10, 11), 500),
        ),
        claims=(
            _Claim("monolith connections", "9675", "=", 9675, _Q("connections", (1924, 5, 11))),
            _Claim("monolith weight adjustments", "over 20 million", ">", 20e6, _Q("wa", (1924, 5, 11), 2150)),
            _Claim("the slower FeNN", "the range FeNN", "is", "range_fenn", _Q("slowest")),
            _Claim("range FeNN connections", "7245", "=", 7245, _Q("connections", _RANGE7)),
            _Claim("range FeNN weight adjustments", "just over 1.8 million", ">", 1.8e6, _Q("wa", _RANGE7, 250)),
            _Claim("Task Net connections", "230", "=", 230, _Q("connections", (12, 10, 11))),
            _Claim("Task Net weight adjustments", "115,000", "=", 115_000, _Q("wa", (12, 10, 11), 500)),
            _Claim("MAMMOTH weight adjustments", "under 1.85 million", "<", 1.85e6, _Q("mammoth"),
                   note="the two figures it adds, 1,811,250 (\"just over 1.8 million\") and 115,000, "
                        "make over 1.9 million"),
            _Claim("hypothetical monolith 1924-7-11 x 1000", "13,545,000", "=", 13_545_000, _Q("wa", _MONO7, 1000)),
            _Claim("hypothetical range FeNN 1024-7-11 x 1000", "7,245,000", "=", 7_245_000, _Q("wa", _RANGE7, 1000)),
            _Claim("hypothetical Task Net 14-10-11 x 1000", "250,000", "=", 250_000, _Q("wa", (14, 10, 11), 1000)),
            _Claim("hypothetical MAMMOTH", "7,495,000", "=", 7_495_000,
                   _Q("sum", terms=((_RANGE7, 1000), ((14, 10, 11), 1000)))),
        ),
        figure46=_Fig46("> 20 million", 20e6, "< 2 million", 2e6, "> 50 hours", 50, "< 5 hours", 5,
                        "90% (> 45 hours)", 90, 45),
        stage_text={"monolith": "7.6.2.4: 5 hidden units, 2150 epochs", "range_fenn": "7.6.2.5-6: 7 hidden "
                    "units, trained 250 epochs (\"around 300\" in 7.6.2.5)", "colour_fenn": "7.6.2.5: 5 hidden "
                    "units, 250 epochs", "task": "7.6.2.6: 10 hidden units, 500 epochs"},
    ),
    _Experiment(
        key="conflicting_random", title="2nd Simulated Conflicting Obstacle", section="7.6.2.9.1",
        names=("conflicting_random",),
        nets=(
            _Net("monolith", "monolith", "monolith", (1924, 6, 11), 2000),
            _Net("fenn", "colour_fenn", "colour FeNN", (900, 6, 11), 600),
            _Net("fenn", "range_fenn", "range FeNN", (1024, 9, 11), 250),
            _Net("tasknet", "task", "Task Net", (15, 10, 11), 2300),  # 6 + 9 FeNN hidden units
        ),
        claims=(
            _Claim("monolith weight adjustments", "22,320,000", "=", 22_320_000, _Q("wa", (1924, 6, 11), 2000),
                   note="1924-6-11 has 11,610 connections; 11,610 x 2000 = 23,220,000 (two digits swapped)"),
            _Claim("the slower FeNN", "the colour FeNN", "is", "colour_fenn", _Q("slowest")),
            _Claim("colour FeNN weight adjustments", "3,279,600", "=", 3_279_600, _Q("wa", (900, 6, 11), 600)),
            _Claim("range FeNN weight adjustments", "2,328,750", "=", 2_328_750, _Q("wa", (1024, 9, 11), 250)),
            _Claim("Task Net weight adjustments", "621,000", "=", 621_000, _Q("wa", (15, 10, 11), 2300),
                   note="621,000 = 270 x 2300: a 16-10-11 Task Net; the FeNNs' 6 + 9 hidden units make 15 "
                        "inputs, and 15-10-11 has 260 connections"),
            _Claim("MAMMOTH weight adjustments", "3,900,600", "=", 3_900_600, _Q("mammoth"),
                   note="the printed 3,279,600 + 621,000; with the 15-10-11 Task Net it is 3,279,600 + 598,000"),
        ),
        figure46=_Fig46("> 22 million", 22e6, "< 4 million", 4e6, "> 55 hours", 55, "< 10 hours", 10,
                        "82% (> 45 hours)", 82, 45),
        stage_text={"": "7.6.2.9.1: hidden units found by ANGEL, epochs to peak on the test set"},
    ),
)

_FIGURE4 = ThesisStage(
    stage="range_fenn", section="3.3.3, Figure 4", hidden=9, epochs=141,
    text="Figure 4: the two best nets on the test set had 9 hidden units (at 141 epochs) and 12 (at 212); "
         "repeat training showed 9 to be consistently good",
)

_DRIVES: dict[str, ThesisDrive] = {
    "conflicting_random": ThesisDrive(
        section="7.6.2.9.2", scenario="conflicting_random",
        rows=[ThesisDriveRow(driver="monolith", mean_deviation=10.9, mean_min_distance=8.9, collisions=1066,
                             cycles=1_000_000),
              ThesisDriveRow(driver="mammoth", mean_deviation=10.3, mean_min_distance=8.9, collisions=1232,
                             cycles=1_000_000),
              ThesisDriveRow(driver="ioda", mean_deviation=None, mean_min_distance=9.1, collisions=375,
                             cycles=1_000_000)],
        z=35.35, checks=[],
    ),
    "conflicting_site2": ThesisDrive(
        section="7.6.2.7", scenario="conflicting_site2",
        rows=[ThesisDriveRow(driver="monolith", mean_deviation=6.5, mean_min_distance=None, collisions=None, cycles=None),
              ThesisDriveRow(driver="mammoth", mean_deviation=6.7, mean_min_distance=None, collisions=None, cycles=None)],
        z=None, checks=[],
    ),
}


# ------------------------------------------------------------------------------------------------
# recomputing
# ------------------------------------------------------------------------------------------------
def _net_text(layers: Layers, epochs: int | None = None) -> str:
    name = "-".join(map(str, layers))
    if epochs is None:
        return f"{name}: {connections(layers):,} connections"
    return f"{name}: {connections(layers):,} connections x {epochs:,} epochs = {weight_adjustments(layers, epochs):,}"


def _cost(exp: _Experiment) -> MammothCost:
    mono = next(n for n in exp.nets if n.role == "monolith")
    fenns = [n for n in exp.nets if n.role == "fenn"]
    task = next(n for n in exp.nets if n.role == "tasknet")
    return mammoth_cost([(MLPSpec(n.layers), n.epochs) for n in fenns], (MLPSpec(task.layers), task.epochs),
                        (MLPSpec(mono.layers), mono.epochs))


def _holds(relation: Relation, computed: float | str, printed: float | str, printed_text: str) -> bool:
    if relation == "is":
        return computed == printed
    assert isinstance(computed, (int, float)) and isinstance(printed, (int, float))
    match relation:
        case "=":
            return computed == printed
        case ">":
            return computed > printed
        case "<":
            return computed < printed
        case ">=":
            return computed >= printed - 1e-9
        case "%":  # a printed percentage may be rounded or truncated
            return printed in (round(computed), math.floor(computed))
        case "~":  # equal to the printed number of decimals
            decimals = len(printed_text.split(".")[1]) if "." in printed_text else 0
            return round(computed, decimals) == round(printed, decimals)
    raise AssertionError(relation)


def _check(section: str, claim: _Claim, computed: float | str, text: str) -> ThesisCheck:
    ok = _holds(claim.relation, computed, claim.value, claim.printed)
    note = None
    if not ok:
        note = claim.note or _default_note(claim, computed)
    return ThesisCheck(section=section, what=claim.what, printed=claim.printed, relation=claim.relation,
                       printed_value=claim.value, computed=computed, computed_text=text, holds=ok, note=note)


def _default_note(claim: _Claim, computed: float | str) -> str:
    shown = f"{computed:,.4g}" if isinstance(computed, float) and not computed.is_integer() else (
        f"{int(computed):,}" if isinstance(computed, float) else str(computed))
    return f"computed from the stated architecture: {shown}, printed: {claim.printed}"


def _compute(q: _Q, exp: _Experiment, cost: MammothCost) -> tuple[float | str, str]:
    stages = {n.stage: n for n in exp.nets}
    match q.kind:
        case "connections":
            return connections(q.layers), _net_text(q.layers)
        case "wa":
            return weight_adjustments(q.layers, q.epochs), _net_text(q.layers, q.epochs)
        case "monolith":
            assert cost.monolith is not None
            return cost.monolith, f"monolith {cost.monolith_net.net if cost.monolith_net else '?'} = {cost.monolith:,}"
        case "mammoth":
            fenn = next(n for n in exp.nets if n.role == "fenn" and
                        weight_adjustments(n.layers, n.epochs) == cost.slowest_fenn.weight_adjustments)
            task = stages["task"]
            return cost.mammoth_sequential, (
                f"slowest FeNN {_net_text(fenn.layers, fenn.epochs)} + Task Net {_net_text(task.layers, task.epochs)}"
                f" -> {cost.mammoth_sequential:,}")
        case "ratio":
            assert cost.ratio is not None and cost.monolith is not None
            return 100.0 * cost.ratio, f"{cost.mammoth_sequential:,} / {cost.monolith:,} = {100 * cost.ratio:.1f}%"
        case "slowest":
            fenn = next(n for n in exp.nets if n.role == "fenn" and
                        weight_adjustments(n.layers, n.epochs) == cost.slowest_fenn.weight_adjustments)
            others = ", ".join(f"{n.label} {weight_adjustments(n.layers, n.epochs):,}"
                               for n in exp.nets if n.role == "fenn")
            return fenn.stage, f"{fenn.label} ({others})"
        case "sum":
            total = sum(weight_adjustments(layers, epochs) for layers, epochs in q.terms)
            parts = " + ".join(f"{weight_adjustments(layers, epochs):,}" for layers, epochs in q.terms)
            return total, f"{parts} = {total:,}"
    raise AssertionError(q.kind)


def _figure46(exp: _Experiment, cost: MammothCost) -> Figure46Row | None:
    """Figure 46's row checked two ways: its bounds and hours against the architectures' exact
    figures, and its savings against its own hours by 7.7's rule (25 nets at 10 million an hour,
    MAMMOTH 2 h more for gathering its data)."""
    f = exp.figure46
    if f is None:
        return None
    assert cost.monolith is not None
    s = time_savings(cost.monolith, cost.mammoth_sequential, THESIS_THROUGHPUT, THESIS_OVERHEAD_HOURS, NETWORKS)
    sec = "7.7, Figure 46"

    def rate(wa: int) -> str:
        return f"{NETWORKS} x {wa:,} / {THESIS_THROUGHPUT:,.0f} an hour"

    mono_note = ("follows 7.6.1.5's misprinted 10,587,500; from the architecture the monolith costs "
                 f"{cost.monolith:,}") if exp.key == "additive" else ""
    checks = [
        _check(sec, _Claim("monolithic weight adjustments", f.monolith, ">", f.monolith_bound, _Q("monolith"),
                           mono_note), cost.monolith, f"{cost.monolith:,}"),
        _check(sec, _Claim("modular weight adjustments", f.modular, "<", f.modular_bound, _Q("mammoth")),
               cost.mammoth_sequential, f"{cost.mammoth_sequential:,}"),
        _check(sec, _Claim("time to train 25 monolithic networks", f.monolith_hours, ">", f.monolith_hours_bound,
                           _Q("monolith"), mono_note), s.monolith_hours,
               f"{rate(cost.monolith)} = {s.monolith_hours:.2f} h"),
        _check(sec, _Claim("time to train 25 modular networks", f.modular_hours, "<", f.modular_hours_bound,
                           _Q("mammoth")), s.mammoth_hours,
               f"{rate(cost.mammoth_sequential)} = {s.mammoth_hours:.2f} h"),
    ]
    # the savings, from the row's own hours by 7.7's rule
    mono_h, mod_h, extra = f.monolith_hours_bound, f.modular_hours_bound, THESIS_OVERHEAD_HOURS
    rule_h = mono_h - mod_h - extra
    rule_pct = 100.0 * rule_h / mono_h
    without = mono_h - mod_h
    omitted = (f"the {extra:g} h data-gathering overhead that 7.7 adds for MAMMOTH (and rows 1 and 2 subtract) "
               f"is left out: {mono_h:g} - {mod_h:g} = {without:g} h, {100 * without / mono_h:.0f}%; with it "
               f"{rule_h:g} h, {rule_pct:.0f}%")
    pct_text, _, hours_text = f.savings.partition(" (")
    hours_text = hours_text.rstrip(")")
    pct = _check(sec, _Claim("time savings, percent", pct_text, "%", f.savings_percent, _Q("ratio"), omitted),
                 rule_pct, f"from the row's hours: ({mono_h:g} - {mod_h:g} - {extra:g}) / {mono_h:g} = "
                           f"{rule_pct:.1f}%; from the architectures: {s.savings_percent or 0.0:.1f}%")
    checks.append(pct)
    # the hours saved must follow from the row's hours by the rule, and hold for the exact figures
    rule_ok = rule_h >= f.savings_hours - 1e-9
    exact_ok = s.savings_hours > f.savings_hours
    note = None
    if not rule_ok:
        note = omitted + (f" (the exact figures happen to save {s.savings_hours:.2f} h)" if exact_ok else "")
    elif not exact_ok:
        note = mono_note or (f"from the architectures {s.monolith_hours:.2f} - {s.mammoth_hours:.2f} - {extra:g} = "
                             f"{s.savings_hours:.2f} h")
    checks.append(ThesisCheck(
        section=sec, what="time savings, hours", printed=hours_text, relation=">", printed_value=f.savings_hours,
        computed=s.savings_hours,
        computed_text=f"from the row's hours: {mono_h:g} - {mod_h:g} - {extra:g} = {rule_h:g} h; from the "
                      f"architectures: {s.monolith_hours:.2f} - {s.mammoth_hours:.2f} - {extra:g} = {s.savings_hours:.2f} h",
        holds=rule_ok and exact_ok, note=note))
    return Figure46Row(experiment=exp.title, monolith_printed=f.monolith, modular_printed=f.modular,
                       monolith_hours_printed=f.monolith_hours, modular_hours_printed=f.modular_hours,
                       savings_printed=f.savings, computed=s, checks=checks)


def _build(exp: _Experiment) -> ThesisExperiment:
    cost = _cost(exp)
    checks = [_check(exp.section, c, *_compute(c.quantity, exp, cost)) for c in exp.claims]
    slow = _compute(_Q("slowest"), exp, cost)[0]
    assert cost.monolith is not None
    return ThesisExperiment(
        key=exp.key, title=exp.title, section=exp.section, descriptor_names=list(exp.names),
        nets=[ThesisNet(role=n.role, stage=n.stage, label=n.label, net="-".join(map(str, n.layers)),
                        hidden=n.layers[1], epochs=n.epochs, connections=connections(n.layers),
                        weight_adjustments=weight_adjustments(n.layers, n.epochs)) for n in exp.nets],
        monolith=cost.monolith, mammoth_sequential=cost.mammoth_sequential, mammoth_total=cost.mammoth_total,
        slowest_fenn=str(slow), ratio=cost.ratio, checks=checks, figure46=_figure46(exp, cost),
    )


def thesis_experiments() -> list[ThesisExperiment]:
    """Every experiment the thesis printed weight-adjustment arithmetic for, recomputed."""
    return [_build(e) for e in _EXPERIMENTS]


def thesis_experiment(descriptor_name: str | None) -> ThesisExperiment | None:
    """The thesis experiment a descriptor of this ``name`` reproduces, or None."""
    if descriptor_name is None:
        return None
    exp = next((e for e in _EXPERIMENTS if descriptor_name in e.names), None)
    return None if exp is None else _build(exp)


def thesis_stages(descriptor_name: str | None) -> dict[str, ThesisStage]:
    """Per stage of a thesis descriptor, the net the thesis chose (hidden units, epochs to peak)."""
    if descriptor_name == "figure4_range_fenn":
        return {"range_fenn": _FIGURE4}
    exp = next((e for e in _EXPERIMENTS if descriptor_name in e.names), None)
    if exp is None:
        return {}
    out = {}
    for n in exp.nets:
        text = exp.stage_text.get(n.stage) or exp.stage_text.get("") or exp.section
        out[n.stage] = ThesisStage(stage=n.stage, section=exp.section, hidden=n.layers[1], epochs=n.epochs,
                                   text=f"{n.label} {'-'.join(map(str, n.layers))} at {n.epochs} epochs; {text}")
    return out


def thesis_drive(descriptor_name: str | None, scenarios: Sequence[str] = ()) -> list[ThesisDrive]:
    """The thesis's closed-loop figures for this descriptor or for any of these scenarios."""
    keys = [k for k in _DRIVES if k == descriptor_name or k in scenarios]
    out = []
    for k in keys:
        d = _DRIVES[k]
        checks = []
        if d.z is not None:
            # 7.6.2.9.2's sample variances: MAMMOTH 121.91, monolith 166.15, a million cycles each
            z = z_value(10.9, 166.15, 1_000_000, 10.3, 121.91, 1_000_000)
            claim = _Claim("z, monolith minus MAMMOTH", "35.35", "~", 35.35, _Q("sum"))
            checks.append(_check(d.section, claim, z, f"(10.9 - 10.3) / sqrt(166.15 / 1e6 + 121.91 / 1e6) = {z:.3f}"))
        out.append(d.model_copy(update={"checks": checks}))
    return out
