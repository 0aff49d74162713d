"""The ``angel`` command line: a thin Typer shell, one function per verb.

Each verb calls a tested library function and prints its result (``--json`` for scripts).
Errors on purpose (``AngelError``, ``MammothError``) print one clear line and exit non-zero;
they never show a traceback.
"""

from __future__ import annotations

import typer

from angel import __version__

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
