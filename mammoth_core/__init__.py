"""MAMMOTH core: MLP specs, weight-adjustment accounting, batch training, fused bundles.

Pure maths and data: no networking, no processes. Importing the package imports nothing heavy;
its modules that use torch turn on flush-to-zero for denormal floats before torch starts its
worker threads (see ``_numerics``).
"""

from __future__ import annotations

__all__: list[str] = []
