"""``angel dashboard``: the User Interface module (thesis B 2.1.5) as a live web page.

Its own process, a client of the farm like any other (it asks the Monitor over Zenoh, as
``angel status`` does, and reads nothing behind its back): a poller keeps the latest status, the
page is pushed updates (server-sent events), and actions (kill, restart, submit) go to the
Monitor as the CLI sends them.

* :class:`DashboardView` -- pure: the latest status as the page needs it (runs, workers, modules,
  every net's row, each net's curve as its live test errors arrived), paged, sorted and filtered
  nets, a stage's fitness surface (mean test error over hidden units x epochs) as it grows;
* :func:`make_app` -- the Starlette app: the page and its one local script (plotly.js, from the
  installed plotly: no asset from outside the machine), the JSON API, the event stream;
* :class:`Poller` -- the thread that asks the Monitor: the light status every second, every net's
  row at a pace that follows what a full status costs (2 s at least; 5 times its time at most);
* :func:`serve` -- all of it under uvicorn.

Actions need the dashboard's token (``X-Angel-Token``), printed in its ready line as part of the
page's address; the page keeps it for the session. It listens on loopback unless told otherwise;
with TLS on, it acts under the identity it was given (an operator's, to kill and restart).
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import re
import secrets
import threading
import time
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["DashboardView", "Poller", "make_app", "serve", "hidden_of", "MAX_POINTS"]

log = logging.getLogger("angel.dashboard")

MAX_POINTS = 400  # curve points kept per net (older ones thinned, every other one, when it fills)
SURFACE_BINS = 40  # epoch columns of a live surface
_ARCH = re.compile(r"^\d+(?:-\d+)+$")
_SORTS = ("net_id", "stage", "state", "epoch", "best_test_error", "test_error", "worker", "moves", "updated")


OrderKey = tuple[str | None, str, bool, str, str]  # a page's run, sort column, descending, text and state filters


def hidden_of(net_id: str) -> int | None:
    """A net's first hidden layer's units, from its id (``stage/.../1024-3-11/lr0.1/r0``)."""
    for part in net_id.split("/"):
        if _ARCH.match(part):
            layers = part.split("-")
            return int(layers[1]) if len(layers) > 2 else 0
    return None


@dataclass
class DashboardView:
    """The farm as the page shows it, from the Monitor's status replies (as JSON objects)."""

    max_points: int = MAX_POINTS
    overview: dict[str, Any] = field(default_factory=dict)  # coordinator, runs, workers, modules
    nets: dict[tuple[str, str], dict[str, Any]] = field(default_factory=dict)  # (run, net) -> row
    # each net's curve: its epochs and its test errors there, as two lists (cheap to gather)
    curves: dict[tuple[str, str], tuple[list[int], list[float]]] = field(default_factory=dict)
    version: int = 0  # bumps with every change the page should hear of
    nets_version: int = 0
    _order: dict[tuple[object, ...], list[tuple[str, str]]] = field(default_factory=dict, repr=False)
    _surfaces: dict[tuple[str, str], tuple[int, dict[str, Any]]] = field(default_factory=dict, repr=False)
    _hidden: dict[str, int | None] = field(default_factory=dict, repr=False)  # net id -> hidden units
    asked: dict[OrderKey, None] = field(default_factory=dict, repr=False)  # the orders pages asked for lately

    def take_overview(self, reply: dict[str, Any], *, tell: bool = True) -> None:
        self.overview = {k: reply.get(k) for k in ("coordinator", "runs", "workers", "modules")}
        if tell:
            self.tell()

    def take_nets(self, rows: list[dict[str, Any]], *, tell: bool = True) -> None:
        """Every net's row (a full status): rows replace what was there; a new (epoch, test error)
        is a point of the net's curve. ``tell``: the page hears of it now (else at :meth:`tell`)."""
        nets, curves, cap = self.nets, self.curves, self.max_points
        for r in rows:
            key = (r["run_id"], r["net_id"])
            nets[key] = r
            e, err = r.get("epoch"), r.get("test_error")
            if type(e) is int and isinstance(err, float) and math.isfinite(err):
                c = curves.get(key)
                if c is None:
                    curves[key] = ([e], [err])
                elif e > c[0][-1]:
                    c[0].append(e)
                    c[1].append(err)
                    if len(c[0]) > cap:  # thin the middle: the first and the latest stay
                        del c[0][1:-1:2], c[1][1:-1:2]
        self.nets_version += 1
        self._order.clear()
        if tell:
            self.tell()

    def tell(self) -> None:
        """Let the page know something changed (the event stream sends an update)."""
        self.version += 1

    def page(self, run: str | None = None, offset: int = 0, limit: int = 100, sort: str = "updated",
             desc: bool = True, text: str = "", state: str = "") -> dict[str, Any]:
        """A page of net rows, sorted and filtered (``text``: in the id or stage; ``state``)."""
        sort = sort if sort in _SORTS else "updated"
        asked: OrderKey = (run, sort, desc, text, state)
        key = (*asked, self.nets_version)
        self.asked.pop(asked, None)
        self.asked[asked] = None  # most recent last: the poller sorts these ahead of the next request
        while len(self.asked) > 8:
            self.asked.pop(next(iter(self.asked)))
        order = self._order.get(key)
        if order is None:
            want = text.lower()
            keys = [k for k, r in self.nets.items() if (run is None or k[0] == run)
                    and (not state or r.get("state") == state)
                    and (not want or want in k[1].lower() or want in str(r.get("stage", "")).lower())]
            present = [k for k in keys if self.nets[k].get(sort) is not None]
            absent = [k for k in keys if self.nets[k].get(sort) is None]
            present.sort(key=lambda k: (self.nets[k][sort], k[1]), reverse=desc)
            order = present + sorted(absent, key=lambda k: k[1])  # no value: last, whichever way
            if len(self._order) > 64:
                self._order.clear()
            self._order[key] = order
        limit = max(1, min(limit, 1000))
        offset = max(0, offset)
        return {"total": len(order), "offset": offset, "limit": limit, "sort": sort, "desc": desc,
                "rows": [self.nets[k] for k in order[offset : offset + limit]]}

    def curve(self, run: str, net: str) -> dict[str, Any]:
        epochs, errors = self.curves.get((run, net), ([], []))
        return {"run_id": run, "net_id": net, "epochs": list(epochs), "test_error": list(errors)}

    def surface(self, run: str, stage: str) -> dict[str, Any]:
        """Mean test error over hidden units x epochs of a stage's nets, as their curves have
        arrived: at each epoch column, each net's latest point at or before it (a net not yet
        there is left out of that column's mean). Kept until the next full status
        (:meth:`surfaces` makes them all at once)."""
        got = self._surfaces.get((run, stage))
        if got is None or got[0] != self.nets_version:
            got = (self.nets_version, self._surface(run, stage))
            self._surfaces[run, stage] = got
        return got[1]

    def surfaces(self, orders: Sequence[OrderKey] = ()) -> None:
        """Make every run's stages' surfaces now, and the nets' orders in ``orders`` (the pages'
        recent requests): the poller, after a full status, so that the page's requests find them
        made."""
        for run, stage in {(k[0], str(r.get("stage"))) for k, r in self.nets.items()}:
            self.surface(run, stage)
        for o in orders:
            self.page(o[0], 0, 1, o[1], o[2], o[3], o[4])

    def _surface(self, run: str, stage: str) -> dict[str, Any]:
        import numpy as np

        hidden_of_net: list[int] = []
        starts: list[int] = []
        epochs_l: list[int] = []
        values_l: list[float] = []
        known = self._hidden
        for key, net_row in self.nets.items():
            if key[0] != run or net_row.get("stage") != stage:
                continue
            net = key[1]
            h = known[net] if net in known else known.setdefault(net, hidden_of(net))
            c = self.curves.get(key)
            if h is None or c is None:
                continue
            hidden_of_net.append(h)
            starts.append(len(epochs_l))
            epochs_l += c[0]
            values_l += c[1]
        if not hidden_of_net:
            return {"run_id": run, "stage": stage, "hidden": [], "epochs": [], "z": [], "nets": 0}
        n = len(hidden_of_net)
        ep = np.asarray(epochs_l, dtype=np.int64)
        val = np.asarray(values_l, dtype=np.float64)
        start = np.asarray(starts, dtype=np.int64)
        end = np.append(start[1:], len(ep))
        top = int(ep[end - 1].max())
        if top <= 0:
            return {"run_id": run, "stage": stage, "hidden": [], "epochs": [], "z": [], "nets": 0}
        step = max(1, math.ceil(top / SURFACE_BINS))
        cols = list(range(0, top + 1, step))
        if cols[-1] != top:
            cols.append(top)
        edges = np.asarray(cols, dtype=np.int64)
        # each net's points are one ascending run of a single sorted key: net index, then epoch
        owner = np.repeat(np.arange(n, dtype=np.int64), end - start)
        span = int(max(top, int(ep.max())) + 2)
        keys = owner * span + ep
        q = (np.arange(n, dtype=np.int64)[:, None] * span + edges[None, :]).ravel()
        idx = np.searchsorted(keys, q, side="right") - 1
        ok = (idx >= 0) & (owner[np.clip(idx, 0, None)] == np.repeat(np.arange(n), len(cols)))
        at = np.where(ok, val[np.clip(idx, 0, None)], np.nan).reshape(n, len(cols))
        hid = np.asarray(hidden_of_net)
        hidden = sorted(set(hidden_of_net))
        z: list[list[float | None]] = []
        for h in hidden:
            block = at[hid == h]
            counts = (~np.isnan(block)).sum(axis=0)
            sums = np.nansum(block, axis=0)
            z.append([float(s / c) if c else None for s, c in zip(sums, counts)])
        return {"run_id": run, "stage": stage, "hidden": hidden, "epochs": cols, "z": z, "nets": n}


class Poller(threading.Thread):
    """Asks the Monitor for the status: the light one every ``every`` seconds, every net's row at
    a pace that follows what that costs. ``ask(nets)`` returns a status reply's JSON object."""

    def __init__(self, view: DashboardView, lock: threading.Lock, ask: Callable[[bool], dict[str, Any]],
                 every: float = 1.0) -> None:
        super().__init__(daemon=True, name="dashboard-poller")
        self.view, self.lock, self.ask, self.every = view, lock, ask, every
        self.stopping = threading.Event()
        self.full_seconds = 0.0  # what the last full status took
        self.error: str | None = None  # the last failure to reach the Monitor (None: reached)

    def run(self) -> None:
        next_full = 0.0
        while not self.stopping.is_set():
            t0 = time.monotonic()
            try:
                full = t0 >= next_full
                reply = self.ask(full)
                took = time.monotonic() - t0
                with self.lock:
                    self.view.take_overview(reply, tell=not full)
                    if full:
                        self.view.take_nets(reply.get("nets") or [], tell=False)
                if full:  # this thread alone changes the view: it reads it without the lock
                    with self.lock:
                        orders = list(self.view.asked)
                    made = DashboardView(nets=self.view.nets, curves=self.view.curves,
                                         nets_version=self.view.nets_version, _hidden=self.view._hidden)
                    made.surfaces(orders)
                    with self.lock:
                        for k, v in made._surfaces.items():
                            had = self.view._surfaces.get(k)
                            if had is None or had[0] < v[0]:  # not one a request made older
                                self.view._surfaces[k] = v
                        for k2, o in made._order.items():
                            self.view._order.setdefault(k2, o)
                        # the page hears of it once its surfaces are made: its requests then find
                        # this thread asleep, not holding the interpreter for them
                        self.view.tell()
                if full:
                    self.full_seconds = took
                    next_full = time.monotonic() + max(2.0 * self.every, 5 * took)
                self.error = None
            except Exception as e:  # the Monitor away, restarting: say so on the page, keep asking
                if self.error is None:
                    log.warning("cannot reach the Monitor: %s", e)
                self.error = str(e)[:300]
                with self.lock:
                    self.view.version += 1
            self.stopping.wait(max(0.05, self.every - (time.monotonic() - t0)))


def make_app(view: DashboardView, lock: threading.Lock, token: str, *, kill: Callable[[str, str | None], Any],
             restart: Callable[[str, str | None], Any], submit: Callable[[str, str], Any],
             poller: Poller | None = None) -> Any:
    """The Starlette app over ``view``; ``kill``/``restart``/``submit`` carry out actions (they
    return a ``SimpleReply``/``SubmitReply``-like object with ``ok`` and ``message``/``errors``)."""
    from starlette.applications import Starlette
    from starlette.requests import Request
    from starlette.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
    from starlette.concurrency import run_in_threadpool
    from starlette.routing import Route

    from angel.dashboard_page import PAGE

    plotly_js: list[bytes] = []

    def _json(data: object, status: int = 200) -> Response:
        return Response(json.dumps(data, allow_nan=False, default=_none), status_code=status,
                        media_type="application/json")

    def _allowed(request: Request) -> bool:
        return secrets.compare_digest(request.headers.get("x-angel-token", ""), token)

    async def index(_: Request) -> Response:
        return HTMLResponse(PAGE)

    async def plotly(_: Request) -> Response:
        if not plotly_js:
            from plotly.offline import get_plotlyjs  # type: ignore[import-untyped,import-not-found,unused-ignore]

            plotly_js.append(get_plotlyjs().encode())
        return Response(plotly_js[0], media_type="text/javascript",
                        headers={"cache-control": "max-age=86400"})

    async def status(_: Request) -> Response:
        with lock:
            body = dict(view.overview)
        body["dashboard"] = {"error": poller.error if poller else None,
                             "full_status_seconds": poller.full_seconds if poller else None,
                             "nets": len(view.nets)}
        return _json(body)

    async def nets(request: Request) -> Response:
        q = request.query_params
        try:
            offset, limit = int(q.get("offset", 0)), int(q.get("limit", 100))
        except ValueError:
            return _json({"error": "offset and limit are whole numbers"}, 400)
        with lock:
            out = view.page(q.get("run") or None, offset, limit, q.get("sort", "updated"),
                            q.get("desc", "1") not in ("0", "false"), q.get("q", ""), q.get("state", ""))
        return _json(out)

    async def curve(request: Request) -> Response:
        with lock:
            return _json(view.curve(request.query_params.get("run", ""), request.query_params.get("net", "")))

    async def surface(request: Request) -> Response:
        with lock:
            return _json(view.surface(request.query_params.get("run", ""), request.query_params.get("stage", "")))

    async def events(request: Request) -> Response:
        async def stream() -> AsyncIterator[bytes]:
            seen = -1
            yield b"retry: 2000\n\n"
            while not await request.is_disconnected():
                with lock:
                    v, nv = view.version, view.nets_version
                if v != seen:
                    seen = v
                    data = json.dumps({"version": v, "nets_version": nv, "error": poller.error if poller else None})
                    yield f"event: update\ndata: {data}\n\n".encode()
                await asyncio.sleep(0.05)

        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={"cache-control": "no-cache", "x-accel-buffering": "no"})

    async def act(request: Request) -> Response:
        if not _allowed(request):
            return _json({"ok": False, "message": "this needs the dashboard's token (see its ready line)"}, 403)
        try:
            body = await request.json()
        except ValueError:
            return _json({"ok": False, "message": "the body is not JSON"}, 400)
        action = request.path_params["action"]
        try:
            if action in ("kill", "restart"):
                net = body.get("net")
                if not isinstance(net, str) or not net:
                    return _json({"ok": False, "message": "name a net"}, 400)
                run = body.get("run") if isinstance(body.get("run"), str) else None
                # a request to the Monitor waits for its answer: on a thread, not the page's event loop
                reply = await run_in_threadpool(kill if action == "kill" else restart, net, run)
                return _json({"ok": bool(reply.ok), "message": str(getattr(reply, "message", ""))},
                             200 if reply.ok else 409)
            text, name = body.get("descriptor"), body.get("filename") or "dashboard.yaml"
            if not isinstance(text, str) or not isinstance(name, str):
                return _json({"ok": False, "errors": ["send the descriptor's text"]}, 400)
            problems = await run_in_threadpool(_check, text, name)
            if problems:
                return _json({"ok": False, "errors": problems}, 422)
            reply = await run_in_threadpool(submit, text, name)
            if not reply.ok:
                return _json({"ok": False, "errors": [{"message": e} for e in reply.errors]}, 422)
            return _json({"ok": True, "run_id": reply.run_id})
        except Exception as e:  # the Monitor away: the page says so, the dashboard stays up
            return _json({"ok": False, "message": f"the Monitor did not answer: {str(e)[:300]}"}, 503)

    return Starlette(routes=[
        Route("/", index), Route("/assets/plotly.js", plotly), Route("/api/status", status), Route("/api/nets", nets),
        Route("/api/curve", curve), Route("/api/surface", surface), Route("/api/events", events),
        Route("/api/{action:str}", act, methods=["POST"]),
    ])


def _none(x: object) -> None:
    return None  # a value JSON cannot hold (NaN is already null in the Monitor's rows)


def _check(text: str, filename: str) -> list[dict[str, Any]]:
    """A descriptor's problems, each with its line and field, before the Monitor sees it."""
    from angel.descriptor import loads
    from angel.exceptions import DescriptorError

    try:
        loads(text, file=filename)
    except DescriptorError as e:
        return [{"line": p.line, "field": p.path, "message": p.message} for p in e.problems]
    return []


@dataclass
class Served:
    """A dashboard's address and token (what its ready line prints)."""

    url: str
    token: str


def serve(connect: tuple[str, ...], listen: str = "127.0.0.1:8470", *, extra: dict[str, object] | None = None,
          base_dir: Path | None = None, token: str | None = None,
          ready: Callable[[Served], None] | None = None) -> None:
    """Run the dashboard until SIGTERM/SIGINT: a client of the router(s) at ``connect``."""
    import uvicorn

    from angel import protocol as P
    from angel.client import Client

    host, _, port = listen.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--listen {listen!r}: expected HOST:PORT, e.g. 127.0.0.1:8470")
    client = Client(connect, timeout=30, extra=extra)
    view, lock = DashboardView(), threading.Lock()
    token = token or secrets.token_urlsafe(18)
    base = (base_dir or Path.cwd()).resolve()

    def ask(nets: bool) -> dict[str, Any]:
        import pydantic_core

        raw = client._rpc(P.StatusRequest(nets=nets))
        out: dict[str, Any] = pydantic_core.from_json(raw)  # twice as fast as json.loads on 50,000 rows
        return out

    def submit(text: str, name: str) -> P.SubmitReply:
        msg = P.Submit(descriptor=text, filename=name, base_dir=str(base))
        return P.SubmitReply.model_validate_json(client._rpc(msg, timeout=120))

    poller = Poller(view, lock, ask)
    app = make_app(view, lock, token, kill=lambda n, r: client.kill(n, r), restart=lambda n, r: client.restart(n, r),
                   submit=submit, poller=poller)
    config = uvicorn.Config(app, host=host, port=int(port), log_level="warning", access_log=False, lifespan="off")
    server = uvicorn.Server(config)
    poller.start()
    url = f"http://{host if ':' not in host else '[' + host + ']'}:{port}/"

    async def main() -> None:
        task = asyncio.create_task(server.serve())
        while not server.started and not task.done():
            await asyncio.sleep(0.05)
        if server.started and ready is not None:
            ready(Served(url, token))
        await task

    try:
        asyncio.run(main())
    finally:
        poller.stopping.set()
        client.close()
