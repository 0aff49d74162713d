"""The ``angel`` command line: a thin Typer shell, one function per verb.

Each verb calls a tested library function and prints its result (``--json`` for scripts).
Errors on purpose (``AngelError``, ``MammothError``) print one clear line and exit non-zero;
they never show a traceback.
"""

from __future__ import annotations

import json
from typing import Annotated, NoReturn

import typer
from rich.console import Console

from angel import __version__
from angel.exceptions import AngelError, UsageError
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
) -> None:
    """ANGEL command line."""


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
        Console().print(table)
