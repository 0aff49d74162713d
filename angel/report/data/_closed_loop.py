"""Closed loop: the driving table of 7.6.2.9.2 from an experiment's JSON (:func:`closed_loop`)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError

from angel.report._common import ReportModel
from angel.report.thesis import ThesisDrive, thesis_drive

__all__ = ["ClosedLoop", "DriveRow", "ZRow", "closed_loop"]


class _Loose(BaseModel):
    model_config = ConfigDict(extra="ignore")


class DriveRow(ReportModel):
    """One driver's closed-loop figures on one scenario (angel.experiment.DriveRow's fields)."""

    driver: str
    scenario: str
    seed: int | None = None
    cycles: int
    mean_deviation: float  # % of the steering range, against the IODA
    mean_min_distance: float  # m
    collisions: int
    collisions_per_million: float


class ZRow(ReportModel):
    scenario: str
    sample1: str
    sample2: str
    z: float | None
    p_value: float | None
    significant_1pct: bool | None


class _DriveIn(_Loose):
    driver: str
    scenario: str
    seed: int | None = None
    cycles: int
    mean_deviation: float
    mean_min_distance: float
    collisions: int


class _ZIn(_Loose):
    scenario: str
    sample1: str
    sample2: str
    z: float | None = None
    p_value: float | None = None
    significant_1pct: bool | None = None


class ClosedLoop(ReportModel):
    """The closed-loop table of 7.6.2.9.2 per scenario: deviation, distance, collisions, z."""

    source: str
    scenarios: list[str]
    rows: list[DriveRow]
    z: list[ZRow]
    thesis: list[ThesisDrive]


def closed_loop(data: Mapping[str, Any], source: str = "", descriptor_name: str | None = None) -> ClosedLoop:
    """Read :meth:`angel.experiment.ExperimentResult.to_dict` (``drives``, ``z``) or ``angel drive
    --json`` (``results``, ``z``). Raises ValueError naming what is wrong."""
    raw_rows = data.get("drives", data.get("results"))
    if not isinstance(raw_rows, list):
        raise ValueError("expected a 'drives' list (angel.experiment) or a 'results' list (angel drive --json)")
    raw_z = data.get("z") or []
    if isinstance(raw_z, dict):
        raw_z = [raw_z]
    if not isinstance(raw_z, list):
        raise ValueError("'z' must be a list of z-tests or one z-test")
    try:
        rows = [_DriveIn.model_validate(r) for r in raw_rows]
        zs = [_ZIn.model_validate(z) for z in raw_z]
    except ValidationError as e:
        first = e.errors(include_url=False)[0]
        loc = ".".join(str(p) for p in first["loc"])
        raise ValueError(f"{loc}: {first['msg']}") from None
    out = [DriveRow(**r.model_dump(), collisions_per_million=1e6 * r.collisions / r.cycles if r.cycles else math.nan)
           for r in rows]
    scenarios = list(dict.fromkeys(r.scenario for r in out))
    return ClosedLoop(source=source, scenarios=scenarios, rows=out, z=[ZRow(**z.model_dump()) for z in zs],
                      thesis=thesis_drive(descriptor_name, scenarios))
