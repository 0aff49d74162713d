"""What the ``angel`` command line's files share, kept in one place: the ``error:`` line and exit
2, a descriptor's problems, the run progress bar, the options the farm's verbs have in common
(``--connect``, ``--tls``, ``--security``, ``--user``, ``--password-file``, ``--log-*``) and the
logging, security settings, endpoints and bus client made from them. ``angel.cli``,
``angel.cli_serve`` and ``angel.cli_steer`` import it; it imports none of them, and nothing heavy
at import time (each helper imports what it uses when it runs).
"""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated, NoReturn

import typer
from rich.console import Console

from angel.exceptions import AngelError, DescriptorError

# options given before the verb (`angel --connect-timeout 5 status`), set by angel.cli's main() on every invocation
_GLOBAL: dict[str, float] = {"connect_timeout": 2.0}


# ----------------------------------------------------------------------------------------------
# failures and progress
# ----------------------------------------------------------------------------------------------
def _fail(message: str) -> NoReturn:
    """Bad input: one line on stderr, exit code 2, no traceback."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


def _print_problems(exc: DescriptorError) -> None:
    for p in exc.problems:
        typer.echo(f"error: {p}", err=True)
    n = len(exc.problems)
    typer.echo(f"{exc.file or 'descriptor'}: {n} problem{'s' * (n != 1)}", err=True)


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
                detail = (f"nets {r.done}/{r.nets} done" + (f" ({r.pruned} pruned)" if r.pruned else "")
                          + f", {r.running} running, {r.queued} queued"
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
# the farm's options, and what they make: security settings, endpoints, the bus client
# ----------------------------------------------------------------------------------------------
Connect = Annotated[list[str] | None, typer.Option(
    "--connect", metavar="ENDPOINT", help="The coordinator's router, e.g. tcp/127.0.0.1:7447 (repeat for several).")]
Tls = Annotated[Path | None, typer.Option(
    "--tls", metavar="DIR", envvar="ANGEL_TLS", help="Certificates from `angel certs` (turns on TLS).")]
SecurityFile = Annotated[Path | None, typer.Option(
    "--security", metavar="FILE", envvar="ANGEL_SECURITY", help="Security settings file (TOML or YAML).")]
User = Annotated[str | None, typer.Option("--user", help="User name for user/password authentication.")]
PasswordFile = Annotated[Path | None, typer.Option(
    "--password-file", metavar="FILE", help="File holding the password (never on the command line).")]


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


def _operator_extra(sec) -> dict[str, object]:  # type: ignore[no-untyped-def]
    """The zenoh config of a client acting as an operator (none for plain loopback)."""
    if sec is None:
        return {}
    from angel.security import client_config

    return client_config(sec, "operator")


def _client(connect: list[str] | None, timeout: float = 10.0, sec=None):  # type: ignore[no-untyped-def]
    from angel.client import Client

    extra = _operator_extra(sec)
    try:
        return Client(_endpoints(connect, sec), timeout=timeout, extra=extra, connect_timeout=_GLOBAL["connect_timeout"])
    except AngelError as e:
        _fail(f"{e} — is `angel up` running there?" if str(e).startswith("nothing answers") else str(e))
