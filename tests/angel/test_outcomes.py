"""One outcome vocabulary (angel.outcomes): the Trainer's, the event log's, the wire's, the
chooser's and the Monitor's sets are the same words, and no module spells them out again."""

from __future__ import annotations

import re
import typing
from pathlib import Path

import pytest
from pydantic import TypeAdapter, ValidationError

from angel import events as E
from angel import protocol as P
from angel.monitor import NetEntry
from angel.netmaker._base import ChoiceResult
from angel.outcomes import CONDITIONS, ENDINGS, OK, OUTCOMES
from angel.ranking import OK_STATUSES
from mammoth_core.state import NetStatus

ROOT = Path(__file__).resolve().parents[2]


def test_the_sets_nest() -> None:
    assert OUTCOMES == {s.value for s in NetStatus if s.is_finished()}  # the Trainer's, once ended
    assert ENDINGS == OUTCOMES | {"failed"}
    assert CONDITIONS == ENDINGS | {"queued", "running"}
    assert OK == OK_STATUSES and OK < OUTCOMES


@pytest.mark.parametrize("word", sorted(CONDITIONS | {"pruned", "Finished", ""}))
def test_each_carrier_takes_exactly_its_set(word: str) -> None:
    def takes(annotation: object) -> bool:
        try:
            TypeAdapter(annotation).validate_python(word)
            return True
        except ValidationError:
            return False

    hints = {"event": typing.get_type_hints(E.NetResult)["outcome"],
             "wire": typing.get_type_hints(P.ToldResult)["status"],
             "chooser": typing.get_type_hints(ChoiceResult)["status"],
             "monitor": typing.get_type_hints(NetEntry)["state"]}
    assert takes(hints["event"]) is (word in OUTCOMES)
    assert takes(hints["wire"]) is (word in ENDINGS)
    assert takes(hints["chooser"]) is (word in ENDINGS)
    assert takes(hints["monitor"]) is (word in CONDITIONS)


def test_no_module_spells_the_vocabulary_out_again() -> None:
    word = r'"(?:finished|stopped|killed|diverged|failed|queued|running)"'
    spelled = re.compile(rf"Literal\[\s*{word}\s*,\s*{word}\s*,\s*{word}")  # a run's finished|failed is its own
    found = [f"{p.relative_to(ROOT)}:{i}" for p in sorted((ROOT / "angel").rglob("*.py")) if p.name != "outcomes.py"
             for i, line in enumerate(p.read_text().splitlines(), 1) if spelled.search(line)]
    assert not found, f"use angel.outcomes instead: {found}"
