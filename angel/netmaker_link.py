"""The Monitor's side of its conversation with the NetMaker process (``angel/netmaker/*``).

The Monitor holds the concurrency cap and the record; the NetMaker chooses and bundles. This
link turns the Monitor's commands into asks and the NetMaker's answers into the Monitor's
events, and keeps what a NetMaker that starts to serve must be told (every open run as the record
has it: its descriptor, the nets chosen, the results told). Rules that make two processes agree:

* at most one ``want`` per run is unanswered at a time (another would make more nets than there
  is room for); one unanswered for :data:`WANT_TIMEOUT` seconds is given up and asked again;
* only the serving NetMaker (the lowest live instance) is heeded, and only once it has been told
  the run (a ``resume``); a NetMaker that starts to serve is told every run again (``resync``);
* a made net is re-made here from its choice with the run's own :class:`~angel.netmaker.maker.Maker`:
  its id, seed and data follow from the descriptor and the choice alone.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

from angel import protocol as P
from angel.bus import Bus
from angel.exceptions import AngelError, BusError
from angel.monitor import RunBook
from angel.netmaker import NetResult
from angel.netmaker.maker import Maker
from angel.netmaker.state import NetsMade, NetsReopened, RunDone, WantNets, choice_to_json
from angel.netmaker.wire import made_from_wire, result_to_wire
from mammoth_core.exceptions import MammothError

__all__ = ["NetMakerLink", "WANT_TIMEOUT"]

log = logging.getLogger("angel.coordinator")

WANT_TIMEOUT = 10.0  # seconds an unanswered want holds back the next one


class NetMakerLink:
    def __init__(self, bus: Bus, refuse: Callable[[str, str, str], None]) -> None:
        self.bus, self.refuse = bus, refuse
        self.instances: set[str] = set()  # live NetMaker instances (the lowest serves)
        self.status: P.ModuleStatus | None = None  # the serving NetMaker's last heartbeat
        self.heard = 0.0  # when it arrived (our clock)
        self.makers: dict[str, Maker] = {}  # open runs: each re-makes its nets from their choices
        self.texts: dict[str, P.RunText] = {}
        self.told: dict[str, dict[str, NetResult]] = {}  # run -> net id -> the result told
        self.wanted: dict[str, tuple[int, float]] = {}  # run -> (seq, when) of its unanswered want
        self.resumed: set[str] = set()  # runs the serving NetMaker has been told
        self.asks: list[P.Ask] = []
        self._seq = 0
        self._resync = False

    @property
    def serving(self) -> str | None:
        return min(self.instances) if self.instances else None

    # -- runs ----------------------------------------------------------------------------------
    def open(self, run_id: str, maker: Maker, text: P.RunText) -> None:
        """A run the Monitor holds now (submitted, or reopened from its record)."""
        self.makers[run_id], self.texts[run_id], self.told[run_id] = maker, text, {}
        self.resumed.discard(run_id)
        self.wanted.pop(run_id, None)

    def close(self, run_id: str) -> None:
        if run_id in self.resumed:
            self.asks.append(P.Ask(op="close", run_id=run_id))
        self.makers.pop(run_id, None)
        self.texts.pop(run_id, None)
        self.told.pop(run_id, None)
        self.wanted.pop(run_id, None)
        self.resumed.discard(run_id)

    def resume(self, book: RunBook) -> None:
        """Tell the serving NetMaker the run as the Monitor holds it: its descriptor, every net
        chosen (in the order chosen) and every result told."""
        run_id = book.run_id
        if self.serving is None or run_id not in self.texts:
            return
        n = P.MAX_CHOICES_PER_ASK
        choices = [choice_to_json(e.made.choice) for e in book.nets.values()]
        self.asks.append(P.Ask(op="resume", run_id=run_id, run=self.texts[run_id], choices=choices[:n]))
        self.asks += [P.Ask(op="chosen", run_id=run_id, choices=choices[i:i + n]) for i in range(n, len(choices), n)]
        results = [result_to_wire(r) for r in self.told[run_id].values()]
        self.asks += [P.Ask(op="ended", run_id=run_id, results=results[i:i + n]) for i in range(0, len(results), n)]
        self.resumed.add(run_id)
        self.wanted.pop(run_id, None)

    def resync(self, books: list[RunBook]) -> None:
        """A NetMaker serves now: it is told every open run (and forgets any other)."""
        self.asks.clear()
        self.resumed.clear()
        self.wanted.clear()
        self._resync = True
        for book in books:
            self.resume(book)

    # -- the Monitor's commands ----------------------------------------------------------------
    def want(self, c: WantNets, book: RunBook | None, now: float) -> None:
        if book is None or c.run_id not in self.resumed:
            return  # told once it is resumed there
        asked = self.wanted.get(c.run_id)
        if asked is not None and now - asked[1] < WANT_TIMEOUT:
            return
        self._seq += 1
        self.wanted[c.run_id] = (self._seq, now)
        self.asks.append(P.Ask(op="want", run_id=c.run_id, seq=self._seq,
                               room=min(max(0, c.room), P.MAX_CHOICES_PER_ASK), chosen=len(book.nets),
                               told=len(self.told.get(c.run_id, {}))))

    def ended(self, run_id: str, results: tuple[NetResult, ...]) -> None:
        told = self.told.get(run_id)
        if told is None:
            return
        for r in results:
            told[self._net_id(run_id, r)] = r
        if run_id in self.resumed:
            n = P.MAX_CHOICES_PER_ASK
            wire = [result_to_wire(r) for r in results]
            self.asks += [P.Ask(op="ended", run_id=run_id, results=wire[i:i + n]) for i in range(0, len(wire), n)]

    def _net_id(self, run_id: str, r: NetResult) -> str:
        return self.makers[run_id].net_id(r.choice)

    def reopened(self, c: NetsReopened) -> None:
        told = self.told.get(c.run_id)
        if told is None:
            return
        for choice in c.choices:
            told.pop(self._net_id(c.run_id, NetResult(choice)), None)
        if c.run_id in self.resumed:
            self.asks.append(P.Ask(op="reopened", run_id=c.run_id, choices=[choice_to_json(x) for x in c.choices]))

    # -- the NetMaker's answers ----------------------------------------------------------------
    def answers(self, msg: P.NetMakerMade, books: dict[str, RunBook]) -> list[NetsMade | RunDone | str]:
        """What the serving NetMaker said, as the Monitor's events; a run id where the run must
        be told again (resumed), a ``failed:<run>:<reason>`` string where the NetMaker cannot
        read the run's descriptor."""
        if msg.netmaker != self.serving:
            self.refuse("netmaker answers", msg.netmaker, f"netmaker {self.serving} serves")
            return []
        out: list[NetsMade | RunDone | str] = []
        for a in msg.made:
            book = books.get(a.run_id)
            if book is None or a.run_id not in self.resumed:
                continue
            if a.seq and self.wanted.get(a.run_id, (0, 0.0))[0] == a.seq:
                del self.wanted[a.run_id]
            if a.op == "made" and a.choices:
                try:
                    out.append(made_from_wire(a, self.makers[a.run_id]))
                except (ValueError, KeyError, TypeError, AngelError, MammothError) as e:
                    log.warning("run %s: nets from the netmaker not understood (%s): telling it the run again",
                                a.run_id, e)
                    out.append(a.run_id)
            elif a.op == "done":
                out.append(RunDone(a.run_id))
            elif a.op == "resync":
                out.append(a.run_id)
            elif a.op == "failed":
                out.append(f"failed:{a.run_id}:{a.reason}")
        return out

    def expire(self, now: float) -> None:
        for run_id, (_, at) in list(self.wanted.items()):
            if now - at >= WANT_TIMEOUT:
                log.warning("run %s: the netmaker has not answered for %g s: asking again", run_id, WANT_TIMEOUT)
                del self.wanted[run_id]

    # -- who serves ----------------------------------------------------------------------------
    def alive(self, instance: str, alive: bool) -> None:
        before = self.serving
        (self.instances.add if alive else self.instances.discard)(instance)
        if self.serving != before:
            self.status = None
            self.resumed.clear()
            self.wanted.clear()
            self.asks.clear()
            if self.serving is None:
                log.warning("no netmaker: no nets are chosen until one is back")

    def heartbeat(self, st: P.ModuleStatus) -> bool:
        """A NetMaker's heartbeat; True when the serving one has just begun to serve (tell it every run)."""
        if st.instance != self.serving:
            return False
        began = st.serving and (self.status is None or not self.status.serving)
        self.status, self.heard = st, time.time()
        if began:
            log.info("netmaker %s serves (pid %d)", st.instance, st.row.pid)
        return began

    def flush(self) -> None:
        if not self.asks and not self._resync:
            return
        asks, self.asks = self.asks, []
        resync, self._resync = self._resync, False
        for i, group in enumerate(P.packed(asks) or [[]]):
            msg = P.NetMakerAsks(asks=group, resync=resync and i == 0)
            try:
                self.bus.put(P.K_NETMAKER_ASKS, msg.model_dump_json().encode())
            except BusError as e:
                log.warning("asks to the netmaker not sent: %s", e)
