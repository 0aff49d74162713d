"""The NetMaker as its own process (``angel netmaker``): :class:`~angel.netmaker.state.NetMakerState` behind Zenoh.

It hears the Monitor's asks on ``angel/netmaker/asks`` (a run to hold as the record has it, room
for more nets, results, nets restarted, a run closed, data sets to make) and answers on
``angel/netmaker/made``: the nets it chose and made, grouped into bundles, when a run has nothing
more to train, and each data set made (or why it cannot be). Every ``want`` is answered, also
when nothing was made, so the Monitor knows it may ask again.

Its data: each job's data set is materialised on one of two data threads (read, generated, or
harvested from FeNNs whose final states it asks the Monitor for on ``angel/coord/final/{run}``),
stored by content hash under ``--data-dir`` and served to Trainers on ``angel/coord/data/{hash}``;
the fitness routines besides sse are computed there too, on each ended net's best weights. A large
harvest never holds up the Monitor. It reads each run's descriptor itself (its data files must be
where the Monitor found them: the same machine, or a shared file system). Its state is soft: a restarted NetMaker gets every run
again from the Monitor's record (the Monitor resumes them when it hears a NetMaker serve).
Several copies may run; the lowest live instance serves and the Monitor heeds it alone.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from angel import protocol as P
from angel.bus import Message, Request
from angel.descriptor import loads
from angel.exceptions import AngelError, BusError, StoreError
from angel.fitness import evaluate
from angel.module_server import ModuleServer, module_main
from angel.netmaker._base import ChoiceResult
from angel.netmaker.data import DataService, constant_sse
from angel.netmaker.maker import MadeNet, Maker
from angel.netmaker.state import (
    CloseRun,
    NetMakerCommand,
    NetMakerState,
    NetsEnded,
    NetsMade,
    NetsReopened,
    ResultsAwaited,
    ResumeRun,
    ResyncAsked,
    RunDone,
    WantNets,
    choice_from_json,
)
from angel.netmaker.wire import made_to_wire, result_from_wire
from mammoth_core.checkpoint import states_from_bytes
from mammoth_core.exceptions import MammothError
from mammoth_core.mlp import forward
from mammoth_core.state import NetState

__all__ = ["NetMakerSettings", "NetMakerServer"]

log = logging.getLogger("angel.netmaker")
BROKEN_AFTER = 3  # asks about a run failing in a row (each after the Monitor told the run again): the run is broken


@dataclass(frozen=True)
class NetMakerSettings:
    connect: tuple[str, ...]
    data_dir: Path = Path("netmaker-data")  # data sets by content hash (data/), harvest cache (harvests/)
    data_roots: tuple[Path, ...] = ()  # folders descriptors may read NPZ files from (as the Monitor's)
    lease_ms: int = 3000
    tick: float = 0.2
    heartbeat: float = 1.0
    bus_extra: Any = field(default=None)  # zenoh config entries: TLS, credentials


class NetMakerServer(ModuleServer):
    name = "netmaker"
    log = log

    def __init__(self, settings: NetMakerSettings) -> None:
        super().__init__(settings.connect, settings.lease_ms, settings.bus_extra, settings.tick, settings.heartbeat)
        self.s = settings
        self.state = NetMakerState()
        self._resuming: dict[str, ResumeRun] = {}  # a resume whose choices are still arriving
        self._failing: dict[str, int] = {}  # asks about a run that failed in a row (BROKEN_AFTER: it is broken)
        self._out: list[P.Made] = []
        self._prepared: list[P.Prepared] = []
        self.made = 0  # nets made since it started
        self.data = DataService(settings.data_dir, self._finals)
        # data is read, generated and harvested here, and fitness computed, never on the loop
        self.prep = concurrent.futures.ThreadPoolExecutor(2, thread_name_prefix="netmaker-data")
        self.preparing = 0
        self.evaluating = 0

    def listen(self) -> None:
        self.bus.subscribe(P.K_NETMAKER_ASKS, lambda m: self.inbox.put(("asks", m)))
        self.bus.serve(P.K_COORD_DATA, self._serve_data)

    def close(self) -> None:
        self.prep.shutdown(wait=False, cancel_futures=True)

    def _serve_data(self, req: Request) -> tuple[bytes, bytes]:
        h = P.key_hash(req.key, "angel/coord/data")
        if h is None:
            raise StoreError("not a data set key: angel/coord/data/<sha256>")
        blob = self.data.blob(h)
        return blob, P.BlobMeta(sha256=P.sha256(blob), size=len(blob), kind="dataset").model_dump_json().encode()

    def _finals(self, run_id: str, net_ids: tuple[str, ...]) -> dict[str, NetState]:
        """Final states of nets of a run, from the Monitor (on a data thread)."""
        out: dict[str, NetState] = {}
        for i in range(0, len(net_ids), P.MAX_CHOICES_PER_ASK):
            ask = P.FinalsRequest(net_ids=list(net_ids[i:i + P.MAX_CHOICES_PER_ASK]))
            try:
                blob = self.bus.ask(P.coord_final(run_id), ask.model_dump_json().encode(), timeout=60)
            except BusError as e:
                raise StoreError(f"final states of {run_id}: {e}") from None
            out.update((s.net_id, s) for s in states_from_bytes(blob, f"final states of {run_id}"))
        return out

    def _on_asks(self, m: Message) -> None:
        try:
            msg = P.NetMakerAsks.model_validate_json(m.payload)
        except ValueError:
            log.warning("dropped malformed asks")
            return
        if not self.serving:
            return  # a stand-by: the Monitor resumes every run with whoever serves next
        if msg.resync:
            keep = {a.run_id for a in msg.asks if a.op == "resume"}
            for run_id in [r for r in self.state.runs if r not in keep]:
                self.state.handle(CloseRun(run_id))
        for ask in msg.asks:
            try:
                self._ask(ask)
                if ask.op == "want":
                    self._failing.pop(ask.run_id, None)
            except (ValueError, KeyError, TypeError, AngelError, MammothError) as e:
                tries = self._failing[ask.run_id] = self._failing.get(ask.run_id, 0) + 1
                if tries < BROKEN_AFTER:  # the Monitor and this NetMaker may disagree for a moment: retell it
                    log.warning("run %s: %s ask not understood: %s", ask.run_id, ask.op, e)
                    self._out.append(P.Made(op="resync", run_id=ask.run_id))
                else:  # the same failure, told the run again and again: it cannot go on
                    log.error("run %s: its nets cannot be made (%d tries): %s", ask.run_id, tries, e)
                    self._failing.pop(ask.run_id, None)
                    self.state.handle(CloseRun(ask.run_id))
                    self._out.append(P.Made(op="broken", run_id=ask.run_id,
                                            reason=f"the NetMaker cannot make its nets: {e}"))
        for p in msg.prepare:
            self._settle(p.run_id)
            run = self.state.runs.get(p.run_id)
            if run is None:
                continue  # asked again once the run is resumed here
            try:
                made = run.maker.make(choice_from_json(p.choice))
            except (ValueError, KeyError, TypeError, AngelError) as e:
                self._prepared.append(P.Prepared(run_id=p.run_id, bundle_id=p.bundle_id, reason=str(e)))
                continue
            self.preparing += 1
            self.prep.submit(self._prepare, p, made)

    def _prepare(self, p: P.PrepareAsk, made: MadeNet) -> None:
        """On a data thread: materialise a job's data set (stored by content hash), then hand the
        result, or why it failed, to the loop."""
        try:
            ds = self.data.job_data(made, p.run_id)
            h = self.data.put(ds)
            out = P.Prepared(run_id=p.run_id, bundle_id=p.bundle_id, data=h, inputs=ds.n_inputs,
                             outputs=ds.n_outputs, constant_sse=constant_sse(ds))
        except (AngelError, MammothError) as e:
            out = P.Prepared(run_id=p.run_id, bundle_id=p.bundle_id, reason=str(e))
        except MemoryError:
            out = P.Prepared(run_id=p.run_id, bundle_id=p.bundle_id, reason="not enough memory to prepare its data")
        except Exception as e:  # a bug must fail the run with its reason, not leave it waiting
            log.exception("preparing data for %s", p.bundle_id)
            out = P.Prepared(run_id=p.run_id, bundle_id=p.bundle_id, reason=f"{type(e).__name__}: {e}")
        self.inbox.put(("prepared", out))

    def _on_prepared(self, p: P.Prepared) -> None:
        self.preparing -= 1
        self._prepared.append(p)

    def _told(self, run_id: str, told: list[P.ToldResult]) -> tuple[ChoiceResult, ...]:
        """Results as told; those that need fitness routines besides sse are computed on a data
        thread first (they count as told at once) and reach the chooser when done."""
        results = [result_from_wire(t) for t in told]
        later = [(r, t.evaluate) for r, t in zip(results, told) if t.evaluate]
        run = self.state.runs.get(run_id)
        if later and run is not None:
            self.state.handle(ResultsAwaited(run_id, tuple(r.choice for r, _ in later)))
            self.evaluating += len(later)
            self.prep.submit(self._evaluate, run_id, run.maker, later)
        return tuple(r for r, t in zip(results, told) if not t.evaluate)

    def _evaluate(self, run_id: str, maker: Maker, later: list[tuple[ChoiceResult, list[str]]]) -> None:
        """On a data thread: each net's fitness routines besides sse at its best epoch on the set it
        is selected on (its validation set where its data has one, else its test set: as its sse).
        The built-in ones the Trainer followed as curves are read from its state; the rest (routines
        of other packages) run here on its best weights. A net whose state or data cannot be had is
        ranked without them."""
        done: list[ChoiceResult] = []
        try:
            states = self._finals(run_id, tuple(maker.net_id(r.choice) for r, _ in later))
        except (AngelError, MammothError) as e:
            log.warning("fitness of %d nets of %s: %s", len(later), run_id, e)
            states = {}
        for r, names in later:
            values = dict(r.fitness)
            made = maker.make(r.choice)
            s = states.get(made.net_id)
            if s is not None:
                followed = s.fitness_at_best()  # the Trainer's curves, at its best epoch on its selection set
                values.update({k: v for k, v in followed.items() if k in names or k == "sse"})
                names = [n for n in names if n not in followed]  # what it did not follow: routines of other packages
            if s is not None and names:
                try:
                    data = self.data.job_data(made, run_id)
                    w, b = s.best_model()
                    x, t = ((data.validation_inputs, data.validation_targets) if data.validation_inputs is not None
                            and data.validation_targets is not None else (data.test_inputs, data.test_targets))
                    y = forward(w, b, s.spec.activations, x).numpy()
                    values.update(evaluate(names, y, t.numpy()))
                except (AngelError, MammothError, ValueError) as err:
                    log.warning("fitness of %s: %s", made.net_id, err)
                except Exception:  # never lose the endings: rank them without the extra routines
                    log.exception("fitness of %s", made.net_id)
            done.append(ChoiceResult(r.choice, status=r.status, fitness=values, best_epoch=r.best_epoch,
                                     epochs=r.epochs, weight_adjustments=r.weight_adjustments, reason=r.reason))
        self.inbox.put(("evaluated", (run_id, tuple(done))))

    def _on_evaluated(self, data: tuple[str, tuple[ChoiceResult, ...]]) -> None:
        run_id, results = data
        self.evaluating -= len(results)
        run = self.state.runs.get(run_id)
        if run is not None:  # only what is still awaited (a resume since then told them again)
            self.state.handle(NetsEnded(run_id, tuple(r for r in results if r.choice in run.awaited)))
            names = sorted({k for r in results for k in r.fitness if k != "sse"})
            log.info("run %s: %s of %d nets computed", run_id, ", ".join(names) or "no fitness", len(results))

    def _ask(self, a: P.Ask) -> None:
        if a.op == "resume":
            self._resume(a)
            return
        if a.op == "chosen":
            r = self._resuming.get(a.run_id)
            if r is not None:  # more of the record, before any other ask about the run
                self._resuming[a.run_id] = ResumeRun(r.run_id, r.loaded, r.choices + tuple(
                    choice_from_json(c) for c in a.choices), r.results)
            return
        self._settle(a.run_id)  # any other ask: the record has all arrived
        if a.op == "want":
            self._do(a.run_id, self.state.handle(WantNets(a.run_id, a.room, a.chosen, a.told)), a.seq)
        elif a.op == "ended":
            self.state.handle(NetsEnded(a.run_id, self._told(a.run_id, a.results)))
        elif a.op == "reopened":
            self.state.handle(NetsReopened(a.run_id, tuple(choice_from_json(c) for c in a.choices)))
        elif a.op == "close":
            self.state.handle(CloseRun(a.run_id))

    def _resume(self, a: P.Ask) -> None:
        self._resuming.pop(a.run_id, None)  # an earlier resume still arriving is replaced, not applied
        if a.run is None:
            raise ValueError("a resume without its descriptor")
        try:
            loaded = loads(a.run.descriptor, file=a.run.filename,
                           base_dir=Path(a.run.base_dir) if a.run.base_dir else None,
                           data_roots=self.s.data_roots or (Path.cwd(),))
        except AngelError as e:
            self.state.handle(CloseRun(a.run_id))
            self._out.append(P.Made(op="failed", run_id=a.run_id, reason=f"the NetMaker cannot read the "
                                                                            f"descriptor: {e}"))
            return
        self._resuming[a.run_id] = ResumeRun(a.run_id, loaded, tuple(choice_from_json(c) for c in a.choices))
        if len(a.choices) < P.MAX_CHOICES_PER_ASK:
            self._settle(a.run_id)

    def _settle(self, run_id: str) -> None:
        """A resume whose choices have all arrived takes effect (before anything else about the run)."""
        r = self._resuming.pop(run_id, None)
        if r is not None:
            self.state.handle(r)
            if r.choices:
                log.info("run %s resumed here: %d nets chosen", run_id, len(r.choices))

    def _do(self, run_id: str, commands: list[NetMakerCommand], seq: int) -> None:
        """The answers to one ``want`` (an empty ``made`` when there is nothing to say)."""
        before = len(self._out)
        for c in commands:
            if isinstance(c, NetsMade):
                self._out.append(made_to_wire(c, seq))
                self.made += len(c.made)
            elif isinstance(c, RunDone):
                self._out.append(P.Made(op="done", run_id=c.run_id, seq=seq))
            elif isinstance(c, ResyncAsked):
                self._out.append(P.Made(op="resync", run_id=c.run_id, seq=seq))
        if len(self._out) == before:
            self._out.append(P.Made(op="made", run_id=run_id, seq=seq))

    def publish(self) -> None:
        if not self._out and not self._prepared:
            return
        out, self._out = self._out, []
        prepared, self._prepared = self._prepared, []
        if not self.serving:
            return
        n = P.MAX_CHOICES_PER_ASK
        messages = [P.NetMakerMade(netmaker=self.instance, made=group) for group in P.packed(out)]
        messages += [P.NetMakerMade(netmaker=self.instance, made=[], prepared=prepared[i:i + n])
                     for i in range(0, len(prepared), n)]
        for msg in messages:
            try:
                self.bus.put(P.K_NETMAKER_MADE, msg.model_dump_json().encode())
            except BusError as e:
                log.warning("answers to the monitor not sent: %s", e)

    def status(self) -> tuple[dict[str, int], str]:
        pending = sum(r.history.pending_count() for r in self.state.runs.values())
        doing = f"{pending} nets chosen and not yet ended in {len(self.state.runs)} runs"
        if self.preparing:
            doing += f"; preparing the data of {self.preparing} jobs"
        if self.evaluating:
            doing += f"; computing the fitness of {self.evaluating} nets"
        return ({"runs": len(self.state.runs), "pending": pending, "made": self.made, "preparing": self.preparing,
                 "evaluating": self.evaluating}, doing)


def main(argv: list[str] | None = None) -> int:
    """``python -m angel.netmaker_server``: how ``angel up`` starts its NetMaker."""
    def options(ap: argparse.ArgumentParser) -> None:
        ap.add_argument("--data-root", action="append", default=[], type=Path)
        ap.add_argument("--data-dir", type=Path, default=Path("netmaker-data"), help="where data sets are stored")

    return module_main("angel.netmaker_server", argv, options, lambda args, extra: NetMakerServer(NetMakerSettings(
        connect=tuple(args.connect), data_dir=args.data_dir, data_roots=tuple(args.data_root), lease_ms=args.lease_ms,
        bus_extra=extra)))


if __name__ == "__main__":
    raise SystemExit(main())
