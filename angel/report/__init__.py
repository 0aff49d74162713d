"""``angel report``: what a run found and what it cost -- computed first, then drawn.

* :mod:`angel.report.data` -- pure functions from a run's record (:func:`read_run`) to pydantic
  objects (:func:`build_report` -> :class:`Report`): fitness surfaces over hidden units x epochs
  with the spread across repeats, the best and the consistently good net per stage, the
  MAMMOTH-vs-monolith cost table with Figure 46's time savings, the throughput the log shows,
  closed-loop results;
* :mod:`angel.report.integrity` -- whether the run's record is whole: a cut log segment, a
  ``nets.jsonl`` or fitness segment that disagrees with the log, a run that stopped without
  ``run_finished`` -- as the report's ``warnings`` (the report uses the log's version throughout);
* :mod:`angel.report.thesis` -- the thesis's own figures for its experiments, recomputed from its
  architectures, with every printed figure that does not follow flagged;
* :mod:`angel.report.plots` -- matplotlib PNGs and plotly figures (both imported lazily);
* :mod:`angel.report.tables` -- rich tables for the terminal;
* :mod:`angel.report.html` -- the self-contained ``report.html``;
* :mod:`angel.report.output` -- the files: ``report.json``, ``surface-<slug>.csv``, PNGs, HTML.

Use::

    report, files = make_report("runs", "conflicting_site2-20261212-075129-98b2", "out")
    report.best[0].consistent.hidden, report.costs[0].savings.savings_percent
"""

from __future__ import annotations

from angel.report._common import NETWORKS, Savings, time_savings
from angel.report.data import (
    RELATIVE_TO,
    BestCell,
    ClosedLoop,
    CostRow,
    CostTable,
    DriveRow,
    FitnessSurface,
    MeanCell,
    MeasuredWork,
    NetPick,
    NetView,
    PointRow,
    RecordCheck,
    RecordWarning,
    Report,
    RunData,
    RunInfo,
    StageBest,
    StageInfo,
    StageRow,
    Throughput,
    ZRow,
    best_nets,
    build_report,
    closed_loop,
    cost_tables,
    describe_stages,
    find_run,
    fitness_surfaces,
    measure_throughput,
    net_views,
    read_run,
    resolve_throughput,
    submitted_base_dir,
)
from angel.report.output import make_report, write_csv, write_report
from angel.report.thesis import (
    THESIS_OVERHEAD_HOURS,
    THESIS_THROUGHPUT,
    Figure46Row,
    ThesisCheck,
    ThesisDrive,
    ThesisExperiment,
    ThesisNet,
    ThesisStage,
    thesis_drive,
    thesis_experiment,
    thesis_experiments,
    thesis_stages,
)

__all__ = [
    "NETWORKS", "RELATIVE_TO", "THESIS_OVERHEAD_HOURS", "THESIS_THROUGHPUT",
    "BestCell", "ClosedLoop", "CostRow", "CostTable", "DriveRow", "Figure46Row", "FitnessSurface", "MeanCell",
    "MeasuredWork", "NetPick", "NetView", "PointRow", "RecordCheck", "RecordWarning", "Report", "RunData",
    "RunInfo", "Savings", "StageBest",
    "StageInfo", "StageRow", "ThesisCheck", "ThesisDrive", "ThesisExperiment", "ThesisNet", "ThesisStage",
    "Throughput", "ZRow",
    "best_nets", "build_report", "closed_loop", "cost_tables", "describe_stages", "find_run", "fitness_surfaces",
    "make_report", "measure_throughput", "net_views", "read_run", "resolve_throughput", "submitted_base_dir",
    "thesis_drive", "thesis_experiment", "thesis_experiments", "thesis_stages", "time_savings", "write_csv",
    "write_report",
]
