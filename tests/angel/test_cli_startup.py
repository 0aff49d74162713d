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


def test_a_command_pointed_at_nothing_says_so_in_one_line() -> None:
    """Contract: exit 2 and one `error:` line, naming the endpoint, without zenoh's internals
    (it waited 22-39 s once and then printed a Rust source path)."""
    import socket

    from typer.testing import CliRunner

    from angel.cli import app

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    where = ["--connect", f"tcp/127.0.0.1:{port}"]
    for args in (["status", *where], ["--connect-timeout", "0.5", "status", *where], ["kill", "some-net", *where]):
        r = CliRunner().invoke(app, args)
        assert r.exit_code == 2, r.output
        lines = [line for line in r.output.splitlines() if line.strip()]
        assert lines == [f"error: nothing answers at tcp/127.0.0.1:{port} — is `angel up` running there?"], lines


def test_a_worker_given_a_device_it_cannot_name_says_so_before_it_starts() -> None:
    """A typo in --device is one error line at once, not an error after the bus and the speed probe."""
    from typer.testing import CliRunner

    from angel.cli import app

    where = ["--connect", "tcp/127.0.0.1:1"]  # never reached
    for args, words in ((["--device", "gpu0"], "torch knows no such device"),
                        (["--device", "CUDA:0"], "a device is cpu, cuda:N"),
                        (["--fake-device", "fast"], "expected NAME:SPEED")):
        r = CliRunner().invoke(app, ["worker", *where, *args])
        assert r.exit_code == 2 and words in r.output, r.output
