"""Fitness surfaces: per stage and (extra hidden layers, learning rate, momentum, FeNN inputs),
relative summed test error over hidden units x epochs with the spread across repeats
(:func:`fitness_surfaces`; the divisor is explained in :mod:`angel.report.data`)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Literal

import numpy as np
import numpy.typing as npt

from angel.report._common import ReportModel
from angel.report.data._nets import NetView
from angel.report.data._run import RunInfo, StageInfo

__all__ = ["RELATIVE_TO", "BestCell", "FitnessSurface", "MeanCell", "fitness_surfaces"]

F64 = npt.NDArray[np.float64]
RELATIVE_TO = "test exemplars x output units"


class BestCell(ReportModel):
    """The lowest test error of any single net at any epoch."""

    hidden: int
    epoch: int
    test_error: float  # SSE
    relative_test_error: float
    relative_train_error: float | None
    net_id: str
    seed: int
    repeat: int | None


class MeanCell(ReportModel):
    """The (hidden units, epoch) whose mean test error across repeats is lowest, of the cells
    every repeat of that size reached (so a mean of the lucky survivors does not win)."""

    hidden: int
    epoch: int
    mean_test: float  # relative
    std_test: float | None  # sample standard deviation across repeats; None for one repeat
    mean_train: float | None
    n: int


class FitnessSurface(ReportModel):
    """Relative summed test (and training) error over hidden units x epochs for one stage and one
    combination of extra hidden layers, learning rate, momentum and FeNN inputs.

    ``mean_test``/``std_test``/``mean_train``/``n`` are ``[hidden index][epoch index]``; ``None`` where no net of that
    size was evaluated at that epoch (``std``: fewer than two). Epochs are those at which some
    net's test error was evaluated.
    """

    slug: str  # file-name-safe: surface-<slug>.csv / .png
    stage: str
    kind: str
    data: str
    label: str
    extra_layers: list[int]
    learning_rate: float | None
    momentum: float | None
    inputs: int
    outputs: int
    parents: list[str]
    relative_to: Literal["test exemplars x output units", "test exemplars", "none"]
    divisor: float  # SSE / divisor is what is shown
    z_label: str
    hidden: list[int]
    epochs: list[int]
    repeats: list[int]  # nets of each hidden size with a curve
    mean_test: list[list[float | None]]
    std_test: list[list[float | None]]
    mean_train: list[list[float | None]]
    n: list[list[int]]
    best_cell: BestCell | None
    best_mean_cell: MeanCell | None
    # "": the stage's error (its loss: sse, or cross_entropy); else the fitness routine the surface
    # shows (its test-set curve, in its own unit, no divisor; no training curve)
    routine: str = ""
    loss: str = "sse"

    def csv_rows(self) -> Iterable[tuple[int, int, float | None, float | None, float | None, int]]:
        """(hidden, epoch, mean_test, std_test, mean_train, n) for every cell with data."""
        for i, h in enumerate(self.hidden):
            for j, e in enumerate(self.epochs):
                if self.n[i][j]:
                    yield h, e, self.mean_test[i][j], self.std_test[i][j], self.mean_train[i][j], self.n[i][j]


def _cells(a: F64) -> list[list[float | None]]:
    return [[None if not math.isfinite(x) else float(x) for x in row] for row in a.tolist()]


def _stats(values: F64) -> tuple[F64, F64, npt.NDArray[np.int64]]:
    """Mean, sample std (NaN below two) and count over axis 0, ignoring NaN (without numpy's
    empty-slice warnings)."""
    ok = np.isfinite(values)
    n = ok.sum(axis=0)
    filled = np.where(ok, values, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, filled.sum(axis=0) / np.maximum(n, 1), np.nan)
        dev = np.where(ok, values - mean, 0.0)
        var = np.where(n > 1, (dev**2).sum(axis=0) / np.maximum(n - 1, 1), np.nan)
    return mean, np.sqrt(var), n.astype(np.int64)


def _fmt(x: float | None) -> str:
    if x is None:
        return "?"
    return f"{x:g}"


def _group_key(v: NetView) -> tuple[object, ...]:
    return (v.extra, v.learning_rate, v.momentum, v.parents, v.layers[0], v.layers[-1], v.inputs, v.resolution,
            v.connectivity)


def fitness_surfaces(views: Sequence[NetView], info: RunInfo) -> list[FitnessSurface]:
    """One surface per stage and (extra layers, learning rate, momentum, FeNN inputs), stages in
    descriptor order."""
    by_stage: dict[str, list[NetView]] = {}
    for v in views:
        if v.curve is not None and len(v.curve.epochs):
            by_stage.setdefault(v.stage, []).append(v)
    out = []
    for stage in sorted(by_stage, key=lambda s: (info.stage(s).order, s)):
        groups: dict[tuple[object, ...], list[NetView]] = {}
        for v in by_stage[stage]:
            groups.setdefault(_group_key(v), []).append(v)
        keys = list(groups)
        several = {
            "extra": len({k[0] for k in keys}) > 1, "lr": len({k[1] for k in keys}) > 1,
            "m": len({k[2] for k in keys}) > 1,
            "parents": len({(k[3], k[4]) for k in keys if not k[6] and k[7] == 1}) > 1,
            "inputs": len({k[6] for k in keys}) > 1, "resolution": len({k[7] for k in keys}) > 1,
            "connectivity": len({k[8] for k in keys}) > 1 or any(k[8] != "full" for k in keys),
        }
        parent_index = {p: i for i, p in enumerate(dict.fromkeys((k[3], k[4]) for k in keys))}
        si = info.stage(stage)
        for key in keys:
            out.append(_surface(stage, groups[key], si, several, parent_index[(key[3], key[4])]))
        for key in keys:  # a surface per fitness routine the Trainer followed (sse's is the error where that is the loss)
            routines = dict.fromkeys(k.rpartition(":")[0] for v in groups[key] if v.curve is not None
                                     for k in v.curve.curves if k.endswith(":test"))
            for r in routines:
                if not (r == "sse" and si.loss == "sse"):
                    out.append(_surface(stage, groups[key], si, several, parent_index[(key[3], key[4])], r))
    return out


def _nan(x: float | None) -> float:
    return math.nan if x is None else x


def _column(v: NetView, routine: str) -> tuple[F64, F64 | None]:
    """A net's test-set values and training ones (None for a routine) at its curve's epochs."""
    assert v.curve is not None
    if not routine:
        return v.curve.test_error, v.curve.train_error
    got = v.curve.routine(routine, "test")
    return (np.full(len(v.curve.epochs), np.nan) if got is None else got), None


def _surface(stage: str, nets: list[NetView], si: StageInfo, several: Mapping[str, bool],
             parent_no: int, routine: str = "") -> FitnessSurface:
    first = nets[0]
    outputs = first.layers[-1]
    cross = si.loss == "cross_entropy" and not routine
    divisor = 1.0 if routine or not si.n_test else float(si.n_test) if cross else float(si.n_test * outputs)
    relative_to: Literal["test exemplars x output units", "test exemplars", "none"] = (
        "none" if routine or not si.n_test else "test exemplars" if cross else "test exemplars x output units")
    slug, label = stage, f"{stage} ({si.kind} on {si.data})"
    if several["parents"]:
        slug += f"-w{parent_no}"
        label += f", Task Net inputs {first.layers[0]} from {' + '.join(first.parents) or 'raw inputs'}"
    if several["inputs"]:
        slug += "-" + "_".join(first.inputs)
        label += f", inputs {' + '.join(first.inputs)}"
    if several["resolution"]:
        slug += f"-res{first.resolution}"
        label += f", images at 1/{first.resolution} resolution ({first.layers[0]} inputs)"
    if several["connectivity"]:
        slug += f"-{first.connectivity}"
        label += ", receptive fields over image rows" if first.connectivity == "rows" else ", fully connected"
    if first.extra or several["extra"]:
        slug += "-x" + ("-".join(map(str, first.extra)) or "0")
        label += f", extra hidden layers {list(first.extra)}"
    if several["lr"]:
        slug += f"-lr{_fmt(first.learning_rate)}"
    if several["m"]:
        slug += f"-m{_fmt(first.momentum)}"
    label += f", learning rate {_fmt(first.learning_rate)}" + (
        ", adam" if si.optimizer == "adam" else f", momentum {_fmt(first.momentum)}")
    if routine:
        slug += f"-{routine}"
        label += f": {routine}"

    hidden = sorted({v.hidden for v in nets})
    evaluated = [v.curve.epochs[np.isfinite(v.curve.test_error)] for v in nets if v.curve is not None]
    epochs = np.unique(np.concatenate(evaluated)) if evaluated else np.empty(0, np.int32)
    shape = (len(hidden), len(epochs))
    mean_test, std_test, mean_train = (np.full(shape, np.nan) for _ in range(3))
    count = np.zeros(shape, np.int64)
    repeats = []
    for i, h in enumerate(hidden):
        members = [v for v in nets if v.hidden == h]
        repeats.append(len(members))
        test = np.full((len(members), len(epochs)), np.nan)
        train = np.full_like(test, np.nan)
        for k, v in enumerate(members):
            assert v.curve is not None
            pos = np.searchsorted(epochs, v.curve.epochs)
            hit = (pos < len(epochs)) & (epochs[np.minimum(pos, len(epochs) - 1)] == v.curve.epochs)
            values, train_values = _column(v, routine)
            test[k, pos[hit]] = values[hit] / divisor
            if train_values is not None:
                train[k, pos[hit]] = train_values[hit] / divisor
        mean_test[i], std_test[i], count[i] = _stats(test)
        mean_train[i] = _stats(train)[0]

    best_cell = None
    ranked = [(v.best(), v) for v in nets]
    if routine:  # each net at the epoch it was selected at, valued by the routine there
        ranked = [(None if b is None or v.curve is None else (b[0], _nan(v.curve.routine_at(routine, "test", b[0]))), v)
                  for b, v in ranked]
    scored = [(b, v) for b, v in ranked if b is not None and math.isfinite(b[1])]
    if scored:
        (epoch, err), v = min(scored, key=lambda t: (t[0][1], t[1].connections, t[1].repeat or 0, t[1].net_id))
        tr = None if routine else v.train_at(epoch)
        best_cell = BestCell(hidden=v.hidden, epoch=epoch, test_error=err, relative_test_error=err / divisor,
                             relative_train_error=None if tr is None else tr / divisor, net_id=v.net_id,
                             seed=v.seed, repeat=v.repeat)
    best_mean = None
    full = count == np.asarray(repeats, np.int64)[:, None]
    candidates = np.where(full & np.isfinite(mean_test), mean_test, np.inf)
    if candidates.size and np.isfinite(candidates).any():
        i, j = (int(x) for x in np.unravel_index(int(np.argmin(candidates)), candidates.shape))
        best_mean = MeanCell(hidden=hidden[i], epoch=int(epochs[j]), mean_test=float(mean_test[i, j]),
                             std_test=None if not math.isfinite(std_test[i, j]) else float(std_test[i, j]),
                             mean_train=None if not math.isfinite(mean_train[i, j]) else float(mean_train[i, j]),
                             n=int(count[i, j]))
    z_label = (f"{routine} on the test set" if routine
               else ("mean test cross-entropy (nats per test exemplar)" if si.n_test else "summed test cross-entropy")
               if cross else ("relative summed test error (SSE / (test exemplars x outputs))" if si.n_test
                              else "summed squared test error (SSE)"))
    return FitnessSurface(
        slug=slug, stage=stage, kind=si.kind, data=si.data, label=label, extra_layers=list(first.extra),
        learning_rate=first.learning_rate, momentum=first.momentum, inputs=first.layers[0], outputs=outputs,
        parents=list(first.parents), relative_to=relative_to, divisor=divisor, z_label=z_label, hidden=hidden,
        epochs=[int(e) for e in epochs], repeats=repeats, mean_test=_cells(mean_test), std_test=_cells(std_test),
        mean_train=_cells(mean_train), n=count.tolist(),
        best_cell=best_cell, best_mean_cell=best_mean, routine=routine, loss=si.loss,
    )

