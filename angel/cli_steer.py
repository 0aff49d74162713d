"""The verbs that talk to a running farm: ``angel submit``, ``angel status``, ``angel top``,
``angel kill`` and ``angel restart``, and ``angel run``, which brings up a farm on this machine for
one submission. A thin Typer shell over :class:`angel.client.Client` and :mod:`angel.local`;
``angel.cli`` registers them::

    app.command("submit")(submit_command)
    app.command("run")(run_command)

A bad descriptor, or a coordinator that does not answer or refuses the request, prints one
``error:`` line on stderr and exits 2, never a traceback.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated

import typer

from angel.cli_common import (Connect, PasswordFile, SecurityFile, Tls, User, _client, _fail, _print_problems,
                              _run_progress, _security)
from angel.exceptions import AngelError, DescriptorError
from angel.tables import console as _console

__all__ = ["kill_command", "restart_command", "run_command", "status_command", "submit_command", "top_command"]


def submit_command(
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
    why: str | None = None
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
            why = _failed(final, reply.run_id)
            if as_json:
                typer.echo(final.model_dump_json())
            elif why is not None:
                typer.echo(f"error: run {reply.run_id} failed: {why}", err=True)
            else:  # the cautions come from the record: the report reads it (one owner of those rules)
                runs_dir = final.coordinator.get("runs_dir", "RUNS")
                typer.echo(f"next: angel report {reply.run_id} --runs {runs_dir}   (on the coordinator's machine: "
                           "fitness surfaces, costs, and what to know before trusting the winners)", err=True)
    except AngelError as e:
        _fail(str(e))
    finally:
        client.close()
    if why is not None:
        raise typer.Exit(1)


def _follow(client, run_id: str, quiet: bool = False):  # type: ignore[no-untyped-def]
    with _run_progress(_console(stderr=True), quiet) as show:
        return client.wait(run_id, on_update=lambda st: show(next((r for r in st.runs if r.run_id == run_id), None)))


def _failed(final, run_id: str) -> str | None:  # type: ignore[no-untyped-def]
    """Why the run failed, where its final row says it did."""
    row = next((r for r in final.runs if r.run_id == run_id), None)
    return (row.message or "no reason given") if row is not None and row.state == "failed" else None


def status_command(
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


def top_command(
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


def kill_command(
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


def restart_command(
    net: Annotated[str, typer.Argument(help="Net id.")],
    run: Annotated[str | None, typer.Option("--run")] = None,
    connect: Connect = None,
    tls: Tls = None,
    security: SecurityFile = None,
    user: User = None,
    password_file: PasswordFile = None,
) -> None:
    """Queue a killed, pruned or failed net again (from its last checkpoint), or a finished one from scratch."""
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


def run_command(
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

    roots = (file.resolve().parent, Path.cwd())  # the folders its coordinator will read data from
    try:  # checked here, before a farm starts, as its coordinator will check it
        load(file, data_roots=roots)
    except DescriptorError as e:
        _print_problems(e)
        raise typer.Exit(2) from None
    try:
        with local_farm(runs, workers, data_roots=roots) as farm:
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
    why = _failed(final, reply.run_id)
    if as_json:
        typer.echo(final.model_dump_json())
        if why is not None:
            raise typer.Exit(1)
        return
    for t in status_tables(final, nets=True, workers=False):
        _console().print(t)
    if why is not None:
        typer.echo(f"error: run {reply.run_id} failed: {why}", err=True)
        raise typer.Exit(1)
