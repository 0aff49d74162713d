"""The thesis's simulated conflicting-obstacle experiment (7.6.2.3-7.6.2.9), end to end, in this
process: monolith 1924-H-11 against MAMMOTH (range FeNN 1024-H-11 + colour FeNN 900-H-11, frozen
and harvested, + Task Net), on the same Site 2 data.

    python bench/conflicting.py                  # the full run: a few minutes on 2 cores
    python bench/conflicting.py --quick          # a small version, well under a minute
    python bench/conflicting.py --random         # also drive conflicting_random (generalisation)
    angel drive out/conflicting/mammoth.safetensors --baseline straight   # replay a winner

Prints the sweeps (fitness by hidden units), the closed-loop table of thesis 7.6.2.9.2 (deviation
from the IODA, average minimum distance, collisions; monolith, MAMMOTH, IODA, drive-straight),
the z-values, the cost table (weight adjustments to each winner's best epoch; MAMMOTH sequential
= slowest FeNN + Task Net) with the ratio, the harvest's forward passes, the whole sweeps' cost
(thesis 7.7) and the wall time; then the figures as JSON. The machine may be shared: timings are
one run's, not a best-of. Nothing here asserts a result.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rich.console import Console
from rich.markup import escape

import mammoth_core._numerics  # noqa: F401  (flush denormals before torch starts its threads)
from angel.experiment import (
    CYCLES,
    HIDDEN,
    MAX_EPOCHS,
    NEAR_BEST,
    TASK_MAX_EPOCHS,
    ExperimentResult,
    conflicting_experiment,
    drive_table,
)
from angel.tables import best_net_lines, count, mammoth_cost_table, sweep_table

# --quick: exemplars, hidden sizes, repeats, max epochs, Task Net max epochs, cycles
QUICK: tuple[int, tuple[int, ...], int, int, int, int] = (300, (2, 5, 8), 2, 1500, 3000, 2000)


def report(r: ExperimentResult, console: Console) -> None:
    s = r.settings
    console.print(f"[bold]Conflicting obstacles, simulated Site 2[/bold]: {s['exemplars']} + {s['exemplars']} "
                  f"exemplars per data set, H in {s['hidden']}, {s['repeats']} repeats, up to {s['max_epochs']} "
                  f"epochs, Task Net {s['task_max_epochs']} (lr {s['learning_rate']}, momentum {s['momentum']}, test error every "
                  f"{s['eval_every']}), {s['threads']} threads", soft_wrap=True)
    for fam in (r.monolith, *r.fenns, r.task):
        console.print(sweep_table(fam.summary, title=escape(f"{fam.role}: {fam.summary.n_train} exemplars of {fam.data}")))
        for line in best_net_lines(fam.summary):
            console.print(escape(line), soft_wrap=True)
        if fam.role.endswith("fenn"):
            b, c = fam.best, fam.consistent
            console.print(f"  FeNN picks: lowest error {b.net} ({b.net_id}, {b.best_test_error:.1f} at epoch "
                          f"{b.best_epoch}); consistent size {c.net} ({c.net_id}, {c.best_test_error:.1f} at epoch "
                          f"{c.best_epoch}); frozen: {fam.choice} -> {fam.chosen.net_id}", soft_wrap=True)
    for scenario in s["scenarios"]:
        rows = [r.drive_row(d, scenario) for d in ("monolith", "mammoth", "ioda", "straight")]
        labels = [f"Monolithic {r.monolith.chosen.net}", f"MAMMOTH {r.task.chosen.net}", "IODA", "Straight"]
        console.print(drive_table(rows, labels))
        for z in (z for z in r.z if z.scenario == scenario):
            text = "undefined" if z.test is None else (
                f"{z.test.z:+.2f} (p = {z.test.p_value:.2g}, "
                f"{'significant' if z.test.significant(0.01) else 'not significant'} at 1%)")
            console.print(f"  z {z.sample1} - {z.sample2}: {text}")
    console.print(mammoth_cost_table(r.cost, title="Weight adjustments to each winner's best test error"))
    near = r.cost_near_best
    console.print(f"To within {NEAR_BEST:.0%} of each best test error: " + ", ".join(
        f"{c.net} {count(c.epochs)} epochs" for c in near.nets) + f"; MAMMOTH sequential "
        f"{count(near.mammoth_sequential)} vs monolith {count(near.monolith)} weight adjustments "
        f"({near.ratio or float('nan'):.1%}).", soft_wrap=True)
    h, search = r.harvest, r.search
    console.print(f"Harvest: {h.harvests} FeNN harvests ({count(h.forward_passes)} forward passes) spared the "
                  f"Task Net sweep {count(h.forward_passes_avoided)} FeNN forward passes: "
                  f"{count(h.forward_passes_saved)} saved.", soft_wrap=True)
    ratio = search["mammoth_sequential"] / search["monolith"] if search["monolith"] else float("nan")
    console.print(f"Whole sweeps (thesis 7.7): monolith {count(search['monolith'])} weight adjustments; MAMMOTH "
                  f"sequential {count(search['mammoth_sequential'])} (slower FeNN sweep {count(search['fenns_max'])}"
                  f" + Task Net sweep {count(search['task'])}), total {count(search['mammoth_total'])}; "
                  f"sequential/monolith {ratio:.1%}.", soft_wrap=True)
    console.print("Wall time: " + ", ".join(f"{k} {v:.1f} s" for k, v in r.seconds.items()), soft_wrap=True)
    if r.files:
        console.print("Saved: " + ", ".join(f"{k} {v}" for k, v in r.files.items()), soft_wrap=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="a small version: 300 exemplars, H in 2,5,8, 2 repeats, 1500 epochs (Task Net 3000), 2000 cycles")
    ap.add_argument("--exemplars", type=int, default=1000)
    ap.add_argument("--hidden", default="", help="hidden sizes for every family, e.g. 2,4,6 (default 2..12)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--max-epochs", type=int, default=MAX_EPOCHS)
    ap.add_argument("--task-max-epochs", type=int, default=TASK_MAX_EPOCHS)
    ap.add_argument("--cycles", type=int, default=CYCLES)
    ap.add_argument("--random", action="store_true", help="also drive conflicting_random")
    ap.add_argument("--fenn-choice", choices=("best", "consistent"), default="best")
    ap.add_argument("--out", type=Path, default=Path("out/conflicting"), help="where the winners are saved")
    ap.add_argument("--cache", type=Path, default=None, help="on-disk activation cache (default: memory)")
    args = ap.parse_args()
    hidden = tuple(int(h) for h in args.hidden.split(",")) if args.hidden else HIDDEN
    exemplars, repeats, max_epochs, cycles = args.exemplars, args.repeats, args.max_epochs, args.cycles
    task_max_epochs = args.task_max_epochs
    if args.quick:
        exemplars, hidden, repeats, max_epochs, task_max_epochs, cycles = QUICK
    err = Console(stderr=True)
    result = conflicting_experiment(
        exemplars, args.seed, hidden=hidden, fenn_hidden=hidden, task_hidden=hidden, repeats=repeats,
        max_epochs=max_epochs, task_max_epochs=task_max_epochs, cycles=cycles, fenn_choice=args.fenn_choice,
        scenarios=("conflicting_site2", "conflicting_random") if args.random else ("conflicting_site2",),
        cache_dir=args.cache, out_dir=args.out, progress=lambda line: err.print(f"[dim]{line}[/dim]"))
    report(result, Console(width=max(120, Console().width)))
    sys.stdout.flush()
    print(json.dumps(result.to_dict(), indent=2, default=str))


if __name__ == "__main__":
    main()
