"""Run store benchmark: the MCAP event log and the columnar fitness table against naive baselines,
measured in the same run.

    python bench/store.py                    # 20,000 events per kind; fitness 10,000 nets x 100 epochs
    python bench/store.py --events 5000 --nets 2000
    python bench/store.py --file-nets 10000  # run the file-per-row baseline at full size (slow, 1M files)

Baselines:

* events: JSON lines (``json.dumps`` of each event, one line, flushed per event; fsynced per event
  where ANGEL fsyncs too), read back by ``json.loads`` + pydantic validation of each line.
* fitness: (a) JSON lines, one line per (net, epoch) row, read back into per-net arrays;
  (b) one JSON file per net per epoch (the directory-per-trial habit), on ``--file-nets`` nets and
  extrapolated per row to the full size.

Prints a table, then the figures as one JSON line. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from angel.events import ChosenNet, Event, Fitness, NetQueued, NetsChosen, NetSpec, NetStarted, parse_event  # noqa: E402
from angel.store import FileRunStore, replay  # noqa: E402
from angel.store._fitness import FitnessWriter, read_fitness  # noqa: E402

RUN = "bench"


def small_events(n: int) -> list[Event]:
    return [NetQueued(run_id=RUN, net_ids=[f"n{i}"], reason="chosen") for i in range(n)]


def durable_events(n: int) -> list[Event]:
    return [NetStarted(run_id=RUN, net_ids=[f"n{i}"], bundle_id=f"b{i}", worker_id="ws-3", from_epoch=[0]) for i in range(n)]


def fitness_events(n: int, bundle: int) -> list[Event]:
    rng = np.random.default_rng(0)
    ids = [f"n{i}" for i in range(bundle)]
    out: list[Event] = []
    for k in range(n):
        out.append(Fitness(run_id=RUN, bundle_id="b0", net_ids=ids, epochs=[k + 1] * bundle,
                           train_error=rng.random(bundle).tolist(), test_error=rng.random(bundle).tolist(),
                           weight_adjustments=[77 * (k + 1)] * bundle))
    return out


def timed(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def bench_events(tmp: Path, name: str, events: list[Event], fsync_baseline: bool) -> dict[str, float]:
    store = FileRunStore(tmp / f"ev-{name}")

    ids = sorted({n for e in events for n in getattr(e, "net_ids", [])})
    chosen = NetsChosen(run_id=RUN, nets=[ChosenNet(net_id=n, spec=NetSpec(layers=[49, 7, 1]), seed=0) for n in ids])

    def angel_write() -> None:
        with store.create(RUN, "bench") as run:
            run.log(chosen)  # the nets exist, as in a real search
            run.flush()
            preamble.append(seg.stat().st_size)  # header, schemas, channels, first events
            t0 = time.perf_counter()
            for e in events:
                run.log(e)
            run.flush()  # everything written (and fsynced where durable)
            times.append(time.perf_counter() - t0)

    times: list[float] = []
    preamble: list[int] = []
    seg = store.path(RUN) / "events-0001.mcap"

    timed(angel_write)
    t_angel = times[0]
    bytes_angel = seg.stat().st_size - preamble[0]  # the summary written at close is counted
    t_angel_read = timed(lambda: sum(1 for _ in replay(store.path(RUN))))

    jsonl = tmp / f"ev-{name}.jsonl"
    first = json.dumps(chosen.model_dump(mode="json")) + "\n"

    def baseline_write() -> None:
        with open(jsonl, "w") as f:
            f.write(first)
            f.flush()
            t0 = time.perf_counter()
            for e in events:
                f.write(json.dumps(e.model_dump(mode="json")) + "\n")
                f.flush()
                if fsync_baseline:
                    os.fsync(f.fileno())
            times.append(time.perf_counter() - t0)

    timed(baseline_write)
    t_base = times[1]

    def baseline_read() -> None:
        with open(jsonl) as f:
            for line in f:
                parse_event(line)

    t_base_read = timed(baseline_read)
    n = len(events)
    return {
        "events": n,
        "angel_write_ev_s": n / t_angel,
        "baseline_write_ev_s": n / t_base,
        "angel_bytes_per_event": bytes_angel / n,
        "baseline_bytes_per_event": (jsonl.stat().st_size - len(first)) / n,
        "angel_replay_ev_s": n / t_angel_read,
        "baseline_read_ev_s": n / t_base_read,
    }


def bench_fitness(tmp: Path, nets: int, epochs: int, bundle: int, file_nets: int) -> dict[str, float]:
    rng = np.random.default_rng(1)
    train = rng.random((nets, epochs))
    test = rng.random((nets, epochs))
    ids = [f"n{i:05d}" for i in range(nets)]
    conn = np.arange(nets, dtype=np.int64) + 50
    rows = nets * epochs
    out: dict[str, float] = {"nets": nets, "epochs": epochs, "rows": rows}

    # ANGEL, the table alone: one block per bundle epoch
    path = tmp / "fitness-0001.bin"

    def table_write() -> None:
        w = FitnessWriter(path, 1)
        seq = 0
        for b in range(0, nets, bundle):
            for ep in range(epochs):
                seq += 1
                w.append(seq, ids[b : b + bundle], np.full(min(bundle, nets - b), ep + 1), train[b : b + bundle, ep],
                         test[b : b + bundle, ep], conn[b : b + bundle] * (ep + 1))
        w.close()

    out["table_write_s"] = timed(table_write)
    out["table_read_s"] = min(timed(lambda: read_fitness([path])) for _ in range(3))
    out["table_bytes_per_row"] = path.stat().st_size / rows

    # ANGEL end to end: fitness events through the store (MCAP log + table), then the table
    store = FileRunStore(tmp / "fit-store")

    def store_write() -> None:
        with store.create(RUN, "bench") as run:
            for b in range(0, nets, bundle):
                m = ids[b : b + bundle]
                for ep in range(epochs):
                    run.log(Fitness(run_id=RUN, bundle_id=f"b{b}", net_ids=m, epochs=[ep + 1] * len(m),
                                    train_error=train[b : b + bundle, ep].tolist(), test_error=test[b : b + bundle, ep].tolist(),
                                    weight_adjustments=(conn[b : b + bundle] * (ep + 1)).tolist()))

    out["store_write_s"] = timed(store_write)
    out["store_read_s"] = min(timed(lambda: store.fitness(RUN)) for _ in range(3))
    out["store_log_bytes_per_row"] = (store.path(RUN) / "events-0001.mcap").stat().st_size / rows

    # baseline (a): one JSON line per row
    jsonl = tmp / "fitness.jsonl"

    def jsonl_write() -> None:
        with open(jsonl, "w") as f:
            for b in range(0, nets, bundle):
                for ep in range(epochs):
                    for i in range(b, min(b + bundle, nets)):
                        f.write(json.dumps({"net": ids[i], "epoch": ep + 1, "train_error": float(train[i, ep]),
                                            "test_error": float(test[i, ep]), "weight_adjustments": int(conn[i] * (ep + 1))}) + "\n")
                f.flush()

    def jsonl_read() -> None:
        curves: dict[str, list[tuple[int, float, float, int]]] = {}
        with open(jsonl) as f:
            for line in f:
                r = json.loads(line)
                curves.setdefault(r["net"], []).append((r["epoch"], r["train_error"], r["test_error"], r["weight_adjustments"]))
        for k, v in curves.items():
            v.sort()
            curves[k] = np.array(v)  # type: ignore[assignment]

    out["jsonl_write_s"] = timed(jsonl_write)
    out["jsonl_read_s"] = timed(jsonl_read)

    # baseline (b): one JSON file per net per epoch, on a subset, extrapolated per row
    fn = min(file_nets, nets)
    d = tmp / "per-file"

    def files_write() -> None:
        for i in range(fn):
            nd = d / ids[i]
            nd.mkdir(parents=True)
            for ep in range(epochs):
                (nd / f"epoch-{ep + 1:04d}.json").write_text(json.dumps(
                    {"train_error": float(train[i, ep]), "test_error": float(test[i, ep]), "weight_adjustments": int(conn[i] * (ep + 1))}))

    def files_read() -> None:
        for i in range(fn):
            nd = d / ids[i]
            rows_i = [json.loads(p.read_text()) for p in sorted(nd.iterdir())]
            np.array([[r["train_error"], r["test_error"], r["weight_adjustments"]] for r in rows_i])

    scale = nets / fn
    out["files_rows_measured"] = fn * epochs
    out["files_write_s"] = timed(files_write) * scale
    out["files_read_s"] = timed(files_read) * scale
    shutil.rmtree(d)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--events", type=int, default=20_000)
    ap.add_argument("--nets", type=int, default=10_000)
    ap.add_argument("--epochs", type=int, default=100)
    ap.add_argument("--bundle", type=int, default=100)
    ap.add_argument("--file-nets", type=int, default=1_000, help="nets in the file-per-row baseline")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="angel-bench-store-"))
    try:
        ev = {
            "small (net_queued)": bench_events(tmp, "small", small_events(a.events), False),
            "durable (net_started, fsync)": bench_events(tmp, "durable", durable_events(max(a.events // 10, 100)), True),
            f"fitness ({a.bundle} nets each)": bench_events(tmp, "fitness", fitness_events(max(a.events // 4, 100), a.bundle), False),
        }
        fit = bench_fitness(tmp, a.nets, a.epochs, a.bundle, a.file_nets)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    print("Event log: ANGEL (MCAP, one writer thread, flush per event) vs JSON lines (flush per event)")
    print(f"{'events':32} {'n':>7} {'ANGEL ev/s':>11} {'base ev/s':>10} {'ratio':>6} {'B/ev':>7} {'base B/ev':>9} "
          f"{'replay ev/s':>11} {'base read':>10} {'ratio':>6}")
    for name, e in ev.items():
        print(f"{name:32} {e['events']:>7.0f} {e['angel_write_ev_s']:>11,.0f} {e['baseline_write_ev_s']:>10,.0f} "
              f"{e['angel_write_ev_s'] / e['baseline_write_ev_s']:>5.2f}x {e['angel_bytes_per_event']:>7.0f} "
              f"{e['baseline_bytes_per_event']:>9.0f} {e['angel_replay_ev_s']:>11,.0f} {e['baseline_read_ev_s']:>10,.0f} "
              f"{e['angel_replay_ev_s'] / e['baseline_read_ev_s']:>5.2f}x")
    print()
    print(f"Fitness table: {a.nets:,} nets x {a.epochs} epochs = {fit['rows']:,.0f} rows, bundles of {a.bundle}")
    print(f"{'':44} {'write s':>8} {'read s':>8}   time / ANGEL table's (write, read)")
    rows = [
        ("ANGEL table (fitness-NNNN.bin)", fit["table_write_s"], fit["table_read_s"]),
        ("ANGEL store (fitness events: MCAP + table)", fit["store_write_s"], fit["store_read_s"]),
        ("baseline: JSON lines, a line per row", fit["jsonl_write_s"], fit["jsonl_read_s"]),
        (f"baseline: a JSON file per row (x{a.nets / min(a.file_nets, a.nets):.0f} extrap.)", fit["files_write_s"], fit["files_read_s"]),
    ]
    for name, w, r in rows:
        print(f"{name:44} {w:>8.2f} {r:>8.2f}   {w / fit['table_write_s']:>6.1f}x {r / fit['table_read_s']:>6.1f}x")
    print(f"table {fit['table_bytes_per_row']:.1f} B/row on disk; the store's MCAP log adds "
          f"{fit['store_log_bytes_per_row']:.1f} B/row")
    print(json.dumps({"events": ev, "fitness": fit}))


if __name__ == "__main__":
    main()
