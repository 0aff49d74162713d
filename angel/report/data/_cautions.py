"""Cautions: what a reader of the results should know before trusting the winners
(:func:`cautions`) — a stage whose best net is no better than chance, a best epoch at the last
epoch trained (still improving when the cap stopped it), a consistent winner whose lead over
the runner-up is within their repeats' spread (a tie), and test errors that picked what they
measure (no validation set: optimistic)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Literal

from angel.report._common import ReportModel
from angel.report.data._best import StageBest
from angel.report.data._nets import NetView

__all__ = ["CHANCE", "Caution", "cautions"]

CHANCE = 0.9
"""A best net whose test SSE is at least this share of the constant predictor's is at chance level."""


class Caution(ReportModel):
    """One thing to know before trusting a stage's winners."""

    kind: Literal["chance_level", "best_at_last_epoch", "tie", "selected_on_test"]
    stage: str
    message: str
    nets: list[str] = []


def _last_evaluated(v: NetView) -> int | None:
    c = v.curve
    if c is None:
        return None
    finite = [int(e) for e, t in zip(c.epochs, c.test_error, strict=True) if math.isfinite(t)]
    return finite[-1] if finite else None


def cautions(best: Sequence[StageBest], views: Sequence[NetView],
             constant_sse: Mapping[str, float]) -> list[Caution]:
    """The cautions of each stage, in the stages' order. ``constant_sse``: each net's chance level
    (the test SSE of the constant predictor on its data, from its ``net_started`` events)."""
    by_id = {v.net_id: v for v in views}
    out: list[Caution] = []
    unvalidated = [sb.stage for sb in best if sb.selected_on == "test" and sb.best is not None]
    if unvalidated:  # one caution for them all: every stage of a thesis-style run has it
        which = f"stage {unvalidated[0]}" if len(unvalidated) == 1 else f"stages {', '.join(unvalidated)}"
        out.append(Caution(
            kind="selected_on_test", stage=", ".join(unvalidated),
            message=f"{which}: no validation set, so the test set picked each net's best epoch and the winners, "
                    "and measures them too: those test errors are optimistic. Give a stage `validation: 0.2` (or "
                    "its data file a validation/ split) for an honest figure."))
    for sb in best:
        pick = sb.best
        if pick is not None and pick.best_test_error is not None:
            chance = constant_sse.get(pick.net_id)
            if chance is not None and chance > 0 and pick.best_test_error >= CHANCE * chance:
                out.append(Caution(
                    kind="chance_level", stage=sb.stage, nets=[pick.net_id],
                    message=f"stage {sb.stage}: its best net {pick.net_id} reached a test SSE of "
                            f"{pick.best_test_error:.6g}, {pick.best_test_error / chance:.0%} of the constant "
                            f"predictor's {chance:.6g} (every output the mean of its training targets): no "
                            "better than chance. Check the learning rate, the epochs and the data."))
        winners = [p for p in (sb.chosen, sb.best) if p is not None]
        late = []
        for p in dict.fromkeys(w.net_id for w in winners):
            v = by_id.get(p)
            b = v.best() if v is not None else None
            if v is not None and b is not None and v.outcome == "finished" and b[0] == _last_evaluated(v):
                late.append((p, b[0]))
        if late:
            names = ", ".join(f"{n} (best epoch {e})" for n, e in late)
            out.append(Caution(
                kind="best_at_last_epoch", stage=sb.stage, nets=[n for n, _ in late],
                message=f"stage {sb.stage}: {names} still improving at the last epoch trained (max_epochs "
                        "stopped it): a longer run may find better nets, and the weight adjustments compared "
                        "here depend on that cap."))
        w, r = sb.consistent_point, sb.runner_up_point
        if (sb.winners_by == "consistent" and w is not None and r is not None and w.std_best_test_error is not None
                and r.std_best_test_error is not None and w.mean_best_test_error is not None
                and r.mean_best_test_error is not None
                and w.mean_best_test_error + w.std_best_test_error >= r.mean_best_test_error - r.std_best_test_error):
            out.append(Caution(
                kind="tie", stage=sb.stage,
                message=f"stage {sb.stage}: its consistent winner {w.net} (mean best test SSE "
                        f"{w.mean_best_test_error:.6g} ± {w.std_best_test_error:.2g} over {w.nets} repeats) leads "
                        f"the runner-up {r.net} ({r.mean_best_test_error:.6g} ± {r.std_best_test_error:.2g}) by "
                        "less than their repeats' spread: a tie; more repeats would tell them apart."))
    return out
