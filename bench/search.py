"""Search that spends less: weight adjustments spent, and the consistent winner found, by the
exhaustive grid, each pruner and the Optuna chooser through a real farm, against Optuna's own TPE +
median pruner and Ray Tune's ASHA each driving a per-net PyTorch loop, on the same sweep.

    python bench/search.py                       # Figure 4's range-FeNN sweep (1-12 hidden x 3 repeats, 800 epochs)
    python bench/search.py --workload site2      # the Site-2 conflicting monolith sweep (1924-H-11, 3000 epochs)
    python bench/search.py --workload genes      # the wider genetic search's FeNN: inputs x resolution x hidden x rate
    python bench/search.py --quick               # a small version (fewer exemplars and epochs), for a smoke test
    python bench/search.py --json

The baseline is the grid, in the same run. A variant's pick is graded on the grid's own results:
the mean, over its repeats, of the best test error its architecture reached when every net trained
to the end; "within 2%" compares that with the grid's winner's. Ray Tune's ASHA peer
(``bench/ray_peer.py``) runs in a Python that has Ray (``--ray-python``; Ray is installed for the
benchmark only, not a dependency); the table says so where it could not run.
Real processes on 127.0.0.1 (a router, a coordinator, 2 workers); nothing here asserts a result.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import textwrap
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import mammoth_core._numerics  # noqa: F401  (flush denormals before torch starts its threads)
from angel.local import LocalFarm

WORKLOADS: dict[str, dict[str, Any]] = {
    # thesis Figure 4: a range FeNN on an obstacle world, 1024-H-11
    "fig4": {"kind": "fenn", "scenario": "fenn_obstacles", "inputs": "[range]", "epochs": 800, "patience": None,
             "eval_every": 1, "pruner_min": 40},
    # thesis 7.6.2.4: the conflicting Site-2 monolith, 1924-H-11, peak near 2150 epochs
    "site2": {"kind": "monolith", "scenario": "conflicting_site2", "inputs": None, "epochs": 3000, "patience": 500,
              "eval_every": 10, "pruner_min": 150},
    # the wider genetic search (descriptors/examples/wider_genetic.yaml's FeNN): which sensors feed it
    # their resolution and connectivity are genes beside hidden units and the learning rate (432 points)
    "genes": {"kind": "fenn", "scenario": "conflicting_site2", "inputs": "{any_of: [range, colour]}", "epochs": 1000,
              "patience": None, "eval_every": 1, "pruner_min": 100, "exemplars": 500, "repeats": 2,
              "learning_rate": "[0.005, 0.02]", "more": "resolution: [1, 2, 4]\n            connectivity: [full, rows]"},
}

VARIANTS: dict[str, tuple[str, str]] = {  # name -> (chooser, pruner), YAML flow mappings
    "grid": ("grid", "none"),
    "median": ("grid", "{kind: median, min_epochs: MIN, startup: 5}"),
    "halving": ("grid", "{kind: halving, min_epochs: MIN, eta: 3}"),
    "asha": ("grid", "{kind: asha, min_epochs: MIN, eta: 3}"),
    "hyperband": ("grid", "{kind: hyperband, min_epochs: MIN, eta: 3}"),
    "optuna-tpe": ("{kind: optuna, sampler: tpe, trials: 6, batch: 2}", "none"),
    "optuna-tpe+asha": ("{kind: optuna, sampler: tpe, trials: 6, batch: 2}", "{kind: asha, min_epochs: MIN, eta: 3}"),
    "genetic": ("{kind: genetic, population: 8, generations: 5}", "none"),
    "genetic+asha": ("{kind: genetic, population: 8, generations: 5}", "{kind: asha, min_epochs: MIN, eta: 3}"),
    "optuna-tpe-40": ("{kind: optuna, sampler: tpe, trials: 40, batch: 8}", "none"),
}
DEFAULT_VARIANTS = [v for v in VARIANTS if not v.startswith("genetic") and v != "optuna-tpe-40"]
GENES_VARIANTS = ["grid", "genetic", "genetic+asha", "optuna-tpe-40", "asha"]


@dataclass
class Row:
    variant: str
    nets: int
    weight_adjustments: int
    of_grid: float
    winner: int | str | None  # hidden units of the consistent (or best) pick (genes: its net id's point)
    winner_grid_error: float | None  # that architecture's mean best test error in the grid run
    within_2pct: bool
    seconds: float
    note: str = ""


def _descriptor(w: dict[str, Any], exemplars: int, epochs: int, chooser: str, pruner: str) -> str:
    inputs = f"\n            inputs: {w['inputs']}" if w["inputs"] else ""
    patience = f", patience: {w['patience']}" if w["patience"] and w["patience"] < epochs else ""
    more = f"\n            {w['more']}" if w.get("more") else ""
    return textwrap.dedent(f"""\
        name: search
        seed: 0
        concurrency: 100
        data:
          world: {{generate: {{scenario: {w['scenario']}, exemplars: {exemplars}, seed: 0}}}}
        stages:
          sweep:
            kind: {w['kind']}
            data: world{inputs}{more}
            hidden: {{from: 1, to: 12}}
            repeats: {w.get('repeats', 3)}
            chooser: {chooser}
            pruner: {pruner}
            winners: {{by: consistent}}
            train: {{max_epochs: {epochs}, eval_every: {w['eval_every']}, learning_rate: {w.get('learning_rate', 0.002)}, momentum: 0.5{patience}}}
        """)


def _farm_run(root: Path, text: str) -> tuple[Any, float]:
    from angel.report.data import build_report
    from angel.report.data._run import read_run
    from angel.store import FileRunStore

    root.mkdir(parents=True, exist_ok=True)
    desc = root / "search.yaml"
    desc.write_text(text)
    farm = LocalFarm(root / "farm", 2, threads=1)
    farm.start()
    client = farm.client(timeout=60)
    try:
        farm.wait_for_workers(client, timeout=90)
        t0 = time.perf_counter()
        reply = client.submit(desc)
        assert reply.ok and reply.run_id, reply.errors
        client.wait(reply.run_id, every=0.2, timeout=3600)
        seconds = time.perf_counter() - t0
        return build_report(read_run(FileRunStore(root / "farm" / "runs"), reply.run_id)), seconds
    finally:
        client.close()
        farm.stop()


def _key(p: Any, genes: bool) -> Any:
    """What a pick is graded by: its hidden units, or (genes) its whole point."""
    return (p.net, p.learning_rate, tuple(p.inputs), p.resolution) if genes else p.hidden


def _label(key: Any, genes: bool) -> int | str:
    if not genes:
        return int(key)
    net, lr, inputs, res = key
    return f"{'+'.join(inputs)}/res{res}/{net}/lr{lr:g}"


def _grade(report: Any, truth: dict[Any, float], best: float, genes: bool = False
           ) -> tuple[int | str | None, float | None, bool]:
    (stage,) = report.best
    pick = stage.chosen
    if pick is None:
        return None, None, False
    err = truth.get(_key(pick, genes))
    return _label(_key(pick, genes), genes), err, err is not None and err <= best * 1.02


def _optuna_peer(w: dict[str, Any], exemplars: int, epochs: int, truth: dict[int, float], best: float,
                 trials: int, warmup: int) -> Row:
    """Optuna's TPE + MedianPruner, each trial one net trained by a plain per-net PyTorch loop
    (the same maths: sigmoid MLP, summed squared error, 1/sqrt(fan_in) steps, momentum)."""
    import optuna
    import torch

    from _peer_loop import peer_data, peer_job, per_net_epochs
    from mammoth_core.spec import MLPSpec

    data = peer_data(w["scenario"], exemplars, "range" if w["inputs"] else "")
    n_in, n_out = data.n_inputs, data.n_outputs
    spent = [0]

    def objective(trial: optuna.Trial) -> float:
        h = trial.suggest_int("hidden", 1, 12)
        job = peer_job(f"t{trial.number}", data, h, trial.number, epochs)
        best_err = math.inf
        for trained, best_err, since in per_net_epochs(job, data):
            epoch = trained - 1
            spent[0] += job.spec.connections
            if epoch % w["eval_every"] == 0:
                trial.report(best_err, epoch)
                if trial.should_prune():
                    raise optuna.TrialPruned()
            if w["patience"] and since >= w["patience"]:
                break
        return best_err

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=0),
                                pruner=optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=warmup))
    t0 = time.perf_counter()
    torch.set_num_threads(2)
    study.optimize(objective, n_trials=trials)
    seconds = time.perf_counter() - t0
    # its pick, graded like ANGEL's: the hidden size with the best mean over its completed trials
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    by_h: dict[int, list[float]] = {}
    for t in done:
        by_h.setdefault(int(t.params["hidden"]), []).append(float(t.value))  # type: ignore[arg-type]
    pick = min(by_h, key=lambda h: (sum(by_h[h]) / len(by_h[h]), h)) if by_h else None
    err = truth.get(pick) if pick is not None else None
    grid = sum(MLPSpec((n_in, h, n_out)).connections for h in range(1, 13)) * 3 * epochs
    return Row("optuna TPE + median, per-net loop", len(study.trials), spent[0], spent[0] / grid, pick, err,
               err is not None and err <= best * 1.02, seconds,
               f"{len(done)} trials completed, {trials - len(done)} pruned")


def run(workload: str, quick: bool, variants: list[str], peer_trials: int, min_epochs: int | None = None,
        peers: bool = True, ray_python: str = sys.executable) -> list[Row]:
    w = WORKLOADS[workload]
    exemplars, epochs = (300, max(200, w["epochs"] // 4)) if quick else (w.get("exemplars", 1000), w["epochs"])
    genes = workload == "genes"
    minimum = min_epochs or max(10, w["pruner_min"] // (4 if quick else 1))
    rows: list[Row] = []
    truth: dict[int, float] = {}
    best = math.inf
    with tempfile.TemporaryDirectory() as tmp:
        for i, name in enumerate(["grid", *[v for v in variants if v != "grid"]]):
            chooser, pruner = VARIANTS[name]
            text = _descriptor(w, exemplars, epochs, chooser, pruner.replace("MIN", str(minimum)))
            report, seconds = _farm_run(Path(tmp) / f"v{i}", text)
            (stage,) = report.stages
            if name == "grid":
                (sb,) = report.best
                truth = {_key(p, genes): p.mean_best_test_error for p in sb.points if p.mean_best_test_error is not None}
                best = min(truth.values())
                grid_wa = stage.weight_adjustments_spent
            hidden, err, ok = _grade(report, truth, best, genes)
            rows.append(Row(name, stage.nets, stage.weight_adjustments_spent, stage.weight_adjustments_spent / grid_wa,
                            hidden, err, ok, seconds, f"{len(stage.pruned)} pruned" if stage.pruned else ""))
            print(_line(rows[-1]), flush=True)
    if not peers or genes:
        return rows
    try:
        rows.append(_optuna_peer(w, exemplars, epochs, truth, best, peer_trials, minimum))
        print(_line(rows[-1]), flush=True)
    except ImportError as e:
        print(f"optuna peer not run: {e}", flush=True)
    rows.append(_ray_peer(w, exemplars, epochs, truth, best, minimum, ray_python))
    print(_line(rows[-1]), flush=True)
    return rows


def _ray_peer(w: dict[str, Any], exemplars: int, epochs: int, truth: dict[Any, float], best: float,
              warmup: int, python: str) -> Row:
    """Ray Tune's ASHA over the grid's 36 nets, each a per-net loop (``bench/ray_peer.py``, run by a
    Python that has Ray); its pick graded like the Optuna peer's: the hidden size with the best mean
    over its trials that ASHA let finish."""
    import subprocess

    cmd = [python, str(Path(__file__).with_name("ray_peer.py")), "--scenario", w["scenario"], "--exemplars",
           str(exemplars), "--epochs", str(epochs), "--grace", str(warmup), "--every", str(w["eval_every"]),
           "--patience", str(w["patience"] or 0)]
    if w["inputs"]:
        cmd += ["--inputs", "range"]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode != 0:
        why = "Ray is not installed there" if "No module named 'ray'" in out.stderr else out.stderr.strip()[-300:]
        return Row("Ray Tune ASHA, per-net loop", 0, 0, math.nan, None, None, False, 0.0,
                   f"not run ({python}): {why}")
    r = json.loads(out.stdout.strip().splitlines()[-1])
    trials = r["trials"]
    by_h: dict[int, list[float]] = {}
    for t in trials:
        if t["ended"]:  # by its own stop rule: ASHA let it finish
            by_h.setdefault(int(t["hidden"]), []).append(float(t["best"]))
    pick = min(by_h, key=lambda h: (sum(by_h[h]) / len(by_h[h]), h)) if by_h else None
    err = truth.get(pick) if pick is not None else None
    grid = sum(t["connections"] for t in trials) * epochs
    return Row("Ray Tune ASHA, per-net loop", len(trials), int(r["weight_adjustments"]), r["weight_adjustments"] / grid,
               pick, err, err is not None and err <= best * 1.02, float(r["seconds"]),
               f"{len(trials) - r['stopped_by_asha']} trials completed, {r['stopped_by_asha']} stopped by ASHA")


def _line(r: Row) -> str:
    err = "—" if r.winner_grid_error is None else f"{r.winner_grid_error:.5g}"
    share = "—" if math.isnan(r.of_grid) else f"{r.of_grid:6.1%}"
    return (f"  {r.variant:34s} nets {r.nets:3d}  w.a. {r.weight_adjustments:14,d} ({share} of the grid)  "
            f"winner H={r.winner}  its grid error {err}  within 2%: {'yes' if r.within_2pct else 'no':3s}  "
            f"{r.seconds:6.1f} s  {r.note}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workload", choices=[*WORKLOADS, "both"], default="fig4", help="both: fig4 and site2")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--variant", action="append", choices=list(VARIANTS), help="(repeatable) default: all")
    ap.add_argument("--peer-trials", type=int, default=36, help="trials of Optuna's own TPE + median (default 36, the grid's nets)")
    ap.add_argument("--min-epochs", type=int, help="the pruners' grace period (default: the workload's, 40 / 150)")
    ap.add_argument("--no-peers", action="store_true", help="ANGEL's variants only")
    ap.add_argument("--ray-python", default=sys.executable,
                    help="a Python with Ray Tune installed, for the ASHA peer (default: this one)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    out = {}
    for wl in (["fig4", "site2"] if args.workload == "both" else [args.workload]):
        print(f"{wl}{' (quick)' if args.quick else ''}:", flush=True)
        out[wl] = [asdict(r) for r in run(wl, args.quick, args.variant or (GENES_VARIANTS if wl == "genes" else DEFAULT_VARIANTS), args.peer_trials,
                                          args.min_epochs, not args.no_peers, args.ray_python)]
    if args.json:
        json.dump(out, sys.stdout, indent=2, default=str)
        print()


if __name__ == "__main__":
    main()
