"""``angel demo``: the README's main job, end to end (the quick version, on the edge images)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from angel.demo import DEMO_DESCRIPTOR, QUICK_DESCRIPTOR
from tests.system.conftest import REPO

pytestmark = [pytest.mark.system, pytest.mark.timeout(300)]


def test_the_demo_descriptors_are_the_ones_shipped() -> None:
    assert (REPO / "descriptors" / "demo" / "conflicting.yaml").read_text() == DEMO_DESCRIPTOR
    assert (REPO / "descriptors" / "demo" / "edges.yaml").read_text() == QUICK_DESCRIPTOR


def test_quick_demo_farms_the_sweep_and_writes_the_report(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "angel.cli", "demo", "--quick", "--runs", str(tmp_path / "runs"),
                          "--json"], cwd=REPO, capture_output=True, text=True, timeout=280)
    assert out.returncode == 0, out.stderr[-3000:]
    h = json.loads(out.stdout)
    html = Path(h["report_html"])
    assert html.exists() and html.stat().st_size > 100_000  # plotly.js embedded: self-contained
    assert "edge_fenn" in h["best"]
    best = h["best"]["edge_fenn"]
    hidden = int(best["net"].split("-")[1])
    assert best["weight_adjustments_to_peak"] == (49 * hidden + hidden) * best["best_epoch"]
    assert (html.parent / "report.json").exists() and list(html.parent.glob("surface-*.png"))
    # each demo its own folder: the quick one's report is not where the full one's goes
    assert html.parent == (tmp_path / "runs" / "report-quick").resolve()
    # the dashboard ran beside it (angel up --dashboard): its address, with a token, in the ready line
    import re

    log = (tmp_path / "runs" / "logs" / "coordinator.log").read_text()
    assert re.search(r"dashboard pid \d+ at http://127\.0\.0\.1:\d+/\?token=\S+", log), log[-2000:]
