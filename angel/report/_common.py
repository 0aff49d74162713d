"""What the report's data modules share: the frozen model base and the Figure 46 time arithmetic."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

__all__ = ["NETWORKS", "ReportModel", "Savings", "time_savings"]

NETWORKS = 25
"""Nets trained to find one good design (thesis 7.7: "5 different network architectures, and we
train five networks with each architecture")."""


class ReportModel(BaseModel):
    """Every report object: frozen, no unknown fields; NaN and infinity serialise as ``null``."""

    model_config = ConfigDict(extra="forbid", frozen=True, ser_json_inf_nan="null")


class Savings(ReportModel):
    """Figure 46's arithmetic: ``networks`` nets of each kind at ``throughput`` weight adjustments
    an hour, MAMMOTH paying ``overhead_hours`` more for gathering its FeNNs' data.

    ``savings_hours = monolith_hours - (mammoth_hours + overhead_hours)`` and
    ``savings_percent = 100 * savings_hours / monolith_hours`` (the thesis's rows 1 and 2 follow
    this rule exactly; see :mod:`angel.report.thesis` for rows 3 and 4).
    """

    networks: int
    throughput: float  # weight adjustments per hour
    overhead_hours: float
    monolith_weight_adjustments: int
    mammoth_weight_adjustments: int
    monolith_hours: float
    mammoth_hours: float  # training only
    mammoth_hours_with_overhead: float
    savings_hours: float
    savings_percent: float | None  # None when the monolith costs nothing


def time_savings(monolith: int, mammoth: int, throughput: float, overhead_hours: float = 0.0,
                 networks: int = NETWORKS) -> Savings:
    """Hours to train ``networks`` monoliths and ``networks`` MAMMOTH nets of the given weight
    adjustments each, and what MAMMOTH saves. ``throughput`` must be positive."""
    if not throughput > 0:
        raise ValueError(f"throughput must be a positive number of weight adjustments an hour, got {throughput!r}")
    if networks < 1:
        raise ValueError(f"networks must be at least 1, got {networks}")
    mono_h = networks * monolith / throughput
    mam_h = networks * mammoth / throughput
    with_overhead = mam_h + overhead_hours
    saved = mono_h - with_overhead
    return Savings(
        networks=networks, throughput=throughput, overhead_hours=overhead_hours,
        monolith_weight_adjustments=monolith, mammoth_weight_adjustments=mammoth,
        monolith_hours=mono_h, mammoth_hours=mam_h, mammoth_hours_with_overhead=with_overhead,
        savings_hours=saved, savings_percent=100.0 * saved / mono_h if mono_h > 0 else None,
    )
