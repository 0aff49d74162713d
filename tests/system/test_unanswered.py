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
