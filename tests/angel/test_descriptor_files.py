"""Every file in descriptors/ loads and plans; the thesis files say what the thesis did; docs cover every field."""

from __future__ import annotations

from pathlib import Path

import pytest

from angel.demo import DEMO_HIDDEN, demo_config, demo_data
from angel.descriptor import LIMITS, GeneratedData, load
from angel.descriptor._models import FIELD_NAMES
from angel.planning import make_plan
from mammoth_core.data.npz import inspect_npz

ROOT = Path(__file__).resolve().parents[2]
FILES = sorted((ROOT / "descriptors").rglob("*.yaml"))


@pytest.mark.parametrize("path", FILES, ids=[str(p.relative_to(ROOT)) for p in FILES])
def test_every_descriptor_loads_and_plans(path: Path):
    loaded = load(path)
    plan = make_plan(loaded)
    assert plan.nets > 0 and plan.total.hi > 0
    assert path.read_text().lstrip().startswith("#"), "each descriptor opens with a comment saying what it is"


def test_the_thesis_experiments_are_all_there():
    names = {p.stem for p in (ROOT / "descriptors" / "thesis").glob("*.yaml")}
    assert names == {"figure4_range_fenn", "road_obstacles", "road_coloured", "additive", "conflicting_site2",
                     "conflicting_random", "edge_fenn"}
    scenarios = {}
    for p in (ROOT / "descriptors" / "thesis").glob("*.yaml"):
        d = load(p).descriptor
        scenarios[p.stem] = {s.generate.scenario for s in d.data.values() if isinstance(s, GeneratedData)}
    assert "conflicting_site2" in scenarios["conflicting_site2"]
    assert "conflicting_random" in scenarios["conflicting_random"]
    assert "road_obstacles" in scenarios["road_obstacles"] and "road_coloured" in scenarios["road_coloured"]
    assert "additive" in scenarios["additive"] and scenarios["edge_fenn"] == {"edges"}


def test_figure_4_descriptor():
    loaded = load(ROOT / "descriptors" / "thesis" / "figure4_range_fenn.yaml")
    (stage,) = loaded.descriptor.stages.values()
    assert stage.hidden_values() == tuple(range(1, 13))
    assert stage.train.max_epochs == 800 and stage.train.eval_every == 1
    info = next(iter(loaded.data.values()))
    assert info.n_train == info.n_test == 1000 and loaded.raw_inputs("range_fenn")[0].width == 1024


def test_default_descriptor_is_the_demo():
    loaded = load(ROOT / "descriptors" / "default.yaml")
    (name,) = loaded.order
    stage = loaded.stage(name)
    config = demo_config()
    data = demo_data()
    assert stage.hidden_values() == DEMO_HIDDEN and stage.repeats == 3
    assert stage.train.max_epochs == config.max_epochs and stage.train.patience == config.patience
    assert stage.train.learning_rate == [config.learning_rate] and stage.train.momentum == [config.momentum]
    info = loaded.stage_data(name)
    assert (info.n_inputs, info.n_outputs, info.n_train, info.n_test) == (data.n_inputs, data.n_outputs,
                                                                          data.n_train, data.n_test)
    assert info.generate is not None and info.generate.seed == 0


def test_example_npz_is_tiny_and_valid():
    npz = ROOT / "descriptors" / "examples" / "tiny_sensors.npz"
    assert npz.stat().st_size < 100_000
    info = inspect_npz(npz)
    assert [m.name for m in info.modalities] == ["sonar", "camera"] and info.n_outputs == 3


def test_docs_describe_every_field_and_limit():
    doc = (ROOT / "docs" / "descriptors.md").read_text()
    missing = sorted(f for f in FIELD_NAMES if f"`{f}`" not in doc)
    assert not missing, f"docs/descriptors.md does not mention {missing}"
    for what, value in LIMITS.items():
        assert f"{value:,g}" in doc or f"{value:,}" in doc or str(value) in doc, what


@pytest.mark.parametrize("module", ["angel.descriptor", "angel.netmaker", "angel.netmaker.maker", "angel.fitness",
                                    "angel.planning", "angel.exceptions"])
def test_exported_members(module: str):
    import importlib

    mod = importlib.import_module(module)
    assert len(set(mod.__all__)) == len(mod.__all__)
    for name in mod.__all__:
        assert hasattr(mod, name), f"{module}.__all__ names {name}, which it lacks"
