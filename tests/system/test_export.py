"""Winners out: a farmed run's nets exported as ONNX, TorchScript and safetensors, run by their own
runtimes (onnxruntime, ``torch.jit.load``, the safetensors rebuild), give ANGEL's own forward pass
on the test set (to 1e-6 in float32) and the test error the run recorded at the net's best epoch.
A monolith, a FeNN read at half resolution, and a MAMMOTH net (two frozen FeNNs, one of them at
half resolution, plus an additional raw modality, and its Task Net) from raw inputs."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

from angel.export import ExportError, LoadedNet, export, load, open_model, predict
from angel.local import run_file
from angel.store import FileRunStore
from mammoth_core.data.npz import load_npz, save_npz
from mammoth_core.mammoth import FrozenNet, MammothNet
from mammoth_core.mlp import forward
from mammoth_core.sim.data import make_dataset
from tests.system.conftest import REPO

pytestmark = [pytest.mark.system, pytest.mark.timeout(300)]

DESCRIPTOR = """\
    name: export_me
    seed: 5
    data:
      world: {generate: {scenario: fenn_dirt, exemplars: 120, seed: 4}}
    stages:
      range_fenn:
        kind: fenn
        data: world
        inputs: [range]
        resolution: [2]
        hidden: [2, 3]
        train: {max_epochs: 60, learning_rate: 0.1}
      colour_fenn:
        kind: fenn
        data: world
        inputs: [colour]
        hidden: [2]
        train: {max_epochs: 60, learning_rate: 0.1}
      task:
        kind: tasknet
        data: world
        fenns: [range_fenn, colour_fenn]
        additional_inputs: [colour]
        hidden: [3]
        train: {max_epochs: 60, learning_rate: 0.05}
      monolith:
        kind: monolith
        data: world
        hidden: [3]
        train: {max_epochs: 60, learning_rate: 0.05}
    """


class Ran:
    def __init__(self, runs: Path, run_id: str, data: Path) -> None:
        self.runs, self.run_id, self.data = runs, run_id, data
        self.store = FileRunStore(runs / "runs")
        self.loaded: dict[str, LoadedNet] = {}
        self.files: dict[tuple[str, str], Path] = {}

    def net(self, stage: str) -> LoadedNet:
        if stage not in self.loaded:
            self.loaded[stage] = load(self.run_id, runs=self.runs, best=stage)
        return self.loaded[stage]

    def file(self, stage: str, fmt: str) -> Path:
        if (stage, fmt) not in self.files:
            self.files[stage, fmt] = export(self.net(stage), fmt, self.runs / f"{stage}.{fmt}")  # type: ignore[arg-type]
        return self.files[stage, fmt]


@pytest.fixture(scope="module")
def ran(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Ran]:
    root = tmp_path_factory.mktemp("export")
    desc = root / "export_me.yaml"
    desc.write_text(textwrap.dedent(DESCRIPTOR))
    run_id, final = run_file(desc, 2, root / "runs", timeout=240)
    assert [r.state for r in final.runs if r.run_id == run_id] == ["finished"], final.runs
    data = root / "world.npz"
    save_npz(make_dataset("fenn_dirt", exemplars=120, seed=4), data)  # the run's own data, for predict
    yield Ran(root / "runs", run_id, data)


def _state(ran: Ran, net_id: str):  # type: ignore[no-untyped-def]
    from angel.netmaker.data import reused_fenn

    return reused_fenn(ran.store, ran.run_id, net_id)


def _angel_forward(ran: Ran, net: LoadedNet) -> np.ndarray:
    """The library's own forward pass on the test set (not the exported module's code)."""
    ds = load_npz(ran.data)
    state = _state(ran, net.net_id)
    if net.desc.task is None:
        (part,) = net.desc.parts
        inputs = {"range_fenn": ["range"], "colour_fenn": ["colour"]}.get(net.desc.stage)
        picked = ds.select(inputs) if inputs else ds
        picked = picked.at_resolution(2 if net.desc.stage == "range_fenn" else 1)
        w, b = state.best_model()
        return forward(w, b, state.spec.activations, picked.test_inputs).numpy()
    fenns = []
    for fid in net.desc.fenns:
        fs = _state(ran, fid)
        stage = fid.split("/")[0]
        fenns.append(FrozenNet.from_state(fs, ["range"] if stage == "range_fenn" else ["colour"], name=fid,
                                          resolution=2 if stage == "range_fenn" else 1))
    task = FrozenNet.from_state(state, [f.name for f in fenns] + ["colour"], name=net.net_id)
    return MammothNet(tuple(fenns), task, ("colour",)).forward(ds.test_inputs, ds.modalities).numpy()


@pytest.mark.parametrize("stage", ["monolith", "range_fenn", "task"])
@pytest.mark.parametrize("fmt", ["onnx", "torchscript", "safetensors"])
def test_each_format_gives_angel_s_forward_pass_and_the_recorded_error(ran: Ran, stage: str, fmt: str) -> None:
    net = ran.net(stage)
    model = open_model(ran.file(stage, fmt))
    assert model.fmt == fmt and model.desc == net.desc
    got = predict(model, ran.data)["test/outputs"]
    want = _angel_forward(ran, net)
    assert got.dtype == np.float32 and got.shape == want.shape
    assert np.abs(got - want).max() <= 1e-6, np.abs(got - want).max()
    targets = load_npz(ran.data).test_targets.numpy()
    sse = float(((got.astype(np.float64) - targets) ** 2).sum())
    assert net.desc.best_test_error is not None
    assert sse == pytest.approx(net.desc.best_test_error, rel=1e-5)  # what the run measured at its best epoch


def test_a_mammoth_net_composes_its_frozen_fenns_at_their_resolutions(ran: Ran) -> None:
    d = ran.net("task").desc
    assert d.kind == "tasknet" and len(d.fenns) == 2 and d.task is not None
    by_name = {p.name: p for p in d.parts}
    assert [p.hidden_only for p in d.parts] == [True, True, False]  # two FeNNs' hidden layers, then raw colour
    reduced = [p for p in d.parts if p.reduced is not None]
    assert len(reduced) == 1 and reduced[0].columns == 1024 and reduced[0].reduced == 256  # range at 1/2
    assert by_name["raw"].columns == 900 and d.task.layers[0] == sum(p.out_width for p in d.parts)
    assert [i.name for i in d.inputs] == ["range", "colour"] and d.n_inputs == 1924


def test_angel_load_gives_the_module_its_curve_costs_and_descriptor(ran: Ran) -> None:
    import angel

    net = angel.load(ran.run_id, runs=ran.runs, consistent="monolith")
    assert isinstance(net.module, torch.nn.Module)
    x = load_npz(ran.data).test_inputs
    assert torch.allclose(net(x), torch.from_numpy(_angel_forward(ran, net)), atol=1e-6)
    table = ran.store.fitness(ran.run_id).curve(net.net_id)
    assert table is not None and net.epochs == [int(e) for e in table.epochs]
    assert net.weight_adjustments == int(table.weight_adjustments.max()) > 0
    assert net.desc.best_epoch is not None and net.weight_adjustments_to_peak == net.spec.connections * net.desc.best_epoch
    assert net.descriptor == ran.store.descriptor(ran.run_id)
    assert angel.load(ran.run_id, net.net_id, runs=ran.runs).desc == net.desc  # by id, the same net


def test_the_cli_exports_and_predicts(ran: Ran, tmp_path: Path) -> None:
    model = tmp_path / "winner.pt"
    cmd = [sys.executable, "-m", "angel.cli"]
    out = subprocess.run([*cmd, "export", ran.run_id, "--runs", str(ran.runs), "--best", "task", "--format",
                          "torchscript", "--out", str(model)], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    assert f"wrote {model}" in out.stdout and "FeNNs" in out.stdout
    with warnings.catch_warnings():  # torch 2.13 calls TorchScript deprecated; it still loads it
        warnings.simplefilter("ignore", DeprecationWarning)
        assert isinstance(torch.jit.load(str(model)), torch.jit.ScriptModule)  # plain TorchScript, no ANGEL needed
    y = tmp_path / "y.npz"
    out = subprocess.run([*cmd, "predict", str(model), "--in", str(ran.data), "--out", str(y)],
                         capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    with np.load(y) as got:
        assert set(got.files) == {"train/outputs", "test/outputs"}
        assert np.abs(got["test/outputs"] - _angel_forward(ran, ran.net("task"))).max() <= 1e-6


def test_angel_drive_drives_an_exported_mammoth_net(ran: Ran) -> None:
    """A farmed MAMMOTH winner drives in closed loop straight from its exported file."""
    model = ran.file("task", "onnx")
    out = subprocess.run([sys.executable, "-m", "angel.cli", "drive", str(model), "--scenario", "conflicting_site2",
                          "--cycles", "32", "--json"], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    assert got["net"]["kind"] == "mammoth" and "onnx" in got["net"]["label"]
    assert got["results"][0]["cycles"] >= 32
    monolith = ran.file("monolith", "torchscript")
    from angel.experiment import load_driver

    driver = load_driver(monolith)
    assert driver.kind == "monolith" and driver.connections == 1924 * 3 + 3 * 11


def test_bad_requests_say_what_is_wrong(ran: Ran, tmp_path: Path) -> None:
    with pytest.raises(ExportError, match="no net 'nope'"):
        load(ran.run_id, "nope", runs=ran.runs)
    with pytest.raises(ExportError, match="no stage 'nowhere'"):
        load(ran.run_id, runs=ran.runs, best="nowhere")
    with pytest.raises(ExportError, match="name one net"):
        load(ran.run_id, runs=ran.runs)
    small = tmp_path / "small.npz"
    ds = make_dataset("fenn_dirt", exemplars=10, seed=1).select(["range"])
    save_npz(ds, small)
    with pytest.raises(ExportError, match="1024 input columns, the model takes 1924"):
        predict(ran.file("monolith", "safetensors"), small)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"\x08\x07 not a model")
    with pytest.raises(ExportError, match="not a model this can run"):
        open_model(junk)
    out = subprocess.run([sys.executable, "-m", "angel.cli", "export", ran.run_id, "--runs", str(ran.runs), "--best",
                          "monolith", "--format", "pickle", "--out", str(tmp_path / "x")],
                         capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 2 and out.stderr.startswith("error: --format 'pickle'"), out.stderr
