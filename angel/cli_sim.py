"""The simulator's verbs: ``angel data make``, ``angel data show`` and ``angel drive``.

A thin Typer shell over :mod:`mammoth_core.sim`, :mod:`mammoth_core.data.npz`,
:mod:`angel.simviews` and :mod:`angel.experiment`. ``angel.cli`` registers them::

    app.add_typer(data_app, name="data")
    app.command("drive")(drive_command)

Bad input (an unknown scenario, a missing or damaged file, a checkpoint of the wrong kind) prints
one ``error:`` line on stderr and exits 2, never a traceback.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, NoReturn

import typer
from rich.console import Console

from mammoth_core.exceptions import MammothError
from mammoth_core.sim.names import SCENARIO_HELP

if TYPE_CHECKING:
    from mammoth_core.data.dataset import Dataset

__all__ = ["data_app", "data_make", "data_show", "drive_command", "KNOWN_DATA"]

EDGES = "edges"
KNOWN_DATA: dict[str, str] = {**SCENARIO_HELP, EDGES: "6.4.1.3: the built-in 7x7 artificial edge images"}
"""Every name ``angel data make`` accepts: the simulator's scenarios and the built-in edges."""
BASELINES = ("straight", "ioda")

data_app = typer.Typer(
    help="Data sets: generate them from the simulator (or the built-in edges), look at them.",
    no_args_is_help=True,
)


def _fail(message: str) -> NoReturn:
    """Bad input: one line on stderr, exit code 2, no traceback."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


def _balance(data: Dataset) -> dict[str, dict[str, int]] | None:
    """Straight/left/right per split for steering targets; edge/no edge for one 0/1 target."""
    from mammoth_core.data.npz import balance_summary

    steering = balance_summary(data)
    if steering is not None or data.n_outputs != 1:
        return steering
    return {split: {"edge": int((t >= 0.5).sum()), "no_edge": int((t < 0.5).sum())}
            for split, t in (("train", data.train_targets), ("test", data.test_targets))}


def _generate(scenario: str, exemplars: int, test_exemplars: int | None, seed: int) -> Dataset:
    if scenario == EDGES:
        from mammoth_core.data.edges import make_edges

        return make_edges(exemplars, exemplars if test_exemplars is None else test_exemplars, seed)
    from mammoth_core.sim.data import make_dataset

    return make_dataset(scenario, exemplars, seed, test_exemplars)


@data_app.command("make")
def data_make(
    scenario: Annotated[str, typer.Argument(
        metavar="SCENARIO", help="A simulator scenario (conflicting_site2, fenn_dirt, fenn_vegetation, ...) "
                                 "or 'edges'; an unknown name lists them all.", show_default=False)],
    out: Annotated[Path, typer.Option("--out", "-o", help="The .npz file to write.", show_default=False)],
    exemplars: Annotated[int, typer.Option("--exemplars", "-n", help="Training exemplars.")] = 1000,
    test_exemplars: Annotated[int | None, typer.Option(
        "--test-exemplars", help="Test exemplars (default: as many as training).", show_default=False)] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed: same seed, same data.")] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """Generate a balanced training set and a distinct test set, and save them as .npz.

    Simulator scenarios drive the IODA and sample half straight, a quarter left and a quarter
    right turns (thesis 7.6.1.1); inputs are range (1024) and colour (900) images.
    """
    from mammoth_core.data.npz import save_npz

    if scenario not in KNOWN_DATA:
        _fail(f"unknown scenario {scenario!r}; choose from {', '.join(KNOWN_DATA)}")
    t0 = time.perf_counter()
    try:
        data = _generate(scenario, exemplars, test_exemplars, seed)
    except MammothError as exc:
        _fail(str(exc))
    try:
        save_npz(data, out)
    except OSError as exc:
        _fail(f"{out}: cannot write ({exc.strerror or exc})")
    summary: dict[str, Any] = {
        "file": str(out), "scenario": scenario, "seed": seed, "name": data.name,
        "exemplars": {"train": data.n_train, "test": data.n_test},
        "modalities": [{"name": m.name, "width": m.width} for m in data.modalities],
        "inputs": data.n_inputs, "outputs": data.n_outputs, "balance": _balance(data),
        "content_hash": data.content_hash(), "bytes": out.stat().st_size,
        "seconds": time.perf_counter() - t0,
    }
    if as_json:
        typer.echo(json.dumps(summary))
        return
    mods = " + ".join(f"{m.name} ({m.width})" for m in data.modalities)
    typer.echo(f"wrote {out}: {data.name}, {data.n_train} train + {data.n_test} test exemplars, "
               f"inputs {mods}, {data.n_outputs} target{'s' * (data.n_outputs != 1)}")
    balance = summary["balance"]
    if balance:
        keys = list(balance["train"])
        typer.echo(f"balance ({'/'.join(keys)}): " + ", ".join(
            f"{split} {'/'.join(str(v) for v in counts.values())}" for split, counts in balance.items()))
    typer.echo(f"content hash {summary['content_hash']}  ({summary['seconds']:.1f} s)")


@data_app.command("digits")
def data_digits(
    out: Annotated[Path, typer.Option("--out", "-o", help="The .npz file to write.", show_default=False)],
    seed: Annotated[int, typer.Option("--seed", help="Seed of the half-and-half split.")] = 0,
) -> None:
    """The UCI handwritten digits from scikit-learn's bundled copy (1,797 8x8 images, 10 classes),
    half of each class for training and the rest for testing, pixels in [0, 1], one-hot targets.

    Needs scikit-learn. descriptors/examples/digits.npz is this with seed 0.
    """
    from mammoth_core.data.digits import digits_dataset
    from mammoth_core.data.npz import save_npz

    try:
        data = digits_dataset(seed)
    except MammothError as exc:
        _fail(str(exc))
    try:
        save_npz(data, out, compress=True)
    except OSError as exc:
        _fail(f"{out}: cannot write ({exc.strerror or exc})")
    typer.echo(f"wrote {out}: digits, {data.n_train} train + {data.n_test} test exemplars, inputs pixels (64), "
               f"10 one-hot targets; content hash {data.content_hash()}")


@data_app.command("show")
def data_show(
    file: Annotated[Path, typer.Argument(metavar="FILE", help="An .npz data set (angel data make).",
                                         show_default=False)],
    out: Annotated[Path, typer.Option("--out", "-o", help="The PNG to write.", show_default=False)],
    n: Annotated[int, typer.Option("--n", help="Exemplars to draw.")] = 16,
    split: Annotated[str, typer.Option("--split", help="train or test.")] = "train",
    as_json: Annotated[bool, typer.Option("--json", help="Print what was written as JSON.")] = False,
) -> None:
    """Draw the first N exemplars of a simulator data set: range image, colour image, target."""
    from angel.simviews import dataset_grid_png
    from mammoth_core.data.npz import load_npz

    if n < 1:
        _fail(f"--n must be at least 1, got {n}")
    if split not in ("train", "test"):
        _fail(f"--split must be train or test, got {split!r}")
    try:
        data = load_npz(file)
    except MammothError as exc:
        _fail(str(exc))
    names = [m.name for m in data.modalities]
    if not {"range", "colour"} & set(names):
        _fail(f"{file}: has modalities {', '.join(names)}; data show draws simulator data (range, colour)")
    try:
        dataset_grid_png(data, out, n=n, split=split)
    except OSError as exc:
        _fail(f"{out}: cannot write ({exc.strerror or exc})")
    shown = min(n, data.n_train if split == "train" else data.n_test)
    if as_json:
        typer.echo(json.dumps({"file": str(file), "png": str(out), "exemplars": shown, "split": split}))
        return
    typer.echo(f"wrote {out}: {shown} {split} exemplars of {file} ({data.name})")


def drive_command(
    net: Annotated[Path, typer.Argument(
        metavar="NET", help="A checkpoint holding one monolith 1924-H-11 net, or a MAMMOTH bundle "
                            "(angel-mammoth/1, as bench/conflicting.py saves).", show_default=False)],
    scenario: Annotated[str, typer.Option("--scenario", "-s", help="The scenario to drive.")] = "conflicting_site2",
    cycles: Annotated[int, typer.Option("--cycles", "-c", help="Vehicle-cycles (16 vehicles in parallel).")] = 4000,
    seed: Annotated[int, typer.Option("--seed", help="Starts, layouts and sensor noise.")] = 0,
    record: Annotated[Path | None, typer.Option(
        "--record", help="Write the trajectories over the world's maps to this PNG.", show_default=False)] = None,
    baseline: Annotated[str | None, typer.Option(
        "--baseline", metavar="straight|ioda",
        help="Also drive a baseline and z-test the net's per-cycle deviations against it.",
        show_default=False)] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the figures as JSON.")] = False,
) -> None:
    """Drive a trained net in closed loop; report deviation from the IODA, distance, collisions.

    The table of thesis 7.6.2.9.2: mean steering deviation from the IODA (% of the steering
    range), average minimum distance to the nearest obstacle to avoid (m), collisions per cycles.
    """
    from angel.experiment import DriveRow, baseline_policy, compare, drive_table, load_driver
    from mammoth_core.sim.driving import drive

    if scenario not in SCENARIO_HELP:
        _fail(f"unknown scenario {scenario!r}; choose from {', '.join(SCENARIO_HELP)}")
    if baseline is not None and baseline not in BASELINES:
        _fail(f"--baseline must be one of {', '.join(BASELINES)}, got {baseline!r}")
    if cycles < 1:
        _fail(f"--cycles must be at least 1, got {cycles}")
    try:
        driver = load_driver(net)
    except MammothError as exc:
        _fail(str(exc))
    t0 = time.perf_counter()
    result = drive(driver.policy, scenario, cycles, seed)
    rows = [DriveRow.of(driver.kind, result, time.perf_counter() - t0)]
    z = None
    if baseline is not None:
        t0 = time.perf_counter()
        base = drive(baseline_policy(baseline), scenario, cycles, seed)
        rows.append(DriveRow.of(baseline, base, time.perf_counter() - t0))
        z = compare(result, base, driver.kind, baseline)
    if record is not None:
        from angel.simviews import trajectory_png

        try:
            trajectory_png(result, record)
        except OSError as exc:
            _fail(f"{record}: cannot write ({exc.strerror or exc})")
    if as_json:
        typer.echo(json.dumps({"net": driver.to_dict(), "scenario": scenario, "seed": seed,
                               "results": [r.to_dict() for r in rows],
                               "z": None if z is None else z.to_dict(),
                               "record": None if record is None else str(record)}))
        return
    console = Console()
    console.print(f"{driver.label} ({driver.connections:,} weights) from {net}", soft_wrap=True)
    console.print(f"Closed loop on {scenario}: {result.cycles:,} cycles ({result.vehicles} vehicles), seed {seed}",
                  soft_wrap=True)
    labels = [driver.kind] + ([baseline] if baseline is not None else [])
    console.print(drive_table(rows, labels, title=""))
    if z is not None:
        if z.test is None:
            console.print(f"z: undefined (both {driver.kind} and {baseline} deviate by a constant)")
        else:
            verdict = "significant" if z.test.significant(0.01) else "not significant"
            console.print(f"z = {z.test.z:+.2f} ({driver.kind} minus {baseline}; |z| > 2.576 is significant at "
                          f"1%: {verdict}, p = {z.test.p_value:.2g})", soft_wrap=True)
    if record is not None:
        console.print(f"wrote {record}")
