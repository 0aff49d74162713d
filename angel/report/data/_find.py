"""Finding a run: a run id, a unique prefix of one or a run directory to the store root and run id
(:func:`find_run`), and the folder its descriptor was submitted from (:func:`submitted_base_dir`)."""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["find_run", "submitted_base_dir"]


def find_run(runs: str | Path, run: str) -> tuple[Path, str]:
    """The run store root and run id for ``run``: a run id under ``runs/runs/`` (what ``angel up
    --runs`` writes) or under ``runs/`` itself, a unique prefix of one, or a run directory's
    path. Raises :class:`~angel.exceptions.StoreError` naming what was looked for."""
    from angel.exceptions import StoreError

    direct = Path(run)
    if (direct / "nets.jsonl").is_file() or any(direct.glob("events-*.mcap")):
        return direct.resolve().parent, direct.resolve().name
    if "/" in run or run in (".", ".."):
        raise StoreError("not a run directory (no nets.jsonl or events-*.mcap)", path=direct)
    root = Path(runs)
    roots = [r for r in (root / "runs", root) if r.is_dir()]
    if not roots:
        raise StoreError("no such runs directory", path=root)
    for r in roots:
        if (r / run).is_dir():
            return r, run
    found = sorted({(r, d.name) for r in roots for d in r.iterdir()
                    if d.is_dir() and d.name.startswith(run) and any(d.glob("events-*.mcap"))})
    if len(found) == 1:
        return found[0]
    if found:
        names = ", ".join(name for _, name in found[:8])
        raise StoreError(f"run {run!r} is ambiguous: {names}{' ...' if len(found) > 8 else ''}", path=root)
    have = sorted(d.name for r in roots for d in r.iterdir() if d.is_dir() and any(d.glob("events-*.mcap")))
    hint = f"; runs there: {', '.join(have[-5:])}" if have else "; it holds no runs"
    raise StoreError(f"no run {run!r}{hint}", path=root)


def submitted_base_dir(run_dir: str | Path) -> Path | None:
    """The folder the descriptor was submitted from (``submit.json``), where its relative data
    paths resolve; None when the run does not say."""
    try:
        info = json.loads((Path(run_dir) / "submit.json").read_text())
    except (OSError, ValueError):
        return None
    base = info.get("base_dir") if isinstance(info, dict) else None
    return Path(base) if isinstance(base, str) else None
