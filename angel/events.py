"""The events of a search: what the run store writes to its MCAP log and replays.

Every event is a frozen pydantic model with ``extra="forbid"``, a ``kind`` literal (the
discriminator of :data:`Event`, and the MCAP channel it is written on), an ``event_id`` (unique,
so a log replays and traces like dask's ``stimulus_id``), the ``run_id`` and ``time_ns``, when it
happened (ns since the Unix epoch, the MCAP ``publish_time``).

Events that concern many nets carry lists aligned with ``net_ids``: one :class:`Fitness` event per
bundle per reported epoch, not one per net, because ten thousand tiny nets x hundreds of epochs
would otherwise be millions of records.

==================  ============================================================  =======
kind                meaning                                                       fsync
==================  ============================================================  =======
run_created         a run directory was made from a descriptor                     yes
run_resumed         a coordinator reopened the run (one MCAP segment per start)    yes
run_finished        the search is over (finished, or failed with its reason)       yes
nets_chosen         the NetMaker chose nets: id, spec, seed, stage, parameters     yes
net_queued          nets wait for a machine                                        no
net_started         a bundle of nets started on a worker, from some epoch          yes
fitness             one bundle epoch: train/test error, weight adjustments         no
net_checkpointed    a checkpoint file (several nets) was written                   yes
net_moved           nets moved from one machine to another                         yes
net_stopped         a stop rule ended nets: patience, max epochs, kill, a pruner   yes
net_judged          nets' best test errors at an epoch their stage's pruner judges  no
net_finished        nets' final results: outcome, best epoch and error             yes
net_failed          nets failed: reason text ("Trainer exited with signal 9 ...")  yes
net_restarted       nets were re-queued, from a checkpoint or from scratch         yes
net_diverged        nets' error became NaN or Inf                                  yes
==================  ============================================================  =======

:func:`parse_event` validates bytes into an :data:`Event` and raises
:class:`~angel.exceptions.StoreError` (with ``reason``) for anything else.
"""

from __future__ import annotations

import math
import time
from typing import Annotated, Any, ClassVar, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    TypeAdapter,
    ValidationError,
    field_validator,
    model_validator,
)

from angel._ids import random_id
from angel.exceptions import StoreError
from angel.outcomes import Outcome
from mammoth_core.spec import count_connections

__all__ = [
    "Activation",
    "ChosenNet",
    "Event",
    "EVENT_TYPES",
    "Fitness",
    "NetCheckpointed",
    "NetDiverged",
    "NetFailed",
    "NetFinished",
    "NetJudged",
    "NetMoved",
    "NetQueued",
    "NetRestarted",
    "NetResult",
    "NetSpec",
    "NetStarted",
    "NetStopped",
    "NetsChosen",
    "RunCreated",
    "RunFinished",
    "RunResumed",
    "SegmentRepair",
    "event_schema",
    "kind_of",
    "new_event_id",
    "parse_event",
]

# Ids become parts of file names (run, bundle) or lines of a table (net): printable, no spaces.
Id = Annotated[str, StringConstraints(min_length=1, max_length=128, pattern=r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")]
NetId = Annotated[str, StringConstraints(min_length=1, max_length=256, pattern=r"^\S+$")]
Sha256 = Annotated[str, StringConstraints(pattern=r"^[0-9a-f]{64}$")]
Scalar = str | int | float | bool | None
Activation = Literal["sigmoid", "tanh", "relu", "linear", "softmax"]  # as mammoth_core.spec.Activation
StopReason = Literal["patience", "max_epochs", "killed", "pruned"]
CheckpointPurpose = Literal["snapshot", "best", "pause"]


def new_event_id() -> str:
    """A fresh random event id (64 bits, hex)."""
    return random_id()


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class _EventBase(_Model):
    kind: str
    event_id: Annotated[str, StringConstraints(min_length=1, max_length=128)] = Field(
        default_factory=new_event_id
    )
    run_id: Id
    time_ns: int = Field(default_factory=time.time_ns, ge=0)

    #: Whether the writer fsyncs after this event (a state transition the coordinator recovers).
    DURABLE: ClassVar[bool] = True


class _NetsEvent(_EventBase):
    net_ids: list[NetId] = Field(min_length=1)

    def _aligned(self, **lists: list[Any]) -> None:
        n = len(self.net_ids)
        for name, values in lists.items():
            if len(values) != n:
                raise ValueError(f"{name} has {len(values)} entries for {n} net_ids")


# --------------------------------------------------------------------------- run


class SegmentRepair(_Model):
    """A torn log segment rewritten into a valid one when the run was reopened."""

    file: str
    kept_messages: int = Field(ge=0)
    dropped_bytes: int = Field(ge=0)
    reason: str


class RunCreated(_EventBase):
    kind: Literal["run_created"] = "run_created"
    descriptor_file: str
    descriptor_sha256: Sha256
    host: str
    pid: int
    segment: int = Field(ge=1)


class RunResumed(_EventBase):
    kind: Literal["run_resumed"] = "run_resumed"
    host: str
    pid: int
    segment: int = Field(ge=1)
    repaired: list[SegmentRepair] = []


class RunFinished(_EventBase):
    """The search is over: every chosen net has a result (``finished``), or the run cannot go on
    (``failed``: its data turned out bad, say) and ``reason`` says why."""

    kind: Literal["run_finished"] = "run_finished"
    reason: str = ""
    by: str = "coordinator"
    outcome: Literal["finished", "failed"] = "finished"


# --------------------------------------------------------------------------- nets


class NetSpec(_Model):
    """A net's architecture, as :class:`mammoth_core.spec.MLPSpec` (inputs first)."""

    layers: list[Annotated[int, Field(ge=1)]] = Field(min_length=2)
    activations: list[Activation] = []
    # each first-hidden-layer unit's receptive field, [start, stop) input column ranges (empty: dense)
    fields: list[list[Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=2, max_length=2)]]] = []

    @model_validator(mode="after")
    def _one_activation_per_layer(self) -> NetSpec:
        if self.activations and len(self.activations) != len(self.layers) - 1:
            raise ValueError(f"{len(self.layers) - 1} activations needed, got {len(self.activations)}")
        return self

    @property
    def connections(self) -> int:
        """Weights between layers, biases not counted (the thesis's count); a first layer with
        receptive fields counts the weights its units have."""
        return count_connections(self.layers, self.fields)

    def __str__(self) -> str:
        return "-".join(str(n) for n in self.layers)


class ChosenNet(_Model):
    """One net the NetMaker chose: the line written to the run's ``nets.jsonl``."""

    net_id: NetId
    spec: NetSpec
    seed: int
    stage: int = Field(default=0, ge=0)
    hyperparameters: dict[str, Scalar] = {}
    parents: list[NetId] = []  # nets it was derived from (staged or genetic choosers)


class NetsChosen(_EventBase):
    kind: Literal["nets_chosen"] = "nets_chosen"
    chooser: str = ""
    nets: list[ChosenNet] = Field(min_length=1)


class NetQueued(_NetsEvent):
    kind: Literal["net_queued"] = "net_queued"
    reason: str = ""
    DURABLE: ClassVar[bool] = False  # a chosen net that never started is queued again anyway


class NetStarted(_NetsEvent):
    kind: Literal["net_started"] = "net_started"
    bundle_id: Id
    worker_id: str
    from_epoch: list[Annotated[int, Field(ge=0)]]
    checkpoint: str | None = None  # run-relative file the bundle resumed from
    # the test SSE of the constant predictor (training targets' mean) on this bundle's data: the
    # chance level its nets' test error is judged against (None: not known, older logs)
    constant_sse: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None

    @model_validator(mode="after")
    def _check(self) -> NetStarted:
        self._aligned(from_epoch=self.from_epoch)
        return self


class Fitness(_NetsEvent):
    """Fitness rows (net, epoch) of a bundle: one evaluated epoch of its nets as it trains, or a
    finished net's whole curve. ``None`` in an error list: not evaluated that epoch, or not finite.
    ``validation_error``: where the nets' data has a validation set (None: none has)."""

    kind: Literal["fitness"] = "fitness"
    bundle_id: Id
    epochs: list[Annotated[int, Field(ge=0)]]
    train_error: list[float | None]
    test_error: list[float | None]
    weight_adjustments: list[Annotated[int, Field(ge=0)]]
    validation_error: list[float | None] | None = None
    # fitness routines' curves by "routine:split" (e.g. "classification_error:test"), a value per row
    curves: dict[Annotated[str, Field(pattern=r"^[A-Za-z0-9_.\-]{1,64}:(validation|test)$")],
                 list[float | None]] | None = Field(default=None, max_length=32)
    DURABLE: ClassVar[bool] = False

    @field_validator("curves", mode="after")
    @classmethod
    def _finite_curves(cls, v: dict[str, list[float | None]] | None) -> dict[str, list[float | None]] | None:
        if v is None:
            return None
        return {k: [x if x is not None and math.isfinite(x) else None for x in xs] for k, xs in v.items()}

    @field_validator("train_error", "test_error", "validation_error", mode="after")
    @classmethod
    def _finite_or_none(cls, v: list[float | None] | None) -> list[float | None] | None:
        # JSON has no NaN: a non-finite error becomes null now, so a live event and its replay agree
        if v is None or all(x is not None and math.isfinite(x) for x in v):
            return v
        return [x if x is not None and math.isfinite(x) else None for x in v]

    @model_validator(mode="after")
    def _check(self) -> Fitness:
        self._aligned(
            epochs=self.epochs,
            train_error=self.train_error,
            test_error=self.test_error,
            weight_adjustments=self.weight_adjustments,
            **({} if self.validation_error is None else {"validation_error": self.validation_error}),
            **{f"curves[{k}]": v for k, v in (self.curves or {}).items()},
        )
        return self


class NetCheckpointed(_NetsEvent):
    kind: Literal["net_checkpointed"] = "net_checkpointed"
    bundle_id: Id
    purpose: CheckpointPurpose
    file: str  # relative to the run directory, '/'-separated
    epochs: list[Annotated[int, Field(ge=0)]]
    sha256: Sha256
    size: int = Field(ge=0)

    @model_validator(mode="after")
    def _check(self) -> NetCheckpointed:
        self._aligned(epochs=self.epochs)
        return self


class NetMoved(_NetsEvent):
    kind: Literal["net_moved"] = "net_moved"
    bundle_id: Id
    from_worker: str
    to_worker: str
    reason: str
    checkpoint: str | None = None


class NetStopped(_NetsEvent):
    kind: Literal["net_stopped"] = "net_stopped"
    reason: StopReason
    by: str  # "monitor", "trainer", "user:alice", ...
    epochs: list[Annotated[int, Field(ge=0)]]
    detail: str = ""

    @model_validator(mode="after")
    def _check(self) -> NetStopped:
        self._aligned(epochs=self.epochs)
        return self


class NetJudged(_NetsEvent):
    """What a stage's pruner was told (:mod:`angel.pruning`): each net's best test error up to
    the epoch it is judged at, as its Trainer reported it (None: never finite). Replayed in order
    with the nets' results, it asks a restarted Monitor's pruner the same questions."""

    kind: Literal["net_judged"] = "net_judged"
    epochs: list[Annotated[int, Field(ge=0)]]
    values: list[float | None]

    @model_validator(mode="after")
    def _check(self) -> NetJudged:
        self._aligned(epochs=self.epochs, values=self.values)
        return self


class NetResult(_Model):
    net_id: NetId
    outcome: Outcome
    epochs: int = Field(ge=0)
    best_epoch: int | None = Field(default=None, ge=0)
    best_test_error: float | None = None  # at best_epoch
    # at best_epoch, where its data had a validation set (which then picked best_epoch)
    best_validation_error: float | None = None
    weight_adjustments: int = Field(default=0, ge=0)
    best_checkpoint: str | None = None

    @field_validator("best_test_error", "best_validation_error", mode="after")
    @classmethod
    def _finite(cls, v: float | None) -> float | None:
        return v if v is not None and math.isfinite(v) else None


class NetFinished(_EventBase):
    kind: Literal["net_finished"] = "net_finished"
    results: list[NetResult] = Field(min_length=1)


class NetFailed(_NetsEvent):
    kind: Literal["net_failed"] = "net_failed"
    reason: str = Field(min_length=1)  # e.g. "Trainer exited with signal 9 after epoch 41"
    epoch: int | None = Field(default=None, ge=0)  # last epoch completed
    worker_id: str = ""
    bundle_id: Id | None = None
    details: dict[str, Scalar] = {}


class NetRestarted(_NetsEvent):
    kind: Literal["net_restarted"] = "net_restarted"
    reason: str
    by: str = "coordinator"
    checkpoint: str | None = None  # None: from scratch


class NetDiverged(_NetsEvent):
    kind: Literal["net_diverged"] = "net_diverged"
    bundle_id: Id | None = None
    epochs: list[Annotated[int, Field(ge=0)]]
    values: list[str]  # repr of the value that ended it: "nan", "inf", "-inf"

    @model_validator(mode="after")
    def _check(self) -> NetDiverged:
        self._aligned(epochs=self.epochs, values=self.values)
        return self


EVENT_TYPES: tuple[type[_EventBase], ...] = (
    RunCreated,
    RunResumed,
    RunFinished,
    NetsChosen,
    NetQueued,
    NetStarted,
    Fitness,
    NetCheckpointed,
    NetMoved,
    NetStopped,
    NetFinished,
    NetFailed,
    NetRestarted,
    NetDiverged,
    NetJudged,
)

Event = Annotated[
    RunCreated
    | RunResumed
    | RunFinished
    | NetsChosen
    | NetQueued
    | NetStarted
    | Fitness
    | NetCheckpointed
    | NetMoved
    | NetStopped
    | NetFinished
    | NetFailed
    | NetRestarted
    | NetDiverged
    | NetJudged,
    Field(discriminator="kind"),
]

_ADAPTER: TypeAdapter[Event] = TypeAdapter(Event)


def parse_event(data: bytes | str) -> Event:
    """Validate JSON bytes into an event; anything else raises StoreError with the reason."""
    try:
        return _ADAPTER.validate_json(data)
    except ValidationError as e:
        problems = []
        for err in e.errors(include_url=False)[:3]:
            loc = ".".join(str(p) for p in err["loc"])
            problems.append(f"{loc}: {err['msg']}" if loc else err["msg"])
        more = f" (+{e.error_count() - 3} more)" if e.error_count() > 3 else ""
        reason = "; ".join(problems) + more
        raise StoreError(f"not a valid event: {reason}") from None


def event_schema(model: type[_EventBase]) -> dict[str, Any]:
    """The JSON schema of an event's serialised form, self-contained (no ``$ref``), for MCAP tools."""
    schema = model.model_json_schema(mode="serialization")
    defs = schema.pop("$defs", {})

    def inline(node: Any) -> Any:
        if isinstance(node, dict):
            if "$ref" in node:
                target = inline(defs[node["$ref"].rsplit("/", 1)[-1]])
                return {**target, **{k: inline(v) for k, v in node.items() if k != "$ref"}}
            return {k: inline(v) for k, v in node.items()}
        if isinstance(node, list):
            return [inline(v) for v in node]
        return node

    result: dict[str, Any] = inline(schema)
    return result


def kind_of(model: type[_EventBase]) -> str:
    """The ``kind`` literal of an event class."""
    default = model.model_fields["kind"].default
    assert isinstance(default, str)
    return default
