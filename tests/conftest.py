"""Shared test setup.

``mammoth_core`` is imported first so that flush-to-zero for denormal floats is on before torch
starts its worker threads (see ``mammoth_core._numerics``); hypothesis strategies for floats must
therefore pass ``allow_subnormal=False``.
"""

from __future__ import annotations

import mammoth_core._numerics  # noqa: F401  (must come before any torch work)

import os  # noqa: E402
from collections.abc import Iterator  # noqa: E402

import pytest  # noqa: E402

_LOG_ENV = ("ANGEL_LOG_LEVEL", "ANGEL_LOG_FILE", "ANGEL_LOG_JSON")


@pytest.fixture(autouse=True)
def _no_log_settings_leak() -> Iterator[None]:
    """angel.logs.setup() hands its settings to child processes through the environment; a test
    that leaves them set makes every later test's services log elsewhere (their logs then read
    empty). Fail the test that leaks them."""
    before = {k: os.environ.get(k) for k in _LOG_ENV}
    yield
    after = {k: os.environ.get(k) for k in _LOG_ENV}
    assert after == before, f"this test left the log settings changed in the environment: {after}"
