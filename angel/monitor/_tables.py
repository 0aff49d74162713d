"""The Monitor's tables: every net and job of a run, and who each attempt of a job was given to."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Literal

from angel.descriptor import LoadedDescriptor
from angel.netmaker.maker import MadeNet
from angel.outcomes import NetCondition
from angel.pruning import Judge, make_pruner

__all__ = ["NetEntry", "Voice", "Attempt", "JobEntry", "RunBook", "Paused", "NetCondition", "LIVE",
           "FITNESS_ROWS_PER_EVENT", "ATTEMPTS_PER_SEGMENT", "job_key", "attempt_of"]

FITNESS_ROWS_PER_EVENT = 4096  # a finished bundle's curves: (net, epoch) rows per fitness event
ATTEMPTS_PER_SEGMENT = 1000  # a job's attempt numbers in the n-th coordinator start begin at 1000 (n - 1)
LIVE = ("queued", "running")


def job_key(run_id: str, bundle_id: str) -> str:
    """A job's key, unique across runs (two runs of one descriptor make the same bundle ids)."""
    return f"{run_id}.{bundle_id}"


def attempt_of(job_id: str) -> int:
    """The attempt number of a job id ``<run>.<bundle>~<attempt>`` (-1 when it has none)."""
    tail = job_id.rpartition("~")[2]
    return int(tail) if tail.isdigit() else -1


# ----------------------------------------------------------------------------------------------
# the tables
# ----------------------------------------------------------------------------------------------
class LiveTally:
    """How many of one run's nets are queued or running (and in each state), which has the best
    test error, and each stage's weight adjustments done and planned (:meth:`NetEntry.work`), kept
    as the nets' states, epochs and errors change (the Monitor asks after every result, and `angel
    status` every second: counting the nets each time would cost a pass over them, 73 ms at 50,000)."""

    __slots__ = ("live", "work", "states", "made", "best", "best_stale")

    def __init__(self) -> None:
        self.live = 0
        self.work: dict[str, list[int]] = {}  # stage -> [done, planned]
        self.states: dict[str, int] = {}  # net state -> how many nets are in it
        self.made = 0  # nets counted so far: each one's place, for ties in the best error
        self.best: tuple[float, int, str] | None = None  # (best test error, place, net id)
        self.best_stale = False  # the best net's error rose or was cleared: find it again


@dataclass
class NetEntry:
    made: MadeNet
    state: NetCondition = "queued"
    job: str | None = None  # bundle id
    epoch: int = 0
    test_error: float | None = None
    best_test_error: float | None = None  # at best_epoch
    best_epoch: int | None = None  # picked by its validation error where its data has a set, else by test
    best_validation_error: float | None = None  # at best_epoch, where its data has a validation set
    fitness: dict[str, float] | None = None  # the latest test-set value of each routine its Trainer follows
    worker: str | None = None
    updated: float | None = None
    resume_file: str | None = None  # checkpoint file (run-relative) to continue from
    resume_epoch: int = 0
    moves: int = 0
    best_file: str | None = None  # the checkpoint holding its final state (its best weights), once it ended
    pruning: str | None = None  # its stage's pruner ended it (why), until its Trainer hands back its state
    tally: LiveTally | None = field(default=None, repr=False, compare=False)
    # its weight adjustments per epoch (connections) and its epoch cap, for progress in weight adjustments
    conns: int = field(default=0, init=False, repr=False, compare=False)
    cap: int = field(default=0, init=False, repr=False, compare=False)
    _stage_work: list[int] | None = field(default=None, init=False, repr=False, compare=False)  # the tally's
    _place: int = field(default=0, init=False, repr=False, compare=False)  # its order in the tally

    def __post_init__(self) -> None:
        object.__setattr__(self, "conns", self.made.spec.connections)
        object.__setattr__(self, "cap", self.made.job.config.max_epochs)
        if self.tally is not None:
            self.tally.live += self.state in LIVE
            done, planned = self.work()
            w = self.tally.work.setdefault(self.made.stage, [0, 0])
            w[0] += done
            w[1] += planned
            object.__setattr__(self, "_stage_work", w)
            t = self.tally
            t.states[self.state] = t.states.get(self.state, 0) + 1
            object.__setattr__(self, "_place", t.made)
            t.made += 1
            self._better(self.best_test_error)

    def work(self) -> tuple[int, int]:
        """(weight adjustments done, planned): an ended net counts in full (nothing more of it is
        trained), a live one its epochs so far, of its connections x max epochs."""
        planned = self.conns * self.cap
        return (min(self.conns * self.epoch, planned) if self.state in LIVE else planned), planned

    def __setattr__(self, name: str, value: Any) -> None:
        # the tallies follow every change of a live count or of the work done (hot: every epoch)
        d = self.__dict__
        w = d.get("_stage_work")
        if w is not None:
            if name == "epoch":
                if d["state"] in LIVE:
                    cap = d["cap"]
                    w[0] += d["conns"] * (min(value, cap) - min(d["epoch"], cap))
            elif name == "best_test_error":
                self._better(value)
            elif name == "state":
                states = d["tally"].states
                states[d["state"]] -= 1
                states[value] = states.get(value, 0) + 1
                was, now = d["state"] in LIVE, value in LIVE
                if was != now:
                    d["tally"].live += now - was
                    left = d["conns"] * (d["cap"] - min(d["epoch"], d["cap"]))  # counted in full once ended
                    w[0] += left if was else -left
        object.__setattr__(self, name, value)

    def _better(self, error: float | None) -> None:
        """Its best test error is now ``error``: the run's best follows."""
        t = self.tally
        if t is None:
            return
        me = (error, self._place, self.made.net_id) if error is not None else None
        if me is not None and (t.best is None or me[:2] < t.best[:2]):
            t.best = me
        elif t.best is not None and t.best[2] == self.made.net_id and me != t.best:
            t.best_stale = True  # the best one got worse (a restart clears it): look again when asked


class Voice(Enum):
    """Who a message about a job comes from, as the Monitor's own record has it."""

    CURRENT = "current"  # the worker the job's current attempt was given to, about that attempt
    STALE = "stale"  # the worker an earlier attempt was given to, about that attempt
    STRANGER = "stranger"  # anyone else, or an attempt never given to that worker: refused


@dataclass(frozen=True)
class Attempt:
    """One start of a job: the worker it was given to and the nets it was given (``adopted``: found
    running by a restarted coordinator, which knows only which nets its bundle may hold)."""

    worker: str
    nets: frozenset[str]
    adopted: bool = False


@dataclass
class JobEntry:
    run_id: str
    bundle_id: str
    data_hash: str | None  # None while its data is being prepared (then it is in no queue yet)
    n_inputs: int
    n_outputs: int
    nets: list[str]  # net ids still to train in this job
    constant_sse: float | None = None  # its data's chance level (the constant predictor's test SSE)
    attempt: int = 0
    # waiting: no attempt is out (its data is being made, or it waits in the Executor's queue);
    # given: the current attempt was given to ``worker``; done. Where it runs, and whether a start
    # is confirmed, is the Executor's to know (its Placement), not this table's.
    state: Literal["waiting", "given", "done"] = "waiting"
    worker: str | None = None
    resume_file: str | None = None
    accepted: bool = False  # the worker said it took the current attempt (its NetStarted is logged)
    heard: bool = False  # the current attempt's Trainer was heard from (the Executor was told it started)
    restarts: int = 0
    moved_from: str | None = None
    move_reason: str = ""
    crashed: set[str] = field(default_factory=set)  # attempts whose Trainer exited with an error code
    floor: int = 0  # this start's first attempt number: never reuse one an earlier start handed out
    attempts: dict[str, Attempt] = field(default_factory=dict)  # job id -> whom it was given, with what

    def voice(self, job_id: str, sender: str) -> Voice:
        """Whether ``sender`` may speak about attempt ``job_id``: only the worker it was given to;
        about the current attempt (it changes the job) or an earlier one (it is ignored)."""
        given = self.attempts.get(job_id)
        if given is None or given.worker != sender:
            return Voice.STRANGER
        return Voice.CURRENT if job_id == self.job_id else Voice.STALE

    def give(self, worker: str) -> None:
        """The current attempt goes to ``worker`` with the nets the job has now."""
        self.state, self.worker, self.accepted, self.heard = "given", worker, False, False
        self.attempts[self.job_id] = Attempt(worker, frozenset(self.nets))

    @property
    def preparing(self) -> bool:
        return self.data_hash is None

    @property
    def crashes(self) -> int:
        return len(self.crashed)

    def next_attempt(self) -> None:
        self.attempt = max(self.attempt + 1, self.floor)

    @property
    def key(self) -> str:
        return job_key(self.run_id, self.bundle_id)

    @property
    def job_id(self) -> str:
        return f"{self.key}~{self.attempt}"


@dataclass
class RunBook:
    """One run's nets and jobs, as the Monitor keeps them."""

    run_id: str
    loaded: LoadedDescriptor
    created: float
    segment: int  # the store's log segment of this opening: attempt numbers start above earlier ones
    nets: dict[str, NetEntry] = field(default_factory=dict)
    jobs: dict[str, JobEntry] = field(default_factory=dict)
    finished: bool = False
    failed: str | None = None  # why the run failed (it is finished then too)
    blobs: dict[str, list[str]] = field(default_factory=dict)  # checkpoint sha256 -> files holding it
    sha: dict[str, str] = field(default_factory=dict)  # checkpoint file -> its sha256
    made_jobs: int = 0  # jobs made in this opening (their ids are unique per segment)
    judges: dict[str, Judge | None] = field(default_factory=dict)  # stage -> its pruner (None: none)

    def judge(self, stage: str) -> Judge | None:
        """The pruner of a stage (made on first use), None where the stage has none."""
        if stage not in self.judges:
            desc = self.loaded.descriptor
            pruner = make_pruner(desc.stages[stage].pruner_config(desc.seed))
            self.judges[stage] = Judge(pruner) if pruner is not None else None
        return self.judges[stage]

    def shadow(self, stage: str) -> bool:
        """Whether the stage's pruner only judges (``pruner.shadow``): its verdicts end no net."""
        return self.loaded.descriptor.stages[stage].pruner.shadow

    def judge_unit(self, made: MadeNet) -> str:
        """What a net is judged as: itself, or (winners by consistent) its point, with its repeats."""
        if self.loaded.descriptor.stages[made.stage].winners.by == "consistent":
            return repr(made.choice.point)
        return made.net_id
    @property
    def floor(self) -> int:
        return ATTEMPTS_PER_SEGMENT * (self.segment - 1)

    def remember(self, sha: str, file: str) -> None:
        """A checkpoint file of this run and its content hash (served to Trainers by that hash)."""
        self.sha[file] = sha
        files = self.blobs.setdefault(sha, [])
        if file not in files:
            files.append(file)

    _tally: LiveTally = field(default_factory=LiveTally, init=False, repr=False)

    def add(self, made: MadeNet) -> NetEntry:
        """A new net of this run (queued), counted among the live ones (and by its stage's pruner)."""
        entry = self.nets[made.net_id] = NetEntry(made, tally=self._tally)
        judge = self.judge(made.stage)
        if judge is not None:
            judge.add(made.net_id, self.judge_unit(made))
        return entry

    def live(self) -> int:
        """Nets queued or running."""
        return self._tally.live

    def work(self) -> dict[str, list[int]]:
        """Each stage's weight adjustments [done, planned] (a copy)."""
        return {s: list(w) for s, w in self._tally.work.items()}

    def counts(self) -> dict[str, int]:
        """How many nets are in each state (a copy)."""
        return {s: k for s, k in self._tally.states.items() if k}

    def best(self) -> tuple[float, str] | None:
        """The lowest best test error of any net, and that net (the first made, on a tie)."""
        t = self._tally
        if t.best_stale:
            t.best, t.best_stale = None, False
            for n in self.nets.values():
                if n.best_test_error is not None and (t.best is None or n.best_test_error < t.best[0]):
                    t.best = (n.best_test_error, n._place, n.made.net_id)
        return (t.best[0], t.best[2]) if t.best is not None else None


@dataclass
class Paused:
    book: RunBook  # as it was when paused (for status)
    why: str
    retry_at: float


