"""Writing a report's files: ``report.json``, ``surface-<slug>.csv``, the PNGs and ``report.html``."""

from __future__ import annotations

import csv
import io
from pathlib import Path

from angel.report.data import FitnessSurface, Report
from mammoth_core.atomic import atomic_write

__all__ = ["CSV_COLUMNS", "make_report", "write_report", "write_csv"]

CSV_COLUMNS = ("hidden", "epoch", "mean_test", "std_test", "mean_train", "n")


def write_csv(s: FitnessSurface, path: str | Path) -> Path:
    """The surface's cells: hidden, epoch, mean_test, std_test, mean_train, n (relative errors;
    empty where undefined)."""
    buf = io.StringIO(newline="")
    w = csv.writer(buf)
    w.writerow(CSV_COLUMNS)
    for h, e, mt, st, mtr, n in s.csv_rows():
        w.writerow([h, e, "" if mt is None else repr(mt), "" if st is None else repr(st),
                    "" if mtr is None else repr(mtr), n])
    return atomic_write(path, buf.getvalue())  # whole or not at all, like every file of a report


def write_report(report: Report, out: str | Path, *, pngs: bool = True, html: bool = True) -> dict[str, Path]:
    """Write every file of the report into ``out`` (created); returns them by name."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    path = out / "report.json"
    atomic_write(path, report.model_dump_json())
    files[path.name] = path
    for s in report.surfaces:
        p = write_csv(s, out / f"surface-{s.slug}.csv")
        files[p.name] = p
    if pngs:
        from angel.report.plots import best_png, cost_png, surface_png

        for s in report.surfaces:
            p = surface_png(s, out / f"surface-{s.slug}.png")
            files[p.name] = p
        for b in report.best:
            if b.points:
                p = best_png(b, out / f"best-{b.stage}.png")
                files[p.name] = p
        for c in report.costs:
            p = cost_png(c, out / f"cost-{c.experiment}.png")
            files[p.name] = p
    if html:
        from angel.report.html import render_html

        page = render_html(report, {k: v for k, v in files.items() if k.endswith(".png")})
        path = out / "report.html"
        atomic_write(path, page)
        files[path.name] = path
    return files


def make_report(runs: str | Path, run: str, out: str | Path | None = None, *, throughput: float | None = None,
                thesis_throughput: bool = False, overhead_hours: float = 0.0, drive: str | Path | None = None,
                pngs: bool = True, html: bool = True) -> tuple[Report, dict[str, Path]]:
    """Find ``run`` under ``runs`` (see :func:`~angel.report.data.find_run`), build its report and
    write it to ``out`` (default ``report-<run id>``). Raises StoreError for a missing run,
    ValueError for bad options or a bad ``drive`` file."""
    import json

    from angel.report.data import build_report, closed_loop, find_run, read_run, submitted_base_dir
    from angel.store import FileRunStore

    if throughput is not None and thesis_throughput:
        raise ValueError("give --throughput or --thesis-throughput, not both")
    drive_data = None
    if drive is not None:
        try:
            drive_data = json.loads(Path(drive).read_text())
        except OSError as e:
            raise ValueError(f"{drive}: cannot read ({e.strerror or e})") from None
        except ValueError as e:
            raise ValueError(f"{drive}: not JSON ({e})") from None
        if not isinstance(drive_data, dict):
            raise ValueError(f"{drive}: expected a JSON object (angel.experiment's result or angel drive --json)")
        try:
            closed_loop(drive_data, str(drive))
        except ValueError as e:
            raise ValueError(f"{drive}: {e}") from None
    root, run_id = find_run(runs, run)
    data = read_run(FileRunStore(root), run_id, submitted_base_dir(root / run_id))
    report = build_report(data, throughput=throughput, thesis_throughput=thesis_throughput,
                          overhead_hours=overhead_hours, drive=drive_data,
                          drive_source=str(drive) if drive is not None else "")
    files = write_report(report, Path(out) if out is not None else Path(f"report-{run_id}"), pngs=pngs, html=html)
    return report, files
