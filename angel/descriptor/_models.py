"""The descriptor's pydantic models: what a search file may say, with defaults and sane maxima.

Every model forbids unknown fields. Numbers are strict: ``true`` is not 1 and ``"12"`` is not 12,
but ``1e9`` (a float that is a whole number) is accepted where a whole number is expected. The
maxima below refuse absurd requests -- a billion hidden units, a trillion epochs, a million
repeats -- before anything is allocated; ``docs/descriptors.md`` lists them.
"""

from __future__ import annotations

import itertools
import math
import re
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    model_validator,
)

from angel.pruning import MAX_JUDGED_EPOCHS, PrunerConfig, PrunerKind, judged_epochs
from mammoth_core.data.modality import MAX_RESOLUTION
from mammoth_core.exceptions import SpecError
from mammoth_core.sim.names import SCENARIO_NAMES
from mammoth_core.spec import Activation, MLPSpec

__all__ = [
    "LIMITS", "SCENARIOS", "StageKind", "ChooserKind", "WinnersBy",
    "HiddenRange", "Activations", "Train", "Winners", "PrunerSpec", "GridChooser", "RandomChooser", "GeneticChooser",
    "OptunaChooser", "ChooserSpec", "Generate", "GeneratedData", "FileData", "DataSpec", "Reuse", "ReuseEntry",
    "InputChoice", "FennStage", "TaskNetStage", "MonolithStage", "PlainStage", "Stage", "Header", "Descriptor",
    "check_name", "UNION_TAGS", "FIELD_NAMES",
]

# ------------------------------------------------------------------------------------------------
# Sane maxima (documented in docs/descriptors.md). Far above anything the thesis trained (nets of
# a dozen hidden units, a few thousand epochs, a few repeats), far below what would exhaust memory.
# ------------------------------------------------------------------------------------------------
MAX_HIDDEN_UNITS = 4096  # per hidden layer
MAX_EXTRA_LAYERS = 4  # hidden layers after the first, per alternative
MAX_LAYER_ALTERNATIVES = 16
MAX_HIDDEN_CHOICES = 1000  # first-hidden-layer sizes per stage
MAX_SWEEP_VALUES = 100  # learning rates, momenta per stage
MAX_REPEATS = 100
MAX_EPOCHS = 1_000_000
MAX_LEARNING_RATE = 100.0
MAX_INIT_SCALE = 100.0
MAX_BATCH = 100_000_000
MAX_WEIGHT_DECAY = 100.0
MAX_EXEMPLARS = 100_000  # per split, for generated data
MAX_DATA_SETS = 64
MAX_STAGES = 64
MAX_FITNESS = 16
MAX_WINNERS = 10
MAX_NETS_PER_STAGE = 100_000
MAX_POINTS_PER_STAGE = 1_000_000  # a stage's whole space (random and genetic choosers sample it)
MAX_NETS = 1_000_000
MAX_SAMPLES = 100_000
MAX_POPULATION = 1000
MAX_GENERATIONS = 1000
MAX_CONCURRENCY = 10_000
MAX_BUNDLE = 10_000
MAX_BUDGET = 10**18
MAX_SEED = 2**63 - 1
MAX_TEXT = 10_000
MAX_RESOLUTIONS = 8  # resolutions per stage
MAX_ANY_OF = 8  # modalities an any_of may combine (255 subsets)
MAX_INPUT_SETS = 64  # input alternatives per stage

LIMITS: dict[str, int | float] = {
    "hidden units per layer": MAX_HIDDEN_UNITS,
    "extra hidden layers per alternative": MAX_EXTRA_LAYERS,
    "extra-layer alternatives per stage": MAX_LAYER_ALTERNATIVES,
    "hidden-unit choices per stage": MAX_HIDDEN_CHOICES,
    "learning rates or momenta per stage": MAX_SWEEP_VALUES,
    "repeats": MAX_REPEATS,
    "max_epochs": MAX_EPOCHS,
    "learning_rate": MAX_LEARNING_RATE,
    "init_scale": MAX_INIT_SCALE,
    "generated exemplars per split": MAX_EXEMPLARS,
    "data sets": MAX_DATA_SETS,
    "stages": MAX_STAGES,
    "fitness routines per stage": MAX_FITNESS,
    "winners per stage": MAX_WINNERS,
    "nets per stage": MAX_NETS_PER_STAGE,
    "points in a stage's space": MAX_POINTS_PER_STAGE,
    "nets per descriptor": MAX_NETS,
    "random samples": MAX_SAMPLES,
    "genetic population": MAX_POPULATION,
    "genetic generations": MAX_GENERATIONS,
    "concurrency": MAX_CONCURRENCY,
    "max_bundle": MAX_BUNDLE,
    "budget (weight adjustments)": MAX_BUDGET,
    "seed": MAX_SEED,
    "resolution factor": MAX_RESOLUTION,
    "resolutions per stage": MAX_RESOLUTIONS,
    "modalities in inputs.any_of": MAX_ANY_OF,
    "input alternatives per stage": MAX_INPUT_SETS,
}

SCENARIOS: tuple[str, ...] = (*SCENARIO_NAMES, "edges")
"""What ``generate.scenario`` may name: the driving simulator's scenarios and the edge images."""

StageKind = Literal["fenn", "tasknet", "monolith", "plain"]
ChooserKind = Literal["grid", "random", "genetic", "optuna"]
WinnersBy = Literal["best", "consistent"]

_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]{0,63}$")
_RUN_ID = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}$")
_LAYERS_IN_ID = re.compile(r"(?:^|/)(\d+(?:-\d+){2,})(?:/|$)")


# ------------------------------------------------------------------------------------------------
# Value types
# ------------------------------------------------------------------------------------------------
def _whole(v: Any) -> Any:
    """Accept ints and floats that are whole numbers (``1e9``); refuse booleans."""
    if isinstance(v, bool):
        raise ValueError(f"expected a whole number, got {str(v).lower()}")
    if isinstance(v, float):
        if not math.isfinite(v) or v != math.floor(v):
            raise ValueError(f"expected a whole number, got {v:g}")
        return int(v)
    return v


def _real(v: Any) -> Any:
    if isinstance(v, bool):
        raise ValueError(f"expected a number, got {str(v).lower()}")
    if isinstance(v, int):
        return float(v)
    return v


def _finite(v: float) -> float:
    if not math.isfinite(v):
        raise ValueError(f"must be a finite number, got {v}")
    return v


def check_name(v: str) -> str:
    if not _NAME.match(v):
        raise ValueError(f"{v!r} is not a usable name: start with a letter, then letters, digits, "
                         "'_' or '-', at most 64 characters")
    return v


def _one_or_many(v: Any) -> Any:
    """A single value where a list is allowed means a list of one."""
    return v if isinstance(v, list) else [v]


def _unique(v: list[Any]) -> list[Any]:
    seen: list[Any] = []
    for x in v:
        if x in seen:
            raise ValueError(f"lists {x!r} twice")
        seen.append(x)
    return v


Whole = Annotated[int, BeforeValidator(_whole)]
Real = Annotated[float, BeforeValidator(_real), AfterValidator(_finite)]
Name = Annotated[str, AfterValidator(check_name)]
Text = Annotated[str, Field(max_length=MAX_TEXT)]
Seed = Annotated[Whole, Field(ge=0, le=MAX_SEED)]
HiddenUnits = Annotated[Whole, Field(ge=1, le=MAX_HIDDEN_UNITS)]
Modalities = Annotated[list[Annotated[str, Field(min_length=1, max_length=64)]],
                       Field(min_length=1, max_length=64), AfterValidator(_unique)]

LearningRate = Annotated[Real, Field(gt=0, le=MAX_LEARNING_RATE)]
Momentum = Annotated[Real, Field(ge=0, lt=1)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, populate_by_name=False)


# ------------------------------------------------------------------------------------------------
# Architecture and training
# ------------------------------------------------------------------------------------------------
class HiddenRange(_Model):
    """``{from: 1, to: 12, step: 1}``: every ``step``-th hidden-unit count from ``from`` to ``to``."""

    from_: HiddenUnits = Field(alias="from")
    to: HiddenUnits
    step: Annotated[Whole, Field(ge=1, le=MAX_HIDDEN_UNITS)] = 1

    @model_validator(mode="after")
    def _not_empty(self) -> HiddenRange:
        if self.to < self.from_:
            raise ValueError(f"an empty range: from {self.from_} to {self.to} (to must be at least from)")
        n = (self.to - self.from_) // self.step + 1
        if n > MAX_HIDDEN_CHOICES:
            raise ValueError(f"{n} hidden-unit counts; at most {MAX_HIDDEN_CHOICES} per stage")
        return self

    def values(self) -> tuple[int, ...]:
        return tuple(range(self.from_, self.to + 1, self.step))


def _hidden_tag(v: Any) -> str:
    return "range" if isinstance(v, dict) else "list"


def _hidden_list(v: Any) -> Any:
    return v if isinstance(v, (list, dict)) else [v]


HiddenSpec = Annotated[
    Annotated[Annotated[list[HiddenUnits], Field(min_length=1, max_length=MAX_HIDDEN_CHOICES),
                        AfterValidator(_unique)], Tag("list")]
    | Annotated[HiddenRange, Tag("range")],
    Discriminator(_hidden_tag),
    BeforeValidator(_hidden_list),
]


def _full_batch(v: Any) -> Any:
    return None if v == "full" else v


def _activations(v: Any) -> Any:
    return {"hidden": v, "output": v} if isinstance(v, str) else v


class Activations(_Model):
    """``sigmoid`` (the thesis's), ``tanh``, ``relu`` or ``linear``, for hidden and output layers;
    ``softmax`` for outputs under ``loss: cross_entropy`` (its default there)."""

    hidden: Activation = "sigmoid"
    output: Activation = "sigmoid"


class Train(_Model):
    """How each net trains (mammoth_core.state.TrainConfig); lists of rates and momenta are swept."""

    max_epochs: Annotated[Whole, Field(ge=1, le=MAX_EPOCHS)] = 1000
    learning_rate: Annotated[list[LearningRate], BeforeValidator(_one_or_many),
                             Field(min_length=1, max_length=MAX_SWEEP_VALUES), AfterValidator(_unique)] = [0.002]
    momentum: Annotated[list[Momentum], BeforeValidator(_one_or_many),
                        Field(min_length=1, max_length=MAX_SWEEP_VALUES), AfterValidator(_unique)] = [0.5]
    lr_scale: Literal["sqrt_fan_in", "none"] = "sqrt_fan_in"
    eval_every: Annotated[Whole, Field(ge=1, le=MAX_EPOCHS)] = 1
    checkpoint_every: Annotated[Whole, Field(ge=0, le=MAX_EPOCHS)] = 0
    patience: Annotated[Whole, Field(ge=1, le=MAX_EPOCHS)] | None = None
    init_scale: Annotated[Real, Field(gt=0, le=MAX_INIT_SCALE)] = 1.0
    # how the fused engine runs layer 1 (mammoth_core.bundle): bf16 GEMMs with fp32 weights and
    # running sums, and exemplar coordinates (dual) or the textbook form (primal); auto picks by FLOPs
    precision: Literal["fp32", "bf16"] = "fp32"
    engine: Literal["auto", "primal", "dual"] = "auto"
    # sgd: the thesis's rule; adam: torch.optim.Adam's (betas, eps; no momentum, no lr_scale)
    optimizer: Literal["sgd", "adam"] = "sgd"
    betas: Annotated[list[Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False)]],
                     Field(min_length=2, max_length=2)] = [0.9, 0.999]
    eps: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 1e-8
    # the loss descended and reported (cross_entropy: softmax outputs, targets class probabilities)
    loss: Literal["sse", "cross_entropy"] = "sse"
    # full batch (the thesis's: one update an epoch) or mini-batches of this many training exemplars,
    # in an order drawn every epoch from shuffle_seed and the epoch
    batch: Annotated[Annotated[Whole, Field(ge=1, le=MAX_BATCH)] | None, BeforeValidator(_full_batch)] = None
    shuffle_seed: Seed = 0
    weight_decay: Annotated[Real, Field(ge=0, le=MAX_WEIGHT_DECAY)] = 0.0  # L2 on weights, as torch.optim's
    schedule: Literal["constant", "cosine", "step"] = "constant"
    step_every: Annotated[Whole, Field(ge=1, le=MAX_EPOCHS)] | None = None  # schedule step: epochs between drops
    step_gamma: Annotated[Real, Field(gt=0, le=1)] = 0.1  # and the factor of each
    # epochs between the points of its fitness routines' curves (none: about 20 over max_epochs)
    fitness_every: Annotated[Whole, Field(ge=1, le=MAX_EPOCHS)] | None = None

    @model_validator(mode="after")
    def _rules(self) -> Train:
        if self.schedule == "step" and self.step_every is None:
            raise ValueError("schedule step needs step_every: the epochs between two drops of the rate")
        if self.schedule != "step" and {"step_every", "step_gamma"} & self.model_fields_set:
            raise ValueError("step_every and step_gamma are schedule step's; this stage's schedule is "
                             f"{self.schedule}")
        if self.batch is not None or self.weight_decay:
            what = "mini-batches" if self.batch is not None else "weight decay"
            if self.engine == "dual":
                raise ValueError(f"{what} train on the primal engine (their steps are not those exemplar coordinates "
                                 "follow); use engine auto or primal")
            if self.batch is not None and self.precision == "bf16":
                raise ValueError("mini-batches train in fp32 (bf16's running pre-activations follow full-batch steps)")
        if "shuffle_seed" in self.model_fields_set and self.batch is None:
            raise ValueError("shuffle_seed orders mini-batches; this stage trains full batch (set batch)")
        return self

    @model_validator(mode="after")
    def _optimizer(self) -> Train:
        if self.optimizer == "adam":
            if self.precision == "bf16":
                raise ValueError("adam trains in fp32 only (bf16's running pre-activations follow sgd's steps)")
            if self.engine == "dual":
                raise ValueError("adam's steps leave the span of the training exemplars: the dual engine cannot "
                                 "run it (use auto or primal)")
            if "momentum" in self.model_fields_set:
                raise ValueError("momentum does not apply to adam (its betas do that part); drop momentum")
            if "lr_scale" in self.model_fields_set:
                raise ValueError("lr_scale does not apply to adam (it scales each weight's step itself)")
        elif {"betas", "eps"} & self.model_fields_set:
            raise ValueError("betas and eps are adam's; this stage trains with sgd (optimizer: adam to use them)")
        return self

    @model_validator(mode="after")
    def _intervals(self) -> Train:
        if self.eval_every > self.max_epochs:
            raise ValueError(f"eval_every {self.eval_every} is more than max_epochs {self.max_epochs}: "
                             "the test set would be seen only at the start and the end")
        if self.checkpoint_every > self.max_epochs:
            raise ValueError(f"checkpoint_every {self.checkpoint_every} is more than max_epochs {self.max_epochs}")
        return self


class Winners(_Model):
    """Which nets of a stage win: what a Task Net takes from a FeNN stage, what reports call best.

    ``best``: architectures ranked by their single best net's fitness. ``consistent``: ranked by
    the mean over repeats (a repeat that failed counts as infinitely bad), as the thesis preferred
    9 hidden units over 12 in Figure 4. Either way an architecture's winning net is its best repeat;
    ties go to fewer weights. ``fitness`` names the routine ranked on (default: the stage's first).
    """

    by: WinnersBy = "consistent"
    count: Annotated[Whole, Field(ge=1, le=MAX_WINNERS)] = 1
    fitness: str | None = None


class PrunerSpec(_Model):
    """``pruner: {kind: asha, min_epochs: 50, eta: 3}``: the Monitor ends a stage's poor nets early
    (:mod:`angel.pruning`), judged on their best test error so far; none before ``min_epochs``.

    ``eta`` (halving, asha, hyperband): keep the best 1/eta at each rung, rungs at min_epochs x
    eta^k. ``interval`` and ``startup`` (median): epochs between judgements (default min_epochs),
    and how many other nets need a value at that epoch before any is pruned. ``shadow``: judge
    every net as the pruner would, but prune none: every net trains to its end, and ``angel report``
    says which the pruner would have ended, what that would have saved, and whether one of them
    would have won."""

    kind: PrunerKind = "none"
    shadow: bool = False
    min_epochs: Annotated[Whole, Field(ge=1, le=MAX_EPOCHS)] | None = None  # default: max_epochs // 10
    eta: Annotated[Whole, Field(ge=2, le=100)] = 3
    interval: Annotated[Whole, Field(ge=1, le=MAX_EPOCHS)] | None = None
    startup: Annotated[Whole, Field(ge=1, le=MAX_NETS_PER_STAGE)] = 5

    def config(self, max_epochs: int, seed: int) -> PrunerConfig:
        first = self.min_epochs if self.min_epochs is not None else max(1, max_epochs // 10)
        return PrunerConfig(self.kind, first, max_epochs, self.eta, self.interval or 0, self.startup, seed)


def _pruner_shorthand(v: Any) -> Any:
    return {"kind": v} if isinstance(v, str) else v


# ------------------------------------------------------------------------------------------------
# Choosers
# ------------------------------------------------------------------------------------------------
class GridChooser(_Model):
    """Every architecture x learning rate x momentum x repeat: the thesis's exhaustive search."""

    kind: Literal["grid"] = "grid"


class RandomChooser(_Model):
    """``samples`` distinct points of the stage's space, drawn from the run's seed, x repeats."""

    kind: Literal["random"] = "random"
    samples: Annotated[Whole, Field(ge=1, le=MAX_SAMPLES)]


class GeneticChooser(_Model):
    """Generations of ``population`` new points, bred from the best evaluated so far (appendix B 2.1.6)."""

    kind: Literal["genetic"] = "genetic"
    population: Annotated[Whole, Field(ge=2, le=MAX_POPULATION)] = 8
    generations: Annotated[Whole, Field(ge=1, le=MAX_GENERATIONS)] = 5
    mutation: Annotated[Real, Field(ge=0, le=1)] = 0.3
    crossover: Annotated[Real, Field(ge=0, le=1)] = 0.7


class OptunaChooser(_Model):
    """``trials`` points asked of one of Optuna's samplers, ``batch`` at a time (angel.netmaker._optuna);
    needs the optional extra ``angel-mammoth[optuna]``."""

    kind: Literal["optuna"] = "optuna"
    sampler: Literal["tpe", "cmaes", "gp", "nsga2"] = "tpe"
    trials: Annotated[Whole, Field(ge=1, le=MAX_SAMPLES)] = 20
    batch: Annotated[Whole, Field(ge=1, le=MAX_POPULATION)] = 4

    @model_validator(mode="after")
    def _installed(self) -> OptunaChooser:
        try:
            import optuna  # noqa: F401
        except ImportError:
            raise ValueError("the optuna chooser needs Optuna where the coordinator runs: "
                             "pip install 'angel-mammoth[optuna]'") from None
        return self


def _chooser_shorthand(v: Any) -> Any:
    return {"kind": v} if isinstance(v, str) else v


ChooserSpec = Annotated[
    GridChooser | RandomChooser | GeneticChooser | OptunaChooser,
    Field(discriminator="kind"),
    BeforeValidator(_chooser_shorthand),
]


# ------------------------------------------------------------------------------------------------
# Data
# ------------------------------------------------------------------------------------------------
def _scenario(v: str) -> str:
    if v not in SCENARIOS:
        raise ValueError(f"unknown scenario {v!r}; choose from {', '.join(SCENARIOS)}")
    return v


class Generate(_Model):
    """A built-in generator: ``exemplars`` training and as many distinct test exemplars."""

    scenario: Annotated[str, AfterValidator(_scenario)]
    exemplars: Annotated[Whole, Field(ge=1, le=MAX_EXEMPLARS)] = 1000
    seed: Seed = 0


class GeneratedData(_Model):
    generate: Generate
    description: Text = ""


class FileData(_Model):
    """An NPZ data file (mammoth_core.data.npz); relative paths resolve against the descriptor's folder."""

    path: Annotated[str, Field(min_length=1, max_length=4096)]
    description: Text = ""


def _data_tag(v: Any) -> str | None:
    if not isinstance(v, dict) or ("path" in v) == ("generate" in v):
        return None
    return "path" if "path" in v else "generate"


DataSpec = Annotated[
    Annotated[FileData, Tag("path")] | Annotated[GeneratedData, Tag("generate")],
    Discriminator(_data_tag, custom_error_type="data_source",
                  custom_error_message="a data set needs exactly one of path: FILE.npz or "
                                       "generate: {scenario: ..., exemplars: ..., seed: ...}"),
]


# ------------------------------------------------------------------------------------------------
# Stages
# ------------------------------------------------------------------------------------------------
def _fitness_names(v: list[str]) -> list[str]:
    return _unique(v)


Resolutions = Annotated[list[Annotated[Whole, Field(ge=1, le=MAX_RESOLUTION)]], BeforeValidator(_one_or_many),
                        Field(min_length=1, max_length=MAX_RESOLUTIONS), AfterValidator(_unique)]


class InputChoice(_Model):
    """Which modalities feed the stage's nets, as a gene of the search ("automatic FeNN generation",
    appendix B 2.1.6): ``{any_of: [range, colour]}`` tries every non-empty subset (range; colour;
    range + colour), ``{one_of: [[range], [range, colour]]}`` these alternatives."""

    any_of: Annotated[Modalities, Field(max_length=MAX_ANY_OF)] | None = None
    one_of: Annotated[list[Modalities], Field(min_length=1, max_length=MAX_INPUT_SETS),
                      AfterValidator(_unique)] | None = None

    @model_validator(mode="after")
    def _one_way(self) -> InputChoice:
        if (self.any_of is None) == (self.one_of is None):
            raise ValueError("give exactly one of any_of: [MODALITY, ...] or one_of: [[MODALITY, ...], ...]")
        return self

    def alternatives(self) -> tuple[tuple[str, ...], ...]:
        """The input sets, in canonical order: any_of's subsets smallest first, each in the order
        written; one_of's as written."""
        if self.one_of is not None:
            return tuple(tuple(a) for a in self.one_of)
        names = self.any_of or []
        return tuple(tuple(c) for k in range(1, len(names) + 1) for c in itertools.combinations(names, k))

    def names(self) -> list[str]:
        """Every modality named, once, in the order first written."""
        return list(dict.fromkeys(n for a in self.alternatives() for n in a))


def _inputs_tag(v: Any) -> str:
    return "choice" if isinstance(v, dict) else "list"


InputsSpec = Annotated[
    Annotated[Modalities, Tag("list")] | Annotated[InputChoice, Tag("choice")],
    Discriminator(_inputs_tag),
]


class _Stage(_Model):
    data: str
    outputs: Annotated[Whole, Field(ge=1, le=1_000_000)] | None = None
    activations: Annotated[Activations, BeforeValidator(_activations)] = Activations()
    # how the first layer connects, a gene where several are given: full, or receptive fields over
    # bands of each image's rows (mammoth_core.spec.row_fields)
    connectivity: Annotated[list[Literal["full", "rows"]], BeforeValidator(_one_or_many), Field(min_length=1, max_length=2),
                            AfterValidator(_unique)] = ["full"]
    hidden: HiddenSpec
    extra_layers: Annotated[
        list[Annotated[list[HiddenUnits], Field(max_length=MAX_EXTRA_LAYERS)]],
        Field(min_length=1, max_length=MAX_LAYER_ALTERNATIVES), AfterValidator(_unique),
    ] = [[]]
    repeats: Annotated[Whole, Field(ge=1, le=MAX_REPEATS)] = 1
    train: Train = Train()
    fitness: Annotated[list[Annotated[str, Field(min_length=1, max_length=128)]],
                       BeforeValidator(_one_or_many), Field(min_length=1, max_length=MAX_FITNESS),
                       AfterValidator(_fitness_names)] = ["sse"]
    winners: Winners = Winners()
    chooser: ChooserSpec | None = None
    pruner: Annotated[PrunerSpec, BeforeValidator(_pruner_shorthand)] = PrunerSpec()
    # reduce every raw image input by these factors (block means), a gene of the search
    resolution: Resolutions = [1]
    # a validation set carved from the training exemplars: it picks best epochs and winners, the
    # test set only measures them (None: the data's own split if it has one, else the test set picks)
    validation: Annotated[float, Field(gt=0.0, lt=1.0, allow_inf_nan=False)] | None = None
    after: Annotated[list[str], Field(max_length=MAX_STAGES), AfterValidator(_unique)] = []
    description: Text = ""

    def hidden_values(self) -> tuple[int, ...]:
        """First-hidden-layer sizes, ascending."""
        raw = self.hidden.values() if isinstance(self.hidden, HiddenRange) else tuple(self.hidden)
        return tuple(sorted(raw))

    def hidden_layers(self) -> tuple[tuple[int, ...], ...]:
        """Every hidden-layer stack the stage tries: first-layer size x extra-layer alternative."""
        return tuple((h, *extra) for extra in self.extra_layers for h in self.hidden_values())

    def resolutions(self) -> tuple[int, ...]:
        """Input resolutions tried (reduction factors), ascending."""
        return tuple(sorted(self.resolution))

    def input_sets(self) -> int:
        """How many alternatives of raw inputs the stage tries."""
        return 1

    def connectivities(self) -> tuple[str, ...]:
        """First-layer connectivities tried, ``full`` first."""
        return tuple(c for c in ("full", "rows") if c in self.connectivity)

    def points(self) -> int:
        """Distinct (hidden layers, learning rate, momentum, inputs, resolution) points of the stage's space."""
        return (len(self.hidden_layers()) * len(self.train.learning_rate) * len(self.train.momentum)
                * self.input_sets() * len(self.resolution) * len(self.connectivity))

    @model_validator(mode="before")
    @classmethod
    def _softmax_default(cls, v: Any) -> Any:
        """Under ``loss: cross_entropy`` the outputs are a softmax unless the stage says otherwise."""
        if isinstance(v, dict) and isinstance(v.get("train"), dict) and v["train"].get("loss") == "cross_entropy":
            acts = v.get("activations")
            if acts is None:
                return {**v, "activations": {"output": "softmax"}}
            if isinstance(acts, dict) and "output" not in acts:
                return {**v, "activations": {**acts, "output": "softmax"}}
        return v

    @model_validator(mode="after")
    def _loss_fits(self) -> _Stage:
        acts = self.activations
        if acts.hidden == "softmax":
            raise ValueError("softmax is an output activation (a distribution over the classes), not a hidden one")
        if self.train.loss == "cross_entropy" and acts.output != "softmax":
            raise ValueError(f"loss cross_entropy trains softmax outputs, but the output activation is {acts.output} "
                             "(drop activations.output, or set it to softmax)")
        if acts.output == "softmax" and self.train.loss != "cross_entropy":
            raise ValueError("softmax outputs train with loss cross_entropy (train: {loss: cross_entropy})")
        return self

    @model_validator(mode="after")
    def _pruner_fits(self) -> _Stage:
        if self.pruner.kind == "none":
            return self
        cfg = self.pruner_config(0)
        if cfg.min_epochs >= self.train.max_epochs:
            raise ValueError(f"pruner min_epochs {cfg.min_epochs} is not below max_epochs {self.train.max_epochs}: "
                             "no net would ever be judged")
        n = len(judged_epochs(cfg))
        if n > MAX_JUDGED_EPOCHS:
            raise ValueError(f"the pruner would judge nets at {n} epochs; at most {MAX_JUDGED_EPOCHS} "
                             "(raise interval or min_epochs)")
        return self

    def pruner_config(self, seed: int) -> PrunerConfig:
        """Its pruner with the defaults filled in (``seed``: the run's, for hyperband's brackets)."""
        return self.pruner.config(self.train.max_epochs, seed)

    @property
    def winners_fitness(self) -> str:
        return self.winners.fitness or self.fitness[0]


class _RawInputs(_Stage):
    inputs: InputsSpec | None = None  # modality names, or alternatives of them; default: all the data set's

    def input_sets(self) -> int:
        return len(self.inputs.alternatives()) if isinstance(self.inputs, InputChoice) else 1

    def input_names(self) -> list[str] | None:
        """Every modality the stage may read (None: the data set's all)."""
        return self.inputs.names() if isinstance(self.inputs, InputChoice) else self.inputs


class FennStage(_RawInputs):
    """A feature net: trained on its own data, frozen; its hidden units feed Task Nets."""

    kind: Literal["fenn"]


class MonolithStage(_RawInputs):
    """The monolithic net MAMMOTH is compared against (all modalities by default)."""

    kind: Literal["monolith"]


class PlainStage(_RawInputs):
    """A net on its own, neither FeNN nor Task Net nor monolith."""

    kind: Literal["plain"]


class Reuse(_Model):
    """A FeNN trained in an earlier run: its run id and net id, the modalities it reads, its layers."""

    run: str
    net: Annotated[str, Field(min_length=1, max_length=256, pattern=r"^\S+$")]
    inputs: Modalities
    spec: str | None = None  # e.g. 1024-7-11; may be left out when the net id names it
    resolution: Annotated[Whole, Field(ge=1, le=MAX_RESOLUTION)] = 1  # the factor its images were reduced by

    @model_validator(mode="after")
    def _layers_known(self) -> Reuse:
        if not _RUN_ID.match(self.run):
            raise ValueError(f"run {self.run!r} is not a run id (letters, digits, '_', '.', '-')")
        text = self.spec
        if text is None:
            m = _LAYERS_IN_ID.search(self.net)
            if m is None:
                raise ValueError(f"net id {self.net!r} does not name its layers: add spec: INPUTS-HIDDEN-OUTPUTS")
            text = m.group(1)
        try:
            spec = MLPSpec.parse(text)
        except SpecError as e:
            raise ValueError(str(e)) from None
        if len(spec.hidden) < 1:
            raise ValueError(f"FeNN {spec} has no hidden layer for a Task Net to read")
        return self

    @property
    def layers(self) -> tuple[int, ...]:
        text = self.spec
        if text is None:
            m = _LAYERS_IN_ID.search(self.net)
            assert m is not None  # checked on validation
            text = m.group(1)
        return MLPSpec.parse(text).layers


class ReuseEntry(_Model):
    reuse: Reuse


def _fenn_ref_tag(v: Any) -> str:
    return "reused" if isinstance(v, dict) else "named"


FennRef = Annotated[
    Annotated[str, Tag("named")] | Annotated[ReuseEntry, Tag("reused")],
    Discriminator(_fenn_ref_tag),
]


def _some_fenn(v: list[Any]) -> list[Any]:
    if not v:
        raise ValueError("a Task Net needs at least one FeNN: the name of a fenn stage, "
                         "or {reuse: {run: RUN_ID, net: NET_ID, inputs: [...]}}")
    return v


class TaskNetStage(_Stage):
    """A Task Net: its inputs are its FeNNs' winners' hidden units, plus raw ``additional_inputs``."""

    kind: Literal["tasknet"]
    fenns: Annotated[list[FennRef], Field(max_length=MAX_STAGES), AfterValidator(_some_fenn)]
    additional_inputs: Annotated[list[Annotated[str, Field(min_length=1, max_length=64)]],
                                 Field(max_length=64), AfterValidator(_unique)] = []


Stage = Annotated[FennStage | TaskNetStage | MonolithStage | PlainStage, Field(discriminator="kind")]


# ------------------------------------------------------------------------------------------------
# The whole file
# ------------------------------------------------------------------------------------------------
class Header(_Model):
    """Everything in a descriptor but its data sets and stages."""

    version: Literal[1] = 1
    name: Name | None = None
    description: Text = ""
    seed: Seed = 0
    chooser: ChooserSpec = GridChooser()
    concurrency: Annotated[Whole, Field(ge=1, le=MAX_CONCURRENCY)] = 20
    budget: Annotated[Whole, Field(ge=1, le=MAX_BUDGET)] | None = None
    max_bundle: Annotated[Whole, Field(ge=1, le=MAX_BUNDLE)] = 64

    @property
    def whole_bundle(self) -> int:
        """Nets a bundle is made of when there is room: ``max_bundle``, or all the concurrency cap
        lets train at once if that is fewer. While nets are still training, the NetMaker makes no
        smaller bundle when the stage has more nets to give: as the cap's room opens one ended
        net at a time, every net would otherwise start a bundle of its own, each paying for a
        Trainer, a data fetch and the engine's per-bundle costs (a 72-net stage ran as 23
        bundles, most of one net, and cost 2.9x the CPU of the same nets fused)."""
        return min(self.max_bundle, self.concurrency)


class Descriptor(Header):
    """A search: named data sets, named stages, how to choose nets, and limits."""

    data: dict[str, DataSpec]
    stages: dict[str, Stage]


UNION_TAGS: frozenset[str] = frozenset(
    {"fenn", "tasknet", "monolith", "plain", "grid", "random", "genetic", "optuna", "path", "generate", "list", "range",
     "named", "reused", "choice"}
)
"""Tags pydantic puts in error locations for the unions above (they are not document keys)."""


def _field_names(*models: type[BaseModel]) -> frozenset[str]:
    names: set[str] = set()
    for m in models:
        for name, f in m.model_fields.items():
            names.add(f.alias or name)
    return frozenset(names)


FIELD_NAMES = _field_names(
    HiddenRange, Activations, Train, Winners, PrunerSpec, GridChooser, RandomChooser, GeneticChooser, OptunaChooser, Generate,
    GeneratedData, FileData, Reuse, ReuseEntry, InputChoice, FennStage, TaskNetStage, MonolithStage, PlainStage, Descriptor,
)
"""Every field name a descriptor may use (for "did you mean" hints)."""
