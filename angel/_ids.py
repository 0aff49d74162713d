"""Random ids for events and messages: unique, not secret, so no system call per id."""

from __future__ import annotations

import os
import random
import secrets

_ids = random.Random(secrets.randbits(128))
os.register_at_fork(after_in_child=lambda: _ids.seed(secrets.randbits(128)))


def random_id() -> str:
    """64 random bits as 16 hex digits."""
    return f"{_ids.getrandbits(64):016x}"
