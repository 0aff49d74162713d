"""NetMakerLink, the Monitor's side of the NetMaker conversation: one want in flight per run, and
a want that came due meanwhile asked as soon as that one is answered."""

from __future__ import annotations

from angel import protocol as P
from angel.descriptor import loads
from angel.monitor import RunBook
from angel.netmaker.maker import Maker
from angel.netmaker.state import WantNets
from angel.netmaker_link import NetMakerLink

DESCRIPTOR = """\
name: link
data:
  edges: {generate: {scenario: edges, exemplars: 50, seed: 0}}
stages:
  s: {kind: plain, data: edges, hidden: [2, 3], train: {max_epochs: 10}}
"""


def _link() -> tuple[NetMakerLink, RunBook]:
    loaded = loads(DESCRIPTOR, file="link.yaml")
    link = NetMakerLink(bus=None, refuse=lambda *_: None)  # type: ignore[arg-type]  # nothing is sent here
    link.alive(P.alive_module("netmaker", "nm1"), True)
    book = RunBook("r", loaded, 0.0, 1)
    link.open("r", Maker(loaded), P.RunText(descriptor=DESCRIPTOR, filename="link.yaml"))
    link.resume(book)
    link.asks.clear()
    return link, book


def test_a_want_due_while_one_is_in_flight_is_asked_once_that_one_is_answered() -> None:
    """Two bundles end 10 ms apart: the first's want is in flight when the second's comes due,
    and its answer ("nothing yet") was made before the NetMaker heard of the second result. The
    run's end must not wait for the next periodic ask (a second) to be asked again."""
    link, book = _link()
    link.want(WantNets("r", 4), book, now=0.0)
    (first,) = [a for a in link.asks if a.op == "want"]
    link.want(WantNets("r", 4), book, now=0.01)  # due meanwhile: not a second want in flight
    assert [a.op for a in link.asks].count("want") == 1
    assert not link.wants_again()
    link.answers(P.NetMakerMade(netmaker="nm1", made=[P.Made(op="made", run_id="r", seq=first.seq)]),
                 {"r": book})
    assert link.wants_again()  # the Monitor asks again at once
    assert not link.wants_again()  # taken
    link.want(WantNets("r", 4), book, now=0.02)
    assert [a.op for a in link.asks].count("want") == 2


def test_an_answered_want_with_none_due_meanwhile_asks_nothing_more() -> None:
    link, book = _link()
    link.want(WantNets("r", 4), book, now=0.0)
    (first,) = [a for a in link.asks if a.op == "want"]
    link.answers(P.NetMakerMade(netmaker="nm1", made=[P.Made(op="made", run_id="r", seq=first.seq)]),
                 {"r": book})
    assert not link.wants_again()


def test_broken_and_failed_answers_are_told_apart() -> None:
    """``failed``: the NetMaker cannot read the descriptor (tried again at the next start);
    ``broken``: it cannot make the run's nets, the same way each time (the run ends failed)."""
    from angel.monitor import RunBroken, Unresumable

    link, book = _link()
    got = link.answers(P.NetMakerMade(netmaker="nm1", made=[P.Made(op="broken", run_id="r", reason="no fit"),
                                                            P.Made(op="failed", run_id="r", reason="no file")]),
                       {"r": book})
    assert got == [RunBroken("r", "no fit"), Unresumable("r", "no file")]
