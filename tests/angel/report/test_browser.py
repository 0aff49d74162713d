"""``report.html`` in a real headless browser with no network: the plotly plots render.

Chromium comes from Debian's packages (``/usr/bin/chromium``); when it is missing the test runs
``apt-get install -y chromium`` (as root), and skips -- saying why -- only if that fails. The
browser runs headless with the network cut off (every host name resolves to nothing, every
connection goes to a closed local proxy port), so a page that needed a CDN would not render:

1. ``--dump-dom`` after a virtual-time budget: ``<body data-plots-rendered>`` equals the number of
   plots (the page sets it when every ``Plotly.newPlot`` promise has resolved), each surface's
   container holds a WebGL ``<canvas>`` and each heat map's SVG its ``hm`` image layers, the
   page's error trap (``<pre id="report-errors">``) is empty, and Chromium logged no uncaught
   console error;
2. ``--screenshot``: a PNG of the page goes to the test's ``tmp_path`` (its path is printed) and
   must not be blank.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from angel.report import make_report
from angel.store import FileRunStore

from .conftest import RUN, write_run

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

from tests.browser import FLAGS, NO_NETWORK, SOFTWARE_WEBGL, chromium as _chromium


def _run(browser: str, profile: Path, *args: str, extra: tuple[str, ...] = ()) -> subprocess.CompletedProcess[str]:
    cmd = [browser, *FLAGS, *NO_NETWORK, *extra, f"--user-data-dir={profile}", "--enable-logging=stderr", "--v=0",
           *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=180)


def _segments(dom: str) -> dict[str, str]:
    """Each plot container's markup, up to the next plot container (the body's only plot ids)."""
    body = dom[dom.index("<body"):]
    marks = [(m.start(), m.group(1)) for m in re.finditer(r'<div id="(plot-(?:surface|heatmap)-\d+)"', body)]
    return {name: body[start:(marks[k + 1][0] if k + 1 < len(marks) else len(body))]
            for k, (start, name) in enumerate(marks)}


def _check_dom(dom: str, plots: int, surfaces: int) -> list[str]:
    problems = []
    body = dom[dom.index("<body"):]
    rendered = re.search(r'data-plots-rendered="(\d+)"', body)
    if rendered is None or int(rendered.group(1)) != plots:
        problems.append(f"data-plots-rendered is {rendered.group(1) if rendered else 'missing'}, expected {plots}")
    if "data-report-errors" in body:
        problems.append("the page recorded script errors")
    errors = re.search(r'<pre id="report-errors">(.*?)</pre>', body, re.S)
    if errors is None or errors.group(1).strip():
        problems.append(f"report-errors: {errors.group(1).strip() if errors else 'missing'}")
    seg = _segments(dom)
    if len(seg) != surfaces:
        problems.append(f"{len(seg)} surface and heat-map containers, expected {surfaces}")
    if len(re.findall(r'<div id="pareto-\d+"[^>]*class="[^"]*js-plotly-plot', body)) != plots - surfaces:
        problems.append(f"plotly did not take every Pareto container (expected {plots - surfaces})")
    for name, markup in seg.items():
        if "js-plotly-plot" not in markup[:200]:
            problems.append(f"{name}: plotly did not take the container")
        if "WebGL is not supported" in markup:
            problems.append(f"{name}: no WebGL")
        if name.startswith("plot-surface") and "<canvas" not in markup:
            problems.append(f"{name}: no WebGL canvas")
        if name.startswith("plot-heatmap") and markup.count('class="hm"') < 2:
            problems.append(f"{name}: no heat-map layers")
    return problems


def test_report_renders_in_headless_chromium_without_network(tmp_path: Path) -> None:
    pytest.importorskip("plotly", reason="the interactive plots need plotly (pip install plotly)")
    browser = _chromium()
    store = FileRunStore(tmp_path / "runs" / "runs")
    write_run(store)
    report, files = make_report(tmp_path / "runs", RUN, tmp_path / "out", overhead_hours=2.0)
    page = files["report.html"].resolve().as_uri()
    surfaces = 2 * len(report.surfaces)
    assert surfaces == 8
    paretos = files["report.html"].read_text().count('data-plot="pareto-')  # a stage with 2 ranked points or more
    assert paretos >= 1
    plots = surfaces + paretos

    extra: tuple[str, ...] = ()
    dom = _run(browser, tmp_path / "profile-1", "--virtual-time-budget=30000", "--dump-dom", page)
    problems = _check_dom(dom.stdout, plots, surfaces)
    if any("WebGL" in p for p in problems):  # this Chromium no longer falls back by itself
        extra = SOFTWARE_WEBGL
        dom = _run(browser, tmp_path / "profile-2", "--virtual-time-budget=30000", "--dump-dom", page, extra=extra)
        problems = _check_dom(dom.stdout, plots, surfaces)
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert not problems, problems
    console = [line for line in dom.stderr.splitlines() if "CONSOLE" in line]
    assert not [line for line in console if "Uncaught" in line or "Error" in line], console

    shot = tmp_path / "report-screenshot.png"
    done = _run(browser, tmp_path / "profile-3", "--virtual-time-budget=30000", "--window-size=1400,3200",
                "--hide-scrollbars", f"--screenshot={shot}", page, extra=extra)
    assert done.returncode == 0 and shot.is_file(), done.stderr[-2000:]
    print(f"\nscreenshot of report.html: {shot}")

    from PIL import Image

    with Image.open(shot) as im:
        assert im.size == (1400, 3200)
        grey = im.convert("L")
        lo, hi = grey.getextrema()
        assert hi - lo > 100, "the screenshot is blank"
        pixels = np.asarray(im.convert("RGB").resize((140, 320))).reshape(-1, 3)
        colours = len(np.unique(pixels, axis=0))
        assert colours > 200, f"only {colours} colours: plots missing?"
