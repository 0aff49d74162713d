"""The Monitor's side of its conversation with the NetMaker process (``angel/netmaker/*``).

The Monitor holds the concurrency cap and the record; the NetMaker chooses and bundles. This
link turns the Monitor's commands into asks and the NetMaker's answers into the Monitor's
events, and keeps what a NetMaker that starts to serve must be told (every open run as the record
has it: its descriptor, the nets chosen, the results told). Rules that make two processes agree:

* at most one ``want`` per run is unanswered at a time (another would make more nets than there
  is room for); a want due meanwhile (a result told, room opened) is asked as soon as the
  answer comes (see :meth:`NetMakerLink.wants_again`), not at the next periodic ask; one
  unanswered for :data:`WANT_TIMEOUT` seconds is given up and asked again;
* only the serving NetMaker (the lowest live instance) is heeded, and only once it has been told
  the run (a ``resume``); a NetMaker that starts to serve is told every run again (``resync``);
* a made net is re-made here from its choice with the run's own :class:`~angel.netmaker.maker.Maker`:
  its id, seed and data follow from the descriptor and the choice alone;
* a job whose data set the NetMaker is to make is asked for until it is answered: again after a
  resume (a NetMaker that starts to serve has lost what its predecessor was making).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

from angel import protocol as P
from angel.bus import Bus
from angel.exceptions import AngelError, BusError
from angel.module_server import ServingModule
from angel.monitor import DataPrepared, EndedNet, RunBook, RunBroken, Unresumable
from angel.netmaker import ChoiceResult
from angel.netmaker._base import NetChoice
from angel.netmaker.maker import Maker
from angel.netmaker.state import NetsMade, NetsReopened, RunDone, WantNets, choice_to_json
from angel.netmaker.wire import made_from_wire, result_to_wire
from mammoth_core.exceptions import MammothError

__all__ = ["NetMakerLink", "WANT_TIMEOUT", "told"]

log = logging.getLogger("angel.coordinator")

WANT_TIMEOUT = 10.0  # seconds an unanswered want holds back the next one


def told(e: EndedNet) -> P.ToldResult:
    """A net's ending as its chooser learns it; the fitness routines besides its own error (sse
    where that is its loss; of a net that finished or stopped) are named in ``evaluate``: the
    NetMaker reads them from its curves or computes them from its best weights."""
    ok = e.status in ("finished", "stopped")
    sse = e.selection_error  # on the validation set where its data had one
    fitness = {"sse": math.inf if sse is None else sse} if ok else {}
    return result_to_wire(ChoiceResult(e.made.choice, status=e.status, fitness=fitness, best_epoch=e.best_epoch,
                                       epochs=e.epochs, weight_adjustments=e.weight_adjustments, reason=e.reason),
                          evaluate=[f for f in e.made.fitness if f != "sse" or e.made.job.config.loss != "sse"]
                          if ok else [])


class NetMakerLink:
    def __init__(self, bus: Bus, refuse: Callable[[str, str, str], None]) -> None:
        self.bus, self.refuse = bus, refuse
        self.module = ServingModule("netmaker", log, "no nets are chosen")
        self.makers: dict[str, Maker] = {}  # open runs: each re-makes its nets from their choices
        self.texts: dict[str, P.RunText] = {}
        self.told: dict[str, dict[str, P.ToldResult]] = {}  # run -> net id -> the result told
        self.preparing: dict[str, dict[str, str]] = {}  # run -> bundle -> its first net's choice: data asked for
        self.wanted: dict[str, tuple[int, float]] = {}  # run -> (seq, when) of its unanswered want
        self.again: set[str] = set()  # runs whose want came due while one was unanswered
        self._again_due = False  # such a want was answered: the Monitor asks again at once
        self.resumed: set[str] = set()  # runs the serving NetMaker has been told
        self.asks: list[P.Ask] = []
        self.prepares: list[P.PrepareAsk] = []
        self._seq = 0
        self._resync = False

    @property
    def serving(self) -> str | None:
        return self.module.serving

    # -- runs ----------------------------------------------------------------------------------
    def open(self, run_id: str, maker: Maker, text: P.RunText) -> None:
        """A run the Monitor holds now (submitted, or reopened from its record)."""
        self.makers[run_id], self.texts[run_id], self.told[run_id], self.preparing[run_id] = maker, text, {}, {}
        self.resumed.discard(run_id)
        self.wanted.pop(run_id, None)
        self.again.discard(run_id)

    def close(self, run_id: str) -> None:
        if run_id in self.resumed:
            self.asks.append(P.Ask(op="close", run_id=run_id))
        self.makers.pop(run_id, None)
        self.texts.pop(run_id, None)
        self.told.pop(run_id, None)
        self.preparing.pop(run_id, None)
        self.wanted.pop(run_id, None)
        self.again.discard(run_id)
        self.resumed.discard(run_id)

    def resume(self, book: RunBook) -> None:
        """Tell the serving NetMaker the run as the Monitor holds it: its descriptor, every net
        chosen (in the order chosen) and every result told; and ask again for the data sets it
        waits for."""
        run_id = book.run_id
        if self.serving is None or run_id not in self.texts:
            return
        n = P.MAX_CHOICES_PER_ASK
        choices = [choice_to_json(e.made.choice) for e in book.nets.values()]
        self.asks.append(P.Ask(op="resume", run_id=run_id, run=self.texts[run_id], choices=choices[:n]))
        self.asks += [P.Ask(op="chosen", run_id=run_id, choices=choices[i:i + n]) for i in range(n, len(choices), n)]
        self._tell(run_id, list(self.told[run_id].values()))
        self.prepares += [P.PrepareAsk(run_id=run_id, bundle_id=b, choice=c) for b, c in self.preparing[run_id].items()]
        self.resumed.add(run_id)
        self.wanted.pop(run_id, None)
        self.again.discard(run_id)

    def resync(self, books: list[RunBook]) -> None:
        """A NetMaker serves now: it is told every open run (and forgets any other)."""
        self.asks.clear()
        self.prepares.clear()
        self.resumed.clear()
        self.wanted.clear()
        self.again.clear()
        self._resync = True
        for book in books:
            self.resume(book)

    # -- the Monitor's commands ----------------------------------------------------------------
    def want(self, c: WantNets, book: RunBook | None, now: float) -> None:
        if book is None or c.run_id not in self.resumed:
            return  # told once it is resumed there
        if c.run_id in self.wanted:
            self.again.add(c.run_id)  # asked once the one in flight is answered (its answer may
            return  # predate what made this one due: the last result of a stage, say)
        self._seq += 1
        self.wanted[c.run_id] = (self._seq, now)
        self.asks.append(P.Ask(op="want", run_id=c.run_id, seq=self._seq,
                               room=min(max(0, c.room), P.MAX_CHOICES_PER_ASK), chosen=len(book.nets),
                               told=len(self.told.get(c.run_id, {}))))

    def ended(self, run_id: str, told: list[tuple[str, P.ToldResult]]) -> None:
        """Results for the chooser, by net id (kept: a NetMaker that starts to serve is told them again)."""
        table = self.told.get(run_id)
        if table is None:
            return
        table.update(told)
        if run_id in self.resumed:
            self._tell(run_id, [t for _, t in told])

    def _tell(self, run_id: str, results: list[P.ToldResult]) -> None:
        n = P.MAX_CHOICES_PER_ASK
        self.asks += [P.Ask(op="ended", run_id=run_id, results=results[i:i + n]) for i in range(0, len(results), n)]

    def reopened(self, c: NetsReopened) -> None:
        table = self.told.get(c.run_id)
        if table is None:
            return
        for choice in c.choices:
            table.pop(self.makers[c.run_id].net_id(choice), None)
        if c.run_id in self.resumed:
            self.asks.append(P.Ask(op="reopened", run_id=c.run_id, choices=[choice_to_json(x) for x in c.choices]))

    def prepare(self, run_id: str, bundle_id: str, choice: NetChoice) -> None:
        """Ask for a job's data set (its first net's choice names it), until it is answered."""
        waiting = self.preparing.get(run_id)
        if waiting is None:
            return
        waiting[bundle_id] = choice_to_json(choice)
        if run_id in self.resumed:
            self.prepares.append(P.PrepareAsk(run_id=run_id, bundle_id=bundle_id, choice=waiting[bundle_id]))

    # -- the NetMaker's answers ----------------------------------------------------------------
    def answers(self, msg: P.NetMakerMade, books: dict[str, RunBook]
                ) -> list[NetsMade | RunDone | DataPrepared | Unresumable | RunBroken]:
        """What the serving NetMaker said, as the Monitor's events (:class:`Unresumable` where it
        cannot read the run's descriptor). A run it does not hold as the Monitor does, or whose
        nets it sent are not understood, is told to it again here."""
        if msg.netmaker != self.serving:
            self.refuse("netmaker answers", msg.netmaker, f"netmaker {self.serving} serves")
            return []
        out: list[NetsMade | RunDone | DataPrepared | Unresumable | RunBroken] = []
        for p in msg.prepared:
            waiting = self.preparing.get(p.run_id)
            if waiting is None or waiting.pop(p.bundle_id, None) is None:
                continue  # not asked for (any more)
            out.append(DataPrepared(p.run_id, p.bundle_id, (p.data, p.inputs, p.outputs) if p.data is not None
                                    else p.reason or "its data could not be made", constant_sse=p.constant_sse))
        for a in msg.made:
            book = books.get(a.run_id)
            if book is None or a.run_id not in self.resumed:
                continue
            if a.seq and self.wanted.get(a.run_id, (0, 0.0))[0] == a.seq:
                del self.wanted[a.run_id]
                if a.run_id in self.again:
                    self.again.discard(a.run_id)
                    self._again_due = True
            if a.op == "made" and a.choices:
                try:
                    out.append(made_from_wire(a, self.makers[a.run_id]))
                except (ValueError, KeyError, TypeError, AngelError, MammothError) as e:
                    log.warning("run %s: nets from the netmaker not understood (%s): telling it the run again",
                                a.run_id, e)
                    self.resume(book)
            elif a.op == "done":
                out.append(RunDone(a.run_id))
            elif a.op == "resync":
                self.resume(book)
            elif a.op == "failed":
                out.append(Unresumable(a.run_id, a.reason))
            elif a.op == "broken":
                out.append(RunBroken(a.run_id, a.reason))
        return out

    def wants_again(self) -> bool:
        """Whether a want came due while another was unanswered, and that one has been answered
        now (the Monitor then asks for nets again at once; taking it clears it)."""
        due, self._again_due = self._again_due, False
        return due

    def expire(self, now: float) -> None:
        for run_id, (_, at) in list(self.wanted.items()):
            if now - at >= WANT_TIMEOUT:
                log.warning("run %s: the netmaker has not answered for %g s: asking again", run_id, WANT_TIMEOUT)
                del self.wanted[run_id]

    # -- who serves ----------------------------------------------------------------------------
    def alive(self, key: str, alive: bool) -> None:
        """A NetMaker's token came or went: another serving one has been told nothing yet."""
        if self.module.alive(key, alive):
            self.resumed.clear()
            self.wanted.clear()
            self.again.clear()
            self.asks.clear()
            self.prepares.clear()

    def flush(self) -> None:
        if not self.asks and not self.prepares and not self._resync:
            return
        asks, self.asks = self.asks, []
        prepares, self.prepares = self.prepares, []
        resync, self._resync = self._resync, False
        n = P.MAX_CHOICES_PER_ASK
        messages = [P.NetMakerAsks(asks=group, resync=resync and i == 0) for i, group in enumerate(P.packed(asks))]
        messages += [P.NetMakerAsks(asks=[], prepare=prepares[i:i + n]) for i in range(0, len(prepares), n)]
        if resync and not asks:
            messages.insert(0, P.NetMakerAsks(asks=[], resync=True))
        for msg in messages:
            try:
                self.bus.put(P.K_NETMAKER_ASKS, msg.model_dump_json().encode())
            except BusError as e:
                log.warning("asks to the netmaker not sent: %s", e)
