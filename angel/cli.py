"""The ``angel`` command line: a thin Typer shell, one function per verb.

Each verb calls a tested library function and prints its result (``--json`` for scripts).
Errors on purpose (``AngelError``, ``MammothError``) print one clear line and exit non-zero;
they never show a traceback.
"""

from __future__ import annotations

import json
from enum import StrEnum
import os
import socket
import time
from pathlib import Path
from collections.abc import Callable
from typing import TYPE_CHECKING, Annotated, Literal, NoReturn

import typer
from rich.console import Console

from angel import __version__
from angel.exceptions import AngelError, DescriptorError, UsageError
from angel.tables import console as _console
from angel.tables import mammoth_cost_table, net_cost_table
from mammoth_core.accounting import MammothCost, NetCost, mammoth_cost, net_cost, parse_net_epochs
from mammoth_core.atomic import atomic_write
from mammoth_core.exceptions import MammothError, SpecError
from mammoth_core.spec import MLPSpec

if TYPE_CHECKING:
    from angel.module_server import ModuleServer

app = typer.Typer(
    name="angel",
    help="ANGEL: find the best small neural network for a task, and what it cost to train.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"angel {__version__}")
        raise typer.Exit()


# options given before the verb (`angel --connect-timeout 5 status`), set by main() on every invocation
_GLOBAL: dict[str, float] = {"connect_timeout": 2.0}


@app.callback()
def main(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
    connect_timeout: float = typer.Option(
        2.0, "--connect-timeout", envvar="ANGEL_CONNECT_TIMEOUT", min=0.1, metavar="SECONDS",
        help="How long a command waits for a coordinator's router to answer before it gives up."),
) -> None:
    """ANGEL command line."""
    _GLOBAL["connect_timeout"] = connect_timeout


def _fail(message: str) -> NoReturn:
    """Bad input: one line on stderr, exit code 2, no traceback."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


def _positional_net(text: str, epochs: int | None) -> tuple[MLPSpec, int]:
    if epochs is None and ":" not in text:
        spec = MLPSpec.parse(text)  # an unreadable net is the first problem to report
        raise UsageError(f"missing epochs for {spec}: pass --epochs N or write {spec}:N")
    return parse_net_epochs(text, epochs)


def _option_net(option: str, text: str) -> tuple[MLPSpec, int]:
    try:
        return parse_net_epochs(text)
    except SpecError as exc:
        raise UsageError(f"{option} {text}: {exc}") from None


def _count(
    nets: list[str],
    epochs: int | None,
    fenns: list[str],
    task: str | None,
    monolith: str | None,
    additional_inputs: int | None,
) -> list[NetCost] | MammothCost:
    """Decide what the command line asks for and cost it; UsageError/SpecError otherwise."""
    mammoth = bool(fenns) or task is not None or monolith is not None
    if nets and (mammoth or additional_inputs is not None):
        raise UsageError(
            "positional nets cannot be mixed with --fenn/--task/--monolith/--additional-inputs: "
            "either count nets (angel count 1924-7-11 --epochs 500) "
            "or one MAMMOTH net (angel count --fenn NET:EPOCHS ... --task NET:EPOCHS)"
        )
    if nets:
        return [net_cost(*_positional_net(text, epochs)) for text in nets]
    if not mammoth:
        if additional_inputs is not None:
            raise UsageError("--additional-inputs needs --fenn and --task")
        raise UsageError(
            "nothing to count: give a net (angel count 1924-7-11 --epochs 500) "
            "or a MAMMOTH net (--fenn NET:EPOCHS ... --task NET:EPOCHS)"
        )
    if epochs is not None:
        raise UsageError(
            "--epochs applies to positional nets; give --fenn/--task/--monolith as NET:EPOCHS"
        )
    if not fenns:
        raise UsageError("a MAMMOTH net needs at least one --fenn NET:EPOCHS")
    if task is None:
        raise UsageError("a MAMMOTH net needs a --task NET:EPOCHS")
    return mammoth_cost(
        [_option_net("--fenn", text) for text in fenns],
        _option_net("--task", task),
        None if monolith is None else _option_net("--monolith", monolith),
        additional_inputs=additional_inputs or 0,
    )


@app.command()
def count(
    nets: Annotated[
        list[str] | None,
        typer.Argument(
            metavar="NET[:EPOCHS]",
            help="Nets to count, e.g. 1924-7-11 (with --epochs) or 1924-7-11:500.",
            show_default=False,
        ),
    ] = None,
    epochs: Annotated[
        int | None,
        typer.Option("--epochs", "-e", help="Epochs for positional nets without :EPOCHS."),
    ] = None,
    fenn: Annotated[
        list[str] | None,
        typer.Option("--fenn", metavar="NET:EPOCHS", help="A FeNN; repeat for each one."),
    ] = None,
    task: Annotated[
        str | None,
        typer.Option("--task", metavar="NET:EPOCHS", help="The Task Net fed by the FeNNs."),
    ] = None,
    monolith: Annotated[
        str | None,
        typer.Option("--monolith", metavar="NET:EPOCHS", help="A monolithic net to compare with."),
    ] = None,
    additional_inputs: Annotated[
        int | None,
        typer.Option(
            "--additional-inputs",
            metavar="N",
            help="Raw inputs the Task Net takes beside the FeNNs' hidden units (default 0).",
        ),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON for scripts.")] = False,
) -> None:
    """Count weights and weight adjustments (connections x epochs; biases not counted).

    One net: angel count 1924-7-11 --epochs 500. A MAMMOTH net against a monolith:
    angel count --fenn 1024-7-11:600 --fenn 900-5-11:400 --task 12-7-11:500
    --monolith 1924-7-11:500.
    """
    try:
        result = _count(nets or [], epochs, fenn or [], task, monolith, additional_inputs)
    except (AngelError, MammothError) as exc:
        _fail(str(exc))
    if isinstance(result, MammothCost):
        payload: object = result.to_dict()
        table = mammoth_cost_table(result)
    else:
        rows = [{k: v for k, v in c.to_dict().items() if k != "role"} for c in result]
        payload = rows[0] if len(rows) == 1 else rows
        table = net_cost_table(result)
    if as_json:
        typer.echo(json.dumps(payload))
    else:
        _console().print(table)



# ----------------------------------------------------------------------------------------------
# validate, plan: descriptors
# ----------------------------------------------------------------------------------------------
def _print_problems(exc: DescriptorError) -> None:
    for p in exc.problems:
        typer.echo(f"error: {p}", err=True)
    n = len(exc.problems)
    typer.echo(f"{exc.file or 'descriptor'}: {n} problem{'s' * (n != 1)}", err=True)


@app.command()
def validate(
    files: Annotated[list[str], typer.Argument(metavar="FILE...", help="Descriptor files (YAML) to check.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print the results as JSON.")] = False,
) -> None:
    """Check search descriptors and report every problem, each with its file, line and field.

    Exits 0 when every file is valid, 2 otherwise. Data files are read in full: shapes as their headers say, every value finite.
    """
    from angel.descriptor import load
    from angel.planning import make_plan

    results: list[dict[str, object]] = []
    bad = False
    for file in files:
        try:
            loaded = load(file)
        except DescriptorError as exc:
            bad = True
            results.append({"file": file, "ok": False, "problems": [p.to_dict() for p in exc.problems]})
            if not as_json:
                _print_problems(exc)
            continue
        plan = make_plan(loaded)
        results.append({"file": file, "ok": True, "problems": [], "name": loaded.name,
                        "stages": len(plan.stages), "nets": plan.nets})
        if not as_json:
            typer.echo(f"ok: {file}: {loaded.name}, {len(plan.stages)} stage{'s' * (len(plan.stages) != 1)}, "
                       f"{plan.nets:,} nets")
    if as_json:
        typer.echo(json.dumps(results[0] if len(results) == 1 else results))
    if bad:
        raise typer.Exit(2)


@app.command()
def plan(
    file: Annotated[str, typer.Argument(metavar="FILE", help="A descriptor file (YAML).")],
    as_json: Annotated[bool, typer.Option("--json", help="Print the plan as JSON.")] = False,
) -> None:
    """What a search will train, before anything runs: nets per stage and weight adjustments.

    Counts every stage's nets (architectures x learning parameters x repeats), their weight
    adjustments at max epochs (total and sequential), and for MAMMOTH against a monolith both
    costs and their ratio. A Task Net whose FeNN winners are not known yet shows a range.
    """
    from angel.descriptor import load
    from angel.planning import make_plan, render

    try:
        result = make_plan(load(file))
    except DescriptorError as exc:
        if as_json:
            typer.echo(json.dumps({"file": file, "ok": False, "problems": [p.to_dict() for p in exc.problems]}))
        else:
            _print_problems(exc)
        raise typer.Exit(2) from None
    if as_json:
        typer.echo(json.dumps(result.to_dict()))
        return
    console = _console()
    for part in render(result):
        console.print(part)


# ----------------------------------------------------------------------------------------------
# demo: the built-in default job
# ----------------------------------------------------------------------------------------------
@app.command()
def demo(
    quick: Annotated[bool, typer.Option("--quick", help="The edge-detector FeNN on built-in edge images: under a minute.")] = False,
    workers: Annotated[int, typer.Option("--workers", min=1, help="Local worker processes.")] = 2,
    runs: Annotated[Path, typer.Option("--runs", help="Run store directory.")] = Path("runs"),
    out: Annotated[Path | None, typer.Option("--out", help="Report directory (default RUNS/report, RUNS/report-quick with --quick).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the headline as JSON.")] = False,
) -> None:
    """The built-in default job: MAMMOTH against a monolith, farmed to local workers, with a report.

    Starts a coordinator and two workers on loopback as real processes, searches the simulator's
    conflicting-obstacle task (FeNN sweeps in parallel, the Task Net sweep on their cached hidden
    activations, the monolith sweep), writes report.html and prints the best nets, the weight
    adjustments each needed to reach its best test error, and the MAMMOTH/monolith ratio.
    """
    from angel.demo import run_demo

    err = _console(stderr=True)
    if not as_json:
        err.print(f"ANGEL demo: a coordinator and {workers} workers on loopback; run store in {runs}", soft_wrap=True)
    with _run_progress(err, as_json) as show:
        try:
            h = run_demo(quick, runs, out, workers, on_update=lambda st: show(st.runs[0] if st.runs else None))
        except AngelError as e:
            _fail(str(e))
    if as_json:
        typer.echo(json.dumps({"run_id": h.run_id, "report_html": str(h.report_html), "seconds": h.seconds,
                               "monolith_weight_adjustments": h.monolith_weight_adjustments,
                               "mammoth_weight_adjustments": h.mammoth_weight_adjustments, "ratio": h.ratio,
                               "best": h.best}))
        return
    con = _console()
    con.print(f"run {h.run_id} finished in {h.seconds:.0f} s", soft_wrap=True)
    for line in h.lines:
        con.print(line, soft_wrap=True)
    con.print(f"report: {h.report_html}", soft_wrap=True)


def _run_progress(console: Console, disable: bool):  # type: ignore[no-untyped-def]
    """A context manager yielding ``show(run_row)``, which drives a progress bar in weight
    adjustments (connections x epochs: the nets of a bundle progress together, so counting ended
    nets would sit at 0 until a whole bundle ends), with each stage's share, the nets, the best
    so far and the time left at the speed measured so far."""
    from contextlib import contextmanager

    from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn, \
        TimeRemainingColumn

    @contextmanager
    def manager():  # type: ignore[no-untyped-def]
        with Progress(TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(), TimeRemainingColumn(),
                      TextColumn("{task.fields[detail]}"), TimeElapsedColumn(), console=console, disable=disable,
                      transient=False) as progress:
            task = progress.add_task("training", total=None, detail="starting")

            def show(r) -> None:  # type: ignore[no-untyped-def]
                if r is None:
                    return
                stages = " ".join(f"{s} {d / p:.0%}" for s, (d, p) in r.stages.items() if p)
                best = "" if r.best_test_error is None else f"; best {r.best_test_error:.4g} ({r.best})"
                detail = (f"nets {r.done}/{r.nets} done, {r.running} running, {r.queued} queued"
                          + (f", {r.failed} failed" if r.failed else "") + (f"; {stages}" if stages else "") + best)
                if r.work_planned:
                    progress.update(task, total=r.work_planned, completed=r.work_done, detail=detail)
                else:  # a coordinator that does not say its work: by nets
                    progress.update(task, total=max(r.nets, 1), completed=r.done, detail=detail)

            yield show

    return manager()


def _epoch_progress(console: Console, total: int, disable: bool):  # type: ignore[no-untyped-def]
    """A context manager yielding an ``on_epoch`` callback that drives a rich progress bar."""
    from contextlib import contextmanager

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    @contextmanager
    def manager():  # type: ignore[no-untyped-def]
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                      TextColumn("running {task.fields[running]}"), TimeElapsedColumn(),
                      console=console, disable=disable, transient=True) as progress:
            task = progress.add_task("epochs", total=total + 1, running=0)

            def advance(report):  # type: ignore[no-untyped-def]
                progress.update(task, completed=report.epoch + 1, running=len(report.net_ids))
                return None

            yield advance

    return manager()


# ----------------------------------------------------------------------------------------------
# bench
# ----------------------------------------------------------------------------------------------
bench_app = typer.Typer(help="Benchmarks, each against a baseline measured in the same run.", no_args_is_help=True)
app.add_typer(bench_app, name="bench")

_VARIANTS = ("auto/fp32", "primal/fp32", "auto/bf16")


@bench_app.command("sweep")
def bench_sweep(
    seeds: Annotated[int, typer.Option("--seeds", min=1, help="Seeds per hidden size (12 nets each).")] = 1,
    inputs: Annotated[int, typer.Option("--inputs", help="1024 (range FeNN) or 1924 (monolith width).")] = 1024,
    epochs: Annotated[int, typer.Option("--epochs", min=1, help="Epochs per net (Figure 4: 800).")] = 800,
    variant: Annotated[list[str] | None, typer.Option(
        "--variant", metavar="ENGINE/PRECISION",
        help="Fused runs to time, e.g. auto/fp32, primal/fp32, dual/bf16 (repeat). The first is the headline.",
    )] = None,
    baseline: Annotated[bool, typer.Option("--baseline/--no-baseline", help="Time the per-net PyTorch loop.")] = True,
    repeat: Annotated[int, typer.Option(
        "--repeat", min=1, help="Timed runs of each fused variant, interleaved; the best is reported (for shared machines).",
    )] = 1,
    as_json: Annotated[bool, typer.Option("--json", help="Print the figures as JSON.")] = False,
) -> None:
    """The thesis's Figure 4 workload: fused bundle engine vs a plain per-net PyTorch loop.

    Range FeNN 1024-H-11 for H = 1..12, 800 epochs, 1000 training and 1000 test exemplars, test
    error every epoch; also the machine's FP32 GEMM rate for the same shapes, in the same run.
    """
    from angel.tables import bench_table
    from mammoth_core.benchmark import run_sweep_benchmark

    if inputs not in (1024, 1924, 900):
        _fail(f"--inputs must be 1024, 1924 or 900, got {inputs}")
    variants = []
    for v in variant or _VARIANTS:
        engine, _, precision = v.partition("/")
        if engine not in ("auto", "primal", "dual") or precision not in ("fp32", "bf16", "fp64"):
            _fail(f"--variant {v}: expected ENGINE/PRECISION with ENGINE auto|primal|dual and PRECISION fp32|bf16|fp64")
        variants.append((engine, precision))
    console = _console(stderr=True)
    if not as_json:
        runs = f"{len(variants)} fused run(s)" + (f" x {repeat}" if repeat > 1 else "")
        console.print(f"Timing {runs}{' and the per-net loop' if baseline else ''}: "
                      f"{12 * seeds} nets x {epochs} epochs at {inputs} inputs ...")
    result = run_sweep_benchmark(inputs=inputs, seeds=seeds, epochs=epochs, variants=variants, baseline=baseline,
                                 repeat=repeat)
    if as_json:
        typer.echo(json.dumps(result.to_dict()))
        return
    out = _console()
    out.print(bench_table(result))
    head = result.variants[0]
    speed = "" if result.speedup is None else f", {result.speedup:.1f}x the per-net loop"
    out.print(*[f"Headline ({result.fused_engine}): {result.fused_seconds:.2f} s{speed}, "
              f"{result.weight_adjustments_per_second / 1e6:,.1f} M weight adjustments/s, "
              f"{head.executed_gflops:,.0f} GFLOP/s executed vs {head.gemm_gflops:,.0f} GFLOP/s GEMM rate for its shapes."], soft_wrap=True)


# ----------------------------------------------------------------------------------------------
# the farm: up, worker, submit, status, top, kill, restart, run
# ----------------------------------------------------------------------------------------------
Connect = Annotated[list[str] | None, typer.Option(
    "--connect", metavar="ENDPOINT", help="The coordinator's router, e.g. tcp/127.0.0.1:7447 (repeat for several).")]


Tls = Annotated[Path | None, typer.Option(
    "--tls", metavar="DIR", envvar="ANGEL_TLS", help="Certificates from `angel certs` (turns on TLS).")]
SecurityFile = Annotated[Path | None, typer.Option(
    "--security", metavar="FILE", envvar="ANGEL_SECURITY", help="Security settings file (TOML or YAML).")]
User = Annotated[str | None, typer.Option("--user", help="User name for user/password authentication.")]
StartTimeout = Annotated[float, typer.Option(
    "--start-timeout", min=1, help="Seconds a worker has to confirm a start before the job goes elsewhere.")]
WorkerSilence = Annotated[float, typer.Option(
    "--worker-silence", min=1, help="Seconds without a status report after which a worker counts as gone.")]
RunsDir = Annotated[Path, typer.Option("--runs", help="Run store directory.")]


class LogLevelChoice(StrEnum):
    debug = "debug"
    info = "info"
    warning = "warning"
    error = "error"


LogLevel = Annotated[LogLevelChoice | None, typer.Option(
    "--log-level", help="What to log: debug, info (the default), warning or error.", show_default=False)]
LogFile = Annotated[Path | None, typer.Option(
    "--log-file", metavar="FILE", help="Append the log to FILE instead of stderr (the modules it starts too).")]
LogJson = Annotated[bool, typer.Option("--log-json", help="Log one JSON object a line (time, level, logger, pid, "
                                                          "message, error).")]


def _logging(level: LogLevelChoice | None, file: Path | None, as_json: bool) -> None:
    from angel import logs

    try:
        logs.setup(level.value if level is not None else None, file, as_json or None)
    except (OSError, ValueError) as e:
        _fail(f"cannot log to {file}: {e}" if isinstance(e, OSError) else str(e))
DataRoots = Annotated[list[Path] | None, typer.Option(
    "--data-root", metavar="DIR", help="Folders submitted descriptors may read NPZ files from (default: here).")]
MaxCrashes = Annotated[int, typer.Option(
    "--max-crashes", min=1, help="Trainer crashes (error exits, not signals) after which a job's nets fail.")]
MaxRestarts = Annotated[int, typer.Option(
    "--max-restarts", min=0, help="Restarts of a job whose Trainer vanished before its nets fail.")]
PasswordFile = Annotated[Path | None, typer.Option(
    "--password-file", metavar="FILE", help="File holding the password (never on the command line).")]


def _security(tls: Path | None, security: Path | None, user: str | None, password_file: Path | None):  # type: ignore[no-untyped-def]
    """The process's security settings, or None for plain loopback."""
    if tls is None and security is None and user is None and password_file is None:
        return None
    from angel.security import load_settings

    try:
        return load_settings(security, tls=tls, username=user, password_file=password_file)
    except AngelError as e:
        _fail(str(e))


def _endpoints(connect: list[str] | None, sec=None) -> tuple[str, ...]:  # type: ignore[no-untyped-def]
    from angel.client import DEFAULT_ENDPOINT

    eps = tuple(connect or [DEFAULT_ENDPOINT])
    if sec is None:
        return eps
    from angel.security import secure_endpoints

    return secure_endpoints(eps, sec)


def _client(connect: list[str] | None, timeout: float = 10.0, sec=None):  # type: ignore[no-untyped-def]
    from angel.client import Client

    extra: dict[str, object] = {}
    if sec is not None:
        from angel.security import client_config

        extra = client_config(sec, "operator")
    try:
        return Client(_endpoints(connect, sec), timeout=timeout, extra=extra, connect_timeout=_GLOBAL["connect_timeout"])
    except AngelError as e:
        _fail(f"{e} — is `angel up` running there?" if str(e).startswith("nothing answers") else str(e))


@app.command()
def up(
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
    try:
        serve(eps, tuple(connect or ()), runs, data_roots=tuple(p.resolve() for p in data_root or [Path.cwd()]),
              router_extra=router_config(sec, eps) if sec is not None else None,
              coord_extra=client_config(sec, "coordinator") if sec is not None else None,
              module_extra={m: client_config(sec, m) for m in ("netmaker", "executor")} if sec is not None else None,
              start_timeout=start_timeout, worker_silence=worker_silence, max_crashes=max_crashes,
              max_restarts=max_restarts)
    except AngelError as e:
        _fail(str(e))


@app.command()
def monitor(
    connect: Annotated[list[str], typer.Option(
        "--connect", metavar="ENDPOINT", help="The site's router(s) the modules meet at (required).")],
    runs: RunsDir = Path("runs"),
    data_root: DataRoots = None,
    tls: Tls = None,
    security: SecurityFile = None,
    worker_silence: WorkerSilence = 30.0,
    max_crashes: MaxCrashes = 3,
    max_restarts: MaxRestarts = 10,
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
              modules=False, worker_silence=worker_silence, max_crashes=max_crashes, max_restarts=max_restarts)
    except AngelError as e:
        _fail(str(e))


@app.command()
def executor(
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


@app.command()
def netmaker(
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
app.add_typer(worker_app, name="worker")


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
                              bus_extra=extra)
    try:
        run_worker(settings)
    except AngelError as e:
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


@app.command()
def submit(
    file: Annotated[Path, typer.Argument(help="The search descriptor (YAML).")],
    connect: Connect = None,
    wait: Annotated[bool, typer.Option("--wait", help="Follow progress until the run ends.")] = False,
    as_json: Annotated[bool, typer.Option("--json")] = False,
    tls: Tls = None,
    security: SecurityFile = None,
    user: User = None,
    password_file: PasswordFile = None,
) -> None:
    """Start a search; prints the run id."""
    from angel.descriptor import load

    try:
        load(file)  # the same validation the coordinator runs, without a round trip
    except DescriptorError as e:
        _print_problems(e)
        raise typer.Exit(2) from None
    client = _client(connect, timeout=30, sec=_security(tls, security, user, password_file))
    try:
        reply = client.submit(file)
        if not reply.ok or reply.run_id is None:
            for line in reply.errors:
                typer.echo(f"error: {line}", err=True)
            raise typer.Exit(2)
        if as_json and not wait:
            typer.echo(json.dumps({"run_id": reply.run_id}))
            return
        if not as_json:
            typer.echo(reply.run_id)
        if wait:
            final = _follow(client, reply.run_id, quiet=as_json)
            if as_json:
                typer.echo(final.model_dump_json())
            else:  # the cautions come from the record: the report reads it (one owner of those rules)
                runs_dir = final.coordinator.get("runs_dir", "RUNS")
                typer.echo(f"next: angel report {reply.run_id} --runs {runs_dir}   (on the coordinator's machine: "
                           "fitness surfaces, costs, and what to know before trusting the winners)", err=True)
    except AngelError as e:
        _fail(str(e))
    finally:
        client.close()


def _follow(client, run_id: str, quiet: bool = False):  # type: ignore[no-untyped-def]
    with _run_progress(_console(stderr=True), quiet) as show:
        return client.wait(run_id, on_update=lambda st: show(next((r for r in st.runs if r.run_id == run_id), None)))


@app.command()
def status(
    run: Annotated[str | None, typer.Argument(help="Only this run.")] = None,
    connect: Connect = None,
    nets: Annotated[bool, typer.Option("--nets/--no-nets", help="List nets.")] = True,
    limit: Annotated[int, typer.Option("--limit", min=0, help="At most this many nets: running first, then the "
                                       "most recently updated (0: all).")] = 100,
    as_json: Annotated[bool, typer.Option("--json")] = False,
    tls: Tls = None,
    security: SecurityFile = None,
    user: User = None,
    password_file: PasswordFile = None,
) -> None:
    """The coordinator, each worker (speed, availability, jobs) and every net (state, epoch, fitness)."""
    from angel.tables import status_tables

    client = _client(connect, sec=_security(tls, security, user, password_file))
    try:
        st = client.status(run, nets=nets, limit=limit or None)
    except AngelError as e:
        _fail(str(e))
    finally:
        client.close()
    if as_json:
        typer.echo(st.model_dump_json())
        return
    for t in status_tables(st, nets=nets):
        _console().print(t)


@app.command()
def top(
    run: Annotated[str | None, typer.Argument(help="Only this run.")] = None,
    connect: Connect = None,
    every: Annotated[float, typer.Option("--every", min=0.2, help="Seconds between refreshes.")] = 1.0,
    limit: Annotated[int, typer.Option("--limit", min=1, help="Nets shown: running first, then the most "
                                       "recently updated.")] = 30,
    tls: Tls = None,
    security: SecurityFile = None,
    user: User = None,
    password_file: PasswordFile = None,
) -> None:
    """``angel status``, live (Ctrl-C to leave)."""
    from rich.console import Group
    from rich.live import Live

    from angel.tables import status_tables

    client = _client(connect, sec=_security(tls, security, user, password_file))
    try:
        with Live(refresh_per_second=4, screen=False) as live:
            while True:
                try:
                    st = client.status(run, nets=True, limit=limit)
                    live.update(Group(*status_tables(st, nets=True)))
                except AngelError as e:
                    live.update(f"[yellow]{e}[/] (retrying)")
                time.sleep(every)
    except KeyboardInterrupt:
        pass
    finally:
        client.close()


@app.command()
def kill(
    net: Annotated[str, typer.Argument(help="Net id, as `angel status` shows it.")],
    run: Annotated[str | None, typer.Option("--run", help="The run, if the id is ambiguous.")] = None,
    connect: Connect = None,
    tls: Tls = None,
    security: SecurityFile = None,
    user: User = None,
    password_file: PasswordFile = None,
) -> None:
    """Stop one net now (its state is kept; `angel restart` continues it)."""
    _steer(lambda c: c.kill(net, run), connect, _security(tls, security, user, password_file))


@app.command()
def restart(
    net: Annotated[str, typer.Argument(help="Net id.")],
    run: Annotated[str | None, typer.Option("--run")] = None,
    connect: Connect = None,
    tls: Tls = None,
    security: SecurityFile = None,
    user: User = None,
    password_file: PasswordFile = None,
) -> None:
    """Queue a killed or failed net again (from its last checkpoint), or a finished one from scratch."""
    _steer(lambda c: c.restart(net, run), connect, _security(tls, security, user, password_file))


def _steer(ask, connect, sec) -> None:  # type: ignore[no-untyped-def]
    """Send one kill/restart request and print the coordinator's answer (exit 2 when refused)."""
    client = _client(connect, sec=sec)
    try:
        reply = ask(client)
    except AngelError as e:
        _fail(str(e))
    finally:
        client.close()
    if not reply.ok:
        _fail(reply.message)
    typer.echo(reply.message)


@app.command("run")
def run_cmd(
    file: Annotated[Path, typer.Argument(help="The search descriptor (YAML).")],
    workers: Annotated[int, typer.Option("--workers", min=1, help="Local worker processes.")] = 2,
    runs: Annotated[Path, typer.Option("--runs", help="Run store directory.")] = Path("runs"),
    as_json: Annotated[bool, typer.Option("--json")] = False,
) -> None:
    """Everything on this machine: a coordinator and N workers as real processes on loopback;
    submits FILE, waits, stops them, and prints the result."""
    from angel.descriptor import load
    from angel.local import local_farm
    from angel.tables import status_tables

    try:
        load(file)
    except DescriptorError as e:
        _print_problems(e)
        raise typer.Exit(2) from None
    try:
        with local_farm(runs, workers, data_roots=(file.resolve().parent, Path.cwd())) as farm:
            client = farm.client()
            try:
                farm.wait_for_workers(client)
                reply = client.submit(file)
                if not reply.ok or reply.run_id is None:
                    for line in reply.errors:
                        typer.echo(f"error: {line}", err=True)
                    raise typer.Exit(2)
                if not as_json:
                    _console(stderr=True).print(f"run {reply.run_id}: {workers} local workers, store in {runs}")
                final = _follow(client, reply.run_id, quiet=as_json)
            finally:
                client.close()
    except AngelError as e:
        _fail(str(e))
    if as_json:
        typer.echo(final.model_dump_json())
        return
    for t in status_tables(final, nets=True, workers=False):
        _console().print(t)


# the simulator's verbs: angel data make/show, angel drive; and angel certs
from angel.cli_security import certs_command  # noqa: E402
from angel.cli_sim import data_app, drive_command  # noqa: E402

app.command("certs")(certs_command)

from angel.cli_report import report_command  # noqa: E402

app.command("report")(report_command)

app.add_typer(data_app, name="data")
app.command("drive")(drive_command)


if __name__ == "__main__":
    app()
