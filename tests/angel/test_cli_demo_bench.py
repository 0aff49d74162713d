"""Sweep summaries and the benchmark command, through the real CLI (``angel demo`` is in tests/system)."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from angel.cli import app
from angel.sweep import summarize
from mammoth_core.train import train

from tests.mammoth_core.helpers import sweep, teacher_data

runner = CliRunner()


def test_summary_prefers_the_consistently_good_size() -> None:
    """Lowest single error and lowest mean across seeds can differ; both are reported."""
    data = teacher_data()
    states = train(sweep(20, 5, [2, 6], seeds=3, max_epochs=40, learning_rate=0.05), data)
    # make one 2-unit net look best by itself while 6 units are better on average
    states[0].best_test_error = 0.001
    s = summarize(states, data, seconds=1.0)
    assert s.best.hidden == 2 and s.best.net_id == states[0].net_id
    by = {r.hidden: r.mean_best_test_error for r in s.by_hidden}
    assert all(m is not None for m in by.values())  # no net failed
    assert s.consistent_hidden == min(by, key=lambda h: by[h] or 0.0)
    # the consistent point's net is its best repeat (angel.ranking, as the NetMaker's winners)
    assert s.consistent.hidden == s.consistent_hidden
    assert s.consistent.best_test_error == min(r.best_test_error for r in s.nets if r.hidden == s.consistent_hidden)


def test_bench_sweep_reports_ratios_against_the_same_run() -> None:
    result = runner.invoke(app, ["bench", "sweep", "--epochs", "3", "--inputs", "900", "--json",
                                 "--variant", "auto/fp32", "--variant", "primal/bf16"])
    assert result.exit_code == 0, result.output
    r = json.loads(result.stdout)
    for key in ("fused_seconds", "per_net_seconds", "speedup", "weight_adjustments_per_second", "gflops",
                "gemm_gflops"):
        assert isinstance(r[key], float) and r[key] > 0, key
    assert r["nets"] == 12 and r["weight_adjustments"] == sum((900 * h + 11 * h) * 3 for h in range(1, 13))
    assert abs(r["speedup"] - r["per_net_seconds"] / r["fused_seconds"]) < 1e-9
    assert [v["precision"] for v in r["variants"]] == ["fp32", "bf16"]


def test_bench_sweep_trains_the_newer_rules_in_both_runs() -> None:
    """Cross-entropy with Adam on mini-batches runs in both (on the primal engine), and the weight
    adjustments count each mini-batch update."""
    result = runner.invoke(app, ["bench", "sweep", "--epochs", "4", "--inputs", "900", "--json", "--optimizer", "adam",
                                 "--loss", "cross_entropy", "--batch", "250", "--variant", "auto/fp32"])
    assert result.exit_code == 0, result.output
    r = json.loads(result.stdout)
    assert r["weight_adjustments"] == sum((900 * h + 11 * h) * 4 * 4 for h in range(1, 13))  # 1000 / 250 updates
    assert r["variants"][0]["engine"] == "primal"
    bad = runner.invoke(app, ["bench", "sweep", "--loss", "hinge"])
    assert bad.exit_code == 2 and "--loss must be sse or cross_entropy" in bad.output


def test_bench_repeat_reports_the_best_of_interleaved_runs() -> None:
    result = runner.invoke(app, ["bench", "sweep", "--epochs", "2", "--inputs", "900", "--json", "--no-baseline",
                                 "--repeat", "3", "--variant", "primal/fp32", "--variant", "dual/fp32"])
    assert result.exit_code == 0, result.output
    r = json.loads(result.stdout)
    assert r["repeat"] == 3 and r["per_net_seconds"] is None
    for v in r["variants"]:
        assert len(v["runs_seconds"]) == 3 and v["seconds"] == min(v["runs_seconds"])
    assert r["fused_seconds"] == r["variants"][0]["seconds"]


def test_bench_rejects_a_bad_variant() -> None:
    result = runner.invoke(app, ["bench", "sweep", "--variant", "fast/fp8"])
    assert result.exit_code == 2
    assert "error: --variant fast/fp8" in result.output and "Traceback" not in result.output


def test_angel_run_refuses_data_outside_its_folders_before_starting_a_farm(tmp_path, monkeypatch) -> None:  # noqa: ANN001
    """``angel run`` serves data from the descriptor's folder and the working directory only: a
    file elsewhere is refused at once, with the folders it may use, as its coordinator would refuse
    it after starting."""
    import shutil
    from pathlib import Path

    ROOT = Path(__file__).resolve().parents[2]
    (tmp_path / "data").mkdir()
    (tmp_path / "search").mkdir()
    (tmp_path / "elsewhere").mkdir()
    shutil.copy(ROOT / "descriptors" / "examples" / "tiny_sensors.npz", tmp_path / "data" / "d.npz")
    desc = tmp_path / "search" / "s.yaml"
    desc.write_text(f"data: {{d: {{path: {tmp_path / 'data' / 'd.npz'}}}}}\n"
                    "stages: {s: {kind: plain, data: d, hidden: [2], train: {max_epochs: 5}}}\n")
    monkeypatch.chdir(tmp_path / "elsewhere")
    result = runner.invoke(app, ["run", str(desc), "--workers", "1", "--runs", str(tmp_path / "runs")])
    assert result.exit_code == 2, result.output
    assert "outside the folders" in result.output and str(tmp_path / "search") in result.output
    assert not (tmp_path / "runs").exists()  # no farm was started
