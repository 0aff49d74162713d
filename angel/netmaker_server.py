"""The NetMaker as its own process (``angel netmaker``): :class:`~angel.netmaker.state.NetMakerState` behind Zenoh.

It hears the Monitor's asks on ``angel/netmaker/asks`` (a run to hold as the record has it, room
for more nets, results, nets restarted, a run closed) and answers on ``angel/netmaker/made``: the
nets it chose and made, grouped into bundles, and when a run has nothing more to train. Every
``want`` is answered, also when nothing was made, so the Monitor knows it may ask again.

It reads each run's descriptor itself (its data files must be where the Monitor found them: the
same machine, or a shared file system). Its state is soft: a restarted NetMaker gets every run
again from the Monitor's record (the Monitor resumes them when it hears a NetMaker serve).
Several copies may run; the lowest live instance serves and the Monitor heeds it alone.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from angel import protocol as P
from angel.bus import Message
from angel.descriptor import loads
from angel.exceptions import AngelError, BusError
from angel.module_server import ModuleServer, watch_parent
from angel.netmaker.state import (
    CloseRun,
    NetMakerCommand,
    NetMakerState,
    NetsEnded,
    NetsMade,
    NetsReopened,
    ResumeRun,
    ResyncAsked,
    RunDone,
    WantNets,
    choice_from_json,
)
from angel.netmaker.wire import made_to_wire, result_from_wire
from mammoth_core.exceptions import MammothError

__all__ = ["NetMakerSettings", "NetMakerServer"]

log = logging.getLogger("angel.netmaker")


@dataclass(frozen=True)
class NetMakerSettings:
    connect: tuple[str, ...]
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
        self._out: list[P.Made] = []
        self.made = 0  # nets made since it started

    def listen(self) -> None:
        self.bus.subscribe(P.K_NETMAKER_ASKS, lambda m: self.inbox.put(("asks", m)))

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
            except (ValueError, KeyError, TypeError, AngelError, MammothError) as e:
                log.warning("run %s: %s ask not understood: %s", ask.run_id, ask.op, e)
                self._out.append(P.Made(op="resync", run_id=ask.run_id))

    def _ask(self, a: P.Ask) -> None:
        if a.op == "resume":
            self._resume(a)
            return
        self._settle(a.run_id)
        if a.op == "chosen":
            r = self._resuming.get(a.run_id)
            if r is not None:  # more of the record, before any other ask about the run
                self._resuming[a.run_id] = ResumeRun(r.run_id, r.loaded, r.choices + tuple(
                    choice_from_json(c) for c in a.choices), r.results)
            return
        if a.op == "want":
            self._do(a.run_id, self.state.handle(WantNets(a.run_id, a.room, a.chosen, a.told)), a.seq)
        elif a.op == "ended":
            self.state.handle(NetsEnded(a.run_id, tuple(result_from_wire(t) for t in a.results)))
        elif a.op == "reopened":
            self.state.handle(NetsReopened(a.run_id, tuple(choice_from_json(c) for c in a.choices)))
        elif a.op == "close":
            self.state.handle(CloseRun(a.run_id))

    def _resume(self, a: P.Ask) -> None:
        self._settle(a.run_id)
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
        self._resuming[a.run_id] = ResumeRun(a.run_id, loaded, tuple(choice_from_json(c) for c in a.choices),
                                             tuple(result_from_wire(t) for t in a.results))
        if len(a.choices) < P.MAX_CHOICES_PER_ASK:
            self._settle(a.run_id)

    def _settle(self, run_id: str) -> None:
        """A resume whose choices have all arrived takes effect (before anything else about the run)."""
        r = self._resuming.pop(run_id, None)
        if r is not None:
            self.state.handle(r)
            log.info("run %s: %d nets chosen, %d results", run_id, len(r.choices), len(r.results))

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
        if not self._out:
            return
        out, self._out = self._out, []
        if self.serving:
            for group in P.packed(out):
                msg = P.NetMakerMade(netmaker=self.instance, made=group)
                try:
                    self.bus.put(P.K_NETMAKER_MADE, msg.model_dump_json().encode())
                except BusError as e:
                    log.warning("answers to the monitor not sent: %s", e)

    def status(self) -> tuple[dict[str, int], str]:
        pending = sum(r.history.pending_count() for r in self.state.runs.values())
        return ({"runs": len(self.state.runs), "pending": pending, "made": self.made},
                f"{pending} nets chosen and not yet ended in {len(self.state.runs)} runs")


def main(argv: list[str] | None = None) -> int:
    """``python -m angel.netmaker_server``: how ``angel up`` starts its NetMaker (the zenoh config
    entries, TLS and credentials, arrive as JSON on stdin, never on the command line)."""
    import argparse
    import json
    import signal
    import sys

    ap = argparse.ArgumentParser(prog="angel.netmaker_server")
    ap.add_argument("--connect", action="append", required=True)
    ap.add_argument("--data-root", action="append", default=[], type=Path)
    ap.add_argument("--lease-ms", type=int, default=3000)
    ap.add_argument("--config-stdin", action="store_true", help="read extra zenoh config entries (JSON) from stdin")
    ap.add_argument("--parent", type=int, default=None, help="exit when this process is gone")
    ap.add_argument("--for", dest="store", default="", help="the run store of the angel up that started it")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    extra = json.loads(sys.stdin.read() or "{}") if args.config_stdin else {}
    server = NetMakerServer(NetMakerSettings(connect=tuple(args.connect), data_roots=tuple(args.data_root),
                                             lease_ms=args.lease_ms, bus_extra=extra))
    signal.signal(signal.SIGTERM, lambda *_: server.stop())
    signal.signal(signal.SIGINT, lambda *_: server.stop())
    if args.store:
        log.info("netmaker for the run store %s", args.store)
    if args.parent is not None:
        watch_parent(server, args.parent)
    server.run()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
