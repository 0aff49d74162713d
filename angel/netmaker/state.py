"""The NetMaker as a pure state machine: per run, a Chooser, a Maker and the history they decide from.

:class:`NetMakerState` takes events and returns commands, like
:class:`~angel.executor.ExecutorState` and :class:`~angel.monitor.MonitorState`; it reads no
clock, sends nothing and writes nothing. The Monitor holds the concurrency cap: it asks for
``room`` more nets (:class:`WantNets`) and reports every net that ended (:class:`NetsEnded`); the
NetMaker answers with the nets it made, already grouped into bundles (:class:`NetsMade`), and says
when a run has nothing more to train (:class:`RunDone`). Choosing is deterministic given the
run's seed and the results so far, so a NetMaker rebuilt from the Monitor's record
(:class:`ResumeRun`: the recorded choices, in their recorded batches) re-makes exactly the nets
and bundles the record names.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

from angel.descriptor import LoadedDescriptor
from angel.netmaker._base import History, NetChoice, NetResult, Winner
from angel.netmaker._staged import StagedChooser
from angel.netmaker.maker import Bundle, MadeNet, Maker

__all__ = [
    "OpenRun", "ResumeRun", "WantNets", "NetsEnded", "NetsReopened", "CloseRun", "NetMakerEvent",
    "NetsMade", "RunRemade", "RunDone", "NetMakerCommand", "NetMakerState", "choice_to_json", "choice_from_json",
]


# -- events ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class OpenRun:
    """A new submission."""

    run_id: str
    loaded: LoadedDescriptor


@dataclass(frozen=True)
class ResumeRun:
    """A run reopened from its record: ``choices`` in the order they were chosen, ``batches`` the
    net ids of each ``nets_chosen`` event (bundles are re-made batch by batch, exactly as first made)."""

    run_id: str
    loaded: LoadedDescriptor
    choices: tuple[NetChoice, ...]
    batches: tuple[tuple[str, ...], ...]


@dataclass(frozen=True)
class WantNets:
    """The Monitor has room for ``room`` more live nets (zero or less: none, but say if the run is done)."""

    run_id: str
    room: int


@dataclass(frozen=True)
class NetsEnded:
    """Results for the chooser (finished, stopped, diverged, killed, failed)."""

    run_id: str
    results: tuple[NetResult, ...]


@dataclass(frozen=True)
class NetsReopened:
    """``angel restart``: these nets have no result any more and will train again."""

    run_id: str
    choices: tuple[NetChoice, ...]


@dataclass(frozen=True)
class CloseRun:
    run_id: str


NetMakerEvent = OpenRun | ResumeRun | WantNets | NetsEnded | NetsReopened | CloseRun


# -- commands -------------------------------------------------------------------------------
@dataclass(frozen=True)
class NetsMade:
    """New nets, chosen by ``chooser`` (the descriptor's kind), grouped into bundles."""

    run_id: str
    chooser: str
    made: tuple[MadeNet, ...]
    bundles: tuple[Bundle, ...]


@dataclass(frozen=True)
class RunRemade:
    """A resumed run's nets re-made from its record; ``original``: each net's bundle as first made."""

    run_id: str
    made: tuple[MadeNet, ...]
    original: dict[str, Bundle] = field(hash=False)


@dataclass(frozen=True)
class RunDone:
    """Every chosen net has a result and the chooser proposes no more."""

    run_id: str


NetMakerCommand = NetsMade | RunRemade | RunDone


@dataclass
class _Run:
    loaded: LoadedDescriptor
    chooser: StagedChooser
    maker: Maker
    history: History = field(default_factory=History)


class NetMakerState:
    """Choosers, makers and histories of every open run. See the module's contract."""

    def __init__(self) -> None:
        self.runs: dict[str, _Run] = {}

    def handle(self, *events: NetMakerEvent) -> list[NetMakerCommand]:
        out: list[NetMakerCommand] = []
        for ev in events:
            if isinstance(ev, OpenRun):
                self.runs[ev.run_id] = _Run(ev.loaded, StagedChooser(ev.loaded), Maker(ev.loaded))
            elif isinstance(ev, ResumeRun):
                out.append(self._resume(ev))
            elif isinstance(ev, WantNets):
                out += self._advance(ev.run_id, ev.room)
            elif isinstance(ev, NetsEnded):
                run = self.runs.get(ev.run_id)
                if run is not None:
                    run.history = run.history.with_results(ev.results)
            elif isinstance(ev, NetsReopened):
                run = self.runs.get(ev.run_id)
                if run is not None:
                    run.history = run.history.without_results(ev.choices)
            elif isinstance(ev, CloseRun):
                self.runs.pop(ev.run_id, None)
        return out

    def history(self, run_id: str) -> History:
        return self.runs[run_id].history

    def _resume(self, ev: ResumeRun) -> RunRemade:
        run = self.runs[ev.run_id] = _Run(ev.loaded, StagedChooser(ev.loaded), Maker(ev.loaded))
        run.history = History(ev.choices)
        made = run.maker.make_all(ev.choices)
        by_id = {m.net_id: m for m in made}
        original: dict[str, Bundle] = {}
        for ids in ev.batches:
            for b in run.maker.bundles([by_id[i] for i in ids if i in by_id]):
                for m in b.nets:
                    original[m.net_id] = b
        return RunRemade(ev.run_id, tuple(made), original)

    def _advance(self, run_id: str, room: int) -> list[NetMakerCommand]:
        run = self.runs.get(run_id)
        if run is None:
            return []
        out: list[NetMakerCommand] = []
        if room > 0:
            choices = run.chooser.propose(run.history, room)
            if choices:
                run.history = run.history.with_chosen(choices)
                made = run.maker.make_all(choices)
                out.append(NetsMade(run_id, run.loaded.descriptor.chooser.kind, tuple(made),
                                    tuple(run.maker.bundles(made))))
        if not run.history.has_pending() and run.chooser.done(run.history):
            out.append(RunDone(run_id))
        return out



# -- a choice survives restarts: serialised into its net's record ---------------------------------
def choice_to_json(c: NetChoice) -> str:
    return json.dumps({
        "stage": c.stage, "layers": list(c.layers), "lr": c.learning_rate, "m": c.momentum,
        "winners": [[w.source, w.rank, w.net_id, list(w.layers)] for w in c.winners],
        "repeat": c.repeat, "max_epochs": c.max_epochs,
    })


def choice_from_json(text: str) -> NetChoice:
    d = json.loads(text)
    return NetChoice(d["stage"], tuple(d["layers"]), float(d["lr"]), float(d["m"]),
                     tuple(Winner(s, int(r), n, tuple(ls)) for s, r, n, ls in d["winners"]),
                     int(d["repeat"]), int(d["max_epochs"]))
