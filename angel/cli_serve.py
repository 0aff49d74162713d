"""The verbs that start the farm's long-running processes: ``angel up``, ``angel monitor``,
``angel executor``, ``angel netmaker`` and ``angel worker`` (with the machine owner's
``angel worker pause`` / ``angel worker resume``). A thin Typer shell over :mod:`angel.local`,
the module servers and :mod:`workers.daemon`; ``angel.cli`` registers them::

    app.command("up")(up_command)
    app.add_typer(worker_app, name="worker")

Bad input (an unreadable security file, a bad policy or worker id, a log file that cannot be
opened) prints one ``error:`` line on stderr and exits 2, never a traceback.
"""

from __future__ import annotations

import os
import re
import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal

import typer

from angel.cli_common import (Connect, LogFile, LogJson, LogLevel, PasswordFile, SecurityFile, Tls, User, _endpoints,
                              _fail, _logging, _operator_extra, _security)
from angel.exceptions import AngelError
from mammoth_core.atomic import atomic_write

if TYPE_CHECKING:
    from angel.module_server import ModuleServer

__all__ = ["executor_command", "monitor_command", "netmaker_command", "up_command", "worker_app"]

# the options of the coordinator and its modules (the ones the client verbs share are in angel.cli_common)
StartTimeout = Annotated[float, typer.Option(
    "--start-timeout", min=1, help="Seconds a worker has to confirm a start before the job goes elsewhere.")]
WorkerSilence = Annotated[float, typer.Option(
    "--worker-silence", min=1, help="Seconds without a status report after which a worker counts as gone.")]
RunsDir = Annotated[Path, typer.Option("--runs", help="Run store directory.")]
DataRoots = Annotated[list[Path] | None, typer.Option(
    "--data-root", metavar="DIR", help="Folders submitted descriptors may read NPZ files from (default: here).")]
MaxCrashes = Annotated[int, typer.Option(
    "--max-crashes", min=1, help="Trainer crashes (error exits, not signals) after which a job's nets fail.")]
MaxRestarts = Annotated[int, typer.Option(
    "--max-restarts", min=0, help="Restarts of a job whose Trainer vanished before its nets fail.")]
SnapshotSeconds = Annotated[float, typer.Option(
    "--snapshot-seconds", min=0.1, help="Seconds of training between snapshots of nets whose descriptor sets no "
    "checkpoint_every: what a lost machine can cost.")]


def up_command(
    listen: Annotated[list[str] | None, typer.Option(
        "--listen", metavar="ENDPOINT", help="Where the router listens (default tcp/127.0.0.1:7447, loopback only).")] = None,
    connect: Connect = None,
    runs: RunsDir = Path("runs"),
    data_root: DataRoots = None,
    tls: Tls = None,
    security: SecurityFile = None,
    start_timeout: StartTimeout = 60.0,
    worker_silence: WorkerSilence = 30.0,
    max_crashes: MaxCrashes = 3,
    max_restarts: MaxRestarts = 10,
    snapshot_seconds: SnapshotSeconds = 30.0,
    dashboard: Annotated[str | None, typer.Option(
        "--dashboard", metavar="HOST:PORT", help="Also start the dashboard (angel dashboard) there, e.g. 127.0.0.1:8470; "
                                                 "its address and token are in the ready line.", show_default=False)] = None,
    log_level: LogLevel = None,
    log_file: LogFile = None,
    log_json: LogJson = False,
) -> None:
    """Start the coordinator: a Zenoh router plus the NetMaker, Executor, Monitor and run store.

    It listens only where told (default loopback). A larger site may instead --connect it to its
    own zenohd routers. Restarted on the same --runs, it resumes every unfinished run.
    """
    from angel.client import DEFAULT_ENDPOINT
    from angel.local import serve

    _logging(log_level, log_file, log_json)
    from angel.security import client_config, open_endpoints_warning, router_config, secure_endpoints

    sec = _security(tls, security, None, None)
    eps = tuple(listen or ([] if connect else [DEFAULT_ENDPOINT]))
    if sec is not None:
        eps = secure_endpoints(eps, sec)
    warning = open_endpoints_warning(eps, tls=sec is not None and sec.tls is not None)
    if warning:
        typer.echo(f"warning: {warning}", err=True)
    if dashboard is not None and sec is not None:
        _fail("--dashboard with TLS: the dashboard acts as an operator; start it with its own identity: "
              "angel dashboard --tls DIR --user OPERATOR ...")
    if dashboard is not None and not re.fullmatch(r"\[?[A-Za-z0-9.:-]+\]?:\d+", dashboard):
        _fail(f"--dashboard {dashboard!r}: expected HOST:PORT, e.g. 127.0.0.1:8470")
    try:
        serve(eps, tuple(connect or ()), runs, data_roots=tuple(p.resolve() for p in data_root or [Path.cwd()]),
              dashboard=dashboard,
              router_extra=router_config(sec, eps) if sec is not None else None,
              coord_extra=client_config(sec, "coordinator") if sec is not None else None,
              module_extra={m: client_config(sec, m) for m in ("netmaker", "executor")} if sec is not None else None,
              start_timeout=start_timeout, worker_silence=worker_silence, max_crashes=max_crashes,
              max_restarts=max_restarts, snapshot_seconds=snapshot_seconds)
    except AngelError as e:
        _fail(str(e))


def monitor_command(
    connect: Annotated[list[str], typer.Option(
        "--connect", metavar="ENDPOINT", help="The site's router(s) the modules meet at (required).")],
    runs: RunsDir = Path("runs"),
    data_root: DataRoots = None,
    tls: Tls = None,
    security: SecurityFile = None,
    worker_silence: WorkerSilence = 30.0,
    max_crashes: MaxCrashes = 3,
    max_restarts: MaxRestarts = 10,
    snapshot_seconds: SnapshotSeconds = 30.0,
    log_level: LogLevel = None,
    log_file: LogFile = None,
    log_json: LogJson = False,
) -> None:
    """Run a Monitor on its own: the run store, the CLI's requests and every net's and job's record.

    For a site that puts its modules on different machines: it starts no router, NetMaker or
    Executor (start those with angel netmaker and angel executor, at the same --connect). One
    Monitor serves a run store; a second on the same store stands by until the first stops.
    """
    from angel.local import serve

    _logging(log_level, log_file, log_json)
    extra = _module_setup(tls, security, "coordinator")
    try:
        serve((), _endpoints(connect, _security(tls, security, None, None)), runs,
              data_roots=tuple(p.resolve() for p in data_root or [Path.cwd()]), coord_extra=extra or None,
              modules=False, worker_silence=worker_silence, max_crashes=max_crashes, max_restarts=max_restarts,
              snapshot_seconds=snapshot_seconds)
    except AngelError as e:
        _fail(str(e))


def executor_command(
    connect: Connect = None,
    tls: Tls = None,
    security: SecurityFile = None,
    start_timeout: StartTimeout = 60.0,
    worker_silence: WorkerSilence = 30.0,
    move_cost: Annotated[float, typer.Option(
        "--move-cost", min=0, help="Seconds a move to a faster machine costs (checkpoint, data, start).")] = 10.0,
    log_level: LogLevel = None,
    log_file: LogFile = None,
    log_json: LogJson = False,
) -> None:
    """Run an Executor on its own (angel up starts one itself): the machine queue and placements.

    For a site that puts its modules on different machines. Several may run: the oldest serves,
    the others stand by and take over when it stops.
    """
    from angel.executor_server import ExecutorServer, ExecutorSettings

    _logging(log_level, log_file, log_json)
    extra = _module_setup(tls, security, "executor")
    _run_module(lambda: ExecutorServer(ExecutorSettings(connect=_endpoints(connect, _security(tls, security, None, None)),
                                                        start_timeout=start_timeout, worker_silence=worker_silence,
                                                        move_cost=move_cost, bus_extra=extra)))


def netmaker_command(
    connect: Connect = None,
    tls: Tls = None,
    security: SecurityFile = None,
    data_root: Annotated[list[Path] | None, typer.Option(
        "--data-root", help="A folder descriptors may read NPZ files from (repeat; default: this folder). "
                            "The same folders as the coordinator's.")] = None,
    data_dir: Annotated[Path, typer.Option(
        "--data-dir", help="Where it keeps the data sets it makes (data/) and its harvest cache (harvests/).")
    ] = Path("netmaker-data"),
    log_level: LogLevel = None,
    log_file: LogFile = None,
    log_json: LogJson = False,
) -> None:
    """Run a NetMaker on its own (angel up starts one itself): it chooses, makes and bundles nets.

    For a site that puts its modules on different machines (it reads each run's data files where
    the descriptor names them: the same machine, or a shared file system). Several may run: the
    oldest serves, the others stand by and take over when it stops.
    """
    from angel.netmaker_server import NetMakerServer, NetMakerSettings

    _logging(log_level, log_file, log_json)
    extra = _module_setup(tls, security, "netmaker")
    roots = tuple(p.resolve() for p in data_root or [Path.cwd()])
    _run_module(lambda: NetMakerServer(NetMakerSettings(connect=_endpoints(connect, _security(tls, security, None, None)),
                                                        data_dir=data_dir, data_roots=roots, bus_extra=extra)))


def _module_setup(tls: Path | None, security: Path | None,
                  role: Literal["coordinator", "netmaker", "executor"]) -> dict[str, object]:
    """The zenoh config entries of a module started by hand: its own identity (``coordinator``
    for the Monitor, ``netmaker``, ``executor``) and certificate."""
    sec = _security(tls, security, None, None)
    if sec is None:
        return {}
    from angel.security import SecurityError, client_config

    try:
        return client_config(sec, role)
    except SecurityError as e:
        _fail(str(e))


def _run_module(make: Callable[[], ModuleServer]) -> None:
    import signal

    try:
        server = make()
    except AngelError as e:
        _fail(str(e))
    signal.signal(signal.SIGTERM, lambda *_: server.stop())
    signal.signal(signal.SIGINT, lambda *_: server.stop())
    server.run()


worker_app = typer.Typer(help="The worker daemon for a spare machine, and its owner's pause/resume.",
                         invoke_without_command=True)


@worker_app.callback()
def worker(
    ctx: typer.Context,
    connect: Connect = None,
    slots: Annotated[int, typer.Option("--slots", min=1, help="Jobs (Trainers) at once.")] = 1,
    policy: Annotated[str, typer.Option("--policy", help="When this machine may be used: always, desktop, "
                                        "no-user, idle:15, load:0.5, schedule:mon-fri 19:00-07:00,sat-sun, ...")] = "always",
    worker_id: Annotated[str | None, typer.Option("--id", help="Worker id (default: host name and pid).")] = None,
    cache_dir: Annotated[Path | None, typer.Option("--cache-dir", help="Data cache and pause flag directory.")] = None,
    speed: Annotated[float | None, typer.Option("--speed", hidden=True, help="Declare a speed instead of measuring.")] = None,
    threads: Annotated[int, typer.Option("--threads", min=0, help="Torch threads per Trainer (0, the default: the cores other processes leave free, shared by the slots, followed as the load changes).")] = 0,
    device: Annotated[list[str] | None, typer.Option("--device", help="A device to train on, its own slots and speed: cpu, cuda:0, ... (repeat; default: the CPU and every CUDA GPU).")] = None,
    fake_device: Annotated[list[str] | None, typer.Option("--fake-device", hidden=True, metavar="NAME:SPEED", help="Tests: a slot named NAME that trains on the CPU at a declared speed.")] = None,
    trainer_jobs: Annotated[int, typer.Option("--trainer-jobs", min=1, help="Jobs one Trainer process takes before a fresh one replaces it (it also retires once it has grown 1 GiB); 1: a new process for every job.")] = 100,
    prefetch: Annotated[bool, typer.Option("--prefetch/--no-prefetch", help="Fetch the data sets of the jobs next in the queue into the cache while a job trains (off: only what each job needs, when it starts; for a metered link).")] = True,
    tls: Tls = None,
    security: SecurityFile = None,
    user: User = None,
    password_file: PasswordFile = None,
    log_level: LogLevel = None,
    log_file: LogFile = None,
    log_json: LogJson = False,
) -> None:
    """Run the worker daemon: announce this machine, measure its speed, train what it is given."""
    if ctx.invoked_subcommand is not None:
        return
    from workers import idle
    from workers.daemon import WorkerSettings, default_cache_dir, main as run_worker

    fakes: list[tuple[str, float]] = []
    for f in fake_device or []:
        name, _, value = f.partition(":")
        try:
            fakes.append((name, float(value)))
        except ValueError:
            _fail(f"--fake-device {f!r}: expected NAME:SPEED")
    from angel.protocol import DeviceSlot

    for name in [*(device or []), *(n for n, _ in fakes)]:
        try:
            DeviceSlot(device=name, speed=1.0, slots=1)
        except ValueError:
            _fail(f"--device {name!r}: a device is cpu, cuda:N or another lower-case name")
    if device:  # a typo is told now, not once the bus is up and the speed measured
        import torch

        for name in device:
            try:
                torch.device(name)
            except RuntimeError:
                _fail(f"--device {name!r}: torch knows no such device (cpu, cuda:0, ...)")
    _logging(log_level, log_file, log_json)
    try:
        idle.parse_policy(policy)
    except ValueError as e:
        _fail(str(e))
    sec = _security(tls, security, user, password_file)
    extra: dict[str, object] = {}
    wid = worker_id
    if sec is not None:
        from angel.security import client_config, worker_id_from

        wid = wid or worker_id_from(sec)
    wid = wid or f"{socket.gethostname()}-{os.getpid()}"
    import re

    if not re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}", wid):
        _fail(f"--id {wid!r}: use letters, digits, '_', '.' and '-' (it becomes part of bus keys)")
    if sec is not None:
        try:
            extra = client_config(sec, "worker", wid)
        except AngelError as e:
            _fail(str(e))
    settings = WorkerSettings(connect=_endpoints(connect, sec), worker_id=wid, slots=slots, policy=policy,
                              cache_dir=cache_dir or default_cache_dir(), speed=speed, threads=threads,
                              trainer_jobs=trainer_jobs, devices=tuple(device or ()), fake_devices=tuple(fakes),
                              bus_extra=extra, prefetch=prefetch)
    try:
        run_worker(settings)
    except (AngelError, ValueError) as e:
        _fail(str(e))


def _flag_dirs(worker_id: str | None, cache_dir: Path | None) -> list[Path]:
    from workers.daemon import default_cache_dir, state_dir

    root = (cache_dir or default_cache_dir()) / "workers"
    if worker_id:
        return [state_dir(worker_id, cache_dir or default_cache_dir())]
    return sorted(p for p in root.glob("*") if p.is_dir()) if root.exists() else []


@worker_app.command("pause")
def worker_pause(
    worker_id: Annotated[str | None, typer.Option("--id", help="Only this worker (default: all on this machine).")] = None,
    cache_dir: Annotated[Path | None, typer.Option("--cache-dir")] = None,
) -> None:
    """The owner needs the machine: running work is checkpointed and moved, nothing new starts."""
    dirs = _flag_dirs(worker_id, cache_dir)
    if not dirs:
        _fail("no worker has run on this machine (nothing to pause)")
    for d in dirs:
        d.mkdir(parents=True, exist_ok=True)
        atomic_write(d / "paused", str(time.time()))  # the daemon tests only that it exists
        typer.echo(f"paused {d.name}")


@worker_app.command("resume")
def worker_resume(
    worker_id: Annotated[str | None, typer.Option("--id")] = None,
    cache_dir: Annotated[Path | None, typer.Option("--cache-dir")] = None,
) -> None:
    """Lift ``angel worker pause``."""
    for d in _flag_dirs(worker_id, cache_dir):
        (d / "paused").unlink(missing_ok=True)
        typer.echo(f"resumed {d.name}")



def dashboard_command(
    connect: Connect = None,
    listen: Annotated[str, typer.Option("--listen", help="HOST:PORT to serve the page on (loopback by default; "
                                                         "anything else is reachable from other machines).")
                      ] = "127.0.0.1:8470",
    token: Annotated[str | None, typer.Option("--token", envvar="ANGEL_DASHBOARD_TOKEN",
                                              help="The token actions need (default: a new random one, printed in the "
                                                   "ready line).", show_default=False)] = None,
    tls: Tls = None,
    security: SecurityFile = None,
    user: User = None,
    password_file: PasswordFile = None,
    log_level: LogLevel = None,
    log_file: LogFile = None,
    log_json: LogJson = False,
) -> None:
    """Run the dashboard: the farm as a live web page (runs, nets, fitness surfaces, workers,
    modules), with kill, restart and submit. A client of the Monitor like `angel status`."""
    from angel.dashboard import Served, serve

    _logging(log_level, log_file, log_json)
    host = listen.rpartition(":")[0].strip("[]")
    if host not in ("127.0.0.1", "localhost", "::1"):
        typer.echo(f"warning: --listen {listen}: the dashboard is reachable from other machines; its actions need "
                   "its token, but its pages are readable by anyone who can reach it", err=True)
    sec = _security(tls, security, user, password_file)
    extra = _operator_extra(sec)

    def ready(s: Served) -> None:
        typer.echo(f"angel dashboard ready: {s.url}?token={s.token}  (the token lets the page kill, restart and "
                   f"submit; without it the page is read-only)", err=True)

    try:
        serve(_endpoints(connect, sec), listen, extra=extra, token=token, ready=ready)
    except (AngelError, ValueError, OSError) as e:
        _fail(str(e))
