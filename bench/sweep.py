"""Figure 4 sweep benchmark: the fused bundle engine vs a plain per-net PyTorch loop, in one run.

    python bench/sweep.py                 # 12 nets 1024-H-11, 800 epochs
    python bench/sweep.py --inputs 1924   # the monolith's input width
    python bench/sweep.py --seeds 5       # 60 nets

Same as ``angel bench sweep``; prints the table, then the JSON figures.
"""

from __future__ import annotations

import sys

from typer.testing import CliRunner

import mammoth_core._numerics  # noqa: F401  (flush denormals before torch starts its threads)
from angel.cli import app

if __name__ == "__main__":
    runner = CliRunner()
    for extra in ([], ["--json"]):
        result = runner.invoke(app, ["bench", "sweep", *sys.argv[1:], *extra])
        sys.stdout.write(result.output)
        if result.exit_code:
            sys.exit(result.exit_code)
