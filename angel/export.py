"""Winners out: a trained net of a run as one model that runs from raw inputs.

:func:`load` takes a net out of a run store -- by id, or the best or consistently good net of a
stage, ranked as ``angel report`` ranks them -- at its best weights (the epoch its selection set
picked). The model it builds (:class:`LoadedNet`'s ``module``, a ``torch.nn.Module``) maps a
float32 batch of *raw* inputs, the data set's modalities concatenated in its ``meta`` order, to
the net's outputs:

* it picks the columns the net read (its modalities, in the order it read them) and reduces their
  images to the resolution it read them at, as the run did;
* the input centring the net trained with is folded into its first layer's biases
  (:meth:`mammoth_core.state.NetState.best_model`), so raw inputs go straight in;
* a MAMMOTH net is its FeNNs (frozen, each at its best weights, each reading its own columns),
  their last hidden layers and any additional raw modalities concatenated, then its Task Net.

:func:`export` writes it as ONNX (run by onnxruntime), TorchScript (``torch.jit.load``) or
safetensors (the weights, with the model's description in the file's metadata, rebuilt by
:func:`open_model`). :func:`open_model` runs any of the three; :func:`predict` writes a data
file's outputs.

Everything a model is, is :class:`ModelDesc` (pydantic: what it reads and how its parts connect)
plus its named tensors: :func:`compose` builds the module from them, the same for a model loaded
from a run and one read back from safetensors.
"""

from __future__ import annotations

import json
import logging
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn

import mammoth_core._numerics  # noqa: F401  (denormals flushed before torch starts its threads)
from angel.exceptions import AngelError, StoreError
from mammoth_core.data.modality import Modality, decimate
from mammoth_core.spec import MLPSpec
from mammoth_core.state import NetState
from angel._export_modules import Modular, Part, Single

__all__ = ["FORMATS", "MODEL_FORMAT", "ModelDesc", "PartDesc", "LoadedNet", "compose", "load", "export",
           "model_format", "open_model", "predict", "ExportError"]

log = logging.getLogger("angel.export")

Format = Literal["onnx", "torchscript", "safetensors"]
FORMATS: tuple[Format, ...] = ("onnx", "torchscript", "safetensors")
MODEL_FORMAT = "angel-model/1"
_SUFFIX = {"onnx": ".onnx", "torchscript": ".pt", "safetensors": ".safetensors"}


class ExportError(AngelError):
    """A net that cannot be taken out (no such net, no best weights, its data's layout unknown) or a
    model file that cannot be run."""


# -- what a model is --------------------------------------------------------------------------
class InputDesc(BaseModel):
    """One block of the raw inputs: a modality of the data set, in its ``meta`` order."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    width: int = Field(ge=1)
    shape: tuple[int, ...] = ()  # its image shape, where it has one


class PartDesc(BaseModel):
    """An MLP reading columns of its input row (the raw row; a Task Net: the concatenated features).

    ``columns``: indices into that row, in the order the net reads them (tensor ``<name>.index``);
    ``reduced``: they then pass through a fixed block-mean matrix (``<name>.reduce``: lower
    resolution); ``layers``/``activations``: the MLP (``<name>.w<l>``, ``<name>.b<l>``);
    ``hidden_only``: the part gives its last hidden layer (a FeNN feeding a Task Net). A part with
    no layers passes its columns on (a Task Net's additional raw modalities)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    columns: int = Field(ge=1)
    reduced: int | None = None  # the width after the block means, where the net read lower resolution
    layers: tuple[int, ...] = ()
    activations: tuple[str, ...] = ()
    hidden_only: bool = False

    @property
    def out_width(self) -> int:
        if not self.layers:
            return self.reduced or self.columns
        return self.layers[-2] if self.hidden_only else self.layers[-1]


class ModelDesc(BaseModel):
    """A model: the raw inputs it takes, its parts (concatenated), and the Task Net reading them."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    format: Literal["angel-model/1"] = "angel-model/1"
    inputs: tuple[InputDesc, ...]
    parts: tuple[PartDesc, ...] = Field(min_length=1)
    task: PartDesc | None = None  # reads the parts' outputs concatenated; None: a single part is the model
    outputs: int = Field(ge=1)
    # provenance: where it came from
    run_id: str = ""
    net_id: str = ""
    stage: str = ""
    kind: str = ""
    best_epoch: int | None = None
    best_test_error: float | None = None
    fenns: tuple[str, ...] = ()

    @property
    def n_inputs(self) -> int:
        return sum(i.width for i in self.inputs)


def compose(desc: ModelDesc, tensors: Mapping[str, torch.Tensor]) -> nn.Module:
    """The module a description and its tensors make (in eval mode, no gradients)."""
    try:
        parts = [Part(p.name, p.reduced is not None, p.layers, p.activations, p.hidden_only, tensors) for p in desc.parts]
        t = desc.task
        module: nn.Module = (Single(parts[0]) if t is None
                             else Modular(parts, Part(t.name, False, t.layers, t.activations, False, tensors)))
    except KeyError as e:
        raise ExportError(f"the model's tensors lack {e.args[0]}") from None
    module.eval()
    for p in module.parameters():
        p.requires_grad_(False)
    return module


# -- from a run ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class LoadedNet:
    """A net of a run, ready to use: ``module`` (raw inputs -> outputs, float32), what it is and
    where it came from. ``weight_adjustments``: what training it cost (its whole record; to its
    best epoch in ``weight_adjustments_to_peak``); ``curve``: its fitness curves as recorded."""

    desc: ModelDesc
    tensors: dict[str, torch.Tensor]
    module: nn.Module
    spec: MLPSpec  # the net's own (a Task Net's, for a MAMMOTH net)
    descriptor: str  # the run's descriptor, as submitted
    epochs: list[int]
    train_error: list[float]
    test_error: list[float]
    validation_error: list[float] | None
    weight_adjustments: int
    weight_adjustments_to_peak: int | None

    @property
    def net_id(self) -> str:
        return self.desc.net_id

    @property
    def layout(self) -> tuple[Modality, ...]:
        return tuple(Modality(i.name, i.width, i.shape) for i in self.desc.inputs)

    def __call__(self, x: torch.Tensor | np.ndarray) -> torch.Tensor:
        with torch.no_grad():
            y: torch.Tensor = self.module(torch.as_tensor(x, dtype=torch.float32))
            return y


def _net_id(run_dir_root: Path, run_id: str, net: str | None, best: str | None, consistent: str | None) -> str:
    from angel.report import describe_stages, net_views, read_run
    from angel.report.data import best_nets
    from angel.store import FileRunStore

    if sum(x is not None for x in (net, best, consistent)) != 1:
        raise ExportError("name one net: a net id, --best STAGE or --consistent STAGE")
    if net is not None:
        return net
    store = FileRunStore(run_dir_root)
    data = read_run(store, run_id)
    info = describe_stages(data.descriptor, data.base_dir)
    picks = {b.stage: b for b in best_nets(net_views(data.nets, data.fitness, data.state), info, info.name)}
    stage = best if best is not None else consistent
    assert stage is not None
    if stage not in picks:
        raise ExportError(f"run {run_id} has no stage {stage!r} with ranked nets (stages: {', '.join(picks) or 'none'})")
    pick = picks[stage].best if best is not None else picks[stage].consistent
    if pick is None:
        raise ExportError(f"stage {stage!r} of run {run_id} has no {'best' if best else 'consistent'} net yet")
    return pick.net_id


def _raw_layout(ref: object) -> tuple[InputDesc, ...]:
    """The raw inputs of a data source (its modalities in ``meta`` order), from headers alone."""
    from angel.netmaker.maker import DataSource

    assert isinstance(ref, DataSource)
    if ref.source == "npz":
        from mammoth_core.data.npz import inspect_npz

        assert ref.path is not None
        try:
            mods = inspect_npz(ref.path).modalities
        except (OSError, AngelError) as e:
            raise ExportError(f"cannot read the layout of data {ref.name!r} ({ref.path}): {e}") from None
    elif ref.scenario == "edges":
        from mammoth_core.data.edges import make_edges

        ds = make_edges(2, 2, seed=0)
        mods = ds.modalities or (Modality("inputs", ds.n_inputs),)
    else:
        from mammoth_core.sim.data import MODALITIES

        mods = MODALITIES
    return tuple(InputDesc(name=m.name, width=m.width, shape=m.shape) for m in mods)


def _columns(layout: Sequence[InputDesc], modalities: Sequence[str], resolution: int, name: str,
             tensors: dict[str, torch.Tensor]) -> tuple[int, int | None]:
    """Record a part's column index (and block-mean matrix) into ``tensors``; (columns, reduced)."""
    starts, start = {}, 0
    for m in layout:
        starts[m.name] = (start, m)
        start += m.width
    picked = list(modalities) or [m.name for m in layout]
    try:
        blocks = [starts[n] for n in picked]
    except KeyError as e:
        raise ExportError(f"{name} reads modality {e.args[0]!r}, which its data does not have") from None
    tensors[f"{name}.index"] = torch.cat([torch.arange(s, s + m.width) for s, m in blocks])
    width = sum(m.width for _, m in blocks)
    if resolution == 1:
        return width, None
    mats = [decimate(np.eye(m.width), Modality(m.name, m.width, m.shape), resolution) for _, m in blocks]
    reduce = np.zeros((width, sum(a.shape[1] for a in mats)), dtype=np.float32)  # block diagonal: each its own
    r = c = 0
    for a in mats:
        reduce[r : r + a.shape[0], c : c + a.shape[1]] = a
        r, c = r + a.shape[0], c + a.shape[1]
    tensors[f"{name}.reduce"] = torch.from_numpy(reduce)
    return width, reduce.shape[1]


def _mlp(state: NetState, name: str, tensors: dict[str, torch.Tensor]) -> None:
    w, b = state.best_model()
    for l, (wl, bl) in enumerate(zip(w, b)):
        tensors[f"{name}.w{l}"] = wl.detach().to(torch.float32).contiguous()
        tensors[f"{name}.b{l}"] = bl.detach().to(torch.float32).contiguous()


def load(run: str, net: str | None = None, *, runs: str | Path = "runs", best: str | None = None,
         consistent: str | None = None) -> LoadedNet:
    """A net of a run at its best weights, as a model that runs from raw inputs.

    ``run``: a run id (or a unique prefix) under ``runs``, or a run directory; name the net by its
    id, or ``best=STAGE`` / ``consistent=STAGE`` for the stage's best net or the best repeat of its
    consistently good architecture (``angel report``'s picks)."""
    from angel.monitor_store import recorded_run
    from angel.netmaker.data import reused_fenn
    from angel.netmaker.maker import Maker
    from angel.report import find_run
    from angel.store import FileRunStore

    root, run_id = find_run(runs, run)
    net_id = _net_id(root, run_id, net, best, consistent)
    store = FileRunStore(root)
    rec = recorded_run(store, run_id, None)  # any folder: the user reads their own run
    # the recorded choices are in the order the nets were chosen, as nets.jsonl lists them
    choice = next((c for c, n in zip(rec.choices, store.nets(run_id)) if n.net_id == net_id), None)
    if choice is None:
        raise ExportError(f"run {run_id} has no net {net_id!r}")
    made = Maker(rec.loaded).make(choice)
    if made.net_id != net_id:
        raise ExportError(f"run {run_id}: the record of net {net_id} re-makes {made.net_id} (a descriptor changed?)")
    try:
        state = reused_fenn(store, run_id, net_id)
    except StoreError as e:
        raise ExportError(f"net {net_id} of run {run_id} has no best weights yet: {e.reason}") from None
    layout = _raw_layout(made.data)
    tensors: dict[str, torch.Tensor] = {}
    parts: list[PartDesc] = []
    task: PartDesc | None = None
    fenns: list[str] = []
    if not made.features:  # one MLP on raw columns
        cols, reduced = _columns(layout, made.data.modalities, made.data.resolution, "net", tensors)
        _mlp(state, "net", tensors)
        parts.append(PartDesc(name="net", columns=cols, reduced=reduced, layers=state.spec.layers,
                              activations=state.spec.activations))
    else:
        for i, f in enumerate(made.features):
            src = f.source[4:] if f.source.startswith("run:") else run_id
            try:
                fs = reused_fenn(store, src, f.net_id)
            except StoreError as e:
                raise ExportError(f"FeNN {f.net_id} of run {src}: {e.reason}") from None
            name = f"fenn{i}"
            cols, reduced = _columns(layout, f.modalities, f.resolution, name, tensors)
            _mlp(fs, name, tensors)
            parts.append(PartDesc(name=name, columns=cols, reduced=reduced, layers=fs.spec.layers,
                                  activations=fs.spec.activations, hidden_only=True))
            fenns.append(f.net_id if src == run_id else f"{src}:{f.net_id}")
        if made.data.modalities:  # additional raw modalities, after the FeNNs' features
            cols, _ = _columns(layout, made.data.modalities, 1, "raw", tensors)
            parts.append(PartDesc(name="raw", columns=cols))
        width = sum(p.out_width for p in parts)
        if width != state.spec.inputs:
            raise ExportError(f"Task Net {net_id} takes {state.spec.inputs} inputs, its FeNNs and raw inputs give {width}")
        tensors["task.index"] = torch.arange(width)
        _mlp(state, "task", tensors)
        task = PartDesc(name="task", columns=width, layers=state.spec.layers, activations=state.spec.activations)
    curve = store.fitness(run_id).curve(net_id)
    best_err = state.best_test_error if math.isfinite(state.best_test_error) else None
    desc = ModelDesc(inputs=layout, parts=tuple(parts), task=task, outputs=state.spec.outputs, run_id=run_id,
                     net_id=net_id, stage=made.stage, kind=str(made.kind), best_epoch=state.best_epoch,
                     best_test_error=best_err, fenns=tuple(fenns))
    from mammoth_core.accounting import weight_adjustments

    wa = [int(x) for x in curve.weight_adjustments] if curve is not None else []
    peak = None
    if state.best_epoch is not None:
        epochs = [int(e) for e in curve.epochs] if curve is not None else []
        peak = wa[epochs.index(state.best_epoch)] if state.best_epoch in epochs else weight_adjustments(
            state.spec, state.best_epoch)
    return LoadedNet(
        desc=desc, tensors=tensors, module=compose(desc, tensors), spec=state.spec, descriptor=rec.text.descriptor,
        epochs=[int(e) for e in curve.epochs] if curve is not None else [],
        train_error=[float(x) for x in curve.train_error] if curve is not None else [],
        test_error=[float(x) for x in curve.test_error] if curve is not None else [],
        validation_error=([float(x) for x in curve.validation_error]
                          if curve is not None and curve.validation_error is not None else None),
        weight_adjustments=max(wa) if wa else weight_adjustments(state.spec, state.epoch),
        weight_adjustments_to_peak=peak)


# -- out to a file, and back --------------------------------------------------------------------
def export(net: LoadedNet, fmt: Format, out: str | Path) -> Path:
    """Write ``net`` as ``fmt`` to ``out`` (a folder: ``<net>.<suffix>`` inside it). Each format
    holds the model's description (ONNX and TorchScript in their metadata, as ``angel.model``)."""
    from mammoth_core.atomic import atomic_write

    path = Path(out)
    if path.is_dir():
        path = path / (net.net_id.replace("/", "_").replace(":", "_") + _SUFFIX[fmt])
    meta = net.desc.model_dump_json()
    example = torch.zeros(2, net.desc.n_inputs)
    if fmt == "safetensors":
        from safetensors.torch import save

        blob = save({k: v.contiguous() for k, v in net.tensors.items()}, metadata={"angel.model": meta})
        atomic_write(path, blob)
    elif fmt == "torchscript":
        with warnings.catch_warnings():  # torch 2.13 calls TorchScript deprecated; it still writes and loads it
            warnings.simplefilter("ignore", DeprecationWarning)
            scripted = torch.jit.script(net.module)
            atomic_write(path, lambda f: torch.jit.save(scripted, f, _extra_files={"angel.model": meta}))
    elif fmt == "onnx":
        with warnings.catch_warnings():  # the exporter's own deprecation notices are not the user's
            warnings.simplefilter("ignore")
            quiet = [logging.getLogger(n) for n in ("torch.onnx", "torch.export", "torch._dynamo", "onnxscript")]
            levels = [q.level for q in quiet]
            for q in quiet:
                q.setLevel(logging.ERROR)
            try:
                program = torch.onnx.export(net.module, (example,), dynamo=True, input_names=["inputs"],
                                            output_names=["outputs"], verbose=False,
                                            dynamic_shapes=({0: torch.export.Dim("batch")},))
            finally:
                for q, lv in zip(quiet, levels):
                    q.setLevel(lv)
        assert program is not None
        model = program.model_proto
        entry = model.metadata_props.add()
        entry.key, entry.value = "angel.model", meta
        atomic_write(path, model.SerializeToString())
    else:
        raise ExportError(f"unknown format {fmt!r}: one of {', '.join(FORMATS)}")
    return path


@dataclass(frozen=True)
class OpenModel:
    """A model file, ready to run: ``run(x)`` maps raw input rows (float32, ``desc.n_inputs``
    columns) to outputs, by the file's own runtime (onnxruntime, TorchScript, or the module
    rebuilt from safetensors)."""

    path: Path
    fmt: Format
    desc: ModelDesc | None  # None: a TorchScript or ONNX model made elsewhere (no description)
    _run: object

    def run(self, x: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=np.float32)
        if self.fmt == "onnx":
            sess = self._run
            name = sess.get_inputs()[0].name  # type: ignore[attr-defined]
            return np.asarray(sess.run(None, {name: x})[0])  # type: ignore[attr-defined]
        module = self._run
        with torch.no_grad():
            return module(torch.from_numpy(x)).numpy()  # type: ignore[operator,no-any-return]

    @property
    def n_inputs(self) -> int | None:
        if self.desc is not None:
            return self.desc.n_inputs
        if self.fmt == "onnx":
            shape = self._run.get_inputs()[0].shape  # type: ignore[attr-defined]
            return shape[1] if len(shape) == 2 and isinstance(shape[1], int) else None
        return None


def model_format(path: str | Path) -> Format | None:
    """What kind of model file ``path`` is, from its name and first bytes: ``onnx``/``torchscript``
    by suffix or a zip archive, ``safetensors`` only where it holds an ``angel.model`` description
    (a checkpoint is a safetensors file too, and no model); None for anything else."""
    p = Path(path)
    if p.suffix == ".onnx":
        return "onnx"
    if p.suffix == ".pt":
        return "torchscript"
    try:
        with p.open("rb") as f:
            head = f.read(8)
            if head[:2] == b"PK":  # a TorchScript archive is a zip
                return "torchscript"
            n = int.from_bytes(head, "little")  # safetensors: an 8-byte header length, then its JSON
            if len(head) < 8 or n > min(100_000_000, p.stat().st_size):
                return None
            header = json.loads(f.read(n))
    except (OSError, ValueError):
        return None
    meta = header.get("__metadata__") if isinstance(header, dict) else None
    return "safetensors" if isinstance(meta, dict) and "angel.model" in meta else None


def open_model(path: str | Path) -> OpenModel:
    """A model file written by :func:`export` (or any ONNX/TorchScript model of one float input
    ``(batch, inputs)``), ready to run."""
    p = Path(path)
    if not p.is_file():
        raise ExportError(f"no model file {p}")
    fmt = model_format(p)
    try:
        if fmt == "safetensors" or (fmt is None and p.suffix == ".safetensors"):
            from safetensors import safe_open

            with safe_open(str(p), framework="pt") as f:
                meta = (f.metadata() or {}).get("angel.model")
                tensors = {k: f.get_tensor(k) for k in f.keys()}
            if meta is None:
                raise ExportError(f"{p}: a safetensors file without an angel.model description")
            desc = ModelDesc.model_validate_json(meta)
            return OpenModel(p, "safetensors", desc, compose(desc, tensors))
        if fmt == "torchscript":
            extra = {"angel.model": ""}
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                module = torch.jit.load(str(p), map_location="cpu", _extra_files=extra)  # type: ignore[no-untyped-call]
            module.eval()
            found = ModelDesc.model_validate_json(extra["angel.model"]) if extra["angel.model"] else None
            return OpenModel(p, "torchscript", found, module)
        import onnxruntime as ort

        from mammoth_core._numerics import flush_denormals

        opts = ort.SessionOptions()
        # onnxruntime otherwise turns flush-to-zero off on the thread that makes the session, which
        # torch's own GEMMs then share: saturated sigmoid nets would train many times slower here
        # (and denormals are zeros in our nets' arithmetic anyway: mammoth_core._numerics)
        opts.add_session_config_entry("session.set_denormal_as_zero", "1")
        sess = ort.InferenceSession(str(p), opts, providers=["CPUExecutionProvider"])
        flush_denormals()
        meta = sess.get_modelmeta().custom_metadata_map.get("angel.model")
        return OpenModel(p, "onnx", ModelDesc.model_validate_json(meta) if meta else None, sess)
    except ExportError:
        raise
    except Exception as e:  # a damaged or foreign file: one line saying so
        raise ExportError(f"{p}: not a model this can run ({type(e).__name__}: {str(e)[:300]})") from None


def predict(model: str | Path | OpenModel, data: str | Path, out: str | Path | None = None
            ) -> dict[str, np.ndarray]:
    """The model's outputs for every split of a data file (ANGEL's NPZ format: its modalities in
    ``meta`` order are the raw inputs), as ``<split>/outputs``; written to ``out`` when given."""
    from mammoth_core.data.npz import load_npz

    m = model if isinstance(model, OpenModel) else open_model(model)
    ds = load_npz(data)
    want = m.n_inputs
    if want is not None and ds.n_inputs != want:
        raise ExportError(f"{data}: {ds.n_inputs} input columns, the model takes {want}")
    if m.desc is not None and ds.modalities:
        have = [(x.name, x.width) for x in ds.modalities]
        expect = [(i.name, i.width) for i in m.desc.inputs]
        if have != expect:
            raise ExportError(f"{data}: modalities {have}, the model reads {expect} (in that order)")
    got = {f"{split}/outputs": m.run(x.numpy()) for split, x, _ in ds.splits()}
    if out is not None:
        from mammoth_core.atomic import atomic_write

        atomic_write(Path(out), lambda f: np.savez(f, **got))  # type: ignore[arg-type]
    return got
