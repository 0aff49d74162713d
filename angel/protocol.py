"""Every message on ANGEL's bus: a pydantic model, with its key expression beside it. No logic.

Key space (``{wid}`` a worker id, ``{job}`` a job id, ``{hash}`` a content hash)::

    angel/alive/coordinator             liveliness  the coordinator is up
    angel/alive/worker/{wid}            liveliness  a worker daemon is up
    angel/alive/trainer/{wid}/{job}     liveliness  a Trainer child is running a job
    angel/coord/rpc                     query       CLI → coordinator: Submit, Status, Kill, Restart, Runs, Shutdown
    angel/coord/report/{wid}            query       Trainer/worker → coordinator, acknowledged: Upload, JobFailed
    angel/coord/data/{hash}             query       a data set by content hash (NPZ bytes)
    angel/coord/ckpt/{run}/{hash}       query       a checkpoint of a run by content hash (safetensors bytes)
    angel/worker/{wid}/rpc              query       coordinator → worker: Assign, Control, WorkerStatusRequest
    angel/worker/{wid}/status           put         worker → all: WorkerStatus, every few seconds
    angel/fitness/{wid}/{job}           put         Trainer → coordinator: FitnessReport, live (at most ~10/s a job)

Everything a worker publishes lies under keys that name it (``{wid}``), so a router's access
control can let each worker write only its own keys: with TLS on, the ``{wid}`` of a key *is* the
sender's certificate name, and the coordinator believes a message about a job only when that
name is the worker the job's current attempt runs on.

Every message is checked for internal consistency on receipt, before anything is applied: ids
come from a safe alphabet (``{wid}``, run and job ids become parts of keys and file names), lists
that go together have the same length, numbers are finite and in range (a speed is positive),
and free text is cut to :data:`MAX_TEXT` characters.

Messages are JSON (``model_dump_json``); binary blobs (data sets, checkpoints) travel as the raw
payload with a JSON :class:`BlobMeta` attachment carrying their SHA-256, so a blob lost or
truncated in transit is detected. Every model forbids unknown fields and carries a ``kind``
discriminator; events carry an ``event_id`` so the event log can trace them. Error replies are
text, never pickles.
"""

from __future__ import annotations

import hashlib
import re
import time
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, StringConstraints, TypeAdapter, model_validator

from angel._ids import random_id
from angel.outcomes import Ending
from angel.pruning import MAX_JUDGED_EPOCHS

__all__ = [
    "K_ALIVE_COORDINATOR", "K_ALIVE_WORKER", "K_ALIVE_TRAINER", "K_COORD_RPC", "K_COORD_REPORT",
    "K_COORD_DATA", "K_COORD_CKPT", "K_WORKER_RPC", "K_WORKER_PROBE", "K_WORKER_STATUS", "K_JOB_FITNESS",
    "K_EXECUTOR_ORDERS", "K_EXECUTOR_DECISIONS", "K_MODULE_STATUS", "K_ALIVE_MODULE", "module_status",
    "alive_module", "key_module", "Order", "ExecutorOrders", "Decision", "ExecutorDecisions", "ModuleStatus",
    "K_NETMAKER_ASKS", "K_NETMAKER_MADE", "MAX_CHOICES_PER_ASK", "Choice", "ToldResult", "RunText", "Ask",
    "NetMakerAsks", "MadeBundle", "Made", "NetMakerMade", "packed", "PrepareAsk", "Prepared", "FinalsRequest",
    "K_COORD_FINAL", "coord_final",
    "alive_worker", "alive_trainer", "worker_rpc", "worker_status", "job_fitness", "coord_report", "coord_data",
    "coord_ckpt", "key_worker", "key_trainer", "key_hash", "key_ckpt", "is_id", "is_job_id",
    "MAX_MESSAGE_BYTES", "MAX_TEXT", "Id", "JobId", "NetId", "Sha256", "Text", "Msg", "NetJobSpec", "DataRef", "Assign", "AssignReply", "Control", "ControlReply",
    "WorkerStatusRequest", "JobInfo", "DeviceSlot", "WorkerStatus", "FitnessReport", "BlobMeta", "Upload", "UploadReply", "JobFailed",
    "Submit", "SubmitReply", "StatusRequest", "NetRow", "RunRow", "WorkerRow", "ModuleRow", "StatusReply", "Kill", "Restart",
    "SimpleReply", "Runs", "Shutdown", "CoordRequest", "WorkerRequest", "ReportRequest", "parse", "new_id",
    "sha256", "now",
]

K_ALIVE_COORDINATOR = "angel/alive/coordinator"
K_ALIVE_WORKER = "angel/alive/worker/*"
K_ALIVE_TRAINER = "angel/alive/trainer/**"
K_COORD_RPC = "angel/coord/rpc"
K_COORD_REPORT = "angel/coord/report/*"
K_COORD_DATA = "angel/coord/data/*"
K_COORD_CKPT = "angel/coord/ckpt/*/*"
K_WORKER_RPC = "angel/worker/*/rpc"  # the Monitor -> a worker: Assign, Control
K_WORKER_PROBE = "angel/worker/*/probe"  # the Executor -> a worker: WorkerStatusRequest only
K_WORKER_STATUS = "angel/worker/*/status"
K_JOB_FITNESS = "angel/fitness/*/*"
K_EXECUTOR_ORDERS = "angel/executor/orders"  # Monitor -> Executor: what to place, what ended
K_EXECUTOR_DECISIONS = "angel/executor/decisions"  # Executor -> Monitor: placements, moves, machines gone
K_COORD_FINAL = "angel/coord/final/*"  # the NetMaker asks the Monitor for nets' final states (FeNNs, fitness)
K_NETMAKER_ASKS = "angel/netmaker/asks"  # Monitor -> NetMaker: runs, room for nets, results, data to make
K_NETMAKER_MADE = "angel/netmaker/made"  # NetMaker -> Monitor: the nets it made, runs done
K_MODULE_STATUS = "angel/module/*/status"  # each module's heartbeat, once a second
K_ALIVE_MODULE = "angel/alive/module/**"  # angel/alive/module/{name}/{instance}

MAX_MESSAGE_BYTES = 4 << 20  # JSON control messages above this are refused (blobs travel as payloads)
MAX_TEXT = 1000  # free text (reasons, host names) is cut to this many characters on receipt

_ID = r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}"  # a worker, run or bundle id: part of keys and file names
_ID_RE = re.compile(_ID)
_JOB_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,260}~[0-9]{1,9}")  # <run>.<bundle>~<attempt>
_SHA_RE = re.compile(r"[0-9a-f]{64}")


def _clip(v: object) -> object:
    if isinstance(v, str) and len(v) > MAX_TEXT:
        return v[: MAX_TEXT - 1] + "…"
    return v


Id = Annotated[str, StringConstraints(pattern=rf"^{_ID}$")]
JobId = Annotated[str, StringConstraints(max_length=300, pattern=rf"^(?:{_JOB_RE.pattern})$")]
NetId = Annotated[str, StringConstraints(min_length=1, max_length=256, pattern=r"^\S+$")]
Sha256 = Annotated[str, StringConstraints(pattern=r"^[0-9a-f]{64}$")]
Text = Annotated[str, BeforeValidator(_clip)]  # free text: never refused for its length, cut instead
Error = Annotated[float, Field(ge=0, allow_inf_nan=False)]  # a summed squared error
Epoch = Annotated[int, Field(ge=0, le=1_000_000_000)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
# a worker's device slot: ``cpu``, ``cuda:0``, ... (a worker's own name for it; the Trainer maps it to torch)
Device = Annotated[str, StringConstraints(max_length=32, pattern=r"^[a-z][a-z0-9_]*(?::[0-9]{1,3})?$")]


def is_id(text: str) -> bool:
    """A worker, run or bundle id: letters, digits, '_', '.', '-' (at most 128, not starting with '.' or '-')."""
    return _ID_RE.fullmatch(text) is not None


def is_job_id(text: str) -> bool:
    """A job (attempt) id: ``<run>.<bundle>~<attempt>``."""
    return _JOB_RE.fullmatch(text) is not None


def alive_worker(wid: str) -> str:
    return f"angel/alive/worker/{wid}"


def alive_trainer(wid: str, job: str) -> str:
    return f"angel/alive/trainer/{wid}/{job}"


def worker_rpc(wid: str) -> str:
    return f"angel/worker/{wid}/rpc"


def worker_probe(wid: str) -> str:
    return f"angel/worker/{wid}/probe"


def worker_status(wid: str) -> str:
    return f"angel/worker/{wid}/status"


def job_fitness(wid: str, job: str) -> str:
    return f"angel/fitness/{wid}/{job}"


def coord_report(wid: str) -> str:
    return f"angel/coord/report/{wid}"


def coord_data(h: str) -> str:
    return f"angel/coord/data/{h}"


def coord_ckpt(run_id: str, h: str) -> str:
    return f"angel/coord/ckpt/{run_id}/{h}"


def coord_final(run_id: str) -> str:
    return f"angel/coord/final/{run_id}"


def module_status(name: str) -> str:
    return f"angel/module/{name}/status"


def alive_module(name: str, instance: str) -> str:
    """A module's liveliness token; of several copies of one module, the lowest instance serves."""
    return f"angel/alive/module/{name}/{instance}"


def key_module(key: str) -> tuple[str, str] | None:
    """(name, instance) of ``angel/alive/module/{name}/{instance}``."""
    parts = key.split("/")
    if len(parts) != 5 or parts[:3] != ["angel", "alive", "module"] or not (is_id(parts[3]) and is_id(parts[4])):
        return None
    return parts[3], parts[4]


# -- reading keys: the parts that name a sender or a blob, or None when a part is not well formed
def key_worker(key: str, prefix: str, suffix: str = "") -> str | None:
    """The ``{wid}`` of ``<prefix>/{wid}<suffix>`` (e.g. ``key_worker(k, "angel/worker", "/status")``)."""
    if not key.startswith(prefix + "/") or not key.endswith(suffix):
        return None
    wid = key[len(prefix) + 1: len(key) - len(suffix)]
    return wid if is_id(wid) else None


def key_trainer(key: str, prefix: str) -> tuple[str, str] | None:
    """``({wid}, {job})`` of ``<prefix>/{wid}/{job}`` (a Trainer's token or fitness key)."""
    if not key.startswith(prefix + "/"):
        return None
    parts = key[len(prefix) + 1:].split("/")
    if len(parts) != 2 or not is_id(parts[0]) or not is_job_id(parts[1]):
        return None
    return parts[0], parts[1]


def key_hash(key: str, prefix: str) -> str | None:
    """The ``{hash}`` of ``<prefix>/{hash}`` when it is a SHA-256 in hex."""
    h = key.rpartition("/")[2]
    return h if key == f"{prefix}/{h}" and _SHA_RE.fullmatch(h) else None


def key_ckpt(key: str) -> tuple[str, str] | None:
    """``({run}, {hash})`` of ``angel/coord/ckpt/{run}/{hash}``."""
    parts = key.split("/")
    if len(parts) != 5 or parts[:3] != ["angel", "coord", "ckpt"] or not is_id(parts[3]):
        return None
    return (parts[3], parts[4]) if _SHA_RE.fullmatch(parts[4]) else None


def new_id() -> str:
    return random_id()


def now() -> float:
    return time.time()


def sha256(blob: bytes) -> str:
    return hashlib.sha256(blob).hexdigest()


class Msg(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    event_id: str = Field(default_factory=new_id, min_length=1, max_length=128)
    sent: Finite = Field(default_factory=now)


# -- jobs ----------------------------------------------------------------------------------
class NetJobSpec(BaseModel):
    """One net of a job, as mammoth_core.state.NetJob (spec, seed, config) in JSON."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    net_id: NetId
    layers: list[Annotated[int, Field(ge=1, le=1_000_000)]] = Field(min_length=2, max_length=64)
    activations: list[Literal["sigmoid", "tanh", "relu", "linear", "softmax"]] = Field(max_length=64)
    seed: int
    config: dict[Annotated[str, Field(max_length=64)], bool | int | float | Annotated[str, Field(max_length=64)] | None] = (
        Field(max_length=64))
    # each first-hidden-layer unit's receptive field: [start, stop) input column ranges (empty: dense)
    fields: list[Annotated[list[Annotated[list[Annotated[int, Field(ge=0, le=1_000_000)]],
                                          Field(min_length=2, max_length=2)]], Field(max_length=64)]] = (
        Field(default_factory=list, max_length=4096))


class DataRef(BaseModel):
    """A data set by content hash (fetched from ``angel/coord/data/{hash}``, cached by the worker)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    hash: Sha256
    name: Text = ""
    n_inputs: int = Field(ge=1)
    n_outputs: int = Field(ge=1)


class Assign(Msg):
    """Coordinator → worker: train this bundle (resume from a checkpoint when ``resume`` is set)."""

    kind: Literal["assign"] = "assign"
    run_id: Id
    job_id: JobId
    nets: list[NetJobSpec] = Field(min_length=1, max_length=100_000)
    data: DataRef
    resume: Sha256 | None = None  # content hash of a checkpoint of this run holding these nets' states
    device: Device = "cpu"  # which of the worker's devices (WorkerStatus.devices) trains it
    precision: Literal["fp32", "bf16", "fp64"] = "fp32"
    engine: Literal["auto", "primal", "dual"] = "auto"
    checkpoint_every: int = 0  # epochs between uploaded snapshots (0: the nets' own config)
    # nets whose own checkpoint_every is 0 are snapshotted after this many seconds of training
    # (a lost machine costs at most that much), whatever their epochs cost
    snapshot_seconds: float = Field(default=30.0, gt=0, allow_inf_nan=False)
    queued: int = Field(default=0, ge=0)  # jobs still waiting for a machine when this one was sent:
    # more work may follow, so the worker starts its next Trainer now rather than when a slot frees
    # epochs its stage's pruner judges nets at (angel.pruning): the Trainer reports its nets' best
    # test errors at each, whatever its live fitness stream's rate
    judge_epochs: list[Epoch] = Field(default=[], max_length=MAX_JUDGED_EPOCHS)
    # nets its pruner ended while they waited for this attempt: they end ``pruned`` at its first
    # epoch, before any weight changes, and hand back their states (curves, best weights)
    prune_nets: list[NetId] = Field(default=[], max_length=100_000)
    # the stage's built-in fitness routines (mammoth_core.fitness.CURVES): the Trainer follows each
    # as a curve on the held-out sets (at each net's fitness_every), and they travel in the nets' states
    routines: list[Annotated[str, Field(max_length=64)]] = Field(default=[], max_length=16)
    # data sets (content hashes) the jobs next in the Executor's queue train on, other than this
    # one's: the worker may fetch those it lacks into its cache while this job trains
    prefetch: list[Sha256] = Field(default=[], max_length=8)


class AssignReply(Msg):
    kind: Literal["assign_reply"] = "assign_reply"
    accepted: bool
    reason: Text = ""
    busy: bool = False  # refused only because every slot is taken: offer again soon, not later


class Control(Msg):
    """About a running job (coordinator → worker → Trainer): stop some nets (``prune_nets``: their
    outcome is ``pruned``), upload a checkpoint, checkpoint and release, suspend/resume between
    epochs (the owner is back), or kill."""

    kind: Literal["control"] = "control"
    job_id: JobId
    action: Literal["stop_nets", "prune_nets", "release", "checkpoint", "suspend", "resume", "kill"]
    net_ids: list[NetId] = Field(default=[], max_length=100_000)
    reason: Text = ""


class ControlReply(Msg):
    kind: Literal["control_reply"] = "control_reply"
    ok: bool
    reason: Text = ""


class WorkerStatusRequest(Msg):
    kind: Literal["worker_status_request"] = "worker_status_request"


class JobInfo(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    job_id: JobId
    run_id: Id
    pid: int | None = Field(ge=0)
    epoch: Epoch
    nets: int = Field(ge=0)
    suspended: bool = False
    started: Finite
    threads: int = Field(default=0, ge=0, le=4096)  # its Trainer's torch threads (0: not said)
    device: Device = "cpu"


class DeviceSlot(BaseModel):
    """One device a worker trains on, with its own speed and slots."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    device: Device
    speed: float = Field(gt=0, allow_inf_nan=False)  # weight adjustments per second, as WorkerStatus.speed
    slots: int = Field(ge=1, le=1024)
    memory: int | None = Field(default=None, ge=0)  # bytes, where the device has its own (a GPU)


class WorkerStatus(Msg):
    """Worker → all, every few seconds and on change."""

    kind: Literal["worker_status"] = "worker_status"
    worker_id: Id
    host: Text
    pid: int = Field(ge=0)
    slots: int = Field(ge=1, le=1024)
    threads: int = Field(default=0, ge=0, le=4096)  # torch threads the next Trainer gets (0: not said)
    # weight adjustments per second on the reference net (fused engine): the Executor divides by it
    speed: float = Field(gt=0, allow_inf_nan=False)
    available: bool  # may start new work
    action: Literal["run", "suspend", "release"] = "run"
    reason: Text = ""
    jobs: list[JobInfo] = Field(default=[], max_length=1024)
    cached_data: list[Sha256] = Field(default=[], max_length=1000)
    # every device it offers (none said: one CPU of ``speed`` and ``slots``); ``speed`` and ``slots``
    # are then its CPU's, or its first device's
    devices: list[DeviceSlot] = Field(default=[], max_length=64)


class FitnessReport(Msg):
    """Trainer → coordinator: one evaluated epoch of a job's nets (lists in ``net_ids`` order)."""

    kind: Literal["fitness"] = "fitness"
    run_id: Id
    job_id: JobId
    worker_id: Id
    epoch: Epoch
    net_ids: list[NetId] = Field(min_length=1, max_length=100_000)
    epochs: list[Epoch]
    train_error: list[Error | None]
    test_error: list[Error | None] | None
    ended: list[tuple[NetId, Annotated[str, Field(max_length=16)]]] = []  # (net id, status)
    # where the job's data has a validation set: evaluated with the test set (None: not this epoch)
    validation_error: list[Error | None] | None = None
    # at an epoch a pruner judges: each net's test error at its best epoch so far (None: none
    # finite yet), and its validation error there where its data has a validation set (which then
    # picked that epoch: the pruner judges on it)
    best_test_error: list[Error | None] | None = None
    best_validation_error: list[Error | None] | None = None
    # the fitness routines the Trainer follows (Assign.routines), this epoch, by "routine:split"
    curves: dict[Annotated[str, Field(pattern=r"^[A-Za-z0-9_.\-]{1,64}:(validation|test)$")],
                 list[float | None]] | None = Field(default=None, max_length=32)

    @model_validator(mode="after")
    def _aligned(self) -> FitnessReport:
        n = len(self.net_ids)
        lists: dict[str, list[object]] = {"epochs": list(self.epochs), "train_error": list(self.train_error),
                                          "test_error": list(self.test_error or [None] * n),
                                          "validation_error": list(self.validation_error or [None] * n),
                                          "best_test_error": list(self.best_test_error or [None] * n),
                                          "best_validation_error": list(self.best_validation_error or [None] * n),
                                          **{f"curves[{k}]": list(v) for k, v in (self.curves or {}).items()}}
        for name, values in lists.items():
            if len(values) != n:
                raise ValueError(f"{name} has {len(values)} entries for {n} net_ids")
        if len(set(self.net_ids)) != n:
            raise ValueError("net_ids repeat a net")
        if not {e[0] for e in self.ended} <= set(self.net_ids):
            raise ValueError("ended names a net not in net_ids")
        return self


class BlobMeta(BaseModel):
    """Attachment of a blob payload: what it is and its SHA-256 (checked on receipt)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    sha256: Sha256
    size: int = Field(ge=0)
    kind: Text = ""


class Upload(Msg):
    """Trainer → coordinator (payload: a checkpoint blob): a snapshot, a release, or the final result."""

    kind: Literal["upload"] = "upload"
    run_id: Id
    job_id: JobId
    worker_id: Id
    reason: Literal["snapshot", "release", "result", "requested"]
    epoch: Epoch
    sha256: Sha256
    size: int = Field(ge=0)


class UploadReply(Msg):
    kind: Literal["upload_reply"] = "upload_reply"
    stored: bool
    reason: Text = ""
    resend: bool = False  # not stored because it arrived damaged: send the same upload again now


class JobFailed(Msg):
    """Worker → coordinator: a Trainer died (signal, exception) — the job must be restarted elsewhere."""

    kind: Literal["job_failed"] = "job_failed"
    run_id: Id
    job_id: JobId
    worker_id: Id
    reason: Text
    last_epoch: Epoch | None = None
    exit_code: int | None = Field(default=None, ge=-255, le=255)  # the Trainer's exit status: > 0 it failed by itself (counts as a
    # crash), < 0 the signal that killed it (from outside: not the job's fault); None not known


# -- CLI ------------------------------------------------------------------------------------
class Submit(Msg):
    kind: Literal["submit"] = "submit"
    descriptor: str = Field(max_length=1_000_000)
    filename: str = Field(default="descriptor.yaml", min_length=1, max_length=4096)
    base_dir: str | None = Field(default=None, max_length=4096)  # where relative data paths resolve (the submitter's folder)


class SubmitReply(Msg):
    kind: Literal["submit_reply"] = "submit_reply"
    ok: bool
    run_id: str | None = None
    errors: list[str] = []


class StatusRequest(Msg):
    kind: Literal["status_request"] = "status_request"
    run_id: Id | None = None
    nets: bool = True
    # at most this many net rows (None: all): running nets first, then the most recently updated
    limit: int | None = Field(default=None, ge=0)


class NetRow(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    net_id: str
    run_id: str
    stage: str
    state: str
    epoch: int
    best_test_error: float | None
    best_epoch: int | None
    test_error: float | None
    worker: str | None
    updated: float | None
    moves: int = 0
    # the fitness routines the Trainer follows: each one's latest value on the test set
    fitness: dict[str, float] | None = None


class RunRow(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    run_id: str
    name: str
    state: str
    nets: int
    done: int
    running: int
    queued: int
    failed: int
    best: str | None
    best_test_error: float | None
    created: float
    pruned: int = 0  # of ``done``: ended by their stage's pruner
    message: str = ""  # why a run is paused (its store cannot be written)
    # progress in weight adjustments (connections x epochs): done (an ended net counts in full) and
    # planned (every net chosen so far, to its max_epochs); by stage: [done, planned]
    work_done: int = 0
    work_planned: int = 0
    stages: dict[str, list[int]] = {}


class WorkerRow(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    worker_id: str
    host: str
    speed: float
    available: bool
    action: str
    reason: str
    slots: int
    jobs: list[str]
    seen: float
    threads: int = 0  # torch threads per Trainer now
    job_threads: dict[str, int] = {}  # each job's Trainer's torch threads, where the worker said
    devices: list[DeviceSlot] = []  # what it offers, where it named its devices
    job_devices: dict[str, str] = {}  # each job's device, where not the CPU


class ModuleRow(BaseModel):
    """One of ANGEL's modules (thesis B 2.1.5: the user sees each module's status)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: Literal["netmaker", "executor", "monitor"]
    host: str
    pid: int
    uptime: float  # seconds
    heartbeat_age: float  # seconds since the module last handled an event (a stalled module shows here)
    queues: dict[str, int] = {}  # the lengths of what it holds: runs, jobs waiting, machines, ...
    doing: str = ""  # what it is busy with, in words
    # how long messages waited in its queue before it handled them, ms, over the last LAG_WINDOW s:
    # the Monitor's fitness_p50/p95/max and report_p50/p95/max (fitness ingest, uploads)
    waited_ms: dict[str, float] = {}


# -- between modules: the Monitor and the Executor ---------------------------------------------
JobKey = Annotated[str, StringConstraints(max_length=300, pattern=r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,299}$")]


class Order(BaseModel):
    """One thing the Monitor tells the Executor about a job (``job``: ``<run>.<bundle>``).

    ``enqueue``: it waits for a machine (``work``: weight adjustments left; ``front``: ahead of the
    rest); ``unplace``: forget it (done, or not the Monitor's any more); ``started``: its Trainer
    on ``worker`` was heard; ``progress``: ``work`` left; ``refused``: ``worker`` turned it down
    (``busy``: its slots were full); ``adopt``: it runs on ``worker`` already."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    op: Literal["enqueue", "unplace", "started", "progress", "refused", "adopt"]
    job: JobKey
    worker: Id | None = None
    work: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    front: bool = False
    busy: bool = False
    data: Sha256 | None = None  # for ``enqueue``: its data set's content hash (for prefetch hints)


class ExecutorOrders(Msg):
    """The Monitor's orders, in the order it decided them. ``resync``: these are its whole job
    table (every job waiting or given): the Executor replaces what it had (sent when an Executor
    appears, when the serving one changes, and when the Monitor starts)."""

    kind: Literal["executor_orders"] = "executor_orders"
    orders: list[Order]
    resync: bool = False


class Decision(BaseModel):
    """What the Executor decided: ``place`` job on ``worker``; ``release`` job from ``worker``
    (a move, ``reason``); ``worker_gone`` (``jobs``: the job keys it had there)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    op: Literal["place", "release", "worker_gone"]
    worker: Id
    device: Device = "cpu"  # for ``place``: which of the worker's devices
    job: JobKey | None = None
    reason: Text = ""
    jobs: list[JobKey] = []
    queued: Annotated[int, Field(ge=0)] = 0  # for ``place``: jobs still queued after it (``Assign.queued``)
    prefetch: list[Sha256] = Field(default=[], max_length=8)  # for ``place``: ``Assign.prefetch``


class ExecutorDecisions(Msg):
    kind: Literal["executor_decisions"] = "executor_decisions"
    executor: Id  # the instance that decided (only the serving one is heeded)
    decisions: list[Decision]


class ModuleStatus(Msg):
    """A module's heartbeat on ``angel/module/{name}/status``, once a second."""

    kind: Literal["module_status"] = "module_status"
    instance: Id
    serving: bool  # False: a copy standing by
    row: ModuleRow


# -- between modules: the Monitor and the NetMaker ---------------------------------------------
MAX_CHOICES_PER_ASK = 4096  # choices (or results) in one ask or answer (~250 bytes each)

Choice = Annotated[str, StringConstraints(min_length=2, max_length=100_000)]  # a NetChoice as JSON


class ToldResult(BaseModel):
    """How a net ended, as its chooser learns it (``fitness``: each routine's value at the best
    epoch; None where it is not finite, as JSON has no infinity)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    choice: Choice
    status: Ending
    fitness: dict[Annotated[str, StringConstraints(max_length=100)], Finite | None] = {}
    evaluate: list[Annotated[str, StringConstraints(max_length=100)]] = Field(default=[], max_length=32)
    best_epoch: Epoch | None = None
    epochs: Epoch = 0
    weight_adjustments: Annotated[int, Field(ge=0)] = 0
    reason: Text = ""


class RunText(BaseModel):
    """A run's descriptor as it was submitted (the NetMaker reads it as the Monitor did)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    descriptor: str = Field(max_length=1_000_000)
    filename: str = Field(default="descriptor.yaml", min_length=1, max_length=4096)
    base_dir: str | None = Field(default=None, max_length=4096)


class Ask(BaseModel):
    """One thing the Monitor tells or asks the NetMaker about a run.

    ``resume``: the run as the record has it (``run``; ``choices`` in the order chosen and
    ``results`` told so far: the first of them, the rest in ``chosen`` and ``ended`` asks after it);
    ``chosen``: more of the record's choices; ``want``: room for ``room`` more live nets (``chosen``:
    nets the Monitor holds, ``told``: results it has told; ``seq`` comes back on the answer);
    ``ended``: ``results``; ``reopened``: these ``choices`` train again (``angel restart``);
    ``close``: the run is no longer the Monitor's."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    op: Literal["resume", "chosen", "want", "ended", "reopened", "close"]
    run_id: Id
    seq: Annotated[int, Field(ge=0)] = 0
    run: RunText | None = None
    choices: list[Choice] = Field(default=[], max_length=MAX_CHOICES_PER_ASK)
    results: list[ToldResult] = Field(default=[], max_length=MAX_CHOICES_PER_ASK)
    room: Annotated[int, Field(ge=0, le=MAX_CHOICES_PER_ASK)] = 0
    chosen: Annotated[int, Field(ge=0)] = 0
    told: Annotated[int, Field(ge=0)] = 0


class PrepareAsk(BaseModel):
    """Make the data set of job ``<run>.<bundle>``, whose first net is ``choice``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    run_id: Id
    bundle_id: Id
    choice: Choice


class NetMakerAsks(Msg):
    """The Monitor's asks, in order, and the data sets it waits for. ``resync``: the runs resumed
    here are every run it has: the NetMaker forgets any other (sent when a NetMaker starts to serve,
    and when the Monitor starts)."""

    kind: Literal["netmaker_asks"] = "netmaker_asks"
    asks: list[Ask]
    prepare: list[PrepareAsk] = Field(default=[], max_length=MAX_CHOICES_PER_ASK)
    resync: bool = False


class MadeBundle(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    bundle_id: Id
    nets: list[NetId] = Field(min_length=1)


class Made(BaseModel):
    """What the NetMaker says about a run: ``made`` (``choices`` in the order made, grouped into
    ``bundles`` of their net ids; ``seq``: the ``want`` it answers, also when it made none);
    ``done`` (nothing more to train); ``resync`` (send me the run again); ``failed`` (it cannot
    read the run's descriptor: ``reason``; the run is tried again at the Monitor's next start);
    ``broken`` (it cannot make the run's nets, the same way each time it is told the run again:
    ``reason``; the run ends failed)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    op: Literal["made", "done", "resync", "failed", "broken"]
    run_id: Id
    seq: Annotated[int, Field(ge=0)] = 0
    chooser: Text = ""
    choices: list[Choice] = Field(default=[], max_length=MAX_CHOICES_PER_ASK)
    bundles: list[MadeBundle] = Field(default=[], max_length=MAX_CHOICES_PER_ASK)
    reason: Text = ""


class Prepared(BaseModel):
    """A job's data set is made (``data``: its content hash, served on ``angel/coord/data/{hash}``;
    ``inputs`` and ``outputs``: its widths), or it cannot be (``reason``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    run_id: Id
    bundle_id: Id
    data: Sha256 | None = None
    inputs: Annotated[int, Field(ge=0)] = 0
    outputs: Annotated[int, Field(ge=0)] = 0
    reason: Text = ""
    # the test SSE of the constant predictor (the training targets' mean): what a net that learned
    # nothing scores, the report's chance level
    constant_sse: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None


class NetMakerMade(Msg):
    kind: Literal["netmaker_made"] = "netmaker_made"
    netmaker: Id  # the instance that made them (only the serving one is heeded)
    made: list[Made]
    prepared: list[Prepared] = Field(default=[], max_length=MAX_CHOICES_PER_ASK)


class FinalsRequest(Msg):
    """The NetMaker asks the Monitor (``angel/coord/final/{run}``) for the final states of nets of
    a run: FeNNs a Task Net's data is harvested from, nets whose fitness routines it computes. The
    reply is a checkpoint blob holding them (attachment: :class:`BlobMeta`)."""

    kind: Literal["finals_request"] = "finals_request"
    net_ids: list[NetId] = Field(min_length=1, max_length=MAX_CHOICES_PER_ASK)


def packed(items: list[Ask] | list[Made]) -> list[list[Any]]:
    """Asks or answers in groups of at most :data:`MAX_CHOICES_PER_ASK` choices and results
    together (each group fits a message), in order."""
    groups: list[list[Any]] = [[]]
    weight = 0
    for item in items:
        w = 1 + len(item.choices) + len(getattr(item, "results", ()))
        if groups[-1] and weight + w > MAX_CHOICES_PER_ASK:
            groups.append([])
            weight = 0
        groups[-1].append(item)
        weight += w
    return [g for g in groups if g]


class StatusReply(Msg):
    kind: Literal["status_reply"] = "status_reply"
    coordinator: dict[str, float | int | str]
    runs: list[RunRow]
    workers: list[WorkerRow]
    nets: list[NetRow]
    nets_total: int = 0  # net rows there were before ``limit`` cut them
    modules: list[ModuleRow] = []  # netmaker, executor, monitor


class Kill(Msg):
    kind: Literal["kill"] = "kill"
    net_id: NetId
    run_id: Id | None = None


class Restart(Msg):
    kind: Literal["restart"] = "restart"
    net_id: NetId
    run_id: Id | None = None


class Runs(Msg):
    kind: Literal["runs"] = "runs"


class Shutdown(Msg):
    kind: Literal["shutdown"] = "shutdown"


class SimpleReply(Msg):
    kind: Literal["simple_reply"] = "simple_reply"
    ok: bool
    message: str = ""


CoordRequest = Annotated[Submit | StatusRequest | Kill | Restart | Runs | Shutdown, Field(discriminator="kind")]
WorkerRequest = Annotated[Assign | Control | WorkerStatusRequest, Field(discriminator="kind")]
ReportRequest = Annotated[Upload | JobFailed, Field(discriminator="kind")]

_ADAPTERS: dict[object, TypeAdapter[object]] = {}


def parse(kind: object, payload: bytes) -> object:
    """Validate a received JSON message as ``kind`` (a model or an annotated union).

    Raises ``ValueError`` (pydantic's ValidationError is one) for garbage, unknown fields or a
    message over :data:`MAX_MESSAGE_BYTES`; callers drop and log it.
    """
    if len(payload) > MAX_MESSAGE_BYTES:
        raise ValueError(f"message of {len(payload)} bytes exceeds the {MAX_MESSAGE_BYTES}-byte limit")
    adapter = _ADAPTERS.get(kind)
    if adapter is None:
        adapter = _ADAPTERS[kind] = TypeAdapter(kind)  # type: ignore[arg-type]
    return adapter.validate_json(payload)
