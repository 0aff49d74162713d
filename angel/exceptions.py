"""Errors raised by angel. The CLI prints them as file / field / reason, never as a traceback.

::

    AngelError
    ├── UsageError        a command line that cannot be carried out (bad net string, ...)
    ├── DescriptorError   a search descriptor that does not validate
    ├── BusError          the message bus cannot be reached or misbehaves
    └── StoreError        the run store cannot read or write a run
"""

from __future__ import annotations

__all__ = ["AngelError", "UsageError", "DescriptorError", "BusError", "StoreError"]


class AngelError(Exception):
    """Base of every error angel raises on purpose."""


class UsageError(AngelError, ValueError):
    """A request that cannot be carried out as given."""


class DescriptorError(AngelError):
    """A descriptor that does not validate."""


class BusError(AngelError):
    """The bus cannot be reached or a peer misbehaves."""


class StoreError(AngelError):
    """The run store cannot read or write."""
