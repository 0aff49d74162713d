"""``angel demo``: the README's main job, on any fresh machine.

It starts a local coordinator and two workers on loopback as real processes, runs a small
MAMMOTH-vs-monolith search on the simulator's conflicting-obstacle task (thesis 7.6.2: avoid dirt
mounds, drive over vegetation) — the FeNN sweeps side by side, the Task Net sweep on the
winners' cached hidden activations, the monolith sweep on raw inputs — writes the report
(fitness surfaces, best nets, the cost table) and returns the headline figures. ``quick``
sweeps the edge-detector FeNN on the built-in 7x7 edge images instead (under a minute).

The descriptors are kept here as text so an installed package can run them; the copies under
``descriptors/demo/`` are checked to be identical by the tests.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from angel import protocol as P
from angel.exceptions import UsageError
from mammoth_core.data.dataset import Dataset
from mammoth_core.data.edges import make_edges
from mammoth_core.state import TrainConfig

__all__ = ["DEMO_DESCRIPTOR", "QUICK_DESCRIPTOR", "Headline", "run_demo", "report_dir", "headline",
           "DEMO_HIDDEN", "QUICK_HIDDEN", "demo_config", "demo_data"]

DEMO_DESCRIPTOR = """\
# The demo: MAMMOTH against a monolith on the simulator's conflicting-obstacle task (thesis 7.6.2),
# small enough for a few minutes on a 2-core laptop. Avoid dirt mounds, drive over vegetation.
# FeNN sweeps (range on a dirt-only world, colour on a vegetation-only world) train in parallel;
# the Task Net sweep trains on the winners' cached hidden activations; the monolith sweep on raw inputs.
name: demo-conflicting
seed: 0
concurrency: 64
max_bundle: 6                     # bundles small enough to spread over the workers

data:
  site2: {generate: {scenario: conflicting_site2, exemplars: 500, seed: 0}}   # monolith + Task Net data
  dirt: {generate: {scenario: fenn_dirt, exemplars: 500, seed: 1}}           # range FeNN world
  vegetation: {generate: {scenario: fenn_vegetation, exemplars: 500, seed: 2}}  # colour FeNN world

stages:
  monolith:
    kind: monolith                # 1924-H-11, range + colour
    data: site2
    hidden: [2, 4, 6, 8]
    repeats: 2
    train: &train
      max_epochs: 5000
      learning_rate: 0.01         # 0.002 learns these nets too, but needs ~5x the epochs (angel/experiment.py)
      momentum: 0.5
      eval_every: 10
      patience: 500
      checkpoint_every: 100
    fitness: [sse, steering_deviation]

  range_fenn:
    kind: fenn
    data: dirt
    inputs: [range]               # 1024-H-11
    hidden: [2, 4, 6, 8]
    repeats: 2
    train: *train
    fitness: [sse, steering_deviation]
    winners: {by: consistent, count: 1}

  colour_fenn:
    kind: fenn
    data: vegetation
    inputs: [colour]              # 900-H-11; trained to AVOID vegetation (its output is not the task's)
    hidden: [2, 4, 6, 8]
    repeats: 2
    train: *train
    fitness: [sse, steering_deviation]
    winners: {by: consistent, count: 1}

  task:
    kind: tasknet
    data: site2
    fenns: [range_fenn, colour_fenn]
    hidden: [4, 8, 12]
    repeats: 2
    train: {<<: *train, max_epochs: 8000}   # tiny nets: epochs are cheap
    fitness: [sse, steering_deviation]
"""

QUICK_DESCRIPTOR = """\
# The quick demo: the thesis's edge-detector FeNN (6.4.1.3) on the built-in 7x7 edge images,
# a hidden-unit x seed sweep through a local coordinator and two workers in well under a minute.
name: demo-edges
seed: 0
concurrency: 64
max_bundle: 6
data:
  edges: {generate: {scenario: edges, exemplars: 900, seed: 0}}   # 900 train + 900 distinct test
stages:
  edge_fenn:
    kind: fenn
    data: edges
    hidden: [1, 2, 4, 8, 12]
    repeats: 2
    train:
      max_epochs: 1500
      learning_rate: 0.1          # the edge task learns slowly at the thesis's 0.002 (see demo_config)
      momentum: 0.5
      patience: 300
      checkpoint_every: 250
    fitness: [sse, classification_error]
"""

# the in-process sweep of the edge task (angel.sweep.local_sweep), for notebooks and tests
DEMO_HIDDEN = (1, 2, 3, 4, 6, 8, 12)
QUICK_HIDDEN = (1, 2, 4, 8)


def demo_data() -> Dataset:
    """The thesis's artificial edge images: 900 training, 900 distinct test exemplars."""
    return make_edges(900, 900, seed=0)


def demo_config(quick: bool = False) -> TrainConfig:
    # The edge task learns slowly at the thesis's 0.002 (see train.py's convention); 0.1 with
    # momentum 0.5 was the best of the rates tried (0.02-0.2, momentum 0.5/0.9) within 2000 epochs.
    return TrainConfig(max_epochs=600 if quick else 2000, learning_rate=0.1, momentum=0.5,
                       patience=150 if quick else 400)


@dataclass(frozen=True)
class Headline:
    """The figures the demo ends with."""

    run_id: str
    report_html: Path
    seconds: float
    lines: list[str]
    monolith_weight_adjustments: int | None
    mammoth_weight_adjustments: int | None
    ratio: float | None
    best: Mapping[str, Mapping[str, object]]


def headline(report: object, run_id: str, html: Path, seconds: float) -> Headline:
    """Best nets per stage, weight adjustments to peak, and the MAMMOTH/monolith ratio."""
    from angel.report.data import Report
    from angel.tables import count, percent

    assert isinstance(report, Report)
    lines, best = [], {}
    for b in report.best:
        pick = b.chosen or b.best
        if pick is None:
            continue
        best[b.stage] = {"net": pick.net, "net_id": pick.net_id, "best_test_error": pick.best_test_error,
                         "best_epoch": pick.best_epoch, "weight_adjustments_to_peak": pick.weight_adjustments_to_peak}
        err = "—" if pick.best_test_error is None else f"{pick.best_test_error:,.2f}"
        rel = "" if pick.relative_best_test_error is None else f" (relative {pick.relative_best_test_error:.4g})"
        rule = "consistent" if b.chosen is not None and b.chosen is b.consistent and b.winners_by == "consistent" \
            else "best net"
        lines.append(f"{b.stage:12s} winner ({rule}) {pick.net:12s} test SSE {err}{rel} at epoch {pick.best_epoch}, "
                     f"{count(pick.weight_adjustments_to_peak)} weight adjustments to peak")
    mono = mam = None
    ratio = None
    for c in report.costs:
        mono, mam, ratio = c.monolith, c.mammoth_sequential, c.ratio
        lines.append(f"MAMMOTH ({c.experiment}): slowest FeNN + Task Net = {count(mam)} weight adjustments "
                     f"to peak; monolith {count(mono)}; MAMMOTH/monolith = {percent(ratio)}")
    lines += [f"caution: {c.message}" for c in report.cautions]  # before anyone quotes the figures above
    return Headline(run_id, html, seconds, lines, mono, mam, ratio, best)


def run_demo(quick: bool, runs: Path, out: Path | None = None, workers: int = 2,
             on_update: Callable[[P.StatusReply], None] | None = None,
             on_started: Callable[[str], None] | None = None, dashboard: str | None = None,
             on_dashboard: Callable[[str], None] | None = None) -> Headline:
    """Run the demo on a local farm and write its report; return the headline figures.
    ``dashboard``: HOST:PORT to serve the dashboard on meanwhile (its address to ``on_dashboard``)."""
    import time

    from angel.local import local_farm
    from angel.report.output import make_report

    runs = runs.resolve()
    runs.mkdir(parents=True, exist_ok=True)
    desc = runs / ("demo-edges.yaml" if quick else "demo-conflicting.yaml")
    desc.write_text(QUICK_DESCRIPTOR if quick else DEMO_DESCRIPTOR)
    t0 = time.perf_counter()
    with local_farm(runs, workers, data_roots=(runs,), dashboard=dashboard) as farm:
        client = farm.client()
        try:
            farm.wait_for_workers(client)
            if on_dashboard is not None and farm.dashboard_url:
                on_dashboard(farm.dashboard_url)
            reply = client.submit(desc)
            if not reply.ok or reply.run_id is None:
                raise UsageError("the demo descriptor was refused:\n" + "\n".join(reply.errors))
            if on_started is not None:
                on_started(reply.run_id)
            client.wait(reply.run_id, on_update=on_update)
        finally:
            client.close()
    seconds = time.perf_counter() - t0
    out = out or report_dir(runs, quick)
    report, files = make_report(runs, reply.run_id, out)
    return headline(report, reply.run_id, files.get("html", out / "report.html"), seconds)


def report_dir(runs: Path, quick: bool) -> Path:
    """Where a demo's report goes by default: each demo its own folder (the quick one must not
    overwrite the full one's report.html, nor leave its pictures beside it)."""
    return runs / ("report-quick" if quick else "report")
