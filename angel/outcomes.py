"""How a net ends: one vocabulary for every module's tables, messages and events.

Three nested sets, each the one before it plus what only its owner sees::

    Outcome       finished | stopped | killed | pruned |     how a net's training ended (the
                  diverged
                                                             Trainer's mammoth_core NetStatus, ended;
                                                             the event log's NetResult.outcome)
    Ending        Outcome | failed                           how a net ended, as its chooser learns
                                                             it: failed is the farm giving up on it
                                                             (its Trainer kept crashing, its data
                                                             could not be made)
    NetCondition  queued | running | Ending                  a net as the Monitor holds it and
                                                             ``angel status`` shows it

``finished``: reached ``max_epochs``; ``stopped``: a stop rule ended it (patience); ``killed``:
stopped on request (``angel kill``); ``pruned``: its stage's pruner ended it early, its fitness
poor at an epoch it was judged at (:mod:`angel.pruning`); ``diverged``: its error or gradient
became NaN or infinite.
Only :data:`OK` endings count by their fitness (:mod:`angel.ranking`, rule 1); the others rank
as infinitely bad. The run store's :class:`~angel.store.NetPhase` is a different thing: where a
net is in the *record* (chosen, queued, running, result recorded), not how it ended.
"""

from __future__ import annotations

from typing import Final, Literal, get_args

__all__ = ["Outcome", "Ending", "NetCondition", "OUTCOMES", "ENDINGS", "CONDITIONS", "OK"]

Outcome = Literal["finished", "stopped", "killed", "pruned", "diverged"]
Ending = Literal[Outcome, "failed"]
NetCondition = Literal["queued", "running", Ending]

OUTCOMES: Final[frozenset[str]] = frozenset(get_args(Outcome))
ENDINGS: Final[frozenset[str]] = frozenset(get_args(Ending))  # get_args flattens nested Literals
CONDITIONS: Final[frozenset[str]] = frozenset(get_args(NetCondition))
OK: Final[frozenset[str]] = frozenset({"finished", "stopped"})
"""The endings whose fitness counts."""
