"""``angel report``: a run's fitness surfaces, best nets, MAMMOTH-vs-monolith cost and time, as
files and on the terminal. A thin Typer shell over :func:`angel.report.make_report`; ``angel.cli``
registers it::

    app.command("report")(report_command)

Bad input (no such run, a bad --drive file, contradictory options) prints one ``error:`` line on
stderr and exits 2, never a traceback. A run whose record is cut or inconsistent still reports
(exit 0), with its warnings first: in a panel above the tables, or with ``--json`` in the JSON's
``warnings`` and one ``warning:`` line each on stderr.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, NoReturn

import typer

from angel.exceptions import AngelError
from angel.tables import console as tables_console

__all__ = ["report_command"]


def _fail(message: str) -> NoReturn:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


def report_command(
    run: Annotated[str, typer.Argument(
        metavar="RUN", help="A run id (or a unique prefix of one), or the path of a run directory.",
        show_default=False)],
    runs: Annotated[Path, typer.Option(
        "--runs", help="The directory given to `angel up --runs` / `angel run --runs` (or a run store root).")
    ] = Path("runs"),
    out: Annotated[Path | None, typer.Option(
        "--out", "-o", help="Where to write report.html, report.json, the PNGs and CSVs (default: report-RUN).",
        show_default=False)] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the report's data as JSON instead of tables.")] = False,
    throughput: Annotated[float | None, typer.Option(
        "--throughput", metavar="WA_PER_HOUR", min=0.0,
        help="Weight adjustments an hour for the time-savings table (default: what this run measured).",
        show_default=False)] = None,
    thesis_throughput: Annotated[bool, typer.Option(
        "--thesis-throughput", help="Use the thesis's 10 million an hour (two SPARC workstations, 7.7).")] = False,
    overhead_hours: Annotated[float, typer.Option(
        "--overhead-hours", metavar="H", min=0.0,
        help="Extra hours MAMMOTH spends gathering its FeNNs' data (the thesis assumed 2).")] = 0.0,
    drive: Annotated[Path | None, typer.Option(
        "--drive", metavar="FILE", help="Closed-loop results to include: angel.experiment's JSON or `angel drive "
                                        "--json` output.", show_default=False)] = None,
) -> None:
    """Report on a run: fitness surfaces (test error over hidden units x epochs, as the thesis's
    Figure 4), the best and the consistently good net per stage, and MAMMOTH against the monolith
    in weight adjustments and hours (Figure 46), beside the thesis's own figures for its runs."""
    from angel.report import make_report
    from angel.report.tables import print_report

    if throughput is not None and throughput <= 0:
        _fail(f"--throughput must be more than 0, got {throughput:g}")
    try:
        report, files = make_report(runs, run, out, throughput=throughput, thesis_throughput=thesis_throughput,
                                    overhead_hours=overhead_hours, drive=drive)
    except (AngelError, ValueError) as e:
        _fail(str(e))
    except OSError as e:
        _fail(f"{e.filename or ''}: cannot write ({e.strerror or e})")
    if as_json:
        for w in report.warnings:
            typer.echo(f"warning: {w.text}", err=True)
        typer.echo(report.model_dump_json())
        return
    console = tables_console()
    print_report(report, console)
    where = files["report.html"].parent if "report.html" in files else next(iter(files.values())).parent
    console.print(f"wrote {len(files)} files to {where}: report.html, report.json, "
                  f"{sum(1 for f in files if f.endswith('.png'))} PNGs, "
                  f"{sum(1 for f in files if f.endswith('.csv'))} CSVs", soft_wrap=True)
