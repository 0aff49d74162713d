"""The NetMaker: the Chooser decides which nets to train next, the Maker makes them (appendix B 2.1.1).

::

    history (chosen nets + results) --Chooser.propose(history, n)--> [NetChoice, ...]
    NetChoice --Maker.make--> MadeNet (net id, MLPSpec, seed, TrainConfig, data reference)
    [MadeNet, ...] --Maker.bundles--> [BundlePlan, ...] for the fused engine

Choosers, one per strategy behind the :class:`Chooser` ABC: :class:`GridChooser` (the thesis's
exhaustive search), :class:`RandomChooser`, :class:`GeneticChooser`, :class:`OptunaChooser`
(Optuna's samplers through ask-and-tell); :class:`StagedChooser`
composes one per stage so a Task Net is chosen only once its FeNN stages have winners. A
descriptor's ``chooser.kind`` selects the class through the one dict :data:`CHOOSERS`.
"""

from __future__ import annotations

from angel.netmaker._base import (
    ChoiceResult,
    Chooser,
    History,
    Index,
    NetChoice,
    StageChooser,
    StageSpace,
    Winner,
    derive_seed,
    select_winners,
)
from angel.netmaker._genetic import GeneticChooser
from angel.netmaker._grid import GridChooser
from angel.netmaker._optuna import OptunaChooser
from angel.netmaker._random import RandomChooser
from angel.netmaker._staged import CHOOSERS, StagedChooser, budget_split, make_chooser, stage_space, task_template
from angel.netmaker.maker import BundlePlan, DataSource, FennInput, MadeNet, Maker

__all__ = [
    "Chooser", "StageChooser", "History", "NetChoice", "ChoiceResult", "StageSpace", "Winner", "Index",
    "GridChooser", "RandomChooser", "GeneticChooser", "OptunaChooser", "StagedChooser", "CHOOSERS", "make_chooser",
    "stage_space", "task_template", "budget_split", "derive_seed", "select_winners",
    "Maker", "MadeNet", "DataSource", "FennInput", "BundlePlan",
]
