"""What the Monitor hears (events) and what it asks the server to do (commands).

Every event and command is a frozen dataclass: the server builds events from Zenoh messages,
store results and the other modules' commands, and carries the commands out. Wire messages
(:mod:`angel.protocol`) ride inside them unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from pydantic import BaseModel

from angel import events as E
from angel import protocol as P
from angel.descriptor import LoadedDescriptor
from angel.netmaker.maker import BundlePlan, MadeNet
from angel.netmaker.state import NetsMade, NetsReopened, RunDone, WantNets
from angel.outcomes import Ending
from angel.ranking import selection_error
from angel.store import NetRecord
from mammoth_core.summary import NetSummary

__all__ = [
    "RunOpened", "RunRecovered", "DataPrepared", "WorkerListed", "WorkerGone", "TrainerSeen", "FitnessHeard",
    "JobFailedHeard", "UploadHeard", "CheckpointStored", "Placed", "ReleaseAsked",
    "AssignAnswered", "KillAsked", "RestartAsked", "RunPaused", "ResumeFailed", "Unresumable", "RunBroken",
    "Advance",
    "MonitorEvent",
    "Log", "Flush", "Note", "Refused", "Reply", "SendControl", "SendAssign", "Enqueue", "Unplace", "Started",
    "Progress", "Refusal", "Adopt", "Prepare", "Ended", "EndedNet", "StoreCheckpoint",
    "ForgetRun", "Command", "ExecutorOrder",
]


# ----------------------------------------------------------------------------------------------
# events
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RunOpened:
    run_id: str
    loaded: LoadedDescriptor
    created: float
    segment: int = 1


@dataclass(frozen=True)
class RunRecovered:
    """A run reopened from its record: its nets re-made (``Maker.remake``) with each one's bundle
    as first made, each net's record, and the Trainers found alive (worker, job id). An ended
    net's final state is read from its best checkpoint when it is asked for."""

    run_id: str
    loaded: LoadedDescriptor
    created: float
    segment: int
    made: tuple[MadeNet, ...]
    original: dict[str, BundlePlan]
    records: dict[str, NetRecord]
    trainers: frozenset[tuple[str, str]]
    # what the stages' pruners were told, in log order (RunState.judgements)
    judgements: tuple[tuple[str, tuple[tuple[str, int, float], ...]], ...] = ()


@dataclass(frozen=True)
class DataPrepared:
    """A job's data set is ready (its hash, inputs, outputs), or why it cannot be made."""

    run_id: str
    bundle_id: str
    result: tuple[str, int, int] | str
    constant_sse: float | None = None  # the data's chance level (protocol.Prepared), when known


@dataclass(frozen=True)
class WorkerListed:
    """A worker's status lists these attempts as running there."""

    worker_id: str
    job_ids: tuple[str, ...]


@dataclass(frozen=True)
class WorkerGone:
    """A worker vanished; ``jobs``: the job keys the Executor had placed there."""

    worker_id: str
    jobs: tuple[str, ...]


@dataclass(frozen=True)
class TrainerSeen:
    worker_id: str
    job_id: str
    alive: bool


@dataclass(frozen=True)
class FitnessHeard:
    msg: P.FitnessReport  # its key named its worker and job (checked by the server)


@dataclass(frozen=True)
class JobFailedHeard:
    msg: P.JobFailed


@dataclass(frozen=True)
class UploadHeard:
    """An upload whose bytes matched its hash, decoded by the server before the Monitor hears it
    (off its loop: decoding is pure, and most of an upload's cost)."""

    upload: P.Upload
    blob: bytes = field(default=b"", repr=False)
    states: tuple[NetSummary, ...] = ()
    error: str = ""  # why the checkpoint could not be decoded


@dataclass(frozen=True)
class CheckpointStored:
    upload: P.Upload
    states: tuple[NetSummary, ...]
    file: str


@dataclass(frozen=True)
class Placed:
    """The Executor starts ``job`` on ``worker_id`` (``queued``: jobs still waiting after it)."""

    job: str
    worker_id: str
    queued: int = 0
    device: str = "cpu"  # which of the worker's devices
    prefetch: tuple[str, ...] = ()  # data sets (content hashes) the jobs next in the queue want


@dataclass(frozen=True)
class ReleaseAsked:
    """The Executor moves ``job`` off ``worker_id``."""

    job: str
    worker_id: str
    reason: str


@dataclass(frozen=True)
class AssignAnswered:
    job_id: str
    worker_id: str
    ok: bool
    reason: str = ""
    busy: bool = False


@dataclass(frozen=True)
class KillAsked:
    msg: P.Kill


@dataclass(frozen=True)
class RestartAsked:
    msg: P.Restart


@dataclass(frozen=True)
class RunPaused:
    """The run's store cannot be written: stop deciding anything for it until it reopens."""

    run_id: str
    why: str
    retry_at: float


@dataclass(frozen=True)
class ResumeFailed:
    """A paused run could not be reopened yet."""

    run_id: str
    why: str
    retry_at: float


@dataclass(frozen=True)
class Unresumable:
    """A run this start cannot resume (shown as failed; tried again at the next start)."""

    run_id: str
    why: str


@dataclass(frozen=True)
class RunBroken:
    """The NetMaker cannot make the run's nets (asked again and again, it fails the same way): the
    run ends failed with ``why``, as a run whose data is bad does; other runs go on."""

    run_id: str
    why: str


@dataclass(frozen=True)
class Advance:
    """Ask the NetMaker for nets wherever there is room (after results, and about once a second)."""


MonitorEvent = (RunOpened | RunRecovered | NetsMade | RunDone | DataPrepared | WorkerListed | WorkerGone | TrainerSeen
                | FitnessHeard | JobFailedHeard | UploadHeard | CheckpointStored | Placed
                | ReleaseAsked | AssignAnswered | KillAsked | RestartAsked | RunPaused | ResumeFailed | Unresumable
                | RunBroken | Advance)


# ----------------------------------------------------------------------------------------------
# commands
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Log:
    run_id: str
    event: E.Event


@dataclass(frozen=True)
class Flush:
    """Make the run's logged events durable (before acknowledging what they record)."""

    run_id: str


@dataclass(frozen=True)
class Note:
    level: Literal["info", "warning", "error"]
    text: str


@dataclass(frozen=True)
class Refused:
    """A message refused from ``sender`` (the server logs it, rate-limited)."""

    what: str
    sender: str
    detail: str


@dataclass(frozen=True)
class Reply:
    message: BaseModel


@dataclass(frozen=True)
class SendControl:
    worker_id: str
    control: P.Control


@dataclass(frozen=True)
class SendAssign:
    """Offer an attempt to a worker (the server adds the resume checkpoint's hash)."""

    worker_id: str
    run_id: str
    job_id: str
    nets: tuple[P.NetJobSpec, ...]
    data: P.DataRef
    resume_file: str | None
    queued: int = 0  # jobs waiting behind it: the worker readies its next Trainer when there are some
    precision: Literal["fp32", "bf16", "fp64"] = "fp32"  # the nets' stage's train.precision and train.engine
    engine: Literal["auto", "primal", "dual"] = "auto"
    device: str = "cpu"  # which of the worker's devices (the Executor's choice)
    judge_epochs: tuple[int, ...] = ()  # where the stage's pruner judges its nets
    prune_nets: tuple[str, ...] = ()  # nets it pruned while they waited: ended at the first epoch
    routines: tuple[str, ...] = ()  # the stage's built-in fitness routines, followed as curves
    prefetch: tuple[str, ...] = ()  # data sets for the worker to fetch ahead (the Executor's hint)


@dataclass(frozen=True)
class Enqueue:
    job: str
    work: float
    front: bool
    data: str | None = None  # the content hash of its data set (the Executor's prefetch hints)


@dataclass(frozen=True)
class Unplace:
    """The Executor forgets the job (done, or no longer this Monitor's)."""

    job: str


@dataclass(frozen=True)
class Started:
    job: str
    worker_id: str


@dataclass(frozen=True)
class Progress:
    job: str
    work: float


@dataclass(frozen=True)
class Refusal:
    job: str
    worker_id: str
    busy: bool


@dataclass(frozen=True)
class Adopt:
    job: str
    worker_id: str
    work: float


@dataclass(frozen=True)
class Prepare:
    """Have a job's data set made (by the NetMaker: ``made`` is the job's first net); answered
    with :class:`DataPrepared`."""

    run_id: str
    bundle_id: str
    made: MadeNet


@dataclass(frozen=True)
class EndedNet:
    """A net's ending as the chooser learns it (the NetMaker fetches its final state, for the
    fitness routines besides sse, from the Monitor when it needs it)."""

    made: MadeNet
    status: Ending
    epochs: int
    reason: str = ""
    best_test_error: float | None = None
    best_epoch: int | None = None
    weight_adjustments: int = 0
    best_validation_error: float | None = None  # where its data had a validation set

    @property
    def selection_error(self) -> float | None:
        """What it ranks on (:func:`angel.ranking.selection_error`)."""
        return selection_error(self.best_test_error, self.best_validation_error)

    @classmethod
    def of(cls, made: MadeNet, s: NetSummary) -> EndedNet:
        status = s.status.value if s.status.is_finished() else "killed"
        return cls(made, status, s.epoch, best_test_error=s.best_test_error if math.isfinite(s.best_test_error)  # type: ignore[arg-type]
                   else None, best_epoch=s.best_epoch, weight_adjustments=s.weight_adjustments,
                   best_validation_error=s.best_validation_error if math.isfinite(s.best_validation_error) else None)


@dataclass(frozen=True)
class Ended:
    """Nets that have a result now: the server turns them into the NetMaker's results."""

    run_id: str
    nets: tuple[EndedNet, ...]


@dataclass(frozen=True)
class StoreCheckpoint:
    """Store an upload's checkpoint; answered with :class:`CheckpointStored` or :class:`RunPaused`."""

    upload: P.Upload
    blob: bytes = field(repr=False)
    bundle_id: str
    purpose: Literal["snapshot", "pause", "best"]
    states: tuple[NetSummary, ...]


@dataclass(frozen=True)
class ForgetRun:
    """The run is no longer this Monitor's to decide for (paused, or it cannot be resumed): close it."""

    run_id: str


ExecutorOrder = Enqueue | Unplace | Started | Progress | Refusal | Adopt  # what the server sends the Executor

Command = (Log | Flush | Note | Refused | Reply | SendControl | SendAssign | Enqueue | Unplace | Started | Progress
           | Refusal | Adopt | Prepare | Ended | StoreCheckpoint | ForgetRun | WantNets | NetsReopened)
