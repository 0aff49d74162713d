"""``angel plan``: nets and weight adjustments per stage, checked by hand against the accounting."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from rich.console import Console
from typer.testing import CliRunner

from angel.cli import app
from angel.descriptor import load, loads
from angel.planning import make_plan, render
from mammoth_core.accounting import mammoth_cost, weight_adjustments
from mammoth_core.spec import MLPSpec

ROOT = Path(__file__).resolve().parents[2]
SITE2 = ROOT / "descriptors" / "thesis" / "conflicting_site2.yaml"
runner = CliRunner()


def sweep(inputs: int, epochs: int, repeats: int = 3, hidden: range = range(1, 13), outputs: int = 11) -> int:
    return repeats * sum(weight_adjustments([inputs, h, outputs], epochs) for h in hidden)


def test_site2_plan_by_hand():
    plan = make_plan(load(SITE2))
    stages = {s.name: s for s in plan.stages}
    # monolith 1924-H-11, H = 1..12, 3 repeats, 3000 epochs: 3 x (1924 + 11) x 78 x 3000
    mono, rf, cf, task = (stages[n] for n in ("monolith", "range_fenn", "colour_fenn", "task"))
    assert mono.weight_adjustments.lo == mono.weight_adjustments.hi == sweep(1924, 3000) == 1_358_370_000
    assert rf.weight_adjustments.lo == sweep(1024, 800) == 193_752_000
    assert cf.weight_adjustments.lo == sweep(900, 800) == 170_539_200
    # Task Net: inputs = range winner's hidden + colour winner's hidden, each 1..12 -> 2..24
    assert (task.inputs.lo, task.inputs.hi) == (2, 24)
    assert task.weight_adjustments.lo == sweep(2, 1000) == 3_042_000
    assert task.weight_adjustments.hi == sweep(24, 1000) == 8_190_000
    assert [s.nets for s in plan.stages] == [36, 36, 36, 36] and plan.nets == 144
    (m,) = plan.mammoth
    assert m.slowest_fenn == "range_fenn" and m.monolith == "monolith"
    assert (m.sequential.lo, m.sequential.hi) == (193_752_000 + 3_042_000, 193_752_000 + 8_190_000)
    assert (m.total.lo, m.total.hi) == (193_752_000 + 170_539_200 + 3_042_000, 193_752_000 + 170_539_200 + 8_190_000)
    assert m.ratio == pytest.approx((196_794_000 / 1_358_370_000, 201_942_000 / 1_358_370_000))
    assert (plan.total.lo, plan.total.hi) == (1_725_703_200, 1_730_851_200)
    assert plan.sequential.lo == plan.sequential.hi == 1_358_370_000  # the monolith runs beside MAMMOTH
    # one net each, the largest, at max epochs: mammoth_core.accounting does the sum
    assert m.per_net == mammoth_cost([(MLPSpec((1024, 12, 11)), 800), (MLPSpec((900, 12, 11)), 800)],
                                     (MLPSpec((24, 12, 11)), 1000), (MLPSpec((1924, 12, 11)), 3000))


def test_thesis_arithmetic_per_net():
    """7.6.2.7: 1924-5-11 x 2150 = 20,801,250; 1024-7-11 x 250 + 12-10-11 x 500 = 1,926,250."""
    cost = mammoth_cost([(MLPSpec((1024, 7, 11)), 250), (MLPSpec((900, 5, 11)), 250)],
                        (MLPSpec((12, 10, 11)), 500), (MLPSpec((1924, 5, 11)), 2150))
    assert cost.monolith == 20_801_250 and cost.mammoth_sequential == 1_811_250 + 115_000


def test_plan_cli_table():
    result = runner.invoke(app, ["plan", str(SITE2)], env={"COLUMNS": "140"})
    assert result.exit_code == 0, result.output
    out = result.stdout
    for text in ["conflicting_site2", "1924-H-11, H 1..12", "(2..24)-H-11", "1,358,370,000", "193,752,000",
                 "170,539,200", "3,042,000 – 8,190,000", "196,794,000 – 201,942,000", "14.5% – 14.9%",
                 "MAMMOTH sequential", "(slowest)", "144"]:
        assert text in out, text


def test_plan_cli_json():
    result = runner.invoke(app, ["plan", str(SITE2), "--json"])
    assert result.exit_code == 0, result.output
    d = json.loads(result.stdout)
    assert d["nets"] == 144
    assert d["weight_adjustments"]["total"] == {"min": 1_725_703_200, "max": 1_730_851_200}
    stages = {s["name"]: s for s in d["stages"]}
    assert stages["task"]["inputs"] == {"min": 2, "max": 24}
    assert stages["range_fenn"]["nets"] == 36 and stages["range_fenn"]["depends_on"] == []
    assert stages["task"]["depends_on"] == ["range_fenn", "colour_fenn"]
    (m,) = d["mammoth"]
    assert m["mammoth_sequential"] == {"min": 196_794_000, "max": 201_942_000}
    assert m["monolith_weight_adjustments"] == {"min": 1_358_370_000, "max": 1_358_370_000}
    assert m["ratio"]["min"] == pytest.approx(0.14488, abs=1e-5)


def test_plan_cli_bad_descriptor(tmp_path: Path):
    f = tmp_path / "bad.yaml"
    f.write_text("data: {}\nstages: {}\n")
    result = runner.invoke(app, ["plan", str(f)])
    assert result.exit_code == 2 and result.stdout == ""
    assert result.stderr.startswith(f"error: {f}:1: data:")
    result = runner.invoke(app, ["plan", str(f), "--json"])
    assert result.exit_code == 2 and json.loads(result.stdout)["ok"] is False


def test_plan_genetic_is_a_range():
    plan = make_plan(load(ROOT / "descriptors" / "examples" / "genetic.yaml"))
    (s,) = plan.stages
    assert s.points == 64 * 2 * 4 * 2 and s.chosen_points == 12 * 8 and s.nets == 12 * 8 * 2
    # cheapest 96 points to the dearest 96, x 2 repeats x 3000 epochs
    costs = sorted(weight_adjustments([1924, h, *e, 11], 3000) for h in range(1, 65) for e in ([], [5])
                   for _ in range(8))
    assert (s.weight_adjustments.lo, s.weight_adjustments.hi) == (2 * sum(costs[:96]), 2 * sum(costs[-96:]))
    assert "genetic (12 × 8 generations)" == s.chooser
    assert "96 of 1024 points" in s.formula


def test_plan_reused_fenn_costs_nothing_here():
    plan = make_plan(load(ROOT / "descriptors" / "examples" / "reuse_fenn.yaml"))
    (m,) = plan.mammoth
    stages = {s.name: s for s in plan.stages}
    assert m.reused == ("additive-2024-05-01:obstacle_fenn/1024-7-11/lr0.002/r1",)
    assert stages["task"].inputs.lo == 7 + 1 and stages["task"].inputs.hi == 7 + 12
    assert m.sequential == stages["colour_fenn"].weight_adjustments + stages["task"].weight_adjustments
    assert m.monolith is None and m.ratio is None


def test_plan_budget_shares():
    text = SITE2.read_text().replace("concurrency: 20", "concurrency: 20\nbudget: 1_500_000_000")
    plan = make_plan(loads(text, base_dir=SITE2.parent))
    shares = {s.name: s.budget for s in plan.stages}
    assert shares == {"monolith": 1_358_370_000, "range_fenn": 141_630_000, "colour_fenn": 0, "task": 0}
    console = Console(record=True, width=200)
    for part in render(plan):
        console.print(part)
    out = console.export_text()
    assert "budget 1,500,000,000 weight adjustments" in out
    assert "Shares, in stage order: monolith 1,358,370,000, range_fenn 141,630,000, colour_fenn 0, task 0" in out


@pytest.mark.parametrize(("limits", "whole"), [("concurrency: 8\nmax_bundle: 64", 8),
                                               ("concurrency: 100\nmax_bundle: 16", 16)])
def test_plan_says_how_many_nets_a_bundle_starts_with(limits: str, whole: int):
    """The NetMaker's rule (Header.whole_bundle), as the plan states it."""
    text = SITE2.read_text().replace("concurrency: 20", limits)
    loaded = loads(text, base_dir=SITE2.parent)
    plan = make_plan(loaded)
    assert plan.whole_bundle == loaded.descriptor.whole_bundle == whole == plan.to_dict()["whole_bundle"]
    console = Console(record=True, width=200)
    for part in render(plan):
        console.print(part)
    assert f"a stage's nets start {whole} to a bundle while it has that many left" in console.export_text()


def test_plan_says_each_stage_s_precision_and_what_auto_picks():
    """Monolith and FeNNs have more inputs (900-1924) than exemplars (1000 + 1000): exemplar
    coordinates (dual) cost fewer FLOPs there, and the plan says so before anything runs."""
    text = SITE2.read_text().replace("max_epochs: 800}", "max_epochs: 800, precision: bf16, engine: primal}", 1)
    plan = make_plan(loads(text, base_dir=SITE2.parent))
    got = {s["name"]: (s["precision"], s["engine"], s["engines"]) for s in plan.to_dict()["stages"]}
    assert got == {"monolith": ("fp32", "auto", ["dual"]), "range_fenn": ("bf16", "primal", ["primal"]),
                   "colour_fenn": ("fp32", "auto", ["dual"]), "task": ("fp32", "auto", ["primal"])}
    console = Console(record=True, width=250)
    for part in render(plan):
        console.print(part)
    out = console.export_text()
    assert "bf16, primal engine" in out and "fp32, auto engine: dual" in out and "fp32, auto engine: primal" in out


def test_plan_task_net_winner_combinations():
    plan = make_plan(load(ROOT / "descriptors" / "examples" / "own_npz.yaml"))
    stages = {s.name: s for s in plan.stages}
    task = stages["task"]
    assert task.combinations == 2  # sonar_fenn gives 2 winners, camera_fenn 1
    assert task.points == 2 * 3 * 2 and task.chosen_points == 8 and task.nets == 16
    assert (task.inputs.lo, task.inputs.hi) == (1 + 2, 8 + 6)


def test_plan_piped_prints_full_width_tables() -> None:
    """Not a terminal, no COLUMNS: the tables take their own width instead of 80 columns."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES")}
    out = subprocess.run([sys.executable, "-m", "angel.cli", "plan", str(ROOT / "descriptors" / "demo" / "conflicting.yaml")],
                         capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "…" not in out.stdout, out.stdout
    assert "Weight adjustments" in out.stdout and "colour_fenn" in out.stdout and "Architecture / chooser" in out.stdout
    assert max(len(line) for line in out.stdout.splitlines()) > 80
    assert "\x1b[" not in out.stdout  # no colour codes in a file


def test_the_plan_says_what_each_stage_selects_on():
    text = """
data: {e: {generate: {scenario: edges, exemplars: 80}}}
stages:
  a: {kind: plain, data: e, hidden: [2], validation: 0.25}
  b: {kind: plain, data: e, hidden: [3]}
"""
    plan = make_plan(loads(text))
    assert [s.selects_on for s in plan.stages] == ["validation (25% of training)", "test (no validation set: optimistic)"]
    assert plan.to_dict()["stages"][0]["selects_on"] == "validation (25% of training)"
