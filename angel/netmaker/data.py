"""The NetMaker's data: each job's data set materialised once and stored by content hash.

A descriptor names data as a generator or an NPZ file; a job's data set is its stage's
modalities of it, or, for a Task Net, its FeNN winners' hidden activations over it (harvested once,
cached under ``<root>/harvests/``) plus any additional raw inputs. :class:`DataService` stores
each result as ``<root>/data/<content-hash>.npz`` and serves it by that hash. The FeNNs' final
states come from ``finals(run_id, net_ids)`` (the NetMaker asks the Monitor for them). Everything
here does I/O and heavy computation: it runs on data threads, never on an event loop.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

import mammoth_core._numerics  # noqa: F401  (flush denormals before torch starts its threads)

from angel.exceptions import StoreError
from angel.netmaker.maker import DataSource, MadeNet
from angel.store import RunStore
from mammoth_core.data.dataset import Dataset
from mammoth_core.data.npz import load_npz, save_npz
from mammoth_core.mammoth import ActivationCache, FrozenNet, task_dataset
from mammoth_core.state import NetState

__all__ = ["VALIDATION_SEED", "DataService", "constant_sse", "reused_fenn"]

VALIDATION_SEED = 0  # a stage's `validation` carve: the same exemplars every run


def constant_sse(ds: Dataset) -> float:
    """The test SSE of the constant predictor: every output the mean of its training targets.
    The best a net that learned nothing can do, in the unit the Trainer reports test error in
    (summed squared error over the test set): the report's chance level."""
    mean = ds.train_targets.double().mean(0)
    return float(((ds.test_targets.double() - mean) ** 2).sum())


class DataService:
    """Data sets by content hash. Safe to call from several threads: data is materialised (files
    read, generated, harvested) on data threads and served from bus threads."""

    def __init__(self, root: Path, finals: Callable[[str, tuple[str, ...]], dict[str, NetState]]) -> None:
        self.root = root / "data"
        self.root.mkdir(parents=True, exist_ok=True)
        self.finals = finals  # final states of nets of a run (this run's FeNNs, or an earlier run's)
        self._raw: dict[str, Dataset] = {}  # generator/file key -> all modalities
        self._blobs: dict[str, bytes] = {}
        self.harvests = ActivationCache(root / "harvests")
        self._lock = threading.Lock()  # guards the dicts and the per-key locks
        self._making: dict[str, threading.Lock] = {}  # one materialisation of a key at a time
        self.harvesting = threading.Lock()  # the activation cache is not thread-safe

    def _key_lock(self, key: str) -> threading.Lock:
        with self._lock:
            return self._making.setdefault(key, threading.Lock())

    def raw(self, ref: DataSource) -> Dataset:
        base = ref.key.split("[")[0]
        with self._key_lock(base):
            with self._lock:
                found = self._raw.get(base)
            if found is not None:
                return found
            if ref.source == "npz":
                assert ref.path is not None
                ds = load_npz(ref.path)
            elif ref.scenario == "edges":
                from mammoth_core.data.edges import make_edges

                n = ref.exemplars or 900
                ds = make_edges(n, n, seed=ref.seed or 0)
            else:
                from mammoth_core.sim.data import make_dataset

                assert ref.scenario is not None
                ds = make_dataset(ref.scenario, exemplars=ref.exemplars or 1000, seed=ref.seed or 0)
            with self._lock:
                self._raw[base] = ds
            return ds

    def job_data(self, made: MadeNet, run_id: str) -> Dataset:
        """A net of run ``run_id``: its data set: its data's modalities, or (a Task Net) its
        FeNNs' hidden activations and additional inputs."""
        ds = self._job_data(made, run_id)
        # carved after the columns are chosen, from the targets alone: every net of the stage (and a
        # Task Net on the same data with the same fraction) validates on the same exemplars
        return ds if made.data.validation is None else ds.with_validation(made.data.validation, VALIDATION_SEED)

    def _job_data(self, made: MadeNet, run_id: str) -> Dataset:
        raw = self.raw(made.data)
        if not made.features:
            picked = raw.select(list(made.data.modalities)) if made.data.modalities else raw
            return picked.at_resolution(made.data.resolution)
        wanted: dict[str, list[str]] = {}  # run -> the FeNNs of it this net reads
        for f in made.features:
            wanted.setdefault(f.source[4:] if f.source.startswith("run:") else run_id, []).append(f.net_id)
        states = {run: self.finals(run, tuple(ids)) for run, ids in wanted.items()}
        frozen = []
        for f in made.features:
            state = states[f.source[4:] if f.source.startswith("run:") else run_id].get(f.net_id)
            if state is None:
                raise StoreError(f"FeNN {f.net_id} has no final state")
            frozen.append(FrozenNet.from_state(state, f.modalities, name=f.net_id.replace("/", ":"),
                                               resolution=f.resolution))
        with self.harvesting:
            return task_dataset(frozen, raw, additional=list(made.data.modalities), cache=self.harvests)

    def put(self, ds: Dataset) -> str:
        h = ds.content_hash()
        path = self.root / f"{h}.npz"
        with self._key_lock(h):
            if not path.exists():
                save_npz(ds, path)
        return h

    def blob(self, h: str) -> bytes:
        with self._lock:
            found = self._blobs.get(h)
        if found is not None:
            return found
        path = self.root / f"{h}.npz"
        try:
            blob = path.read_bytes()
        except OSError:
            raise StoreError(f"no data set {h[:12]}") from None
        with self._lock:
            self._blobs[h] = blob
            while len(self._blobs) > 32:  # keep a few recent ones in memory
                self._blobs.pop(next(iter(self._blobs)))
        return blob


def reused_fenn(store: RunStore, run_id: str, net_id: str) -> NetState:
    """The final state of net ``net_id`` of an earlier run (a reused FeNN)."""
    if run_id not in store.runs():
        raise StoreError(f"there is no run {run_id} in this coordinator's store")
    rec = store.state(run_id).nets.get(net_id)
    files = [c.file for c in (rec.checkpoints if rec else []) if c.purpose == "best"]
    if not files:
        raise StoreError(f"run {run_id} has no finished net {net_id} to reuse")
    states = {s.net_id: s for s in store.load_checkpoint(run_id, files[-1])}
    if net_id not in states:
        raise StoreError(f"the best checkpoint of run {run_id} does not hold net {net_id}")
    return states[net_id]
