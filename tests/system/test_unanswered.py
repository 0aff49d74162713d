"""A session whose questions nobody answers is opened afresh (angel.bus.Unanswered): the rule,
and a Client asking a router with no coordinator behind it."""

from __future__ import annotations

import subprocess
import sys

import pytest

from angel.bus import Unanswered
from angel.client import Client
from angel.exceptions import NoReply
from angel.local import free_endpoint
from angel.router import reachable
from tests.system.conftest import wait_for

pytestmark = [pytest.mark.system, pytest.mark.timeout(120)]


def test_a_few_unanswered_questions_in_a_row_call_for_a_fresh_session_now_and_then() -> None:
    u = Unanswered(after=3, every=30.0)
    assert [u.missed(0.0), u.missed(0.1), u.missed(0.2)] == [False, False, True]
    assert [u.missed(1.0), u.missed(1.1), u.missed(1.2)] == [False, False, False]  # not again so soon
    u.answered()
    assert [u.missed(40.0), u.missed(40.1)] == [False, False]  # an answer starts the count again
    assert u.missed(40.2) is True


def test_a_client_no_one_answers_opens_a_fresh_session() -> None:
    endpoint = free_endpoint()
    router = subprocess.Popen([sys.executable, "-m", "angel.router", "--listen", endpoint],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_for(lambda: reachable(endpoint), timeout=30, what="the router")
        with Client((endpoint,), timeout=2) as client:
            first = client.bus
            for _ in range(3):
                with pytest.raises(NoReply, match="nobody answered"):
                    client.status()
            assert client.reopened == 1 and client.bus is not first
            with pytest.raises(NoReply):
                client.status()  # the fresh session asks (and still nobody answers)
    finally:
        router.kill()  # by PID
        router.wait(10)


def test_a_trainer_whose_data_asks_go_unheard_opens_a_fresh_session(caplog: pytest.LogCaptureFixture) -> None:
    """A Trainer asking for its data or its checkpoint where nobody answers renews its session
    between rounds (as its uploads do), and still gives up when the ask's time is out."""
    import logging
    import os
    import tempfile
    from pathlib import Path

    from angel import protocol as P
    from angel.bus import BusConfig, BusError
    from workers.trainer import Controls, _Link, _Trainer

    endpoint = free_endpoint()
    router = subprocess.Popen([sys.executable, "-m", "angel.router", "--listen", endpoint],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_for(lambda: reachable(endpoint), timeout=30, what="the router")
        link = _Link(BusConfig(connect=(endpoint,), connect_timeout_ms=5000))
        assign = P.Assign(run_id="r", job_id="r.b~0", nets=[P.NetJobSpec(net_id="n", layers=[2, 1], activations=["sigmoid"],
                                                                       seed=1, config={})],
                          data=P.DataRef(hash="0" * 64, n_inputs=2, n_outputs=1))
        with tempfile.TemporaryDirectory() as tmp:
            trainer = _Trainer(link, assign, "w1", Path(tmp), os.getppid(), Controls())
            first = link.bus
            with caplog.at_level(logging.WARNING), pytest.raises(BusError, match="nobody served it"):
                trainer._fetch(P.coord_data("0" * 64), None, None, timeout=4)
        assert link.reopened == 1 and link.bus is not first  # once: then not again within 30 s
        assert "opened a fresh bus session (asks for angel/coord/data/" in caplog.text
        link.close()
    finally:
        router.kill()  # by PID
        router.wait(10)
