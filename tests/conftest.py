"""Shared test setup.

``mammoth_core`` is imported first so that flush-to-zero for denormal floats is on before torch
starts its worker threads (see ``mammoth_core._numerics``); hypothesis strategies for floats must
therefore pass ``allow_subnormal=False``.
"""

from __future__ import annotations

import mammoth_core._numerics  # noqa: F401  (must come before any torch work)
