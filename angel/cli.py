"""The ``angel`` command line: a thin Typer shell, one function per verb.

Each verb calls a tested library function and prints its result (``--json`` for scripts).
Errors on purpose (``AngelError``, ``MammothError``) print one clear line and exit non-zero;
they never show a traceback.

This file holds the Typer app (``angel.cli:app``) with its options before the verb and the
verbs that talk to no running farm (``count``, ``validate``, ``plan``, ``demo``, ``bench sweep``);
at its end it registers the verbs the other files define: the farm's processes
(:mod:`angel.cli_serve`), its clients (:mod:`angel.cli_steer`), ``report``, ``certs`` and the
simulator's verbs. The helpers they share are in :mod:`angel.cli_common`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from angel import __version__
from angel.cli_common import _GLOBAL, _fail, _print_problems, _run_progress
from angel.exceptions import AngelError, DescriptorError, UsageError
from angel.tables import console as _console
from angel.tables import mammoth_cost_table, net_cost_table
from mammoth_core.accounting import MammothCost, NetCost, mammoth_cost, net_cost, parse_net_epochs
from mammoth_core.exceptions import MammothError, SpecError
from mammoth_core.spec import MLPSpec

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


@app.callback()
def main(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
    connect_timeout: float = typer.Option(
        2.0, "--connect-timeout", envvar="ANGEL_CONNECT_TIMEOUT", min=0.1, metavar="SECONDS",
        help="How long a command waits for a coordinator's router to answer before it gives up."),
) -> None:
    """ANGEL command line."""
    _GLOBAL["connect_timeout"] = connect_timeout  # angel.cli_common's: the clients read it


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
def _free_address(address: str) -> str:
    """``address`` (HOST:PORT) if its port is free, else the same host on a free port."""
    import socket

    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        _fail(f"--dashboard {address!r}: expected HOST:PORT (e.g. 127.0.0.1:8470) or off")
    with socket.socket() as s:
        try:
            s.bind((host.strip("[]"), int(port)))
            return address
        except OSError:
            s.bind((host.strip("[]"), 0))
            return f"{host}:{s.getsockname()[1]}"


@app.command()
def demo(
    quick: Annotated[bool, typer.Option("--quick", help="The edge-detector FeNN on built-in edge images: under a minute.")] = False,
    workers: Annotated[int, typer.Option("--workers", min=1, help="Local worker processes.")] = 2,
    runs: Annotated[Path, typer.Option("--runs", help="Run store directory.")] = Path("runs"),
    out: Annotated[Path | None, typer.Option("--out", help="Report directory (default RUNS/report, RUNS/report-quick with --quick).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the headline as JSON.")] = False,
    dashboard: Annotated[str, typer.Option("--dashboard", metavar="HOST:PORT|off",
                                           help="Watch it live: the dashboard's address (printed once the farm is "
                                                "up; a free port if that one is taken); off: none.")] = "127.0.0.1:8470",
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
    board = None if dashboard == "off" else _free_address(dashboard)

    def said(url: str) -> None:
        if not as_json:
            err.print(f"dashboard: {url}", soft_wrap=True)

    with _run_progress(err, as_json) as show:
        try:
            h = run_demo(quick, runs, out, workers, on_update=lambda st: show(st.runs[0] if st.runs else None),
                         dashboard=board, on_dashboard=said)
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
    optimizer: Annotated[str, typer.Option("--optimizer", help="sgd (the thesis's rule) or adam, in both the fused "
                                                               "runs and the per-net loop (torch.optim's).")] = "sgd",
    loss: Annotated[str, typer.Option("--loss", help="sse (the thesis's) or cross_entropy (softmax outputs; the "
                                                     "steering codes scaled to class probabilities).")] = "sse",
    batch: Annotated[int | None, typer.Option("--batch", min=1, help="Mini-batches of this many training "
                                                                      "exemplars (default: full batch).")] = None,
) -> None:
    """The thesis's Figure 4 workload: fused bundle engine vs a plain per-net PyTorch loop.

    Range FeNN 1024-H-11 for H = 1..12, 800 epochs, 1000 training and 1000 test exemplars, test
    error every epoch; also the machine's FP32 GEMM rate for the same shapes, in the same run.
    """
    from angel.tables import bench_table
    from mammoth_core.benchmark import run_sweep_benchmark

    if optimizer not in ("sgd", "adam"):
        _fail(f"--optimizer must be sgd or adam, got {optimizer!r}")
    if loss not in ("sse", "cross_entropy"):
        _fail(f"--loss must be sse or cross_entropy, got {loss!r}")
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
                                 repeat=repeat, optimizer=optimizer, loss=loss, batch=batch)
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
# the other files' verbs, registered in the order `angel --help` lists them
# ----------------------------------------------------------------------------------------------
# the farm's processes: angel up, monitor, executor, netmaker, worker (and worker pause/resume)
from angel.cli_serve import (dashboard_command, executor_command, monitor_command, netmaker_command,  # noqa: E402
                             up_command, worker_app)

app.command("up")(up_command)
app.command("monitor")(monitor_command)
app.command("executor")(executor_command)
app.command("netmaker")(netmaker_command)
app.add_typer(worker_app, name="worker")
app.command("dashboard")(dashboard_command)

# the farm's clients: angel submit, status, top, kill, restart; and angel run, a farm on this machine
from angel.cli_steer import (kill_command, restart_command, run_command, status_command,  # noqa: E402
                             submit_command, top_command)

app.command("submit")(submit_command)
app.command("status")(status_command)
app.command("top")(top_command)
app.command("kill")(kill_command)
app.command("restart")(restart_command)
app.command("run")(run_command)

# the simulator's verbs: angel data make/show, angel drive; and angel certs
from angel.cli_security import certs_command  # noqa: E402
from angel.cli_sim import data_app, drive_command  # noqa: E402

app.command("certs")(certs_command)

from angel.cli_report import report_command  # noqa: E402

app.command("report")(report_command)

# winners out: angel export, angel predict
from angel.cli_export import export_command, predict_command  # noqa: E402

app.command("export")(export_command)
app.command("predict")(predict_command)

app.add_typer(data_app, name="data")
app.command("drive")(drive_command)


if __name__ == "__main__":
    app()
