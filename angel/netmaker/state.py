"""The NetMaker as a pure state machine: per run, a Chooser, a Maker and the history they decide from.

:class:`NetMakerState` takes events and returns commands, like
:class:`~angel.executor.ExecutorState` and :class:`~angel.monitor.MonitorState`; it reads no
clock, sends nothing and writes nothing. The Monitor holds the concurrency cap: it asks for
``room`` more nets (:class:`WantNets`) and reports every net that ended (:class:`NetsEnded`); the
NetMaker answers with the nets it made, already grouped into bundles (:class:`NetsMade`), and says
when a run has nothing more to train (:class:`RunDone`). Choosing is deterministic given the
run's seed and the results so far, so a NetMaker rebuilt from the Monitor's record
(:class:`ResumeRun`: the recorded choices and results) goes on as the one before would have.

Between processes a message can be lost (a router restarted). Each :class:`WantNets` says how
many nets the Monitor holds for the run and how many results it has told: nets made since the
Monitor last held them all are sent again (it keeps a net once), and a NetMaker that has heard
fewer results than were told asks for the run again (:class:`ResyncAsked`) rather than wait for
them forever. It says a run is done only when the Monitor holds every net it made.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

from angel.descriptor import LoadedDescriptor
from angel.netmaker._base import ChoiceResult, History, NetChoice, Winner
from angel.netmaker._staged import StagedChooser
from angel.netmaker.maker import BundlePlan, MadeNet, Maker

__all__ = [
    "OpenRun", "ResumeRun", "WantNets", "NetsEnded", "ResultsAwaited", "NetsReopened", "CloseRun", "NetMakerEvent",
    "NetsMade", "RunDone", "ResyncAsked", "NetMakerCommand", "NetMakerState", "choice_to_json", "choice_from_json",
]


# -- events ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class OpenRun:
    """A new submission."""

    run_id: str
    loaded: LoadedDescriptor


@dataclass(frozen=True)
class ResumeRun:
    """A run as the Monitor's record has it: ``choices`` in the order they were chosen, and the
    results it has told so far (it replaces whatever this NetMaker held for the run)."""

    run_id: str
    loaded: LoadedDescriptor
    choices: tuple[NetChoice, ...]
    results: tuple[ChoiceResult, ...] = ()


@dataclass(frozen=True)
class WantNets:
    """The Monitor has room for ``room`` more live nets (zero or less: none, but say if the run is
    done). ``chosen``: how many nets of the run it holds; ``results``: how many results it has
    told (None: not counted, as within one process)."""

    run_id: str
    room: int
    chosen: int | None = None
    results: int | None = None


@dataclass(frozen=True)
class NetsEnded:
    """Results for the chooser (finished, stopped, diverged, killed, failed)."""

    run_id: str
    results: tuple[ChoiceResult, ...]


@dataclass(frozen=True)
class ResultsAwaited:
    """Results told whose fitness routines besides sse are being computed here: they count as
    told now (as the Monitor counts them), and stay pending for the chooser until their
    :class:`NetsEnded` brings them complete."""

    run_id: str
    choices: tuple[NetChoice, ...]


@dataclass(frozen=True)
class NetsReopened:
    """``angel restart``: these nets have no result any more and will train again."""

    run_id: str
    choices: tuple[NetChoice, ...]


@dataclass(frozen=True)
class CloseRun:
    run_id: str


NetMakerEvent = OpenRun | ResumeRun | WantNets | NetsEnded | ResultsAwaited | NetsReopened | CloseRun


# -- commands -------------------------------------------------------------------------------
@dataclass(frozen=True)
class NetsMade:
    """New nets, chosen by ``chooser`` (the descriptor's kind), grouped into bundles."""

    run_id: str
    chooser: str
    made: tuple[MadeNet, ...]
    bundles: tuple[BundlePlan, ...]


@dataclass(frozen=True)
class RunDone:
    """Every chosen net has a result and the chooser proposes no more."""

    run_id: str


@dataclass(frozen=True)
class ResyncAsked:
    """This NetMaker does not hold the run as the Monitor does (it never heard of it, or missed
    results): the Monitor sends it again (:class:`ResumeRun`)."""

    run_id: str


NetMakerCommand = NetsMade | RunDone | ResyncAsked


@dataclass
class _Run:
    loaded: LoadedDescriptor
    chooser: StagedChooser
    maker: Maker
    history: History = field(default_factory=History)
    told: int = 0  # results heard (a reopened net's is taken back)
    awaited: set[NetChoice] = field(default_factory=set)  # told, their fitness being computed
    unheld: list[NetsMade] = field(default_factory=list)  # made since the Monitor last held every net


class NetMakerState:
    """Choosers, makers and histories of every open run. See the module's contract."""

    def __init__(self) -> None:
        self.runs: dict[str, _Run] = {}

    def handle(self, *events: NetMakerEvent) -> list[NetMakerCommand]:
        out: list[NetMakerCommand] = []
        for ev in events:
            if isinstance(ev, (OpenRun, ResumeRun)):
                new = self.runs[ev.run_id] = _Run(ev.loaded, StagedChooser(ev.loaded), Maker(ev.loaded))
                if isinstance(ev, ResumeRun):
                    latest = {r.choice: r for r in ev.results}
                    new.history = History(ev.choices, latest.values())
                    new.told = len(latest)
            elif isinstance(ev, WantNets):
                out += self._advance(ev)
            elif isinstance(ev, NetsEnded):
                run = self.runs.get(ev.run_id)
                if run is not None:  # one told twice (a resume crossed it) counts once, as last told
                    latest = {r.choice: r for r in ev.results}
                    again = [c for c in latest if run.history.result(c) is not None]
                    run.told += sum(1 for c in latest if c not in run.awaited and run.history.result(c) is None)
                    run.awaited -= latest.keys()
                    run.history = run.history.without_results(again).with_results(latest.values())
            elif isinstance(ev, ResultsAwaited):
                run = self.runs.get(ev.run_id)
                if run is not None:
                    fresh = {c for c in ev.choices if c not in run.awaited}
                    run.told += sum(1 for c in fresh if run.history.result(c) is None)
                    run.awaited |= fresh
            elif isinstance(ev, NetsReopened):
                run = self.runs.get(ev.run_id)
                if run is not None:
                    run.told -= sum(1 for c in set(ev.choices) if run.history.result(c) is not None or c in run.awaited)
                    run.awaited -= set(ev.choices)
                    run.history = run.history.without_results(ev.choices)
            elif isinstance(ev, CloseRun):
                self.runs.pop(ev.run_id, None)
        return out

    def history(self, run_id: str) -> History:
        return self.runs[run_id].history

    def _advance(self, ev: WantNets) -> list[NetMakerCommand]:
        run = self.runs.get(ev.run_id)
        if run is None or (ev.results is not None and ev.results != run.told) \
                or (ev.chosen is not None and ev.chosen > len(run.history)):
            return [ResyncAsked(ev.run_id)]
        out: list[NetMakerCommand] = []
        room = ev.room
        if ev.chosen is not None:
            if ev.chosen == len(run.history):
                run.unheld.clear()
            else:  # a batch was lost on the way: all of them again (the Monitor keeps a net once)
                out += run.unheld
                room -= sum(len(m.made) for m in run.unheld)
        if room > 0:
            choices = run.chooser.propose(run.history, room)
            whole = run.loaded.descriptor.whole_bundle
            if choices and len(choices) < whole and run.history.has_pending() \
                    and len(run.chooser.propose(run.history, whole)) > len(choices):
                choices = []  # room for a sliver of a bundle while more nets are on the way: wait for them
            if choices:
                run.history = run.history.with_chosen(choices)
                made = run.maker.make_all(choices)
                batch = NetsMade(ev.run_id, run.loaded.descriptor.chooser.kind, tuple(made),
                                 tuple(run.maker.bundles(made)))
                out.append(batch)
                if ev.chosen is not None:
                    run.unheld.append(batch)
        if (not out and not run.history.has_pending() and run.chooser.done(run.history)
                and (ev.chosen is None or ev.chosen == len(run.history))):
            out.append(RunDone(ev.run_id))
        return out


# -- a choice survives restarts: serialised into its net's record ---------------------------------
# Inputs and resolution are written only where they differ from the defaults, so records made
# before those genes existed read back as the same choices.
def _winner_to_json(w: Winner) -> list[object]:
    out: list[object] = [w.source, w.rank, w.net_id, list(w.layers)]
    if w.inputs or w.resolution != 1:
        out += [list(w.inputs), w.resolution]
    return out


def _winner_from_json(v: list[object]) -> Winner:
    s, r, n, ls, *rest = v
    inputs, res = (tuple(rest[0]), int(rest[1])) if rest else ((), 1)  # type: ignore[arg-type, call-overload]
    return Winner(str(s), int(r), str(n), tuple(ls), inputs, res)  # type: ignore[arg-type, call-overload]


def choice_to_json(c: NetChoice) -> str:
    d: dict[str, object] = {
        "stage": c.stage, "layers": list(c.layers), "lr": c.learning_rate, "m": c.momentum,
        "winners": [_winner_to_json(w) for w in c.winners],
        "repeat": c.repeat, "max_epochs": c.max_epochs,
    }
    if c.inputs:
        d["inputs"] = list(c.inputs)
    if c.resolution != 1:
        d["resolution"] = c.resolution
    if c.connectivity != "full":
        d["connectivity"], d["weights"] = c.connectivity, c.weights
    return json.dumps(d)


def choice_from_json(text: str) -> NetChoice:
    d = json.loads(text)
    return NetChoice(d["stage"], tuple(d["layers"]), float(d["lr"]), float(d["m"]),
                     tuple(_winner_from_json(w) for w in d["winners"]),
                     int(d["repeat"]), int(d["max_epochs"]), tuple(d.get("inputs", ())), int(d.get("resolution", 1)),
                     str(d.get("connectivity", "full")), int(d.get("weights", 0)))
