"""Every message on ANGEL's bus: a pydantic model, with its key expression beside it. No logic.

Key space (``{wid}`` a worker id, ``{job}`` a job id, ``{hash}`` a content hash)::

    angel/alive/coordinator             liveliness  the coordinator is up
    angel/alive/worker/{wid}            liveliness  a worker daemon is up
    angel/alive/trainer/{wid}/{job}     liveliness  a Trainer child is running a job
    angel/coord/rpc                     query       CLI → coordinator: Submit, Status, Kill, Restart, Runs, Shutdown
    angel/coord/report/{wid}            query       Trainer/worker → coordinator, acknowledged: Upload, JobFailed
    angel/coord/data/{hash}             query       a data set by content hash (NPZ bytes)
    angel/coord/ckpt/{hash}             query       a checkpoint by content hash (safetensors bytes)
    angel/worker/{wid}/rpc              query       coordinator → worker: Assign, Control, WorkerStatusRequest
    angel/worker/{wid}/status           put         worker → all: WorkerStatus, every few seconds
    angel/fitness/{wid}/{job}           put         Trainer → coordinator: Fitness, live (at most ~10/s a job)

Everything a worker publishes lies under keys that name it (``{wid}``), so a router's access
control can let each worker write only its own keys.

Messages are JSON (``model_dump_json``); binary blobs (data sets, checkpoints) travel as the raw
payload with a JSON :class:`BlobMeta` attachment carrying their SHA-256, so a blob lost or
truncated in transit is detected. Every model forbids unknown fields and carries a ``kind``
discriminator; events carry an ``event_id`` so the event log can trace them. Error replies are
text, never pickles.
"""

from __future__ import annotations

import hashlib
import time
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from angel._ids import random_id

__all__ = [
    "K_ALIVE_COORDINATOR", "K_ALIVE_WORKER", "K_ALIVE_TRAINER", "K_COORD_RPC", "K_COORD_REPORT",
    "K_COORD_DATA", "K_COORD_CKPT", "K_WORKER_RPC", "K_WORKER_STATUS", "K_JOB_FITNESS",
    "alive_worker", "alive_trainer", "worker_rpc", "worker_status", "job_fitness", "coord_report", "coord_data",
    "coord_ckpt",
    "MAX_MESSAGE_BYTES", "Msg", "NetJobSpec", "DataRef", "Assign", "AssignReply", "Control", "ControlReply",
    "WorkerStatusRequest", "JobInfo", "WorkerStatus", "Fitness", "BlobMeta", "Upload", "UploadReply", "JobFailed",
    "Submit", "SubmitReply", "StatusRequest", "NetRow", "RunRow", "WorkerRow", "StatusReply", "Kill", "Restart",
    "SimpleReply", "Runs", "Shutdown", "CoordRequest", "WorkerRequest", "ReportRequest", "parse", "new_id",
    "sha256", "now",
]

K_ALIVE_COORDINATOR = "angel/alive/coordinator"
K_ALIVE_WORKER = "angel/alive/worker/*"
K_ALIVE_TRAINER = "angel/alive/trainer/**"
K_COORD_RPC = "angel/coord/rpc"
K_COORD_REPORT = "angel/coord/report/*"
K_COORD_DATA = "angel/coord/data/*"
K_COORD_CKPT = "angel/coord/ckpt/*"
K_WORKER_RPC = "angel/worker/*/rpc"
K_WORKER_STATUS = "angel/worker/*/status"
K_JOB_FITNESS = "angel/fitness/*/*"

MAX_MESSAGE_BYTES = 4 << 20  # JSON control messages above this are refused (blobs travel as payloads)


def alive_worker(wid: str) -> str:
    return f"angel/alive/worker/{wid}"


def alive_trainer(wid: str, job: str) -> str:
    return f"angel/alive/trainer/{wid}/{job}"


def worker_rpc(wid: str) -> str:
    return f"angel/worker/{wid}/rpc"


def worker_status(wid: str) -> str:
    return f"angel/worker/{wid}/status"


def job_fitness(wid: str, job: str) -> str:
    return f"angel/fitness/{wid}/{job}"


def coord_report(wid: str) -> str:
    return f"angel/coord/report/{wid}"


def coord_data(h: str) -> str:
    return f"angel/coord/data/{h}"


def coord_ckpt(h: str) -> str:
    return f"angel/coord/ckpt/{h}"


def new_id() -> str:
    return random_id()


def now() -> float:
    return time.time()


def sha256(blob: bytes) -> str:
    return hashlib.sha256(blob).hexdigest()


class Msg(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    event_id: str = Field(default_factory=new_id)
    sent: float = Field(default_factory=now)


# -- jobs ----------------------------------------------------------------------------------
class NetJobSpec(BaseModel):
    """One net of a job, as mammoth_core.train.NetJob (spec, seed, config) in JSON."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    net_id: str = Field(min_length=1, max_length=300)
    layers: list[Annotated[int, Field(ge=1, le=1_000_000)]] = Field(min_length=2, max_length=64)
    activations: list[Literal["sigmoid", "tanh", "relu", "linear"]]
    seed: int
    config: dict[str, bool | int | float | str | None]


class DataRef(BaseModel):
    """A data set by content hash (fetched from ``angel/coord/data/{hash}``, cached by the worker)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    hash: str = Field(pattern=r"^[0-9a-f]{64}$")
    name: str = ""
    n_inputs: int
    n_outputs: int


class Assign(Msg):
    """Coordinator → worker: train this bundle (resume from a checkpoint when ``resume`` is set)."""

    kind: Literal["assign"] = "assign"
    run_id: str
    job_id: str
    nets: list[NetJobSpec] = Field(min_length=1, max_length=100_000)
    data: DataRef
    resume: str | None = None  # content hash of a checkpoint holding these nets' states
    precision: Literal["fp32", "bf16", "fp64"] = "fp32"
    engine: Literal["auto", "primal", "dual"] = "auto"
    checkpoint_every: int = 0  # epochs between uploaded snapshots (0: the nets' own config)
    queued: int = Field(default=0, ge=0)  # jobs still waiting for a machine when this one was sent:
    # more work may follow, so the worker starts its next Trainer now rather than when a slot frees


class AssignReply(Msg):
    kind: Literal["assign_reply"] = "assign_reply"
    accepted: bool
    reason: str = ""
    busy: bool = False  # refused only because every slot is taken: offer again soon, not later


class Control(Msg):
    """About a running job (coordinator → worker → Trainer): stop some nets, upload a checkpoint,
    checkpoint and release, suspend/resume between epochs (the owner is back), or kill."""

    kind: Literal["control"] = "control"
    job_id: str
    action: Literal["stop_nets", "release", "checkpoint", "suspend", "resume", "kill"]
    net_ids: list[str] = []
    reason: str = ""


class ControlReply(Msg):
    kind: Literal["control_reply"] = "control_reply"
    ok: bool
    reason: str = ""


class WorkerStatusRequest(Msg):
    kind: Literal["worker_status_request"] = "worker_status_request"


class JobInfo(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    job_id: str
    run_id: str
    pid: int | None
    epoch: int
    nets: int
    suspended: bool = False
    started: float


class WorkerStatus(Msg):
    """Worker → all, every few seconds and on change."""

    kind: Literal["worker_status"] = "worker_status"
    worker_id: str
    host: str
    pid: int
    slots: int
    speed: float  # weight adjustments per second on the reference net (fused engine)
    available: bool  # may start new work
    action: Literal["run", "suspend", "release"] = "run"
    reason: str = ""
    jobs: list[JobInfo] = []
    cached_data: list[str] = []


class Fitness(Msg):
    """Trainer → coordinator: one evaluated epoch of a job's nets (lists in ``net_ids`` order)."""

    kind: Literal["fitness"] = "fitness"
    run_id: str
    job_id: str
    worker_id: str
    epoch: int
    net_ids: list[str]
    epochs: list[int]
    train_error: list[float | None]
    test_error: list[float | None] | None
    ended: list[tuple[str, str]] = []  # (net id, status)


class BlobMeta(BaseModel):
    """Attachment of a blob payload: what it is and its SHA-256 (checked on receipt)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    size: int
    kind: str = ""


class Upload(Msg):
    """Trainer → coordinator (payload: a checkpoint blob): a snapshot, a release, or the final result."""

    kind: Literal["upload"] = "upload"
    run_id: str
    job_id: str
    worker_id: str
    reason: Literal["snapshot", "release", "result", "requested"]
    epoch: int
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    size: int


class UploadReply(Msg):
    kind: Literal["upload_reply"] = "upload_reply"
    stored: bool
    reason: str = ""
    resend: bool = False  # not stored because it arrived damaged: send the same upload again now


class JobFailed(Msg):
    """Worker → coordinator: a Trainer died (signal, exception) — the job must be restarted elsewhere."""

    kind: Literal["job_failed"] = "job_failed"
    run_id: str
    job_id: str
    worker_id: str
    reason: str
    last_epoch: int | None = None
    exit_code: int | None = None  # the Trainer's exit status: > 0 it failed by itself (counts as a
    # crash), < 0 the signal that killed it (from outside: not the job's fault); None not known


# -- CLI ------------------------------------------------------------------------------------
class Submit(Msg):
    kind: Literal["submit"] = "submit"
    descriptor: str = Field(max_length=1_000_000)
    filename: str = "descriptor.yaml"
    base_dir: str | None = None  # where relative data paths resolve (the submitter's folder)


class SubmitReply(Msg):
    kind: Literal["submit_reply"] = "submit_reply"
    ok: bool
    run_id: str | None = None
    errors: list[str] = []


class StatusRequest(Msg):
    kind: Literal["status_request"] = "status_request"
    run_id: str | None = None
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
    message: str = ""  # why a run is paused (its store cannot be written)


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


class StatusReply(Msg):
    kind: Literal["status_reply"] = "status_reply"
    coordinator: dict[str, float | int | str]
    runs: list[RunRow]
    workers: list[WorkerRow]
    nets: list[NetRow]
    nets_total: int = 0  # net rows there were before ``limit`` cut them


class Kill(Msg):
    kind: Literal["kill"] = "kill"
    net_id: str
    run_id: str | None = None


class Restart(Msg):
    kind: Literal["restart"] = "restart"
    net_id: str
    run_id: str | None = None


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
