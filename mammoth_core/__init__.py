"""MAMMOTH core: MLP specs, weight-adjustment accounting, batch training, fused bundles.

Pure maths and data: no networking, no processes. Importing this package turns on
flush-to-zero for denormal floats before torch starts its worker threads (see ``_numerics``).
"""

from __future__ import annotations

from mammoth_core._numerics import flush_denormals

flush_denormals()

__all__: list[str] = []
