"""Training and test sets from the simulator, balanced as the thesis balanced them.

:func:`make_dataset` drives a fleet of vehicles with the IODA (no images are made while
driving), records every cycle as a *candidate* — layout, pose and the IODA's steering choice —
then samples the exemplars to quotas and only then renders them:

* **Straight or turn.** A candidate is *straight* when the IODA's choice is one of the three
  middle choices, ``|direction| <= 0.2`` ("straight (or near straight)", thesis 7.6.1.1); a
  *left* turn when ``direction <= -0.4``, a *right* turn when ``direction >= 0.4``. Half the
  exemplars are straight, half turns, and of the turns half left and half right (rounding the
  odd one to the right).
* **Spread.** The fleet drives until every class has ``OVERSAMPLE`` times its quota, and the
  exemplars are drawn uniformly from those candidates, so consecutive near-identical frames are
  thinned out and the set covers several times more driving than it has exemplars.
* **Recoveries.** The driver makes deliberate mistakes (:class:`~mammoth_core.sim.scenarios.Perturb`):
  a few cycles of a random turn with recording off, then the IODA's recovery is recorded, as the
  thesis drove off the road and back (7.5.1).
* **Independence.** The training and test sets come from their own random streams: different
  starting points in fixed or per-seed layouts, different layouts where layouts are redrawn. The
  layout of a per-seed scenario (``fenn_*``, ``additive``) is shared by both sets and is the one
  :func:`~mammoth_core.sim.driving.drive` uses with the same seed.

Targets are ``steering.encode(direction)`` of the IODA's choice (11 columns); inputs are the
1924-value exemplars of :func:`~mammoth_core.sim.sensors.render` with sensor noise, modalities
``range`` (1024) and ``colour`` (900).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
from mammoth_core import steering
from mammoth_core.data.dataset import Dataset, Modality
from mammoth_core.exceptions import DataError, SpecError
from mammoth_core.sim.fleet import Fleet, world_of
from mammoth_core.sim.scenarios import Scenario
from mammoth_core.sim.scenarios import scenario as find_scenario
from mammoth_core.sim.sensors import COLOUR_INPUTS, COLOUR_SHAPE, RANGE_INPUTS, RANGE_SHAPE, render
from mammoth_core.sim.vehicle import Poses
from mammoth_core.sim.world import WorldSpec

__all__ = [
    "STRAIGHT_LIMIT",
    "OVERSAMPLE",
    "MODALITIES",
    "classify",
    "quotas",
    "make_dataset",
    "rng_for",
]

STRAIGHT_LIMIT = 0.2
"""``|direction| <= STRAIGHT_LIMIT`` is straight (choices 4, 5, 6 of 11); further out is a turn."""
OVERSAMPLE = 3
"""Candidates collected per exemplar of each class before sampling to the quotas."""
WARMUP = 3
"""Cycles after a (re)start that are not recorded, so the IODA's rate limit has settled."""
MODALITIES = (Modality("range", RANGE_INPUTS, RANGE_SHAPE), Modality("colour", COLOUR_INPUTS, COLOUR_SHAPE))
_MAX_CYCLES_PER_EXEMPLAR = 400


def rng_for(seed: int, stream: int) -> np.random.Generator:
    """The random stream ``stream`` of ``seed``: 0 layouts, 1 training set, 2 test set, 3 drive."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(stream)]))


def classify(choices: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """-1 (left), 0 (straight) or +1 (right) for steering choices (0 hard left .. 10 hard right)."""
    d = np.asarray(steering.from_bin(np.asarray(choices)), np.float64)
    # compare with a margin: from_bin(7) is 0.3999999999999999, not 0.4
    return np.where(np.abs(d) <= STRAIGHT_LIMIT + 1e-9, 0, np.sign(d)).astype(np.int64)


def quotas(n: int) -> dict[int, int]:
    """Exemplars per class for a set of ``n``: half straight, the turns half left, half right."""
    straight = n // 2
    left = (n - straight) // 2
    return {0: straight, -1: left, 1: n - straight - left}


@dataclass(frozen=True)
class _Split:
    inputs: npt.NDArray[np.float32]
    choices: npt.NDArray[np.int64]
    counts: dict[str, int]
    cycles: int
    layouts: int


def make_dataset(scenario: str, exemplars: int = 1000, seed: int = 0,
                 test_exemplars: int | None = None, *, vehicles: int = 16,
                 noise: bool = True) -> Dataset:
    """A balanced training set of ``exemplars`` and a distinct test set (default the same size)
    for the scenario named ``scenario``, as the module docstring describes.

    Deterministic in ``seed``. ``vehicles`` drive in parallel while collecting (it changes which
    poses are recorded, not the rules). ``noise=False`` renders noise-free images. Metadata:
    ``scenario``, ``seed``, ``straight_limit``, and per split (``train``, ``test``) the counts of
    ``straight``/``left``/``right`` exemplars, the vehicle-cycles driven and the layouts used.
    Raises :class:`SpecError` for an unknown scenario or a non-positive size, and
    :class:`DataError` if a class cannot be filled within 400 cycles per exemplar.
    """
    sc = find_scenario(scenario)
    n_test = exemplars if test_exemplars is None else test_exemplars
    if exemplars < 1 or n_test < 1:
        raise SpecError(f"need at least one exemplar per split, got {exemplars} and {n_test}")
    layout = None if sc.redraw is not None else sc.world_spec(rng_for(seed, 0))
    splits = {
        name: _split(sc, n, rng_for(seed, stream), layout, vehicles, noise)
        for name, n, stream in (("train", exemplars, 1), ("test", n_test, 2))
    }
    tr, te = splits["train"], splits["test"]

    def targets(choices: npt.NDArray[np.int64]) -> torch.Tensor:
        return torch.from_numpy(steering.encode(steering.from_bin(choices)))

    return Dataset(
        torch.from_numpy(tr.inputs), targets(tr.choices),
        torch.from_numpy(te.inputs), targets(te.choices),
        name=f"sim:{sc.name}", source=f"mammoth_core.sim:{sc.name}:seed={seed}",
        modalities=MODALITIES,
        metadata={
            "scenario": sc.name,
            "seed": seed,
            "generator": "mammoth_core.sim.make_dataset",
            "straight_limit": STRAIGHT_LIMIT,
            **{name: {**s.counts, "cycles": s.cycles, "layouts": s.layouts}
               for name, s in splits.items()},
        },
    )


def _split(sc: Scenario, n: int, rng: np.random.Generator, layout: WorldSpec | None,
           vehicles: int, noise: bool) -> _Split:
    """Drive, collect candidates, sample them to the quotas, render the chosen ones."""
    fleet = Fleet(sc, vehicles, rng, first=layout, shared=False)
    want = quotas(n)
    need = {k: OVERSAMPLE * q for k, q in want.items()}
    p = sc.perturb
    perturbing = np.zeros(vehicles, np.int64)
    perturb_dir = np.zeros(vehicles)
    since = np.zeros(vehicles, np.int64)
    rec_layout, rec_x, rec_y, rec_h, rec_choice = [], [], [], [], []
    counts = {k: 0 for k in want}
    cycles = 0
    limit = _MAX_CYCLES_PER_EXEMPLAR * n
    while any(counts[k] < need[k] for k in want):
        if cycles >= limit:
            short = {k: counts[k] for k in want if counts[k] < want[k]}
            if short:
                names = {0: "straight", -1: "left", 1: "right"}
                raise DataError(
                    f"after {cycles} cycles the {', '.join(names[k] for k in short)} "
                    f"candidates are too few ({short}) for quotas {want}",
                    source=f"mammoth_core.sim:{sc.name}",
                )
            break
        choice = fleet.teach()
        keep = (perturbing == 0) & (since >= WARMUP)
        if keep.any():
            rec_layout.append(fleet.layout[keep].copy())
            rec_x.append(fleet.poses.x[keep])
            rec_y.append(fleet.poses.y[keep])
            rec_h.append(fleet.poses.heading[keep])
            rec_choice.append(choice[keep].copy())
            cls = classify(choice[keep])
            for k in want:
                counts[k] += int((cls == k).sum())
        # the driver's deliberate mistakes: a random turn for a few cycles, recording off
        start = (perturbing == 0) & (rng.random(vehicles) < p.rate)
        if start.any():
            k = int(start.sum())
            perturbing[start] = rng.integers(p.cycles[0], p.cycles[1] + 1, k)
            perturb_dir[start] = rng.choice([-1.0, 1.0], k) * rng.uniform(*p.magnitude, k)
        drive = np.where(perturbing > 0, perturb_dir,
                         np.asarray(steering.from_bin(choice), np.float64))
        perturbing = np.maximum(perturbing - 1, 0)
        restarted = fleet.move(drive)
        since += 1
        since[restarted] = 0
        perturbing[restarted] = 0
        cycles += vehicles

    layouts = np.concatenate(rec_layout)
    poses = Poses(np.concatenate(rec_x), np.concatenate(rec_y), np.concatenate(rec_h))
    choices = np.concatenate(rec_choice)
    cls = classify(choices)
    chosen = np.concatenate([
        rng.choice(np.flatnonzero(cls == k), size=q, replace=False) for k, q in want.items()
    ])
    chosen = chosen[rng.permutation(chosen.size)]
    inputs = np.empty((chosen.size, RANGE_INPUTS + COLOUR_INPUTS), np.float32)
    noise_rng = rng if noise else None
    used = np.unique(layouts[chosen])
    for lay in used:  # one world at a time: few layouts, each rasterised once
        rows = np.flatnonzero(layouts[chosen] == lay)
        world = world_of(fleet.specs[int(lay)])
        inputs[rows] = render(world, poses.take(chosen[rows]), rng=noise_rng)
    return _Split(
        inputs=inputs, choices=choices[chosen],
        counts={"straight": want[0], "left": want[-1], "right": want[1]},
        cycles=cycles, layouts=int(used.size),
    )
