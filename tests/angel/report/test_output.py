"""The report's files and the ``angel report`` verb, on the hand-checked run."""

from __future__ import annotations

import csv
import json
from html.parser import HTMLParser
from pathlib import Path

import pytest
import typer
from rich.console import Console
from typer.testing import CliRunner

from angel.cli_report import report_command
from angel.report import Report, build_report, make_report, read_run, write_report
from angel.report.html import render_html
from angel.report.plots import plotly_available
from angel.report.tables import hours, print_report
from angel.store import FileRunStore

from .conftest import RUN

runner = CliRunner()
app = typer.Typer()
app.command()(report_command)


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[Report, dict[str, Path]]:
    from .conftest import write_run

    root = tmp_path_factory.mktemp("report")
    store = FileRunStore(root / "runs" / "runs")
    write_run(store)
    return make_report(root / "runs", RUN, root / "out", overhead_hours=2.0)


def test_the_files(written) -> None:  # type: ignore[no-untyped-def]
    report, files = written
    names = set(files)
    assert {"report.json", "report.html", "surface-monolith.csv", "surface-task.csv", "surface-monolith.png",
            "best-monolith.png", "cost-task.png"} <= names
    for name, path in files.items():
        assert path.is_file() and path.stat().st_size > 0
        if name.endswith(".png"):
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert Report.model_validate_json(files["report.json"].read_text()) == report


def test_the_csv(written) -> None:  # type: ignore[no-untyped-def]
    _, files = written
    with open(files["surface-monolith.csv"]) as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["hidden", "epoch", "mean_test", "std_test", "mean_train", "n"]
    by = {(int(r[0]), int(r[1])): r for r in rows[1:]}
    assert float(by[(2, 3)][2]) == pytest.approx(33 / 110) and float(by[(2, 3)][3]) == pytest.approx(15.556 / 110, 1e-4)
    assert by[(3, 4)][3] == "" and by[(3, 4)][5] == "1"  # one repeat: no spread


class _Refs(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.refs: list[str] = []
        self.scripts_with_src: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for k, v in attrs:
            if k in ("src", "href") and v is not None:
                self.refs.append(v)
                if tag == "script":
                    self.scripts_with_src.append(v)


def test_the_page_is_self_contained(written) -> None:  # type: ignore[no-untyped-def]
    report, files = written
    page = files["report.html"].read_text()
    parser = _Refs()
    parser.feed(page)
    assert parser.scripts_with_src == []
    assert parser.refs and all(r.startswith("data:image/png;base64,") or r.startswith("#") for r in parser.refs)
    assert "<link" not in page.split("<script>")[0]
    if plotly_available():
        assert page.count('data-plot="plot-surface-') == len(report.surfaces)
        assert page.count('data-plot="plot-heatmap-') == len(report.surfaces)
    for text in ("23,220,000", "22,320,000", "does not follow", "Time to train 25 monolithic networks",
                 "consistent", "task (MAMMOTH) against monolith"):
        assert text in page, text


def test_the_plotly_figures_hold_the_data(written) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("plotly")
    from angel.report.plots import heatmap_figure, surface_figure

    report, _ = written
    s = report.surfaces[0]
    fig = surface_figure(s)
    surface = fig.data[0]
    assert surface.type == "surface" and list(surface.y) == s.hidden
    assert surface.z[0][3] == pytest.approx(s.mean_test[0][3])
    marks = [t for t in fig.data if t.type == "scatter3d"]
    assert [(t.x[0], t.y[0]) for t in marks] == [(4, 3), (3, 2)]
    heat = heatmap_figure(s)
    assert [t.type for t in heat.data][:2] == ["heatmap", "heatmap"]


def test_terminal_summary(written) -> None:  # type: ignore[no-untyped-def]
    report, _ = written
    console = Console(record=True, width=200)
    print_report(report, console)
    text = console.export_text()
    for needle in ("Best nets per stage", "Fitness surfaces", "Cost to peak: task (MAMMOTH) vs monolith",
                   "Time savings with MAMMOTH", "23,220,000", "22,320,000", "3 @ 4", "2 @ 3",
                   "[recomputed from its architectures"):
        assert needle in text, needle
    assert hours(16.25) == "16.25 h" and hours(0.5) == "30 min" and hours(1 / 3600) == "1 s"


def test_cli_writes_and_prints(runs_dir, tmp_path) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "cli-out"
    r = runner.invoke(app, [RUN, "--runs", str(runs_dir), "--out", str(out), "--thesis-throughput",
                            "--overhead-hours", "2"], env={"COLUMNS": "200"})
    assert r.exit_code == 0, r.output
    assert "Time savings with MAMMOTH" in r.output and "wrote" in r.output
    assert (out / "report.html").is_file()
    r = runner.invoke(app, ["hand", "--runs", str(runs_dir), "--out", str(out), "--json", "--throughput", "1000"])
    assert r.exit_code == 0, r.output
    data = json.loads(r.output)
    assert data["run_id"] == RUN and data["costs"][0]["savings"]["throughput"] == 1000
    assert data["surfaces"][0]["best_cell"]["hidden"] == 3


@pytest.mark.parametrize("args, message", [
    (["nope"], "no run 'nope'"),
    ([RUN, "--throughput", "5", "--thesis-throughput"], "not both"),
    ([RUN, "--throughput", "0"], "more than 0"),
    ([RUN, "--drive", "missing.json"], "cannot read"),
])
def test_cli_bad_input_is_one_line(runs_dir, tmp_path, args, message) -> None:  # type: ignore[no-untyped-def]
    r = runner.invoke(app, [*args, "--runs", str(runs_dir), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2
    assert message in r.output and "Traceback" not in r.output


def test_cli_drive_file(runs_dir, tmp_path) -> None:  # type: ignore[no-untyped-def]
    row = {"driver": "monolith", "scenario": "conflicting_random", "cycles": 100, "mean_deviation": 11.0,
           "mean_min_distance": 8.0, "collisions": 1}
    drive = tmp_path / "drive.json"
    drive.write_text(json.dumps({"drives": [row, {**row, "driver": "mammoth", "mean_deviation": 10.0}], "z": []}))
    r = runner.invoke(app, [RUN, "--runs", str(runs_dir), "--out", str(tmp_path / "o"), "--drive", str(drive)],
                      env={"COLUMNS": "200"})
    assert r.exit_code == 0, r.output
    assert "Closed loop on conflicting_random" in r.output and "[10.9%]" in r.output
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"drives": [{"driver": "x"}]}))
    r = runner.invoke(app, [RUN, "--runs", str(runs_dir), "--out", str(tmp_path / "o"), "--drive", str(bad)])
    assert r.exit_code == 2 and "bad.json" in r.output


def test_without_pngs_or_html(hand_store, tmp_path) -> None:  # type: ignore[no-untyped-def]
    report = build_report(read_run(hand_store, RUN))
    files = write_report(report, tmp_path / "plain", pngs=False, html=False)
    assert sorted(files) == ["report.json", "surface-colour_fenn.csv", "surface-monolith.csv",
                             "surface-range_fenn.csv", "surface-task.csv"]


def test_the_page_without_plotly_keeps_its_tables(written, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    import angel.report.plots

    report, files = written
    monkeypatch.setattr(angel.report.plots, "plotly_available", lambda: False)
    page = render_html(report, {k: v for k, v in files.items() if k.endswith(".png")})
    assert "plotly is not installed" in page and 'data-plot="' not in page
    assert "23,220,000" in page and page.count("data:image/png;base64,") == sum(1 for f in files if f.endswith(".png"))
    assert "monolith: monolith on task, 4 nets, 10 test exemplars, trained fp32 (auto engine)" in page
