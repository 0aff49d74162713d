"""Ray Tune's ASHA driving a per-net PyTorch loop: the peer ``bench/search.py`` grades ANGEL's
pruners against. Installed for the benchmark only (``pip install 'ray[tune]'``), so it runs as its
own process, in whatever Python has Ray (``bench/search.py --ray-python PATH``).

    python bench/ray_peer.py --scenario fenn_obstacles --inputs range --epochs 800 --grace 80

Every trial is one net of the grid (1-12 hidden units x 3 repeats: ``tune.grid_search`` over the
sizes, 3 samples), trained by the same per-net loop as the Optuna peer
(:func:`mammoth_core.reference.plain_net`: sigmoid MLP, summed squared error, 1/sqrt(fan_in) steps,
momentum) and reporting its best test error so far every ``--every`` epochs; ASHA (``grace`` epochs
before any is stopped, reduction factor 3, rungs up to ``--epochs``) ends the poor ones. Prints
JSON: each trial's hidden units, repeat, epochs trained, best test error and whether it ended by
its own stop rule (max epochs, patience) rather than ASHA's, and the weight adjustments they spent
(connections x epochs trained).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _trial(config: dict[str, Any]) -> None:
    import torch
    from ray import tune  # type: ignore[import-not-found,unused-ignore]

    from _peer_loop import peer_data, peer_job, per_net_epochs

    torch.set_num_threads(1)
    data = peer_data(config["scenario"], config["exemplars"], config["inputs"])
    h, repeat, epochs = config["hidden"], config["repeat"], config["epochs"]
    job = peer_job(f"ray-h{h}-r{repeat}", data, h, 1000 * h + repeat, epochs)
    for epoch, best, since in per_net_epochs(job, data):
        stop = bool(config["patience"]) and since >= config["patience"]
        if epoch % config["every"] == 0 or epoch == epochs or stop:
            tune.report({"best": best, "epoch": epoch, "connections": job.spec.connections,
                         "ended": int(epoch == epochs or stop)})  # ended: by its own stop rule, not ASHA
        if stop:
            return


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--inputs", default="", help="one modality (e.g. range); default: all")
    ap.add_argument("--exemplars", type=int, default=1000)
    ap.add_argument("--epochs", type=int, required=True)
    ap.add_argument("--grace", type=int, required=True, help="ASHA's grace period, in epochs")
    ap.add_argument("--every", type=int, default=1, help="epochs between reports (ASHA's time unit is a report)")
    ap.add_argument("--patience", type=int, default=0)
    ap.add_argument("--cpus", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()

    import ray  # type: ignore[import-not-found,unused-ignore]
    from ray import tune  # type: ignore[import-not-found,unused-ignore]
    from ray.tune.schedulers import ASHAScheduler  # type: ignore[import-not-found,unused-ignore]

    here = Path(__file__).resolve().parent  # Ray's workers import mammoth_core and _peer_loop from here
    path = os.pathsep.join([str(here.parent), str(here), os.environ.get("PYTHONPATH", "")])
    ray.init(num_cpus=args.cpus, include_dashboard=False, log_to_driver=False, logging_level="ERROR",
             runtime_env={"env_vars": {"PYTHONPATH": path}})
    space = {"hidden": tune.grid_search(list(range(1, 13))), "repeat": tune.grid_search([0, 1, 2]),
             "scenario": args.scenario, "inputs": args.inputs, "exemplars": args.exemplars, "epochs": args.epochs,
             "every": args.every, "patience": args.patience}
    # ASHA's time is a report: one every `every` epochs
    sched = ASHAScheduler(time_attr="training_iteration", metric="best", mode="min",
                          max_t=max(1, args.epochs // args.every), grace_period=max(1, args.grace // args.every),
                          reduction_factor=3)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        tuner = tune.Tuner(tune.with_resources(_trial, {"cpu": 1}), param_space=space,
                           tune_config=tune.TuneConfig(scheduler=sched, num_samples=1),
                           run_config=tune.RunConfig(storage_path=tmp, name="ray_peer", verbose=0))
        results = tuner.fit()
    seconds = time.perf_counter() - t0
    failed = [r.error for r in results if r.error is not None]
    if failed:  # a trial that crashed is not one ASHA stopped
        ray.shutdown()
        sys.exit(f"{len(failed)} of {len(results)} trials failed; the first: {failed[0]}")
    trials = []
    for r in results:
        m = r.metrics or {}
        trials.append({"hidden": r.config["hidden"], "repeat": r.config["repeat"], "epochs": int(m.get("epoch", 0)),
                       "best": float(m.get("best", math.inf)), "connections": int(m.get("connections", 0)),
                       "ended": bool(m.get("ended", 0))})
    spent = sum(t["epochs"] * t["connections"] for t in trials)
    print(json.dumps({"trials": trials, "weight_adjustments": spent, "seconds": seconds,
                      "stopped_by_asha": sum(not t["ended"] for t in trials)}))
    ray.shutdown()


if __name__ == "__main__":
    main()
