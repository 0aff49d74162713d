"""The chosen nets as the report sees them: :func:`net_views` joins each chosen net to its fitness
curve and how it ended (:class:`NetView`)."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from angel.events import ChosenNet
from angel.ranking import status_value
from angel.store import FitnessTable, NetCurve, RunState
from mammoth_core.accounting import connections, weight_adjustments
from mammoth_core.spec import MLPSpec, count_connections

__all__ = ["NetView", "net_views"]

_REPEAT = re.compile(r"/r(\d+)$")


@dataclass(frozen=True)
class NetView:
    """One chosen net with its curve and how it ended."""

    net_id: str
    stage: str
    layers: tuple[int, ...]
    seed: int
    repeat: int | None
    learning_rate: float | None
    momentum: float | None
    parents: tuple[str, ...]
    phase: str
    outcome: str | None
    epochs: int
    curve: NetCurve | None = field(default=None, repr=False)
    weight_adjustments: int = 0  # trained: connections x epochs, as far as its record goes (a restart from scratch counts once)
    stop_detail: str = ""  # why a stop rule ended it (a pruner: when it judged it, and on what)
    # a Task Net's FeNN winners as its choice names them: (source, rank, net id, layers)
    winners: tuple[tuple[str, int, str, tuple[int, ...]], ...] = ()
    inputs: tuple[str, ...] = ()  # the raw modalities it read, where its stage chose them
    point: str = ""  # its choice's point as the Monitor's pruners key it (repr of NetChoice.point)
    connectivity: str = "full"  # or rows: receptive fields over bands of image rows
    fields: tuple[tuple[tuple[int, int], ...], ...] = field(default=(), repr=False)  # its first layer's (() dense)
    resolution: int = 1  # the factor its raw images were reduced by

    @property
    def hidden(self) -> int:
        """First hidden layer's units (0 for a net without one)."""
        return self.layers[1] if len(self.layers) > 2 else 0

    @property
    def extra(self) -> tuple[int, ...]:
        """Hidden layers after the first."""
        return self.layers[2:-1]

    @property
    def spec(self) -> MLPSpec:
        return MLPSpec(self.layers, fields=self.fields)

    @property
    def connections(self) -> int:
        return count_connections(self.layers, self.fields)

    def best(self) -> tuple[int, float] | None:
        """(epoch, test error) at its best epoch: the one its validation set picked where its data
        had one, else that of its lowest test error."""
        return self.curve.best() if self.curve is not None else None

    def selection(self) -> tuple[int, float] | None:
        """(epoch, error) of its lowest selection error: validation where its data had a set, else test."""
        return self.curve.selection() if self.curve is not None else None

    @property
    def selected_on(self) -> str:
        """``validation`` where its data had a validation set, else ``test``."""
        return self.curve.selected_on if self.curve is not None else "test"

    def rank_value(self) -> float | None:
        """What it ranks on (:mod:`angel.ranking`, rule 1): its best selection error (validation
        where its data had a set, else test); infinite when it failed, diverged, was killed or
        ended never evaluated; None (not counted) while it waits or trains without one yet (one
        training counts with its best so far)."""
        b = self.selection()
        return status_value(None if b is None else b[1], self.outcome or self.phase)

    def score(self) -> float:
        """Its best test error, infinite when it failed or was never evaluated (as the NetMaker ranks)."""
        v = self.rank_value()
        return math.inf if v is None else v

    def adjustments_at(self, epoch: int) -> int:
        """Its weight adjustments by ``epoch``: as its curve recorded them (a mini-batch epoch counts
        its updates), else connections x epochs (:func:`mammoth_core.accounting.weight_adjustments`)."""
        if self.curve is not None:
            i = int(np.searchsorted(self.curve.epochs, epoch))
            if i < len(self.curve.epochs) and self.curve.epochs[i] == epoch:
                return int(self.curve.weight_adjustments[i])
        return weight_adjustments(self.spec, epoch)

    def train_at(self, epoch: int) -> float | None:
        if self.curve is None:
            return None
        i = np.searchsorted(self.curve.epochs, epoch)
        if i < len(self.curve.epochs) and self.curve.epochs[i] == epoch and math.isfinite(self.curve.train_error[i]):
            return float(self.curve.train_error[i])
        return None


def _float(x: object) -> float | None:
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else None


def net_views(nets: Sequence[ChosenNet], fitness: FitnessTable, state: RunState) -> list[NetView]:
    """Every chosen net, in the order chosen, with its curve (None when it reported nothing)."""
    have = set(fitness.net_ids)
    out = []
    for c in nets:
        hp = c.hyperparameters
        stage = hp.get("stage_name")
        choice: dict[str, Any] = {}
        if isinstance(hp.get("choice"), str):
            try:
                parsed = json.loads(str(hp["choice"]))
                choice = parsed if isinstance(parsed, dict) else {}
            except ValueError:
                choice = {}
        name = str(stage) if isinstance(stage, str) else str(choice.get("stage") or c.net_id.split("/")[0])
        repeat = choice.get("repeat")
        if not isinstance(repeat, int):
            m = _REPEAT.search(c.net_id)
            repeat = int(m.group(1)) if m else None
        rec = state.nets.get(c.net_id)
        winners = choice.get("winners")
        out.append(NetView(
            net_id=c.net_id, stage=name, layers=tuple(c.spec.layers), seed=c.seed, repeat=repeat,
            learning_rate=_float(hp.get("learning_rate", choice.get("lr"))),
            momentum=_float(hp.get("momentum", choice.get("m"))), parents=tuple(c.parents),
            phase=rec.phase.value if rec is not None else "chosen",
            outcome=rec.outcome if rec is not None else None, epochs=rec.epoch if rec is not None else 0,
            weight_adjustments=(rec.weight_adjustments or c.spec.connections * rec.epoch)
            if rec is not None else 0, stop_detail=rec.stop_detail if rec is not None else "",
            curve=fitness.curve(c.net_id) if c.net_id in have else None,
            winners=_winners(winners) if isinstance(winners, list) else (),
            inputs=tuple(str(n) for n in choice.get("inputs", ()) if isinstance(n, str)),
            point=_point(hp.get("choice")),
            connectivity=str(choice.get("connectivity", "full")),
            fields=tuple(tuple((a, b) for a, b in f) for f in c.spec.fields),
            resolution=int(r) if isinstance(r := choice.get("resolution", 1), int) else 1,
        ))
    return out


def _point(text: object) -> str:
    """A choice's point as the Monitor's pruners key a unit (``repr(NetChoice.point)``), "" where
    the record holds no readable choice."""
    from angel.netmaker.state import choice_from_json

    if not isinstance(text, str):
        return ""
    try:
        return repr(choice_from_json(text).point)
    except (ValueError, KeyError, TypeError):
        return ""


def _winners(raw: list[Any]) -> tuple[tuple[str, int, str, tuple[int, ...]], ...]:
    """A choice's ``winners`` (``[[source, rank, net id, layers, ...], ...]``); () where it is not that."""
    out = []
    for w in raw:
        if not (isinstance(w, list) and len(w) in (4, 6) and isinstance(w[0], str) and isinstance(w[1], int)
                and isinstance(w[2], str) and isinstance(w[3], list) and all(isinstance(n, int) for n in w[3])):
            return ()
        out.append((w[0], w[1], w[2], tuple(w[3])))
    return tuple(out)
