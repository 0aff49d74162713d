"""Processes on this machine: ``angel up`` (router + coordinator) and ``angel run`` (everything, embedded).

``angel up`` starts the router as a process of its own (or adopts the one already listening
there, e.g. after the coordinator was killed), then runs the coordinator in this process. Stopped
cleanly (SIGINT/SIGTERM), it stops the router it started or adopted, by the pid in
``<runs>/router.json``.

``angel run FILE --workers N`` starts ``angel up`` and N ``angel worker`` processes on loopback,
submits, waits, and stops them all by PID — a whole farm on one machine, with the same processes
and messages as a real one.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from angel import protocol as P
from angel.client import Client
from angel.exceptions import BusError, StoreError, UsageError
from angel.router import alive, reachable, read_pidfile
from mammoth_core.atomic import atomic_write

__all__ = ["start_router", "stop_router", "serve", "free_endpoint", "StoreLease", "RouterWatch", "LocalFarm", "local_farm"]

if TYPE_CHECKING:
    from angel.coordinator import Coordinator

log = logging.getLogger("angel.up")


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def start_router(listen: tuple[str, ...], runs: Path, connect: tuple[str, ...] = (), timeout: float = 20.0,
                 extra: dict[str, object] | None = None) -> int:
    """Make sure a router listens at ``listen``: adopt ours if it is there (with the same
    configuration: a changed roster or TLS setup needs a new router), else start one. Its pid."""
    pidfile = runs / "router.json"
    info = read_pidfile(pidfile)
    config = json.dumps(extra or {}, sort_keys=True)
    digest = hashlib.sha256(config.encode()).hexdigest()
    pid = info.get("pid") if info is not None else None
    if info is not None and isinstance(pid, int) and alive(pid) and reachable(listen[0]):
        if info.get("config_sha256", hashlib.sha256(b"{}").hexdigest()) == digest:
            return pid
        stop_router(runs, pid)  # ours, but configured differently: replace it
    if reachable(listen[0]):
        raise UsageError(f"something else already listens at {listen[0]}; choose another --listen")
    runs.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "angel.router", "--pidfile", str(pidfile), "--config-json", config]
    for ep in listen:
        cmd += ["--listen", ep]
    for ep in connect:
        cmd += ["--connect", ep]
    with open(runs / "router.log", "ab") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise BusError(f"the router exited with code {proc.returncode}; see {runs / 'router.log'}")
        if reachable(listen[0]):
            return proc.pid
        time.sleep(0.05)
    raise BusError(f"the router did not start listening at {listen[0]} within {timeout:g} s")


def stop_router(runs: Path, pid: int | None) -> None:
    if pid is None:
        return
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    for _ in range(100):
        if not alive(pid):
            return
        time.sleep(0.05)
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def serve(listen: tuple[str, ...], connect: tuple[str, ...], runs: Path, lease_ms: int = 3000,
          data_roots: tuple[Path, ...] = (), router_extra: dict[str, object] | None = None,
          coord_extra: dict[str, object] | None = None, modules: bool = True,
          module_extra: dict[str, dict[str, object]] | None = None, dashboard: str | None = None,
          **limits: float) -> None:
    """``angel up``: router (unless connecting to a site's routers) + coordinator, until SIGINT/SIGTERM.

    ``modules``: start (and restart) the Executor and the NetMaker too (``angel monitor``: not).

    ``limits``: :class:`~angel.coordinator.CoordinatorSettings` fields and the Executor's (``start_timeout``,
    ``worker_silence``, ``max_crashes``, ``max_restarts``).

    ``router_extra`` / ``coord_extra``: zenoh config entries (TLS, users, access control) for the
    router and for the coordinator's own client session (``angel.security`` builds them);
    ``module_extra``: the NetMaker's and the Executor's, by name (each its own identity; without
    it, none: the loopback farm). ``dashboard``: HOST:PORT to start (and restart) ``angel
    dashboard`` on too, with a fresh token (its address is in the ready line).
    """
    from angel.coordinator import Coordinator, CoordinatorSettings

    if runs.exists() and not runs.is_dir():
        raise StoreError("cannot use this as the run store: it is not a directory", path=runs)
    try:  # a clear error now rather than a traceback from deep inside
        runs.mkdir(parents=True, exist_ok=True)
        probe = runs / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise StoreError(f"cannot use this as the run store ({e.strerror})", path=runs) from None
    stopping = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stopping.set())
    signal.signal(signal.SIGINT, lambda *_: stopping.set())
    lease = StoreLease.take(runs, stopping)  # one `angel up` serves a run store; another stands by
    if lease is None:
        return  # stopped while standing by: it touched nothing, not even the router
    fenced: str | None = None
    try:
        router = None if connect else start_router(listen, runs, extra=router_extra)
        # the coordinator reaches its own router over loopback (0.0.0.0 is no address to dial, nor a
        # name a certificate can carry)
        endpoints = connect or tuple(_local(ep) for ep in listen[:1])
        executor_limits = {k: limits.pop(k) for k in ("start_timeout", "move_cost") if k in limits}
        watches = [ModuleWatch("executor", executor_command(endpoints, runs, lease_ms=lease_ms, **executor_limits,
                                                            worker_silence=limits.get("worker_silence", 30.0)),
                               dict((module_extra or {}).get("executor", {})), halt=stopping),
                   ModuleWatch("netmaker", netmaker_command(endpoints, runs, lease_ms=lease_ms, data_roots=data_roots),
                               dict((module_extra or {}).get("netmaker", {})), halt=stopping)] if modules else []
        if dashboard is not None:
            # a token given by whoever started us (angel demo, LocalFarm), else a fresh one
            token = os.environ.pop("ANGEL_DASHBOARD_TOKEN", "") or secrets.token_urlsafe(18)
            cmd = [sys.executable, "-m", "angel.cli", "dashboard", "--listen", dashboard,
                   *sum((["--connect", ep] for ep in endpoints), [])]
            # the token goes through the environment, not argv (which every user can read in ps)
            board = ModuleWatch("dashboard", cmd, {}, halt=stopping, env={"ANGEL_DASHBOARD_TOKEN": token})
            board.url = f"http://{dashboard}/?token={token}"
            watches.append(board)
        coord = Coordinator(CoordinatorSettings(runs=runs, connect=endpoints, lease_ms=lease_ms, data_roots=data_roots,
                                                bus_extra=dict(coord_extra or {}), fence=lease.fence,
                                                **limits))  # type: ignore[arg-type]
        for w in watches:
            w.start()

        def stop_when_told() -> None:
            stopping.wait()
            coord.stop()

        threading.Thread(target=stop_when_told, daemon=True, name="up-stop").start()
        threading.Thread(target=_say_ready, args=(coord, listen, connect, endpoints, runs, watches), daemon=True,
                         name="up-ready").start()
        watch = RouterWatch(listen, runs, router, router_extra, coord.stopping) if router is not None else None
        if watch is not None:
            watch.start()
        try:
            coord.run()
        finally:
            coord.stop()
            for w in watches:
                w.stop()
            if watch is not None:
                watch.join()
                router = watch.pid
            fenced = coord.fenced
            if fenced is None:
                stop_router(runs, router)
            # else the new holder adopted the router (start_router): it is not ours to stop
    finally:
        lease.release()
    if fenced is not None:
        raise StoreError(f"{fenced}: this one stopped serving (its runs are as it last wrote them; "
                         "the new holder resumes them)", path=runs)


def _say_ready(coord: Coordinator, listen: tuple[str, ...], connect: tuple[str, ...], endpoints: tuple[str, ...],
               runs: Path, watches: list[ModuleWatch]) -> None:
    """One line once the Monitor serves: where to connect, the run store, TLS, the modules. On
    stderr too when the log goes to a file (the terminal should still see that it is up)."""
    if not coord.ready.wait(600) or coord.stopping.is_set():
        return
    deadline = time.monotonic() + 60  # and its modules serve (or say so: they may be elsewhere)
    while watches and time.monotonic() < deadline and not coord.stopping.is_set() and not (
            coord.executor.serving and coord.netmaker.module.serving):
        time.sleep(0.1)
    tls = any(ep.startswith(("tls/", "quic/")) for ep in (*listen, *connect))
    where = f"listening at {', '.join(listen)}" if listen else f"connected to {', '.join(connect)}"
    mods = "; ".join(f"{w.module} pid {w.proc.pid}" + (f" at {w.url}" if w.url else "")
                     for w in watches if w.proc is not None)
    ep = (listen or connect or endpoints)[0]
    proto, _, rest = ep.partition("/")
    host, _, port = rest.rpartition(":")
    if host in ("0.0.0.0", "[::]"):  # workers elsewhere dial this machine by its name
        ep = f"{proto}/{socket.gethostname()}:{port}"
    line = (f"angel {'up' if watches else 'monitor'} ready: {where} (TLS {'on' if tls else 'off'}), run store {runs}"
            + (f"; {mods}" if mods else "") + f"; start workers with: angel worker --connect {ep}"
            + (" --tls DIR" if tls else ""))
    log.info("%s", line)
    if any(isinstance(h, logging.FileHandler) for h in logging.getLogger().handlers):
        print(line, file=sys.stderr, flush=True)


class StoreLease:
    """The right to serve a run store: an exclusive ``flock`` on ``<runs>/coordinator.lock``, plus
    ``<runs>/coordinator.json`` saying who holds it (pid, host, since, a fencing token that grows
    with each holder). A second ``angel up`` on the same store stands by, touching nothing, and
    takes over when the first stops or dies; ``angel status`` never answers from two."""

    def __init__(self, runs: Path, fd: int, token: int, mine: dict[str, object] | None = None) -> None:
        self.runs, self.fd, self.token = runs, fd, token
        self.mine = mine if mine is not None else self.holder(runs)
        self._seen: tuple[int, int, int] | None = None  # (inode, mtime, size) of coordinator.json as we wrote it
        self._mutex = threading.Lock()

    @classmethod
    def take(cls, runs: Path, stopping: threading.Event, poll: float = 0.5) -> StoreLease | None:
        """Wait for the lease (None if ``stopping`` is set first)."""
        fd = os.open(runs / "coordinator.lock", os.O_RDWR | os.O_CREAT, 0o644)
        said = False
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if not said:
                    held = cls.holder(runs) or {}
                    log.warning("another `angel up` (pid %s on %s) serves the run store %s; standing by until it "
                                "stops", held.get("pid", "?"), held.get("host", "?"), runs)
                    said = True
            if stopping.wait(poll):
                os.close(fd)
                return None
        last = (cls.holder(runs) or {}).get("token", 0)
        token = (last if isinstance(last, int) else 0) + 1
        mine: dict[str, object] = {"pid": os.getpid(), "host": socket.gethostname(), "since": time.time(),
                                   "token": token}
        atomic_write(runs / "coordinator.json", json.dumps(mine))
        if said:
            log.info("the run store %s is free: taking over (lease %d)", runs, token)
        return cls(runs, fd, token, mine)

    def fence(self) -> str | None:
        """None while ``coordinator.json`` still names this holder; else who holds the store now.

        The flock alone cannot tell: on some network file systems it is not enforced, and a lock
        file deleted and made again lets a second ``angel up`` lock the new one. Whoever took the
        lease last wrote ``coordinator.json``; every other holder's writes are fenced off
        (:data:`angel.store.Fence`). A ``stat`` when nothing changed, so the store may call it
        before every batch of writes, from any thread.
        """
        path = self.runs / "coordinator.json"
        try:
            st = os.stat(path)
        except OSError as e:
            return f"the run store's lease file {path} is gone ({e.strerror})"
        seen = (st.st_ino, st.st_mtime_ns, st.st_size)
        with self._mutex:
            if seen == self._seen:
                return None
            now = self.holder(self.runs)
            if now == self.mine:
                self._seen = seen
                return None
        now = now or {}
        return (f"another `angel up` took the run store {self.runs} over (pid {now.get('pid', '?')} on "
                f"{now.get('host', '?')}, lease {now.get('token', '?')}; this one held lease {self.token})")

    @staticmethod
    def holder(runs: Path) -> dict[str, object] | None:
        try:
            info = json.loads((runs / "coordinator.json").read_text())
        except (OSError, ValueError):
            return None
        return info if isinstance(info, dict) else None

    def release(self) -> None:
        try:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
        finally:
            os.close(self.fd)


def executor_command(connect: tuple[str, ...], runs: Path, lease_ms: int = 3000, start_timeout: float = 60.0,
                     worker_silence: float = 30.0, move_cost: float = 10.0) -> list[str]:
    """The command line of the Executor process ``angel up`` starts (it exits when ``angel up`` is
    gone; ``--for`` names the run store it serves, so ``ps`` tells one farm's Executor from another's)."""
    cmd = [sys.executable, "-m", "angel.executor_server", "--lease-ms", str(lease_ms), "--start-timeout",
           str(start_timeout), "--worker-silence", str(worker_silence), "--move-cost", str(move_cost),
           "--config-stdin", "--parent", str(os.getpid()), "--for", str(runs)]
    for ep in connect:
        cmd += ["--connect", ep]
    return cmd


def netmaker_command(connect: tuple[str, ...], runs: Path, lease_ms: int = 3000,
                     data_roots: tuple[Path, ...] = ()) -> list[str]:
    """The command line of the NetMaker process ``angel up`` starts (it reads descriptors' data
    from the same folders the coordinator accepts)."""
    cmd = [sys.executable, "-m", "angel.netmaker_server", "--lease-ms", str(lease_ms), "--config-stdin",
           "--parent", str(os.getpid()), "--for", str(runs), "--data-dir", str(runs)]
    for root in data_roots:
        cmd += ["--data-root", str(root)]
    for ep in connect:
        cmd += ["--connect", ep]
    return cmd


class ModuleWatch(threading.Thread):
    """A module process of ``angel up`` (the Executor, the NetMaker): started, restarted whenever it exits until
    ``angel up`` stops, then stopped by pid (SIGTERM, SIGKILL after 10 s). Its output goes where
    ``angel up``'s goes; its zenoh config (credentials) reaches it on stdin."""

    def __init__(self, name: str, cmd: list[str], extra: dict[str, object],
                 halt: threading.Event | None = None, env: dict[str, str] | None = None) -> None:
        super().__init__(daemon=True, name=f"{name}-watch")
        self.module, self.cmd, self.extra, self.env = name, cmd, extra, env
        self.url = ""  # where it serves, for the ready line (the dashboard)
        self.proc: subprocess.Popen[bytes] | None = None
        self.stopping = halt or threading.Event()  # set: angel up is stopping, start nothing more
        self.lock = threading.Lock()
        self.starts = 0

    def _spawn(self) -> None:
        # a session of its own, as the router's: a Ctrl-C reaches angel up, which stops it in order
        proc = subprocess.Popen(self.cmd, stdin=subprocess.PIPE, start_new_session=True,
                                env={**os.environ, **self.env} if self.env else None)
        assert proc.stdin is not None
        proc.stdin.write(json.dumps(self.extra).encode())
        proc.stdin.close()
        self.proc = proc
        self.starts += 1

    def run(self) -> None:
        wait = 0.5
        while True:
            with self.lock:
                if self.stopping.is_set():
                    return
                if self.proc is None:
                    self._spawn()
                elif self.proc.poll() is not None:
                    code = self.proc.returncode
                    log.error("the %s (pid %d) exited with %s; starting a new one", self.module, self.proc.pid,
                              f"signal {-code}" if code < 0 else f"code {code}")
                    self._spawn()
                    assert self.proc is not None
                    log.info("%s restarted: pid %d", self.module, self.proc.pid)
                    wait = min(10.0, wait * 2)  # a module that keeps dying is not restarted in a busy loop
                else:
                    wait = 0.5
            self.stopping.wait(wait)

    def stop(self) -> None:
        with self.lock:
            self.stopping.set()
            proc = self.proc
        if proc is None or proc.poll() is not None:
            return
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


class RouterWatch(threading.Thread):
    """Restarts the router ``angel up`` started (or adopted) when it dies, at the same endpoint;
    clients reconnect to it by themselves."""

    def __init__(self, listen: tuple[str, ...], runs: Path, pid: int, extra: dict[str, object] | None,
                 stopping: threading.Event, every: float = 1.0) -> None:
        super().__init__(daemon=True, name="router-watch")
        self.listen, self.runs, self.pid, self.extra, self.stopping, self.every = listen, runs, pid, extra, stopping, every

    def run(self) -> None:
        wait = self.every
        while not self.stopping.wait(wait):
            if alive(self.pid):
                wait = self.every
                continue
            log.error("the router (pid %d) is gone; starting a new one at %s", self.pid, self.listen[0])
            try:
                self.pid = start_router(self.listen, self.runs, extra=self.extra)
                log.info("router restarted: pid %d", self.pid)
                wait = self.every
            except (BusError, UsageError, OSError) as e:
                log.error("cannot restart the router: %s (trying again)", e)
                wait = min(30.0, wait * 2)


def stop_processes(procs: list[subprocess.Popen[bytes]], timeout: float = 30.0) -> None:
    """SIGINT each process group (in order), wait up to ``timeout`` in all, then SIGKILL by PID."""
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + timeout
    for p in procs:
        try:
            p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(5)


class LocalFarm:
    """A coordinator and N workers as real processes on loopback."""

    def __init__(self, runs: Path, workers: int, endpoint: str | None = None, policy: str = "always",
                 log_dir: Path | None = None, speeds: list[float] | None = None, threads: int | None = None,
                 data_roots: tuple[Path, ...] = (), coordinator_args: tuple[str, ...] = (),
                 worker_args: tuple[str, ...] = (), dashboard: str | None = None) -> None:
        self.runs = runs
        self.dashboard = dashboard  # HOST:PORT: `angel up --dashboard` there (its address: dashboard_url)
        self.dashboard_url = ""
        self.coordinator_args = coordinator_args  # extra ``angel up`` options
        self.worker_args = worker_args  # extra ``angel worker`` options, for every worker
        self.endpoint = endpoint or free_endpoint()
        self.n_workers = workers
        self.policy = policy
        self.speeds = speeds
        self.data_roots = data_roots
        # workers sharing one machine must not oversubscribe its cores: OpenMP threads that spin
        # waiting for each other on a busy core slow tiny-net epochs down by orders of magnitude
        self.threads = threads if threads is not None else max(1, (os.cpu_count() or 1) // max(1, workers))
        self.log_dir = log_dir or runs / "logs"
        self.procs: dict[str, subprocess.Popen[bytes]] = {}

    def _spawn(self, name: str, *args: str, env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        with open(self.log_dir / f"{name}.log", "ab") as log:
            p = subprocess.Popen([sys.executable, "-m", "angel.cli", *args], stdout=log, stderr=subprocess.STDOUT,
                                 start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})})
        self.procs[name] = p
        return p

    def start(self) -> None:
        roots = sum((["--data-root", str(r)] for r in self.data_roots), [])
        board: tuple[str, ...] = ()
        env = None
        if self.dashboard is not None:
            token = secrets.token_urlsafe(18)
            board, env = ("--dashboard", self.dashboard), {"ANGEL_DASHBOARD_TOKEN": token}
            self.dashboard_url = f"http://{self.dashboard}/?token={token}"
        self._spawn("coordinator", "up", "--listen", self.endpoint, "--runs", str(self.runs), *roots,
                    *board, *self.coordinator_args, env=env)
        for i in range(self.n_workers):
            args = ["worker", "--connect", self.endpoint, "--id", f"local-{i + 1}", "--policy", self.policy,
                    "--cache-dir", str(self.runs / "worker-cache" / f"local-{i + 1}"), "--threads", str(self.threads)]
            if self.speeds is not None:
                args += ["--speed", str(self.speeds[i])]
            args += self.worker_args
            self._spawn(f"worker-{i + 1}", *args)

    def trainer_pids(self, worker_id: str | None = None) -> list[int]:
        """PIDs of this farm's Trainer processes (of ``worker_id``'s only, if given), running a
        job or waiting for one: from /proc, by their command line, which names the worker and
        this farm's endpoint (Linux; elsewhere none are found)."""
        out = []
        proc = Path("/proc")
        for d in proc.iterdir() if proc.is_dir() else ():
            if d.name.isdigit():
                try:
                    argv = (d / "cmdline").read_bytes().split(b"\0")
                except OSError:
                    continue
                if (b"workers.trainer" in argv and self.endpoint.encode() in argv
                        and (worker_id is None or worker_id.encode() in argv)):
                    out.append(int(d.name))
        return sorted(out)

    def client(self, timeout: float = 60.0) -> Client:
        c = Client((self.endpoint,), timeout=timeout)
        c.wait_for_coordinator(timeout)
        return c

    def wait_for_workers(self, client: Client, n: int | None = None, timeout: float = 60.0) -> None:
        want = self.n_workers if n is None else n
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if len(client.bus.alive(P.K_ALIVE_WORKER, timeout=1.0)) >= want:
                return
            time.sleep(0.2)
        raise BusError(f"{want} workers did not come up within {timeout:g} s; logs in {self.log_dir}")

    def stop(self) -> None:
        """SIGINT the workers and wait for them (their Trainers hand their work back to a coordinator
        still there to take it), then the coordinator; SIGKILL by PID whatever outlasts 30 s. A
        coordinator stopped at the same time would leave each Trainer retrying its release, and
        its daemon killed before it could end it."""
        workers = [p for n, p in self.procs.items() if n != "coordinator"]
        stop_processes(workers, timeout=30.0)
        if "coordinator" in self.procs:
            stop_processes([self.procs["coordinator"]], timeout=30.0)
        stop_router(self.runs, _router_pid(self.runs))


def _local(endpoint: str) -> str:
    """``tcp/0.0.0.0:P`` -> ``tcp/127.0.0.1:P``; ``tls/0.0.0.0:P`` -> ``tls/localhost:P``; others unchanged."""
    proto, _, addr = endpoint.partition("/")
    host, _, port = addr.rpartition(":")
    if host.strip("[]") in ("0.0.0.0", "::", ""):
        return f"{proto}/{'localhost' if proto == 'tls' else '127.0.0.1'}:{port}"
    return endpoint


def _router_pid(runs: Path) -> int | None:
    info = read_pidfile(runs / "router.json")
    pid = info.get("pid") if info else None
    return pid if isinstance(pid, int) else None


@contextmanager
def local_farm(runs: Path, workers: int, **kw: object) -> Iterator[LocalFarm]:
    farm = LocalFarm(runs, workers, **kw)  # type: ignore[arg-type]
    farm.start()
    try:
        yield farm
    finally:
        farm.stop()


def run_file(path: Path, workers: int, runs: Path, on_update: Callable[[P.StatusReply], None] | None = None,
             timeout: float | None = None) -> tuple[str, P.StatusReply]:
    """``angel run``: a local farm, one submission, waited for. Returns (run id, final status)."""
    with local_farm(runs, workers) as farm:
        client = farm.client()
        try:
            farm.wait_for_workers(client)
            reply = client.submit(path)
            if not reply.ok or reply.run_id is None:
                raise UsageError("descriptor rejected:\n" + "\n".join(reply.errors))
            final = client.wait(reply.run_id, on_update=on_update, timeout=timeout)
            return reply.run_id, final
        finally:
            client.close()
