"""The command line answers at once: `angel --help` and every verb's `--help` import none of
torch, zenoh, matplotlib or plotly (each verb imports what it uses when it runs). Measured as the
set of modules a fresh interpreter has loaded, not as a time."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
HEAVY = ("torch", "zenoh", "matplotlib", "plotly")

_SCRIPT = """
import json, sys
from typer.main import get_command
from typer.testing import CliRunner
from angel.cli import app
paths, todo = [], [([], get_command(app))]
while todo:
    prefix, cmd = todo.pop()
    paths.append(prefix)
    todo += [(prefix + [name], sub) for name, sub in getattr(cmd, "commands", {}).items()]
failed = [p for p in paths if CliRunner().invoke(app, p + ["--help"]).exit_code != 0]
loaded = sorted({m.split(".")[0] for m in sys.modules} & set(HEAVY))
print(json.dumps({"paths": len(paths), "failed": failed, "loaded": loaded}))
"""


def test_help_imports_nothing_heavy() -> None:
    out = subprocess.run([sys.executable, "-c", f"HEAVY = {HEAVY!r}\n" + _SCRIPT], cwd=REPO, capture_output=True,
                         text=True, timeout=120, check=True)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["paths"] > 15 and got["failed"] == []
    assert got["loaded"] == [], f"--help imported {got['loaded']}"
