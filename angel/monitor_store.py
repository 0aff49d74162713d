"""What the Monitor reads from its run store for others, and what it checks before a run exists.

* :func:`check_submission`: everything about a submitted descriptor that can be checked before a
  run exists (YAML, every data file read in full, reused FeNNs looked up); it runs on an RPC
  thread, never on the Monitor's loop;
* :func:`recorded_run`: a run's descriptor and choices as its store recorded them, to reopen it;
* :func:`finals_blob` and :func:`checkpoint_blob`: the blobs the NetMaker and Trainers fetch,
  read from the run's own files (the Monitor holds no weights in memory).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

from angel import events as E
from angel import protocol as P
from angel.descriptor import LoadedDescriptor, loads
from angel.exceptions import AngelError, DescriptorError, StoreError
from angel.monitor import RunBook
from angel.netmaker import NetChoice
from angel.netmaker.data import reused_fenn
from angel.netmaker.state import choice_from_json
from angel.store import FileRunStore
from mammoth_core.atomic import atomic_write
from mammoth_core.checkpoint import states_to_bytes
from mammoth_core.exceptions import MammothError
from mammoth_core.state import NetState

__all__ = ["RecordedRun", "check_submission", "checkpoint_blob", "descriptor_file", "finals_blob",
           "record_submission", "recorded_run"]


def descriptor_file(filename: str) -> str:
    """The descriptor's file name in its run directory: the submitted name made safe, or ``descriptor.yaml``."""
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(filename).name).lstrip("._-")[:100]
    return name if name.endswith((".yaml", ".yml")) else "descriptor.yaml"


def check_submission(msg: P.Submit, store: FileRunStore, data_roots: tuple[Path, ...]
                     ) -> LoadedDescriptor | P.SubmitReply:
    """The descriptor loaded and checked, or the refusal that lists every problem found."""
    base = Path(msg.base_dir) if msg.base_dir else None
    try:
        loaded = loads(msg.descriptor, file=msg.filename, base_dir=base, data_roots=data_roots, verify_data=True)
    except DescriptorError as e:
        return P.SubmitReply(ok=False, errors=[str(p) for p in e.problems] or [str(e)])
    errors = []
    for name in loaded.order:
        for src in loaded.fenn_sources(name):
            if src.reuse is not None:
                try:
                    state = reused_fenn(store, src.reuse.run, src.reuse.net)
                except (AngelError, MammothError) as e:
                    errors.append(f"stages.{name}: reused FeNN {src.reuse.net}: {e}")
                    continue
                if tuple(state.spec.layers) != tuple(src.reuse.layers):
                    errors.append(f"stages.{name}: reused FeNN {src.reuse.net} of run {src.reuse.run} is "
                                  f"{state.spec}, not {'-'.join(map(str, src.reuse.layers))}")
    if errors:
        return P.SubmitReply(ok=False, errors=errors)
    return loaded


def record_submission(run_dir: Path, msg: P.Submit) -> None:
    """Where the descriptor came from (its file name, the folder its data paths are relative to),
    beside the run's record: a restarted Monitor loads it the same way."""
    meta = {"base_dir": str(Path(msg.base_dir)) if msg.base_dir else None, "filename": msg.filename}
    atomic_write(run_dir / "submit.json", json.dumps(meta))


@dataclass(frozen=True)
class RecordedRun:
    loaded: LoadedDescriptor
    text: P.RunText  # the descriptor as submitted, for the NetMaker
    choices: tuple[NetChoice, ...]  # every net chosen, in the order chosen
    batches: tuple[tuple[str, ...], ...]  # the net ids of each nets_chosen event


def recorded_run(store: FileRunStore, run_id: str, data_roots: tuple[Path, ...] | None) -> RecordedRun:
    meta_path = store.path(run_id) / "submit.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    text = store.descriptor(run_id)
    loaded = loads(text, file=meta.get("filename"), base_dir=meta.get("base_dir"), data_roots=data_roots)
    choices = tuple(choice_from_json(str(c.hyperparameters["choice"])) for c in store.nets(run_id))
    batches = tuple(tuple(c.net_id for c in ev.nets) for ev in store.replay(run_id) if isinstance(ev, E.NetsChosen))
    return RecordedRun(loaded, P.RunText(descriptor=text, filename=meta.get("filename") or "descriptor.yaml",
                                         base_dir=meta.get("base_dir")), choices, batches)


def finals_blob(store: FileRunStore, book: RunBook | None, run_id: str, net_ids: list[str]) -> bytes:
    """The final states of nets of a run, for the NetMaker (FeNNs a Task Net's data is harvested
    from; nets whose fitness routines it computes): each from its best checkpoint; a run no
    longer open (a reused FeNN's), from its store."""
    states: list[NetState] = []
    files: dict[str, dict[str, NetState]] = {}  # a bundle's checkpoint, read once
    for net_id in net_ids:
        n = book.nets.get(net_id) if book is not None else None
        if n is None:
            states.append(reused_fenn(store, run_id, net_id))
        elif n.best_file is not None:
            if n.best_file not in files:
                files[n.best_file] = {s.net_id: s for s in store.load_checkpoint(run_id, n.best_file)}
            found = files[n.best_file].get(net_id)
            if found is None:
                raise StoreError(f"the best checkpoint of {net_id} does not hold it")
            states.append(found)
        else:
            raise StoreError(f"net {net_id} of run {run_id} has no final state")
    return states_to_bytes(states)


def checkpoint_blob(store: FileRunStore, book: RunBook | None, run_id: str, sha: str) -> bytes:
    """A checkpoint by (run, hash), read from that run's own files (two runs of one descriptor
    make identical checkpoints, and each run prunes its own)."""
    for f in reversed(list(book.blobs.get(sha, ())) if book is not None else []):
        try:
            blob = store.checkpoint_bytes(run_id, f)
        except StoreError:
            continue  # that file was pruned: another may hold the same bytes
        if P.sha256(blob) == sha:
            return blob
    raise StoreError(f"run {run_id} has no checkpoint {sha[:12]}")
