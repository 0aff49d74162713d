"""The report's data: pure functions from a run's record to pydantic objects. Nothing here draws.

:func:`read_run` is the only I/O: it reads a run from a :class:`~angel.store.RunStore` (descriptor,
chosen nets, fitness table, and one pass over the event log that folds the state and meters the
work done). :func:`build_report` turns that into a :class:`Report`; each part is its own function,
tested on its own:

* :func:`fitness_surfaces` -- per stage and (extra hidden layers, learning rate, momentum, FeNN
  inputs): relative summed test error over hidden units x epochs, as the thesis's Figure 4, with
  the mean and spread across repeats, the training error beside it (over-training shows as test
  error rising while training error falls), and the best cells marked;
* :func:`best_nets` -- per stage, the best single net and the *consistently* good architecture
  (lowest mean best test error across repeats, as the thesis chose 9 hidden units over 12), with
  their weight adjustments to peak;
* :func:`cost_tables` -- per experiment (a Task Net stage with its FeNN stages, against a
  monolith): weight adjustments to peak, MAMMOTH = slowest FeNN + Task Net, and Figure 46's time
  to train 25 nets of each at a throughput, with an optional data-gathering overhead;
* :func:`measure_throughput` -- weight adjustments performed per hour of worker time, from the
  event log's timestamps;
* :func:`closed_loop` -- the closed-loop driving table (7.6.2.9.2) from an experiment's JSON.

**The record as read.** The event log is the truth; ``nets.jsonl`` and the fitness segments are
views of it. :func:`read_run` takes the chosen nets from the log's ``nets_chosen`` events, and a
fitness segment's curves from the log's ``fitness`` events wherever that segment is damaged or
disagrees with the log; it checks every file (:mod:`angel.report.integrity`), and the report
carries what it found as ``warnings`` and a ``status`` the record supports: ``finished`` only with
``run_finished`` logged, ``active`` only while a writer holds the run, else ``incomplete``.

**Relative error.** Test error is the summed squared output error over the test set (SSE, as
the Trainer reports it). The surfaces show ``SSE / (test exemplars x output units)``: the mean
squared error of one output unit on one exemplar. That divisor is one constant per stage, so the
ranking of nets and cells is the ranking by SSE, and stages of different data sizes compare.
(The other choice, dividing by each net's error at epoch 0, would rescale every net by its own
initial weights, and could reorder the nets.) When the descriptor cannot be read the number of
test exemplars is unknown and the surfaces show plain SSE (``relative_to = "none"``).

**Where things are.** Each role is its own submodule; this package re-exports them all, so import
from ``angel.report.data``:

* :mod:`~angel.report.data._run` -- the run as read: :class:`StageInfo`, :class:`RunInfo`,
  :func:`describe_stages`, :class:`RunData`, :func:`read_run`;
* :mod:`~angel.report.data._nets` -- the chosen nets with their curves: :class:`NetView`,
  :func:`net_views`;
* :mod:`~angel.report.data._surfaces` -- :class:`FitnessSurface` and its cells,
  :func:`fitness_surfaces`, ``RELATIVE_TO``;
* :mod:`~angel.report.data._best` -- :class:`NetPick`, :class:`PointRow`, :class:`StageBest`,
  :func:`best_nets`;
* :mod:`~angel.report.data._throughput` -- :class:`MeasuredWork`, :class:`Throughput`,
  :func:`measure_throughput`, :func:`resolve_throughput`;
* :mod:`~angel.report.data._costs` -- :class:`CostRow`, :class:`CostTable`, :func:`cost_tables`;
* :mod:`~angel.report.data._closed_loop` -- :class:`DriveRow`, :class:`ZRow`, :class:`ClosedLoop`,
  :func:`closed_loop`;
* :mod:`~angel.report.data._report` -- :class:`StageRow`, :class:`Report`, :func:`build_report`;
* :mod:`~angel.report.data._find` -- :func:`find_run`, :func:`submitted_base_dir`.

None imports this package or one listed after it, except that ``_run`` (whose pass over the log
meters the work) imports ``_throughput``; so there is no import circle.
"""

from __future__ import annotations

from angel.report._common import NETWORKS, Savings, time_savings
from angel.report.data._best import NetPick, PointRow, StageBest, best_nets
from angel.report.data._cautions import CHANCE, Caution, cautions
from angel.report.data._closed_loop import ClosedLoop, DriveRow, ZRow, closed_loop
from angel.report.data._costs import CostRow, CostTable, cost_tables, pick_inputs
from angel.report.data._find import find_run, submitted_base_dir
from angel.report.data._nets import NetView, net_views
from angel.report.data._report import PrunedNet, Report, Rung, StageRow, build_report
from angel.report.data._run import RunData, RunInfo, StageInfo, describe_stages, read_run
from angel.report.data._surfaces import RELATIVE_TO, BestCell, FitnessSurface, MeanCell, fitness_surfaces
from angel.report.data._throughput import MeasuredWork, Throughput, measure_throughput, resolve_throughput
from angel.report.integrity import RecordCheck, RecordWarning

__all__ = [
    "RELATIVE_TO", "StageInfo", "RunInfo", "RunData", "NetView", "BestCell", "MeanCell", "FitnessSurface",
    "NetPick", "PointRow", "StageBest", "CostRow", "CostTable", "MeasuredWork", "Throughput", "DriveRow",
    "ZRow", "ClosedLoop", "Report", "describe_stages", "read_run", "net_views", "fitness_surfaces",
    "best_nets", "cost_tables", "measure_throughput", "resolve_throughput", "closed_loop", "build_report",
    "Savings", "time_savings", "NETWORKS", "StageRow", "PrunedNet", "Rung", "find_run", "submitted_base_dir", "pick_inputs",
    "RecordCheck", "RecordWarning", "CHANCE", "Caution", "cautions",
]
