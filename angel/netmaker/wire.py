"""The NetMaker's events and commands as they travel between the Monitor and the NetMaker.

A made net travels as its choice (:func:`~angel.netmaker.state.choice_to_json`), the way the run
record keeps it: the net itself (id, seed, config, data) is a pure function of the descriptor and
the choice (:meth:`~angel.netmaker.maker.Maker.make`), so the Monitor re-makes it from the same
descriptor and never depends on a second copy of those rules. Bundles travel as net ids.
"""

from __future__ import annotations

import math

from angel import protocol as P
from angel.netmaker._base import ChoiceResult
from angel.netmaker.maker import BundlePlan, Maker
from angel.netmaker.state import NetsMade, choice_from_json, choice_to_json

__all__ = ["result_to_wire", "result_from_wire", "made_to_wire", "made_from_wire"]


def result_to_wire(r: ChoiceResult, evaluate: list[str] | None = None) -> P.ToldResult:
    """``evaluate``: fitness routines the NetMaker is still to compute (from the net's best weights)."""
    return P.ToldResult(choice=choice_to_json(r.choice), status=r.status,
                        fitness={k: v if math.isfinite(v) else None for k, v in r.fitness.items()},
                        evaluate=evaluate or [],
                        best_epoch=r.best_epoch, epochs=r.epochs, weight_adjustments=r.weight_adjustments,
                        reason=r.reason)


def result_from_wire(t: P.ToldResult) -> ChoiceResult:
    return ChoiceResult(choice_from_json(t.choice), status=t.status,
                        fitness={k: math.inf if v is None else v for k, v in t.fitness.items()},
                        best_epoch=t.best_epoch, epochs=t.epochs, weight_adjustments=t.weight_adjustments,
                        reason=t.reason)


def made_to_wire(m: NetsMade, seq: int = 0) -> P.Made:
    return P.Made(op="made", run_id=m.run_id, seq=seq, chooser=m.chooser,
                  choices=[choice_to_json(n.choice) for n in m.made],
                  bundles=[P.MadeBundle(bundle_id=b.bundle_id, nets=[n.net_id for n in b.nets]) for b in m.bundles])


def made_from_wire(msg: P.Made, maker: Maker) -> NetsMade:
    """The nets of a ``made`` answer, re-made with the run's own :class:`Maker`. Raises
    ``ValueError`` when a bundle names a net that is not among the choices (or twice)."""
    made = maker.make_all(choice_from_json(c) for c in msg.choices)
    by_id = {m.net_id: m for m in made}
    bundles: list[BundlePlan] = []
    seen: set[str] = set()
    for b in msg.bundles:
        if not set(b.nets) <= by_id.keys() or seen & set(b.nets) or len(set(b.nets)) != len(b.nets):
            raise ValueError(f"bundle {b.bundle_id} names nets that were not made with it")
        seen |= set(b.nets)
        nets = tuple(by_id[i] for i in b.nets)
        bundles.append(BundlePlan(b.bundle_id, nets[0].data, nets[0].features, nets))
    if seen != by_id.keys():
        raise ValueError("some nets made are in no bundle")
    return NetsMade(msg.run_id, msg.chooser, tuple(made), tuple(bundles))
