"""What every module process shares: its Zenoh session, one event loop, who serves, its heartbeat.

A module (the Executor, the NetMaker) declares ``angel/alive/module/{name}/{instance}``; of
several live copies the lowest instance serves once it has heard who else is there (1 s), the
others stand by and take over when it goes. The loop handles what arrives (``_on_<kind>``) one at a
time, ticks at ``tick`` and publishes the module's heartbeat (:class:`~angel.protocol.ModuleStatus`)
once a second; a subclass says what it hears (:meth:`ModuleServer.listen`), what it does on a tick
and what its heartbeat holds.
"""

from __future__ import annotations

import argparse
import logging
import os
import queue
import socket
import threading
import time
from collections.abc import Callable
from typing import Any, ClassVar, Literal

from angel import protocol as P
from angel.bus import Bus, BusConfig
from angel.exceptions import BusError

__all__ = ["ModuleServer", "ServingModule", "watch_parent", "module_main"]


class ModuleServer:
    name: ClassVar[Literal["netmaker", "executor", "monitor"]]
    log: ClassVar[logging.Logger]

    def __init__(self, connect: tuple[str, ...], lease_ms: int, bus_extra: Any, tick: float = 0.2,
                 heartbeat: float = 1.0) -> None:
        self.bus = Bus(BusConfig(connect=connect, lease_ms=lease_ms, extra=dict(bus_extra or {})))
        self.tick_every, self.heartbeat_every = tick, heartbeat
        self.instance = f"{time.time_ns():020d}-{os.getpid()}"
        self.inbox: queue.Queue[tuple[str, Any]] = queue.Queue()
        self.peers: set[str] = set()  # live instances of this module, ours included
        self.stopping = threading.Event()
        self.started = time.time()
        self._beat = time.time()  # when the loop last went round
        self._settled = float("inf")
        self._soon = False  # tick at once, not at the next tick (see tick_soon)

    @property
    def serving(self) -> bool:
        """The lowest live instance serves (once this one has heard who else is there)."""
        return time.monotonic() >= self._settled and min(self.peers) == self.instance

    # -- for a subclass ------------------------------------------------------------------------
    def listen(self) -> None:
        """Subscribe to what the module hears (put ``(kind, data)`` on the inbox)."""

    def tick(self, now: float) -> None:
        """Every ``tick`` seconds."""

    def tick_soon(self) -> None:
        """Tick once the messages waiting now are handled (if they keep coming, the periodic tick
        decides them): work is decided as soon as it is all in, not at the next tick, and a stream
        of it is still decided in batches."""
        self._soon = True

    def publish(self) -> None:
        """After every turn of the loop: send what it decided."""

    def status(self) -> tuple[dict[str, int], str]:
        """The heartbeat's queue lengths and what the module is doing, in words."""
        return {}, ""

    def serves(self) -> None:
        """This instance has just begun to serve."""

    def close(self) -> None:
        """The loop has ended."""

    # -- the loop ------------------------------------------------------------------------------
    def run(self) -> None:
        b = self.bus
        self.listen()
        b.watch(f"angel/alive/module/{self.name}/*", lambda k, a: self.inbox.put(("peer", (k, a))))
        b.announce(P.alive_module(self.name, self.instance))
        self.peers.add(self.instance)
        self._settled = time.monotonic() + 1.0  # the tokens of copies already running arrive first
        self.log.info("%s %s up (pid %d)", self.name, self.instance, os.getpid())
        next_tick = next_beat = time.monotonic()
        was_serving = None
        try:
            while not self.stopping.is_set():
                self._beat = time.time()  # the loop is alive (it wakes at least every tick)
                try:
                    kind, data = self.inbox.get(timeout=max(0.0, min(next_tick, next_beat) - time.monotonic()))
                    getattr(self, f"_on_{kind}")(data)
                except queue.Empty:
                    pass
                except Exception:  # one bad message must not stop the module
                    self.log.exception("while handling a message")
                if time.monotonic() >= self._settled and self.serving != was_serving:
                    was_serving = self.serving
                    self.log.info("%s %s %s", self.name, self.instance, "serves" if was_serving else
                                  f"stands by: {self.name} {min(self.peers)} serves")
                    if was_serving:
                        self.serves()
                        self.heartbeat()  # the Monitor sends what it holds when it hears this
                now = time.monotonic()
                if now >= next_tick or (self._soon and self.inbox.empty()):
                    self._soon = False
                    self.tick(time.time())
                    next_tick = now + self.tick_every
                if now >= next_beat:
                    self.heartbeat()
                    next_beat = now + self.heartbeat_every
                self.publish()
        finally:
            self.close()
            self.bus.close()

    def stop(self) -> None:
        self.stopping.set()

    def _on_peer(self, data: tuple[str, bool]) -> None:
        key, alive = data
        found = P.key_module(key)
        if found is None or found[0] != self.name:
            return
        (self.peers.add if alive else self.peers.discard)(found[1])
        self.peers.add(self.instance)

    def heartbeat(self) -> None:
        queues, doing = self.status()
        row = P.ModuleRow(name=self.name, host=socket.gethostname(), pid=os.getpid(),
                          uptime=time.time() - self.started, heartbeat_age=max(0.0, time.time() - self._beat),
                          queues=queues, doing=doing if self.serving else f"standing by ({self.name} "
                                                                          f"{min(self.peers)} serves)")
        msg = P.ModuleStatus(instance=self.instance, serving=self.serving, row=row)
        try:
            self.bus.put(P.module_status(self.name), msg.model_dump_json().encode())
        except BusError:
            pass


class ServingModule:
    """What the Monitor knows of a module that runs as a process of its own: its live instances
    (from their liveliness tokens; the lowest serves) and the serving one's last heartbeat."""

    def __init__(self, name: str, log: logging.Logger, without: str) -> None:
        self.name, self.log, self.without = name, log, without  # without: what stops while none serves
        self.instances: set[str] = set()
        self.status: P.ModuleStatus | None = None  # the serving instance's last heartbeat
        self.heard = 0.0  # when it arrived (our clock)

    @property
    def serving(self) -> str | None:
        return min(self.instances) if self.instances else None

    def alive(self, key: str, alive: bool) -> bool:
        """A token ``angel/alive/module/{name}/{instance}`` appeared or vanished; True when another
        instance serves now (its heartbeat is awaited again)."""
        found = P.key_module(key)
        if found is None or found[0] != self.name:
            return False
        before = self.serving
        (self.instances.add if alive else self.instances.discard)(found[1])
        if self.serving == before:
            return False
        self.status = None
        if self.serving is None:
            self.log.warning("no %s: %s until one is back", self.name, self.without)
        return True

    def heartbeat(self, st: P.ModuleStatus) -> bool:
        """A heartbeat of this module; True when the serving instance has just begun to serve."""
        if st.row.name != self.name or st.instance != self.serving:
            return False
        began = st.serving and (self.status is None or not self.status.serving)
        self.status, self.heard = st, time.time()
        if began:
            self.log.info("%s %s serves (pid %d)", self.name, st.instance, st.row.pid)
        return began

    def row(self, now: float) -> P.ModuleRow | None:
        """Its row for ``angel status``: the heartbeat's age counts on from when it arrived."""
        st = self.status
        if st is None:
            return None
        return st.row.model_copy(update={"heartbeat_age": st.row.heartbeat_age + max(0.0, now - self.heard)})


def watch_parent(server: ModuleServer, parent: int) -> None:
    """Stop ``server`` when process ``parent`` (the ``angel up`` that started it) is gone: its
    successor starts a module of its own."""
    def orphaned() -> None:
        while not server.stopping.wait(1.0):
            if os.getppid() != parent:
                server.log.warning("angel up (pid %d) is gone: stopping", parent)
                server.stop()

    threading.Thread(target=orphaned, daemon=True).start()


def module_main(prog: str, argv: list[str] | None, options: Callable[[argparse.ArgumentParser], None],
                make: Callable[[argparse.Namespace, dict[str, object]], ModuleServer]) -> int:
    """``python -m angel.<module>_server``: how ``angel up`` starts a module. Its own ``options``
    beside the common ones; the zenoh config entries (TLS, credentials) arrive as JSON on stdin,
    never on the command line."""
    import json
    import signal
    import sys

    ap = argparse.ArgumentParser(prog=prog)
    ap.add_argument("--connect", action="append", required=True)
    ap.add_argument("--lease-ms", type=int, default=3000)
    ap.add_argument("--config-stdin", action="store_true", help="read extra zenoh config entries (JSON) from stdin")
    ap.add_argument("--parent", type=int, default=None, help="exit when this process is gone")
    ap.add_argument("--for", dest="store", default="", help="the run store of the angel up that started it")
    options(ap)
    args = ap.parse_args(argv)
    from angel import logs

    logs.setup()  # as angel up chose (its environment)
    extra = json.loads(sys.stdin.read() or "{}") if args.config_stdin else {}
    server = make(args, extra)
    signal.signal(signal.SIGTERM, lambda *_: server.stop())
    signal.signal(signal.SIGINT, lambda *_: server.stop())
    if args.store:
        server.log.info("%s for the run store %s", server.name, args.store)
    if args.parent is not None:
        watch_parent(server, args.parent)
    server.run()
    return 0
