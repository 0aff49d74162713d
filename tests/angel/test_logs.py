"""angel.logs: one setup for the services' logs (level, file, JSON), handed to their children."""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from pathlib import Path

import pytest

from angel import logs


KEYS = ("ANGEL_LOG_LEVEL", "ANGEL_LOG_FILE", "ANGEL_LOG_JSON")


@pytest.fixture(autouse=True)
def _restore() -> Iterator[None]:
    """setup() writes the environment on purpose (for the processes a service starts): left
    behind, every later test's subprocess would log into this test's file."""
    import os

    saved = {k: os.environ.get(k) for k in KEYS}
    for k in KEYS:
        os.environ.pop(k, None)
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    for h in root.handlers[:]:
        root.removeHandler(h)
        h.close()
    for h in handlers:
        root.addHandler(h)
    root.setLevel(level)


def test_a_file_in_json_at_a_level_and_the_children_told(tmp_path: Path) -> None:
    import os

    f = tmp_path / "sub" / "farm.jsonl"
    logs.setup("warning", f, True)
    logging.getLogger("angel.test").info("not this")
    logging.getLogger("angel.test").warning("this: %d", 7)
    try:
        raise RuntimeError("boom")
    except RuntimeError:
        logging.getLogger("angel.test").exception("and this")
    for h in logging.getLogger().handlers:
        h.flush()
    rows = [json.loads(line) for line in f.read_text().splitlines()]
    assert [r["message"] for r in rows] == ["this: 7", "and this"]
    assert rows[0]["level"] == "warning" and rows[0]["logger"] == "angel.test" and rows[0]["pid"] == os.getpid()
    assert "RuntimeError: boom" in rows[1]["error"] and "error" not in rows[0]
    assert os.environ["ANGEL_LOG_LEVEL"] == "warning" and os.environ["ANGEL_LOG_JSON"] == "1"
    assert os.environ["ANGEL_LOG_FILE"] == str(f.resolve())


def test_a_child_logs_as_its_parent_chose(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("ANGEL_LOG_LEVEL", "error")
    monkeypatch.setenv("ANGEL_LOG_JSON", "0")
    logs.setup()
    assert logging.getLogger().level == logging.ERROR
    assert not any(isinstance(h, logging.FileHandler) for h in logging.getLogger().handlers)
    logs.setup("info")  # a flag beats the environment
    logging.getLogger("angel.test").info("plain")
    assert " angel.test INFO plain" in capsys.readouterr().err


def test_a_bad_level_is_refused() -> None:
    with pytest.raises(ValueError, match="use one of debug, info, warning, error"):
        logs.setup("loud")
