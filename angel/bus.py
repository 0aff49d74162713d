"""The message bus: the only module that imports zenoh.

A small surface over a Zenoh session, with ANGEL's rules built in (see the project's notes on
zenoh-python 1.x, which these rules come from):

* **Explicit endpoints, no multicast scouting.** Every session listens/connects exactly where it
  is told (default loopback); multicast scouting is off.
* **Nothing is silently dropped.** Puts use ``CongestionControl.BLOCK`` unless the caller marks
  them as telemetry; ``DROP`` (zenoh's default) loses messages under back-pressure.
* **Handlers run on our own daemon threads.** Zenoh callback handlers get non-daemon threads that
  keep a process alive at exit (zenoh-python#434) and must not call zenoh; we use channel
  handlers and drain them from daemon threads, so a crashed process exits and its liveliness
  tokens vanish.
* **Requests with replies are queries**; a reply is an ``ok`` payload or an ``err`` text.
* **Presence is liveliness**: a token per live process; watchers see PUT (alive) / DELETE (gone).
  A process killed with SIGKILL is noticed in milliseconds (its TCP link closes); a hung one after
  its own ``lease`` (set it in the config of the process that declares the token).

:func:`run_router` runs a Zenoh router in this process: the coordinator's switchboard, so a lab
needs no other server.
"""

from __future__ import annotations

import json
import logging
import queue
import re
import socket
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import zenoh

from angel.exceptions import BusError, NoReply

__all__ = ["BusConfig", "Bus", "BusError", "NoReply", "Unanswered", "swap_session", "Message", "Request", "Response", "run_router",
           "open_router", "reachable"]

log = logging.getLogger("angel.bus")

_log_init = False


def _init_log() -> None:
    global _log_init
    if not _log_init:
        zenoh.init_log_from_env_or("error")
        _log_init = True


@dataclass(frozen=True)
class BusConfig:
    """Where and how a process joins the bus.

    ``mode`` is ``client`` for workers, Trainers, CLIs and the coordinator's logic, ``router`` for
    the switchboard. ``lease_ms`` bounds how long a hung peer looks alive (the declaring side's
    lease counts). ``extra`` holds raw zenoh config entries (TLS, authentication, access control).
    """

    mode: str = "client"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    lease_ms: int | None = 3000
    connect_timeout_ms: int = -1  # block until the router is there (clients); -1 = forever
    shared_memory: bool = False  # same-host SHM changes behaviour under load; off for realism
    extra: dict[str, Any] = field(default_factory=dict)

    def to_zenoh(self) -> zenoh.Config:
        c = zenoh.Config()

        def put(key: str, value: Any) -> None:
            c.insert_json5(key, json.dumps(value))

        put("mode", self.mode)
        put("scouting/multicast/enabled", False)
        put("scouting/gossip/enabled", self.mode == "router")
        put("listen/endpoints", list(self.listen))
        if self.connect:
            put("connect/endpoints", list(self.connect))
            put("connect/timeout_ms", self.connect_timeout_ms)
        if self.lease_ms is not None:
            put("transport/link/tx/lease", self.lease_ms)
        put("transport/shared_memory/enabled", self.shared_memory)
        for key, value in self.extra.items():
            put(key, value)
        return c


def reachable(endpoint: str, timeout: float = 0.5) -> bool:
    """Is something accepting TCP connections at ``tcp/HOST:PORT`` (or ``tls/...``)?"""
    try:
        proto, addr = endpoint.split("/", 1)
        host, port = addr.rsplit(":", 1)
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            return True
    except (ValueError, OSError):
        return False


def _open_error(config: BusConfig, e: Exception) -> str:
    """Why a session did not open, in words: no source paths of zenoh's, and "nothing answers"
    when nothing accepts connections at any endpoint (rather than a refused handshake)."""
    where = ", ".join(config.connect or config.listen) or "(no endpoint)"
    text = re.sub(r"\s*\bat \S+\.rs:\d+\.?", "", str(e)).strip().rstrip("!.")
    if config.connect and not any(reachable(ep) for ep in config.connect):
        return f"nothing answers at {where}"
    return f"cannot open a {config.mode} session at {where}: {text}"


@dataclass(frozen=True)
class Message:
    """A received publication."""

    key: str
    payload: bytes
    attachment: bytes | None


@dataclass(frozen=True)
class Request:
    """A received query: answer it by returning bytes from the handler (or raising)."""

    key: str
    payload: bytes
    attachment: bytes | None
    parameters: str


@dataclass(frozen=True)
class Response:
    """One reply to a query: ``ok`` with a payload, or an error text."""

    key: str
    ok: bool
    payload: bytes
    attachment: bytes | None = None

    @property
    def text(self) -> str:
        return self.payload.decode(errors="replace")


def _bytes(z: Any) -> bytes:
    return bytes(z.to_bytes()) if z is not None else b""


class _Drain:
    """Drains a zenoh channel handler on a daemon thread, calling ``fn`` for each item."""

    def __init__(self, name: str, source: Any, fn: Callable[[Any], None]) -> None:
        self._source = source
        self._thread = threading.Thread(target=self._run, args=(fn,), name=name, daemon=True)
        self._thread.start()

    def _run(self, fn: Callable[[Any], None]) -> None:
        try:
            for item in self._source:
                try:
                    fn(item)
                except Exception:  # a handler's bug must not stop the stream
                    log.exception("bus handler failed")
        except zenoh.ZError:
            pass  # the entity or session was closed

    def close(self) -> None:
        try:
            self._source.undeclare()
        except zenoh.ZError:
            pass


class Unanswered:
    """Questions in a row that nobody answered, and when that says a session should be opened
    afresh: after ``after`` of them, at most every ``every`` seconds. A farm once had a session
    whose queries the router delivered to every queryable but the one that should answer, for
    ten minutes, while a fresh session's were answered at once; a session whose questions go
    unanswered is cheap to replace (when the answerer is merely away, a fresh one costs nothing)."""

    def __init__(self, after: int = 3, every: float = 30.0) -> None:
        self.after, self.every = after, every
        self.count = 0
        self._last = -float("inf")

    def answered(self) -> None:
        self.count = 0

    def missed(self, now: float) -> bool:
        """One more unanswered; True when the caller should open a fresh session now."""
        self.count += 1
        if self.count < self.after or now - self._last < self.every:
            return False
        self._last, self.count = now, 0
        return True


def swap_session(old: Bus, config: BusConfig, carry: Callable[[Bus], Any] | None = None) -> tuple[Bus, Any]:
    """A fresh session in ``old``'s place (see :class:`Unanswered`): opened (BusError where it cannot
    be, ``old`` left as it was), given what must outlive the swap (``carry(new)``, e.g. a liveliness
    token declared before the old one goes: the router keeps its key alive across), then ``old``
    closed. Returns the new session and what ``carry`` returned."""
    new = Bus(config)
    carried = carry(new) if carry is not None else None
    try:
        old.close()
    except Exception:  # a session in trouble may not close cleanly: it is dropped either way
        pass
    return new, carried


class Bus:
    """One zenoh session with ANGEL's rules. Use as a context manager, or call :meth:`close`."""

    def __init__(self, config: BusConfig) -> None:
        _init_log()
        self.config = config
        try:
            self._session = zenoh.open(config.to_zenoh())
        except zenoh.ZError as e:
            raise BusError(_open_error(config, e)) from None
        self._entities: list[_Drain | Any] = []
        self._lock = threading.Lock()
        self._closed = False

    @property
    def zid(self) -> str:
        return str(self._session.zid())

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            entities, self._entities = self._entities, []
        for e in entities:
            try:
                e.close() if isinstance(e, _Drain) else e.undeclare()
            except zenoh.ZError:
                pass
        try:
            self._session.close()  # type: ignore[no-untyped-call]
        except zenoh.ZError:
            pass

    def _keep(self, entity: Any) -> Any:
        with self._lock:
            self._entities.append(entity)
        return entity

    # -- pub/sub ---------------------------------------------------------------------------
    def put(self, key: str, payload: bytes, *, attachment: bytes | None = None, telemetry: bool = False) -> None:
        """Publish. Blocks under back-pressure (never drops) unless ``telemetry``."""
        cc = zenoh.CongestionControl.DROP if telemetry else zenoh.CongestionControl.BLOCK
        try:
            self._session.put(key, payload, attachment=attachment, congestion_control=cc)
        except zenoh.ZError as e:
            raise BusError(f"put on {key}: {e}") from None

    def subscribe(self, key: str, handler: Callable[[Message], None], capacity: int = 100_000) -> None:
        """Call ``handler`` (on a daemon thread, in arrival order) for every publication on ``key``."""
        sub = self._session.declare_subscriber(key, zenoh.handlers.FifoChannel(capacity))

        def each(sample: Any) -> None:
            handler(Message(str(sample.key_expr), _bytes(sample.payload),
                            _bytes(sample.attachment) if sample.attachment is not None else None))

        self._keep(_Drain(f"sub {key}", sub, each))

    # -- queries ---------------------------------------------------------------------------
    def serve(self, key: str, handler: Callable[[Request], bytes | tuple[bytes, bytes]],
              capacity: int = 10_000, threads: int = 1) -> None:
        """Answer queries on ``key``: the handler's bytes (or ``(payload, attachment)``) are the ``ok``
        reply; an exception's text becomes an ``err`` reply (never a pickle).

        ``threads`` > 1 answers that many queries at once (each on a daemon thread of a small pool),
        so one slow request does not hold up the quick ones behind it; with 1 they are answered in
        arrival order on the drain thread."""
        queryable = self._session.declare_queryable(key, zenoh.handlers.FifoChannel(capacity))

        def answer(query: Any) -> None:
            with query:
                req = Request(str(query.key_expr), _bytes(query.payload),
                              _bytes(query.attachment) if query.attachment is not None else None,
                              str(query.parameters))
                try:
                    reply = handler(req)
                except Exception as e:  # reported to the asker as text
                    query.reply_err(f"{type(e).__name__}: {e}".encode())
                else:
                    if isinstance(reply, tuple):
                        query.reply(query.key_expr, reply[0], attachment=reply[1])
                    else:
                        query.reply(query.key_expr, reply)

        if threads <= 1:
            self._keep(_Drain(f"serve {key}", queryable, answer))
            return
        work: queue.SimpleQueue[Any] = queue.SimpleQueue()

        def pool_worker() -> None:
            while True:
                query = work.get()
                try:
                    answer(query)
                except Exception:  # a handler's bug must not stop the pool
                    log.exception("bus handler failed")

        for i in range(threads):
            threading.Thread(target=pool_worker, name=f"serve {key} #{i}", daemon=True).start()
        self._keep(_Drain(f"serve {key}", queryable, work.put))

    def query(self, key: str, payload: bytes | None = None, *, timeout: float = 10.0,
              attachment: bytes | None = None) -> list[Response]:
        """Ask ``key``; return every reply (empty if nobody serves it)."""
        try:
            replies = self._session.get(key, payload=payload, attachment=attachment, timeout=timeout)
            out = []
            for r in replies:
                if r.ok is not None:
                    s = r.ok
                    out.append(Response(str(s.key_expr), True, _bytes(s.payload),
                                        _bytes(s.attachment) if s.attachment is not None else None))
                else:
                    err = r.err
                    out.append(Response(key, False, _bytes(err.payload) if err is not None else b""))
            return out
        except zenoh.ZError as e:
            raise BusError(f"query {key}: {e}") from None

    def ask(self, key: str, payload: bytes | None = None, *, timeout: float = 10.0,
            attachment: bytes | None = None) -> bytes:
        """Ask one responder; its ``ok`` payload, or BusError with the error text / 'no reply'."""
        replies = self.query(key, payload, timeout=timeout, attachment=attachment)
        for r in replies:
            if r.ok:
                return r.payload
        if replies:
            raise BusError(f"{key}: {replies[0].text}")
        raise NoReply(f"{key}: no reply (nobody answered within {timeout:g} s: is the coordinator up?)")

    # -- presence --------------------------------------------------------------------------
    def announce(self, key: str) -> Any:
        """Declare a liveliness token: others see ``key`` alive until this session ends, or until
        the returned token is given to :meth:`withdraw`."""
        return self._keep(self._session.liveliness().declare_token(key))

    def withdraw(self, token: Any) -> None:
        """Undeclare a token from :meth:`announce`: others see its key vanish (never from a callback)."""
        with self._lock:
            if token in self._entities:
                self._entities.remove(token)
        try:
            token.undeclare()
        except zenoh.ZError:
            pass

    def alive(self, pattern: str, timeout: float = 2.0) -> list[str]:
        """Keys of live tokens matching ``pattern`` now."""
        return sorted(str(r.ok.key_expr) for r in self._session.liveliness().get(pattern, timeout=timeout)
                      if r.ok is not None)

    def watch(self, pattern: str, handler: Callable[[str, bool], None], history: bool = True) -> None:
        """Call ``handler(key, alive)`` when a matching token appears (True) or vanishes (False)."""
        sub = self._session.liveliness().declare_subscriber(pattern, zenoh.handlers.FifoChannel(10_000),
                                                            history=history)

        def each(sample: Any) -> None:
            handler(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        self._keep(_Drain(f"watch {pattern}", sub, each))


def open_router(listen: tuple[str, ...], connect: tuple[str, ...] = (), extra: dict[str, Any] | None = None) -> Bus:
    """A router session in this process (the switchboard every client connects to)."""
    return Bus(BusConfig(mode="router", listen=listen, connect=connect, lease_ms=None, extra=extra or {}))


def run_router(listen: tuple[str, ...], stop: threading.Event, connect: tuple[str, ...] = (),
               extra: dict[str, Any] | None = None) -> None:
    """Run a router until ``stop`` is set."""
    with open_router(listen, connect, extra):
        while not stop.wait(0.5):
            pass


def iter_keys(bus: Bus, pattern: str) -> Iterator[str]:  # pragma: no cover - convenience
    yield from bus.alive(pattern)
