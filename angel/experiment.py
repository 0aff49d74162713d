"""The thesis's simulated conflicting-obstacle experiment (7.6.2.3-7.6.2.9), run in this process.

Avoid dirt mounds, drive over vegetation mounds of the same size. The range sensor cannot tell
them apart; the colour camera can. Two ways to learn it from the same 1000 + 1000 exemplars of
IODA driving on Site 2 (``conflicting_site2``)::

    monolith   range + colour (1924) ──────────────────────────────► 1924-H-11 ──► steering

    MAMMOTH    range (1024) ──► range FeNN 1024-H-11  (trained on fenn_dirt: avoid dirt)
               colour (900) ──► colour FeNN 900-H-11  (trained on fenn_vegetation: AVOID
                                                        vegetation, the opposite of the task)
                  frozen; their hidden units harvested once on the Site 2 data
               ──► Task Net (H_range + H_colour)-H-11 ──► steering

:func:`conflicting_experiment` sweeps each family over hidden units x repeats with the fused
engine, picks the winners by test error, drives them in closed loop (with drive-straight and the
IODA beside them), and counts what each cost in weight adjustments to its best epoch
(:func:`mammoth_core.accounting.mammoth_cost`: MAMMOTH sequential = slowest FeNN + Task Net).

Files, so ``angel drive`` can replay the winners:

* the monolith: a plain :mod:`mammoth_core.checkpoint` file holding its one state;
* MAMMOTH: a **bundle** (:data:`BUNDLE_FORMAT`), which *is* a ``angel-netstate/1`` checkpoint —
  same tensors, same ``format`` and ``nets`` metadata, the FeNN states first and the Task Net
  state last, so :func:`~mammoth_core.checkpoint.load_states` reads it — plus one more
  safetensors metadata key, ``mammoth``, a JSON object::

      {"format": "angel-mammoth/1",
       "fenns": [{"net_id": "...", "name": "range_fenn", "modalities": ["range"]}, ...],
       "task": "<net_id of the Task Net>",
       "layout": [["range", 1024, [16, 64]], ["colour", 900, [3, 15, 20]]],   # the raw input rows it runs on (image shapes optional)
       "additional": []}                                # raw modalities fed to the Task Net too

  Each FeNN is frozen at its best epoch (``NetState.best_model``: raw-input weights); the Task
  Net's inputs are the FeNNs' last hidden layers in ``fenns`` order.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import torch
from rich.markup import escape
from rich.table import Table
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from angel.sweep import NetRow, SweepSummary, summarize
from angel.tables import count
from mammoth_core.accounting import MammothCost, mammoth_cost
from mammoth_core.atomic import atomic_write
from mammoth_core.checkpoint import save_states, states_from_bytes, states_to_bytes
from mammoth_core.data.dataset import Dataset, Modality
from mammoth_core.exceptions import CheckpointError, SpecError
from mammoth_core.mammoth import ActivationCache, FrozenNet, MammothNet, forward_passes_avoided, task_dataset
from mammoth_core.sim.data import MODALITIES, make_dataset
from mammoth_core.sim.driving import IODA, DriveResult, Policy, Teacher, drive, mlp_policy, straight_policy
from mammoth_core.sim.sensors import INPUTS
from mammoth_core.spec import MLPSpec
from mammoth_core.state import NetJob, NetState, TrainConfig
from mammoth_core.stats import ZTest
from mammoth_core.steering import BINS
from mammoth_core.train import train

__all__ = [
    "BUNDLE_FORMAT", "HIDDEN", "MAX_EPOCHS", "TASK_MAX_EPOCHS", "NEAR_BEST", "LEARNING_RATE", "MOMENTUM", "EVAL_EVERY", "CYCLES",
    "Family", "DriveRow", "ZRow", "HarvestRow", "ExperimentResult", "MammothBundle", "Driver",
    "conflicting_experiment", "epochs_near_best", "save_mammoth", "load_mammoth", "load_driver", "mammoth_policy",
    "baseline_policy", "compare", "drive_table",
]

BUNDLE_FORMAT = "angel-mammoth/1"
SITE = "conflicting_site2"
FennChoice = Literal["best", "consistent"]
Baseline = Literal["straight", "ioda"]

# --- defaults: the thesis's shapes, sized to run in a few minutes on 2 cores -------------------
HIDDEN: tuple[int, ...] = tuple(range(2, 13))  # 7.3.1: "around four or five ... as high as a dozen"
MAX_EPOCHS = 5000  # the thesis's monolith peaked at 2150 / 2000 epochs, its FeNNs at 250-600
# Task Nets are cheap (a few hundred weights) but slow in epochs: on the harvest their test error
# keeps creeping down for 10,000+ epochs (measured: 12-H-11 still improving at 12,000), as the
# thesis's second Task Net needed 2300 epochs against its FeNNs' 250-600.
TASK_MAX_EPOCHS = 10_000
NEAR_BEST = 0.01  # also reported: epochs to come within 1% of each winner's best test error
EVAL_EVERY = 10  # test error every 10 epochs: best epochs are multiples of 10
CYCLES = 12_000  # 7.6.2.3: "4000 cycles ... repeated 3 times"
# Learning rate. The engine's convention (summed squared error over 1000 exemplars, each layer's
# step scaled by 1/sqrt(fan_in), centred inputs) learns with the thesis's 0.002 / momentum 0.5, but
# slowly. Measured on this data (1000 + 1000 exemplars, seed 0, H = 2..12, one repeat, up to
# 3000 epochs; best summed squared test error, its epoch):
#   monolith 1924-H-11 on conflicting_site2:
#     0.002/0.5  425-468, still falling at 3000      0.002/0.9  328-337 at 2560-3000
#     0.01/0.5   327-331 at 2510-3000                 0.01/0.9   340-412 at 540-2460 (noisy)
#     0.05/0.5   339-363 at 510-2160                  0.1/0.5    358-451 at 430-1480
#   range FeNN 1024-H-11 on fenn_dirt:        0.002/0.5 400-494 (falling); 0.002/0.9 283-295;
#                                             0.01/0.5 282-290 at 2140-3000; 0.05/0.5 294-325
#   colour FeNN 900-H-11 on fenn_vegetation:  0.002/0.5 380-596 (falling); 0.002/0.9 291-303;
#                                             0.01/0.5 291-296 at 1440-2050; 0.05/0.5 310-358
#   Task Net 12-H-11 on the harvest (FeNNs 7 + 5 hidden, 12000 epochs):
#     0.01/0.5  263-300 at 7720-12000    0.02/0.5 261-300 at 4030-12000    0.01/0.9 270-306
#     0.05/0.5 (5000 epochs) 263-301 at 2330-4880     0.2/0.5 and above: stuck or unstable
#   Task Net 6-H-11 on the FeNNs the default run picks (3 + 3 hidden), 20000 epochs:
#     0.01/0.5  300-328, best epochs 9650-20000     0.05/0.5  302-353 at 3530-20000
# 0.01/0.5 (the same effective step as 0.002/0.9: lr / (1 - momentum) = 0.02) gives every family
# its lowest errors without the late instability of larger steps, so every net here uses it.
LEARNING_RATE = 0.01
MOMENTUM = 0.5

Progress = Callable[[str], None]


# ================================================================================================
# results
# ================================================================================================
@dataclass(frozen=True)
class Family:
    """One sweep (monolith, a FeNN, or the Task Net) and the nets picked from it.

    ``best``: the lowest best test error of any net. ``consistent``: the best net of the hidden
    size whose mean best test error across repeats is lowest (the thesis chose "consistently
    good" sizes). ``chosen`` is one of the two: the net this family contributes.
    """

    role: str
    data: str
    modalities: tuple[str, ...]
    summary: SweepSummary
    best: NetRow
    consistent: NetRow
    chosen: NetRow
    choice: FennChoice

    def to_dict(self) -> dict[str, Any]:
        return {"role": self.role, "data": self.data, "modalities": list(self.modalities),
                "choice": self.choice, "best": asdict(self.best), "consistent": asdict(self.consistent),
                "chosen": asdict(self.chosen), "summary": self.summary.to_dict()}


@dataclass(frozen=True)
class DriveRow:
    """One closed-loop run: the thesis's table row (7.6.2.9.2) for one driver."""

    driver: str  # "monolith", "mammoth", "straight", "ioda", or a file's label
    scenario: str
    seed: int
    cycles: int
    mean_deviation: float  # % of the steering range, against the IODA's choice
    deviation_variance: float  # sample variance of the per-cycle deviations
    mean_min_distance: float  # m, to the edge of the nearest obstacle to avoid
    collisions: int
    seconds: float

    @property
    def collisions_per_million(self) -> float:
        return 1e6 * self.collisions / self.cycles

    @classmethod
    def of(cls, driver: str, result: DriveResult, seconds: float) -> DriveRow:
        dev = result.deviations
        var = float(np.var(dev, ddof=1)) if dev.size > 1 else 0.0
        return cls(driver, result.scenario, result.seed, result.cycles, result.mean_deviation, var,
                   result.mean_min_distance, result.collisions, seconds)

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "collisions_per_million": self.collisions_per_million}


@dataclass(frozen=True)
class ZRow:
    """Two-sample z-test of mean deviation, ``sample1`` minus ``sample2`` (7.6.2.9.2)."""

    scenario: str
    sample1: str
    sample2: str
    test: ZTest | None  # None where z is undefined (both samples constant)

    @property
    def z(self) -> float | None:
        return None if self.test is None else self.test.z

    def to_dict(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "sample1": self.sample1, "sample2": self.sample2,
                **(asdict(self.test) if self.test else {"z": None, "p_value": None}),
                "significant_1pct": None if self.test is None else self.test.significant(0.01)}


@dataclass(frozen=True)
class HarvestRow:
    """What harvesting the frozen FeNNs did, and the FeNN forward passes it spared the Task Nets."""

    fenns: int
    harvests: int  # (FeNN, data set) pairs computed (0 when all came from the disk cache)
    hits: int
    forward_passes: int  # one exemplar through one FeNN, performed by the harvest
    forward_passes_avoided: int  # what training the Task Nets from raw inputs would have needed

    @property
    def forward_passes_saved(self) -> int:
        return self.forward_passes_avoided - self.forward_passes

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "forward_passes_saved": self.forward_passes_saved}


@dataclass
class ExperimentResult:
    """Everything :func:`conflicting_experiment` measured. ``to_dict`` is the JSON; the winners'
    states and the drive traces ride along for callers (not serialised)."""

    settings: dict[str, Any]
    data: dict[str, dict[str, Any]]
    monolith: Family
    fenns: tuple[Family, ...]
    task: Family
    harvest: HarvestRow
    drives: list[DriveRow]
    z: list[ZRow]
    cost: MammothCost
    cost_near_best: MammothCost  # the same nets, to the first epoch within NEAR_BEST of their best
    seconds: dict[str, float]
    files: dict[str, str] = field(default_factory=dict)
    states: dict[str, NetState] = field(default_factory=dict, repr=False)
    traces: dict[tuple[str, str], DriveResult] = field(default_factory=dict, repr=False)

    @property
    def search(self) -> dict[str, int]:
        """Weight adjustments performed by the whole sweeps (every net, every epoch), thesis 7.7."""
        fenn = [f.summary.weight_adjustments for f in self.fenns]
        task = self.task.summary.weight_adjustments
        return {"monolith": self.monolith.summary.weight_adjustments, "fenns_max": max(fenn),
                "fenns_total": sum(fenn), "task": task, "mammoth_sequential": max(fenn) + task,
                "mammoth_total": sum(fenn) + task}

    def drive_row(self, driver: str, scenario: str = SITE) -> DriveRow:
        return next(r for r in self.drives if r.driver == driver and r.scenario == scenario)

    def to_dict(self) -> dict[str, Any]:
        return {
            "settings": self.settings, "data": self.data, "monolith": self.monolith.to_dict(),
            "fenns": [f.to_dict() for f in self.fenns], "task": self.task.to_dict(),
            "harvest": self.harvest.to_dict(), "drives": [r.to_dict() for r in self.drives],
            "z": [r.to_dict() for r in self.z], "cost": self.cost.to_dict(),
            "cost_near_best": {"tolerance": NEAR_BEST, **self.cost_near_best.to_dict()}, "search": self.search,
            "seconds": self.seconds, "files": self.files,
        }


# ================================================================================================
# the experiment
# ================================================================================================
def _jobs(role: str, data: Dataset, hidden: Sequence[int], repeats: int, config: TrainConfig,
          seed: int, family: int) -> list[NetJob]:
    """``inputs-H-outputs`` for every H and repeat; initial-weight seeds distinct per family and
    experiment seed, and a function of (H, repeat) alone within one."""
    return [NetJob(f"{role}-{data.n_inputs}-{h}-{data.n_outputs}/r{r}",
                   MLPSpec((data.n_inputs, h, data.n_outputs)),
                   seed=((seed * 8 + family) * 100 + r) * 100 + h, config=config)
            for h in hidden for r in range(repeats)]


def _family(role: str, states: list[NetState], data: Dataset, seconds: float, choice: FennChoice,
            modalities: Sequence[str]) -> tuple[Family, NetState]:
    summary = summarize(states, data, seconds)
    consistent = summary.consistent  # one ranking rule: angel.ranking, as the NetMaker ranks winners
    chosen = summary.best if choice == "best" else consistent
    state = next(s for s in states if s.net_id == chosen.net_id)
    return Family(role, data.name, tuple(modalities), summary, summary.best, consistent, chosen, choice), state


def _data_row(data: Dataset, seconds: float) -> dict[str, Any]:
    return {"name": data.name, "content_hash": data.content_hash(), "n_train": data.n_train,
            "n_test": data.n_test, "inputs": data.n_inputs, "seconds": seconds}


def epochs_near_best(state: NetState, tolerance: float = NEAR_BEST) -> int:
    """The first evaluated epoch whose test error is within ``tolerance`` (relative) of the net's
    best; its best epoch if never evaluated otherwise."""
    best = state.best_test_error
    if state.best_epoch is None or not math.isfinite(best):
        return state.best_epoch or 0
    limit = best + tolerance * abs(best)
    return next(e for e, err in enumerate(state.test_error) if err <= limit)  # NaN compares False


def compare(a: DriveResult, b: DriveResult, label_a: str, label_b: str) -> ZRow:
    """z-test of ``a``'s per-cycle deviations against ``b``'s (``a`` minus ``b``)."""
    try:
        test = a.z_test(b)
    except SpecError:  # both samples constant: z is undefined
        test = None
    return ZRow(a.scenario, label_a, label_b, test)


def conflicting_experiment(
    exemplars: int = 1000,
    seed: int = 0,
    *,
    hidden: Sequence[int] = HIDDEN,
    fenn_hidden: Sequence[int] = HIDDEN,
    task_hidden: Sequence[int] = HIDDEN,
    repeats: int = 3,
    max_epochs: int = MAX_EPOCHS,
    task_max_epochs: int = TASK_MAX_EPOCHS,
    learning_rate: float = LEARNING_RATE,
    momentum: float = MOMENTUM,
    eval_every: int = EVAL_EVERY,
    cycles: int = CYCLES,
    scenarios: Sequence[str] = (SITE,),
    fenn_choice: FennChoice = "best",
    cache_dir: str | os.PathLike[str] | None = None,
    out_dir: str | os.PathLike[str] | None = None,
    progress: Progress | None = None,
) -> ExperimentResult:
    """Monolith vs MAMMOTH on the simulated Site 2 conflicting-obstacle task (module docstring).

    Data: ``conflicting_site2`` (seed ``seed``) for the monolith and the Task Net, ``fenn_dirt``
    (seed + 1, range columns only) for the range FeNN, ``fenn_vegetation`` (seed + 2, colour
    only) for the colour FeNN; ``exemplars`` training and as many distinct test exemplars each.
    Every family sweeps its hidden sizes x ``repeats`` initial weights for ``max_epochs`` epochs
    (the Task Net for ``task_max_epochs``; test error every ``eval_every``). FeNNs are frozen at
    their best epoch, picked by ``fenn_choice`` (both picks are reported), and harvested once
    each on the Site 2 data through
    an :class:`ActivationCache` (on disk under ``cache_dir`` if given). The best monolith and the
    best Task Net (by best test error) each drive every scenario in ``scenarios`` for ``cycles``
    vehicle-cycles (drive seed ``seed``), as do drive-straight and the IODA. With ``out_dir`` the
    winners are written there: ``monolith.safetensors`` and ``mammoth.safetensors`` (a bundle).
    ``progress`` receives one line per phase. Raises :class:`SpecError` for impossible settings.
    """
    if repeats < 1 or max_epochs < 1 or task_max_epochs < 1:
        raise SpecError(f"need repeats, max_epochs and task_max_epochs >= 1, got {repeats}, {max_epochs} "
                        f"and {task_max_epochs}")
    for name, sizes in (("hidden", hidden), ("fenn_hidden", fenn_hidden), ("task_hidden", task_hidden)):
        if not sizes or any(h < 1 for h in sizes):
            raise SpecError(f"{name} needs at least one hidden size >= 1, got {list(sizes)}")
    if fenn_choice not in ("best", "consistent"):
        raise SpecError(f"fenn_choice must be 'best' or 'consistent', got {fenn_choice!r}")
    if cycles < 1:
        raise SpecError(f"need cycles >= 1, got {cycles}")
    say: Progress = progress or (lambda _line: None)
    config = TrainConfig(max_epochs=max_epochs, learning_rate=learning_rate, momentum=momentum,
                         eval_every=eval_every)
    t_start = time.perf_counter()
    seconds: dict[str, float] = {}
    data_rows: dict[str, dict[str, Any]] = {}

    def clock(phase: str, t0: float) -> float:
        seconds[phase] = seconds.get(phase, 0.0) + time.perf_counter() - t0
        return seconds[phase]

    # 1. data sets (7.6.2.4, 7.6.2.5)
    sets: dict[str, Dataset] = {}
    for key, scenario, data_seed, mods in (("site2", SITE, seed, None), ("dirt", "fenn_dirt", seed + 1, ["range"]),
                                           ("vegetation", "fenn_vegetation", seed + 2, ["colour"])):
        say(f"data: {scenario}, {exemplars} + {exemplars} exemplars, seed {data_seed}")
        t0 = time.perf_counter()
        d = make_dataset(scenario, exemplars, data_seed)
        sets[key] = d.select(mods) if mods else d
        data_rows[key] = _data_row(sets[key], time.perf_counter() - t0)
        clock("data", t0)
    site = sets["site2"]

    # 2. the monolith sweep (7.6.2.4)
    say(f"monolith: {len(hidden) * repeats} nets 1924-H-11, H in {list(hidden)}, {max_epochs} epochs")
    t0 = time.perf_counter()
    states = train(_jobs("monolith", site, hidden, repeats, config, seed, 0), site)
    monolith, mono_state = _family("monolith", states, site, time.perf_counter() - t0, "best", ("range", "colour"))
    clock("monolith", t0)

    # 3. the FeNN sweeps (7.6.2.5): each on its own world and modality
    fenns: list[Family] = []
    frozen: list[FrozenNet] = []
    fenn_states: list[NetState] = []
    for i, (name, key, mod) in enumerate((("range_fenn", "dirt", "range"), ("colour_fenn", "vegetation", "colour"))):
        d = sets[key]
        say(f"{name}: {len(fenn_hidden) * repeats} nets {d.n_inputs}-H-11 on {d.name}")
        t0 = time.perf_counter()
        states = train(_jobs(name, d, fenn_hidden, repeats, config, seed, 1 + i), d)
        fam, state = _family(name, states, d, time.perf_counter() - t0, fenn_choice, (mod,))
        clock(name, t0)
        fenns.append(fam)
        fenn_states.append(state)
        frozen.append(FrozenNet.from_state(state, [mod], name))

    # 4. freeze and harvest on the *same raw data* as the monolith (7.6.2.6)
    say(f"harvest: {' + '.join(f'{f.name} ({f.hidden_units})' for f in frozen)} on {site.name}")
    t0 = time.perf_counter()
    cache = ActivationCache(root=None if cache_dir is None else Path(cache_dir))
    task_data = task_dataset(frozen, site, cache=cache)
    clock("harvest", t0)

    # 5. the Task Net sweep on the harvest
    say(f"task net: {len(task_hidden) * repeats} nets {task_data.n_inputs}-H-11 on the harvest, "
        f"{task_max_epochs} epochs")
    t0 = time.perf_counter()
    task_config = replace(config, max_epochs=task_max_epochs)
    states = train(_jobs("task", task_data, task_hidden, repeats, task_config, seed, 3), task_data)
    task, task_state = _family("task", states, task_data, time.perf_counter() - t0, "best",
                               tuple(f.name for f in frozen))
    clock("task", t0)
    harvest = HarvestRow(len(frozen), cache.stats.harvests, cache.stats.hits, cache.stats.forward_passes,
                         forward_passes_avoided(states, frozen, site))
    net = MammothNet(tuple(frozen), FrozenNet.from_state(task_state, [f.name for f in frozen], "task"))

    # 6. closed loop (7.6.2.7, 7.6.2.9.2)
    w, b = mono_state.best_model()
    drivers: dict[str, Policy | Teacher] = {
        "monolith": mlp_policy(w, b, mono_state.spec.activations), "mammoth": mammoth_policy(net),
        "straight": straight_policy(), "ioda": IODA}
    rows: list[DriveRow] = []
    zs: list[ZRow] = []
    traces: dict[tuple[str, str], DriveResult] = {}
    for scenario in scenarios:
        for label, policy in drivers.items():
            say(f"drive: {label} on {scenario}, {cycles} cycles")
            t0 = time.perf_counter()
            result = drive(policy, scenario, cycles, seed)
            rows.append(DriveRow.of(label, result, time.perf_counter() - t0))
            traces[(scenario, label)] = result
            clock("drive", t0)
        zs.append(compare(traces[(scenario, "monolith")], traces[(scenario, "mammoth")], "monolith", "mammoth"))
        for label in ("monolith", "mammoth"):
            zs.append(compare(traces[(scenario, label)], traces[(scenario, "straight")], label, "straight"))

    # 7. cost to each winner's best epoch (7.6.2.7)
    def spec_epoch(row: NetRow) -> tuple[MLPSpec, int]:
        return MLPSpec.parse(row.net), row.best_epoch or 0

    cost = mammoth_cost([spec_epoch(f.chosen) for f in fenns], spec_epoch(task.chosen),
                        monolith=spec_epoch(monolith.chosen))
    # the same sheet at the first epoch within NEAR_BEST of each winner's best test error: on a
    # long, slowly creeping plateau the exact best epoch is close to arbitrary
    near = mammoth_cost([(s.spec, epochs_near_best(s)) for s in fenn_states],
                        (task_state.spec, epochs_near_best(task_state)),
                        monolith=(mono_state.spec, epochs_near_best(mono_state)))

    # 8. the winners, for angel drive
    files: dict[str, str] = {}
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        files["monolith"] = str(save_states(out / "monolith.safetensors", [mono_state]))
        files["mammoth"] = str(save_mammoth(out / "mammoth.safetensors",
                                            [(f.name, s, f.modalities) for f, s in zip(frozen, fenn_states)],
                                            task_state))
        say(f"saved: {files['monolith']}, {files['mammoth']}")
    seconds["total"] = time.perf_counter() - t_start
    settings = {"exemplars": exemplars, "seed": seed, "hidden": list(hidden), "fenn_hidden": list(fenn_hidden),
                "task_hidden": list(task_hidden), "repeats": repeats, "max_epochs": max_epochs,
                "task_max_epochs": task_max_epochs,
                "learning_rate": learning_rate, "momentum": momentum, "eval_every": eval_every,
                "cycles": cycles, "scenarios": list(scenarios), "fenn_choice": fenn_choice,
                "threads": torch.get_num_threads()}
    return ExperimentResult(
        settings=settings, data=data_rows, monolith=monolith, fenns=tuple(fenns), task=task, harvest=harvest,
        drives=rows, z=zs, cost=cost, cost_near_best=near, seconds=seconds, files=files,
        states={"monolith": mono_state, **{f.name: s for f, s in zip(frozen, fenn_states)}, "task": task_state},
        traces=traces,
    )


# ================================================================================================
# policies, the bundle file, loading a driver
# ================================================================================================
def mammoth_policy(net: MammothNet, layout: Sequence[Modality] = MODALITIES) -> Policy:
    """A MAMMOTH net (FeNNs + Task Net) as a simulator policy, run from raw exemplar rows."""
    lay = tuple(layout)

    def policy(inputs: npt.NDArray[np.float32]) -> torch.Tensor:
        return net.forward(torch.from_numpy(np.ascontiguousarray(inputs, dtype=np.float32)), lay)

    return policy


def baseline_policy(name: str) -> Policy | Teacher:
    """``"straight"`` (always straight ahead) or ``"ioda"`` (the teacher itself)."""
    if name == "straight":
        return straight_policy()
    if name == "ioda":
        return IODA
    raise SpecError(f"unknown baseline {name!r}; choose straight or ioda")


def _header_metadata(blob: bytes, source: str) -> dict[str, str]:
    try:
        n = int.from_bytes(blob[:8], "little")
        meta = json.loads(blob[8 : 8 + n]).get("__metadata__") or {}
    except (ValueError, UnicodeDecodeError, AttributeError) as e:
        raise CheckpointError(f"{source}: not a readable checkpoint ({e})") from None
    return dict(meta)


def save_mammoth(path: str | os.PathLike[str], fenns: Sequence[tuple[str, NetState, Sequence[str]]],
                 task: NetState, layout: Sequence[Modality] = MODALITIES,
                 additional: Sequence[str] = ()) -> Path:
    """Write a MAMMOTH bundle (module docstring): ``fenns`` as ``(name, state, modalities)``.

    Checks first that the pieces compose (the Task Net's inputs are the FeNNs' hidden units plus
    the ``additional`` modalities' widths). Written atomically.
    """
    names = [n for n, _, _ in fenns]
    if len(set(names)) != len(names):
        raise SpecError(f"FeNN names must be unique, got {names}")
    widths = {m.name: m.width for m in layout}
    if any(a not in widths for a in additional):
        raise SpecError(f"additional modalities {list(additional)} are not all in the layout {list(widths)}")
    frozen = tuple(FrozenNet.from_state(s, m, n) for n, s, m in fenns)
    want = sum(f.hidden_units for f in frozen) + sum(widths[a] for a in additional)
    if task.spec.inputs != want:
        raise SpecError(f"Task Net {task.spec} has {task.spec.inputs} inputs; the FeNNs' hidden units "
                        f"and {list(additional)} give {want}")
    blob = states_to_bytes([s for _, s, _ in fenns] + [task])
    meta = _header_metadata(blob, str(path))
    meta["mammoth"] = json.dumps({
        "format": BUNDLE_FORMAT,
        "fenns": [{"net_id": s.net_id, "name": n, "modalities": list(m)} for n, s, m in fenns],
        "task": task.net_id, "layout": [[m.name, m.width, *([list(m.shape)] if m.shape else [])] for m in layout], "additional": list(additional)})
    return atomic_write(path, bytes(st_save(st_load(blob), metadata=meta)))


@dataclass(frozen=True, eq=False)
class MammothBundle:
    """A loaded bundle: the composed net, the raw layout it reads, and the states it came from."""

    net: MammothNet
    layout: tuple[Modality, ...]
    fenn_states: tuple[NetState, ...]
    task_state: NetState


def _read(path: str | os.PathLike[str]) -> tuple[bytes, list[NetState], dict[str, str]]:
    p = Path(path)
    try:
        blob = p.read_bytes()
    except OSError as e:
        raise CheckpointError(f"{p}: cannot read ({e.strerror})") from None
    states = states_from_bytes(blob, str(p))
    return blob, states, _header_metadata(blob, str(p))


def _bundle(source: str, states: list[NetState], raw: str) -> MammothBundle:
    try:
        meta = json.loads(raw)
        if not isinstance(meta, dict) or meta.get("format") != BUNDLE_FORMAT:
            raise CheckpointError(f"{source}: mammoth metadata has format "
                                  f"{meta.get('format') if isinstance(meta, dict) else None!r}, "
                                  f"expected {BUNDLE_FORMAT!r}")
        by_id = {s.net_id: s for s in states}
        layout = tuple(Modality(str(m[0]), int(m[1]), tuple(int(d) for d in m[2]) if len(m) > 2 else ())
                       for m in meta["layout"])
        additional = tuple(str(a) for a in meta.get("additional", []))
        fenn_states, frozen = [], []
        for f in meta["fenns"]:
            s = by_id[f["net_id"]]
            fenn_states.append(s)
            frozen.append(FrozenNet.from_state(s, [str(m) for m in f["modalities"]], str(f["name"])))
        task_state = by_id[meta["task"]]
        task = FrozenNet.from_state(task_state, [f.name for f in frozen] + list(additional), "task")
        net = MammothNet(tuple(frozen), task, additional)
    except CheckpointError:
        raise
    except (ValueError, KeyError, TypeError) as e:
        detail = f"no net {e.args[0]!r}" if isinstance(e, KeyError) else str(e)
        raise CheckpointError(f"{source}: damaged MAMMOTH metadata ({detail})") from None
    for f in frozen:
        want = sum(m.width for m in layout if m.name in f.modalities)
        unknown = [m for m in f.modalities if m not in {x.name for x in layout}]
        if unknown or want != f.spec.inputs:
            raise CheckpointError(f"{source}: FeNN {f.name} ({f.spec}) reads {list(f.modalities)}, which the "
                                  f"layout {[(m.name, m.width) for m in layout]} does not give")
    return MammothBundle(net, layout, tuple(fenn_states), task_state)


def load_mammoth(path: str | os.PathLike[str]) -> MammothBundle:
    """Read a MAMMOTH bundle; :class:`CheckpointError` for a missing, damaged or plain checkpoint."""
    _, states, meta = _read(path)
    if "mammoth" not in meta:
        raise CheckpointError(f"{path}: a plain checkpoint, not a MAMMOTH bundle ({BUNDLE_FORMAT})")
    return _bundle(str(path), states, meta["mammoth"])


@dataclass(frozen=True, eq=False)
class Driver:
    """A net loaded from a file, ready to drive the simulator."""

    kind: Literal["monolith", "mammoth"]
    label: str
    policy: Policy
    connections: int
    path: str

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "label": self.label, "connections": self.connections, "path": self.path}


def _exported_driver(path: str | os.PathLike[str]) -> Driver:
    from angel.exceptions import AngelError
    from angel.export import open_model

    source = str(path)
    try:
        model = open_model(Path(path))
    except AngelError as e:
        raise CheckpointError(str(e)) from None
    d = model.desc
    if d is not None and ([(i.name, i.width) for i in d.inputs] != [(m.name, m.width) for m in MODALITIES]
                          or d.outputs != BINS):
        raise CheckpointError(f"{source}: the model reads {[(i.name, i.width) for i in d.inputs]} and gives "
                              f"{d.outputs} outputs; the simulator gives {[(m.name, m.width) for m in MODALITIES]} "
                              f"and steers with {BINS}")
    if d is None and model.n_inputs not in (None, INPUTS):
        raise CheckpointError(f"{source}: the model takes {model.n_inputs} inputs; the simulator gives {INPUTS}")
    probe = model.run(np.zeros((1, INPUTS), dtype=np.float32))
    if probe.shape != (1, BINS):
        raise CheckpointError(f"{source}: the model gives {probe.shape[1:]} outputs; the simulator steers with {BINS}")

    def policy(inputs: npt.NDArray[np.float32]) -> torch.Tensor:
        return torch.from_numpy(model.run(inputs))

    if d is None:
        return Driver("monolith", f"{model.fmt} model", policy, 0, source)
    kind: Literal["monolith", "mammoth"] = "mammoth" if d.task is not None else "monolith"
    label = (f"MAMMOTH {' + '.join(d.fenns)} -> Task Net {'-'.join(map(str, d.task.layers))}" if d.task is not None
             else f"{d.kind} {d.net_id}") + f" ({model.fmt}, run {d.run_id})"
    # as MammothNet counts them: every FeNN's whole net (its output layer trained it), then the Task Net
    connections = sum(a * b for p in (*d.parts, *([d.task] if d.task else [])) for a, b in zip(p.layers, p.layers[1:]))
    return Driver(kind, label, policy, connections, source)


def load_driver(path: str | os.PathLike[str]) -> Driver:
    """A monolith checkpoint (exactly one net, 1924 inputs, 11 outputs), a MAMMOTH bundle whose
    layout is the simulator's, or a steering model from ``angel export`` (any format); a
    :class:`CheckpointError` for anything else, saying what it holds."""
    source = str(path)
    from angel.export import model_format

    if model_format(Path(path)) is not None:  # a file from angel export, not a checkpoint
        return _exported_driver(path)
    _, states, meta = _read(path)
    if "mammoth" in meta:
        bundle = _bundle(source, states, meta["mammoth"])
        net = bundle.net
        if [(m.name, m.width) for m in bundle.layout] != [(m.name, m.width) for m in MODALITIES] \
                or net.task.spec.outputs != BINS:
            raise CheckpointError(f"{source}: the MAMMOTH net reads {[(m.name, m.width) for m in bundle.layout]} "
                                  f"and gives {net.task.spec.outputs} outputs; the simulator gives "
                                  f"{[(m.name, m.width) for m in MODALITIES]} and steers with {BINS}")
        label = "MAMMOTH " + " + ".join(f"{f.name} {f.spec}" for f in net.fenns) + f" -> Task Net {net.task.spec}"
        return Driver("mammoth", label, mammoth_policy(net, bundle.layout), net.connections, source)
    if len(states) != 1 or states[0].spec.inputs != INPUTS or states[0].spec.outputs != BINS:
        held = ", ".join(f"{s.net_id} ({s.spec})" for s in states[:4]) + (" ..." if len(states) > 4 else "")
        raise CheckpointError(
            f"{source}: holds {len(states)} net{'s' * (len(states) != 1)}: {held}; angel drive needs one "
            f"monolith {INPUTS}-H-{BINS} net or a MAMMOTH bundle ({BUNDLE_FORMAT})")
    s = states[0]
    w, b = s.best_model()
    return Driver("monolith", f"monolith {s.spec}", mlp_policy(w, b, s.spec.activations), s.spec.connections,
                  source)


# ================================================================================================
# the table of thesis 7.6.2.9.2
# ================================================================================================
def _num(x: float, unit: str = "", digits: int = 1) -> str:
    return "—" if not math.isfinite(x) else f"{x:,.{digits}f}{unit}"


def drive_table(rows: Sequence[DriveRow], labels: Sequence[str] | None = None, title: str | None = None) -> Table:
    """One column per driver: deviation from the IODA, average minimum distance, collisions.

    ``labels`` name the columns (default: each row's driver); ``title`` defaults to the first
    row's scenario, cycles and seed (``""``: none)."""
    cols = list(rows)
    names = list(labels) if labels is not None else [r.driver for r in cols]
    first = cols[0] if cols else None
    if title is None:
        title = f"Closed loop on {first.scenario}: {first.cycles:,} cycles, seed {first.seed}" if first else ""
    table = Table(title=title or None,
                  caption="Deviation: |net - IODA| steering, % of the steering range. Distance: from the "
                          "vehicle's centre to the edge of the nearest obstacle to avoid, averaged over "
                          "cycles. Collisions: footprint overlaps, counted once each.",
                  caption_justify="left")
    table.add_column("", no_wrap=True)
    for name in names:
        table.add_column(escape(name), justify="right", no_wrap=True)
    table.add_row("Deviation", *[_num(r.mean_deviation, "%") for r in cols])
    table.add_row("Avg minimum distance", *[_num(r.mean_min_distance, " m") for r in cols])
    table.add_row("# of collisions", *[f"{r.collisions:,}/{count(r.cycles)}" for r in cols])
    table.add_row("  per 1,000,000 cycles", *[_num(r.collisions_per_million, "", 0) for r in cols])
    return table
