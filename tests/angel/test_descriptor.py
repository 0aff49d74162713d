"""Descriptor validation: every malformed case gets a precise message, field path and line."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import pytest
from typer.testing import CliRunner

from angel.cli import app
from angel.descriptor import HiddenRange, LoadedDescriptor, ReuseEntry, TaskNetStage, load, loads
from angel.exceptions import DescriptorError, DescriptorProblem
from mammoth_core.data.dataset import Dataset, Modality
from mammoth_core.data.npz import save_npz

runner = CliRunner()

BASE = textwrap.dedent("""\
    name: t
    data:
      site2:
        generate: {scenario: conflicting_site2, exemplars: 100}
      dirt:
        generate: {scenario: fenn_dirt, exemplars: 100, seed: 3}
    stages:
      mono:
        kind: monolith
        data: site2
        hidden: [2, 4]
      rf:
        kind: fenn
        data: dirt
        inputs: [range]
        hidden: {from: 1, to: 4}
        repeats: 2
        train:
          max_epochs: 300
          learning_rate: 0.002
      task:
        kind: tasknet
        data: site2
        fenns: [rf]
        hidden: [3]
    """)


def line_of(text: str, needle: str, nth: int = 0) -> int:
    lines = [i + 1 for i, line in enumerate(text.splitlines()) if needle in line]
    assert lines, f"{needle!r} not in text"
    return lines[nth]


def problems(text: str, base_dir: Path | None = None) -> list[DescriptorProblem]:
    with pytest.raises(DescriptorError) as info:
        loads(text, file="d.yaml", base_dir=base_dir)
    assert all(p.file == "d.yaml" for p in info.value.problems)
    return list(info.value.problems)


def find(found: list[DescriptorProblem], path: str, line: int | None, *words: str) -> DescriptorProblem:
    for p in found:
        if p.path == path and p.line == line and all(w in p.message for w in words):
            return p
    raise AssertionError(f"no problem at {path}:{line} with {words}; got:\n" + "\n".join(map(str, found)))


def test_base_is_valid():
    loaded = loads(BASE, file="d.yaml")
    assert isinstance(loaded, LoadedDescriptor)
    assert loaded.order == ("mono", "rf", "task")
    assert loaded.name == "t"
    rf = loaded.stage("rf")
    assert isinstance(rf.hidden, HiddenRange) and rf.hidden_values() == (1, 2, 3, 4)
    assert rf.train.learning_rate == [0.002] and rf.train.momentum == [0.5]
    assert loaded.outputs("rf") == 11
    assert [m.name for m in loaded.raw_inputs("mono")] == ["range", "colour"]
    assert loaded.dependencies("task") == ("rf",)
    assert loaded.data["site2"].n_inputs == 1924


def test_defaults():
    loaded = loads("data: {e: {generate: {scenario: edges}}}\nstages: {s: {kind: plain, data: e, hidden: 3}}\n")
    d = loaded.descriptor
    s = loaded.stage("s")
    assert (d.seed, d.concurrency, d.budget, d.max_bundle, d.chooser.kind) == (0, 20, None, 64, "grid")
    assert (s.repeats, s.train.max_epochs, s.train.learning_rate, s.train.momentum) == (1, 1000, [0.002], [0.5])
    assert (s.train.eval_every, s.train.checkpoint_every, s.train.patience, s.train.lr_scale) == (1, 0, None, "sqrt_fan_in")
    assert (s.train.precision, s.train.engine) == ("fp32", "auto")
    assert (s.fitness, s.winners.by, s.winners.count, s.extra_layers) == (["sse"], "consistent", 1, [[]])
    assert (s.activations.hidden, s.activations.output, s.connectivity) == ("sigmoid", "sigmoid", ["full"])
    assert loaded.data["e"].generate is not None and loaded.data["e"].generate.exemplars == 1000
    assert loaded.data["e"].n_inputs == 49 and loaded.data["e"].n_outputs == 1


def test_yaml_1_2_numbers_and_shorthands():
    text = BASE.replace("learning_rate: 0.002", "learning_rate: [2e-3, 1e-2]").replace("name: t", "name: t\nbudget: 1e9\nchooser: random") \
        .replace("hidden: [3]", "hidden: 3\n    activations: tanh")
    with pytest.raises(DescriptorError) as info:  # random needs samples
        loads(text, file="d.yaml")
    find(list(info.value.problems), "chooser.samples", line_of(text, "chooser: random"), "missing")
    loaded = loads(text.replace("chooser: random", "chooser: {kind: random, samples: 3}"))
    assert loaded.descriptor.budget == 1_000_000_000
    assert loaded.stage("rf").train.learning_rate == [0.002, 0.01]
    assert loaded.stage("task").hidden_values() == (3,)
    assert loaded.stage("task").activations.hidden == "tanh" == loaded.stage("task").activations.output


# ------------------------------------------------------------------------------------------------
# One malformed case at a time: (what to replace, with what, expected path, line needle, words)
# ------------------------------------------------------------------------------------------------
CASES = [
    ("wrong type", "repeats: 2", "repeats: two", "stages.rf.repeats", "repeats: two", ["whole number", "'two'"]),
    ("bool is not a number", "repeats: 2", "repeats: true", "stages.rf.repeats", "repeats: true", ["whole number", "true"]),
    ("fractional count", "repeats: 2", "repeats: 2.5", "stages.rf.repeats", "repeats: 2.5", ["whole number", "2.5"]),
    ("unknown field", "repeats: 2", "repeats: 2\n    hiden: 3", "stages.rf.hiden", "hiden: 3", ["unknown field 'hiden'", "did you mean 'hidden'"]),
    ("unknown top-level field", "name: t", "name: t\nchooserr: grid", "chooserr", "chooserr", ["unknown field"]),
    ("empty hidden range", "hidden: {from: 1, to: 4}", "hidden: {from: 5, to: 3}", "stages.rf.hidden", "from: 5", ["empty range", "from 5 to 3"]),
    ("empty hidden list", "hidden: [2, 4]", "hidden: []", "stages.mono.hidden", "hidden: []", ["at least 1"]),
    ("duplicate hidden", "hidden: [2, 4]", "hidden: [2, 4, 2]", "stages.mono.hidden", "hidden: [2, 4, 2]", ["2 twice"]),
    ("zero hidden units", "hidden: [2, 4]", "hidden: [0, 4]", "stages.mono.hidden[0]", "hidden: [0, 4]", ["minimum"]),
    ("a billion hidden units", "hidden: [2, 4]", "hidden: [2, 1000000000]", "stages.mono.hidden[1]", "hidden: [2, 1000000000]", ["1000000000", "maximum, 4,096"]),
    ("a billion-wide range", "hidden: {from: 1, to: 4}", "hidden: {from: 1, to: 1000000000}", "stages.rf.hidden.to", "to: 1000000000", ["maximum"]),
    ("a trillion epochs", "max_epochs: 300", "max_epochs: 1e12", "stages.rf.train.max_epochs", "max_epochs: 1e12", ["1e+12", "maximum, 1,000,000"]),
    ("a million repeats", "repeats: 2", "repeats: 1000000", "stages.rf.repeats", "repeats: 1000000", ["maximum, 100"]),
    ("non-finite learning rate", "learning_rate: 0.002", "learning_rate: .nan", "stages.rf.train.learning_rate", "learning_rate", ["finite", "nan"]),
    ("infinite learning rate in a list", "learning_rate: 0.002", "learning_rate: [0.002, .inf]", "stages.rf.train.learning_rate[1]", "learning_rate", ["finite"]),
    ("negative learning rate", "learning_rate: 0.002", "learning_rate: -0.1", "stages.rf.train.learning_rate", "learning_rate", ["more than 0"]),
    ("momentum of one", "learning_rate: 0.002", "learning_rate: 0.002\n      momentum: 1", "stages.rf.train.momentum", "momentum: 1", ["less than 1"]),
    ("eval interval beyond max epochs", "max_epochs: 300", "max_epochs: 300\n      eval_every: 301", "stages.rf.train", "train:", ["eval_every 301", "max_epochs 300"]),
    ("tasknet with no FeNN", "fenns: [rf]", "fenns: []", "stages.task.fenns", "fenns: []", ["at least one FeNN", "reuse"]),
    ("tasknet without fenns", "    fenns: [rf]\n", "", "stages.task.fenns", "task:", ["missing required field 'fenns'"]),
    ("missing kind", "    kind: monolith\n", "", "stages.mono.kind", "mono:", ["missing field 'kind'", "fenn, tasknet"]),
    ("unknown kind", "kind: monolith", "kind: mono", "stages.mono.kind", "kind: mono", ["unknown kind 'mono'"]),
    ("missing data field", "    data: site2\n    hidden: [2, 4]", "    hidden: [2, 4]", "stages.mono.data", "mono:", ["missing required field 'data'"]),
    ("reference to a missing data set", "data: site2\n    hidden: [2, 4]", "data: site3\n    hidden: [2, 4]", "stages.mono.data", "data: site3", ["no data set 'site3'", "site2, dirt"]),
    ("reference to a missing stage", "fenns: [rf]", "fenns: [rf, cf]", "stages.task.fenns[1]", "fenns: [rf, cf]", ["no stage 'cf'"]),
    ("fenns naming a monolith", "fenns: [rf]", "fenns: [rf, mono]", "stages.task.fenns[1]", "fenns: [rf, mono]", ["'mono' is a monolith stage"]),
    ("after a missing stage", "hidden: [3]", "hidden: [3]\n    after: [nope]", "stages.task.after[0]", "after: [nope]", ["no stage 'nope'"]),
    ("a cycle between stages", "repeats: 2", "repeats: 2\n    after: [task]", "stages.rf", "  rf:", ["cycle", "rf -> task -> rf"]),
    ("a stage after itself", "hidden: [2, 4]", "hidden: [2, 4]\n    after: [mono]", "stages.mono", "  mono:", ["cycle", "mono -> mono"]),
    ("unknown modality", "inputs: [range]", "inputs: [rnage]", "stages.rf.inputs[0]", "inputs: [rnage]", ["no modality 'rnage'", "range, colour"]),
    ("outputs that do not fit", "hidden: [2, 4]", "hidden: [2, 4]\n    outputs: 3", "stages.mono.outputs", "outputs: 3", ["3 outputs", "11 target columns"]),
    ("unknown fitness routine", "hidden: [3]", "hidden: [3]\n    fitness: [sse, steer]", "stages.task.fitness[1]", "fitness: [sse, steer]", ["unknown fitness routine 'steer'", "steering_deviation"]),
    ("winners ranked on an unlisted routine", "repeats: 2", "repeats: 2\n    winners: {fitness: steering_deviation}", "stages.rf.winners.fitness", "winners:", ["not one of the stage's fitness"]),
    ("more winners than points", "repeats: 2", "repeats: 2\n    winners: {count: 5}", "stages.rf.winners.count", "winners:", ["5 winners", "only 4"]),
    ("bad winners rule", "repeats: 2", "repeats: 2\n    winners: {by: luck}", "stages.rf.winners.by", "winners:", ["'best' or 'consistent'", "'luck'"]),
    ("unknown scenario", "scenario: fenn_dirt", "scenario: fenn_durt", "data.dirt.generate.scenario", "fenn_durt", ["unknown scenario 'fenn_durt'", "fenn_dirt"]),
    ("zero exemplars", "exemplars: 100, seed: 3", "exemplars: 0, seed: 3", "data.dirt.generate.exemplars", "exemplars: 0", ["minimum"]),
    ("data with both sources", "generate: {scenario: fenn_dirt, exemplars: 100, seed: 3}", "generate: {scenario: fenn_dirt}\n    path: x.npz", "data.dirt", "  dirt:", ["exactly one of path"]),
    ("unusable stage name", "  rf:", "  r f:", "stages.r f", "  r f:", ["not a usable name"]),
    ("duplicate key", "    repeats: 2\n", "    repeats: 2\n    repeats: 3\n", "stages.rf.repeats", "repeats: 3", ["duplicate key 'repeats'", "first on line"]),
    ("bad chooser kind", "name: t", "name: t\nchooser: annealing", "chooser.kind", "chooser: annealing", ["unknown kind 'annealing'", "'grid'"]),
    ("absurd concurrency", "name: t", "name: t\nconcurrency: 0", "concurrency", "concurrency: 0", ["minimum"]),
    ("a YAML tag", "name: t", "name: !!python/object:os.system t", "name", "name:", ["unsupported YAML tag"]),
    ("a space too big to sample", "hidden: [2, 4]", "hidden: {from: 1, to: 1000}\n    extra_layers: [[], [1], [2], [3], [4], [5], [6], [7], [8], [9], [10]]\n    chooser: {kind: random, samples: 10}\n    train: {learning_rate: [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0], momentum: [0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]}", "stages.mono", "  mono:", ["1,100,000 points", "at most 1,000,000"]),
    ("too many nets", "hidden: [2, 4]", "hidden: {from: 1, to: 1000}\n    extra_layers: [[], [1], [2], [3], [4]]\n    repeats: 100\n    train: {learning_rate: [0.1, 0.2, 0.3]}", "stages.mono", "  mono:", ["1,500,000 nets", "100,000"]),
]


@pytest.mark.parametrize(("old", "new", "path", "needle", "words"),
                         [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_malformed(old: str, new: str, path: str, needle: str, words: list[str]):
    assert old in BASE
    text = BASE.replace(old, new, 1)
    line = line_of(text, needle)
    find(problems(text), path, line, *words)


def test_every_problem_at_once():
    text = (BASE.replace("hidden: {from: 1, to: 4}", "hidden: {from: 5, to: 3}")
            .replace("inputs: [range]", "inputs: [rnage]")          # still checked: rf salvaged without hidden
            .replace("fenns: [rf]", "fenns: [rf, mono, nope]")
            .replace("learning_rate: 0.002", "learning_rate: .nan")
            .replace("hidden: [2, 4]", "hidden: [2, 4]\n    fitness: [sse, steer]\n    repeats: 1000000"))
    found = problems(text)
    find(found, "stages.rf.hidden", line_of(text, "from: 5"), "empty range")
    find(found, "stages.rf.inputs[0]", line_of(text, "rnage"), "no modality")
    find(found, "stages.rf.train.learning_rate", line_of(text, ".nan"), "finite")
    find(found, "stages.task.fenns[1]", line_of(text, "fenns:"), "monolith stage")
    find(found, "stages.task.fenns[2]", line_of(text, "fenns:"), "no stage 'nope'")
    find(found, "stages.mono.fitness[1]", line_of(text, "steer]"), "unknown fitness")
    find(found, "stages.mono.repeats", line_of(text, "1000000"), "maximum")
    assert len(found) == 7
    assert [p.line for p in found] == sorted(p.line for p in found if p.line is not None)


def test_precision_and_engine_are_checked():
    text = "data: {e: {generate: {scenario: edges}}}\nstages: {s: {kind: plain, data: e, hidden: 3,\n" \
           "  train: {precision: fp16,\n    engine: fast}}}\n"
    found = problems(text)
    find(found, "stages.s.train.precision", line_of(text, "fp16"), "expected 'fp32' or 'bf16', got 'fp16'")
    find(found, "stages.s.train.engine", line_of(text, "fast"), "expected 'auto', 'primal' or 'dual', got 'fast'")
    ok = loads(text.replace("fp16", "bf16").replace("fast", "dual")).stage("s").train
    assert (ok.precision, ok.engine) == ("bf16", "dual")


def test_anchor_merge_problems_point_at_the_anchor():
    text = BASE.replace("    train:\n      max_epochs: 300\n      learning_rate: 0.002",
                        "    train: &t\n      max_epochs: 300\n      learning_rate: .inf") \
        .replace("    hidden: [3]", "    hidden: [3]\n    train: {<<: *t, max_epochs: 100}")
    found = problems(text)
    find(found, "stages.rf.train.learning_rate", line_of(text, ".inf"), "finite")
    find(found, "stages.task.train.learning_rate", line_of(text, ".inf"), "finite")


@pytest.mark.parametrize(("text", "line", "words"), [
    ("data: [1, 2\nstages: {}\n", 2, ["YAML syntax"]),
    ("data:\n  a: b\n c: d\n", 3, ["YAML syntax"]),
    ("key: 'unterminated\n", 2, ["YAML syntax"]),
    ("- just\n- a list\n", 1, ["a mapping of fields", "a list"]),
    ("", None, ["empty"]),
    ("# only a comment\n", None, ["empty"]),
    ("a: 1\n---\nb: 2\n", 2, ["YAML syntax", "single document"]),
    ("x: &a [*a]\ndata: {}\nstages: {}\n", 1, ["refers to a collection that contains it"]),
])
def test_unreadable_documents(text: str, line: int | None, words: list[str]):
    found = problems(text)
    assert any(p.line == line and all(w in p.message for w in words) for p in found), found


def test_empty_and_missing_sections():
    found = problems("name: x\n")
    find(found, "data", 1, "missing required field 'data'")
    find(found, "stages", 1, "missing required field 'stages'")
    found = problems("data: {}\nstages:\n")
    find(found, "data", 1, "empty")
    find(found, "stages", 2, "empty")
    found = problems("data: 3\nstages: [a]\n")
    find(found, "data", 1, "mapping of names", "3")
    find(found, "stages", 2, "mapping of names", "a list")


# ------------------------------------------------------------------------------------------------
# Data files
# ------------------------------------------------------------------------------------------------
def _npz(path: Path, mods: tuple[tuple[str, int], ...] = (("range", 1024),), outputs: int = 11, n: int = 6) -> Path:
    import torch

    width = sum(w for _, w in mods)
    g = torch.Generator().manual_seed(0)
    ds = Dataset(torch.rand(n, width, generator=g), torch.rand(n, outputs, generator=g),
                 torch.rand(n, width, generator=g), torch.rand(n, outputs, generator=g),
                 name=path.stem, modalities=tuple(Modality(a, b) for a, b in mods))
    return save_npz(ds, path)


FILE_BASE = BASE.replace("generate: {scenario: fenn_dirt, exemplars: 100, seed: 3}", "path: data/dirt.npz")


def test_npz_data_relative_to_descriptor(tmp_path: Path):
    (tmp_path / "data").mkdir()
    npz = _npz(tmp_path / "data" / "dirt.npz")
    desc = tmp_path / "d.yaml"
    desc.write_text(FILE_BASE)
    loaded = load(desc)
    info = loaded.data["dirt"]
    assert info.path == npz and info.n_train == 6 and info.modalities == (Modality("range", 1024),)
    assert loaded.raw_inputs("rf") == (Modality("range", 1024),)


def test_missing_data_file(tmp_path: Path):
    found = problems(FILE_BASE, tmp_path)
    p = find(found, "data.dirt.path", line_of(FILE_BASE, "path: data/dirt.npz"), "no such file")
    assert str(tmp_path / "data" / "dirt.npz") in p.message


def test_not_an_npz(tmp_path: Path):
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "dirt.npz").write_text("hello")
    find(problems(FILE_BASE, tmp_path), "data.dirt.path", line_of(FILE_BASE, "path:"), "not a readable .npz")


def test_npz_modalities_and_outputs_must_fit(tmp_path: Path):
    (tmp_path / "data").mkdir()
    _npz(tmp_path / "data" / "dirt.npz", mods=(("sonar", 16),), outputs=3)
    text = FILE_BASE.replace("repeats: 2", "repeats: 2\n    outputs: 11")
    found = problems(text, tmp_path)
    find(found, "stages.rf.inputs[0]", line_of(text, "inputs: [range]"), "no modality 'range'", "it has sonar")
    find(found, "stages.rf.outputs", line_of(text, "outputs: 11"), "11 outputs", "3 target columns")


def test_fenn_modality_must_exist_in_task_data(tmp_path: Path):
    (tmp_path / "data").mkdir()
    _npz(tmp_path / "data" / "dirt.npz", mods=(("range", 1000),))  # 1000 wide, the Task Net's is 1024
    found = problems(FILE_BASE, tmp_path)
    find(found, "stages.task.fenns[0]", line_of(FILE_BASE, "fenns: [rf]"), "'range' is 1000 wide", "1024")
    text = BASE.replace("inputs: [range]", "inputs: [range]\n    outputs: 11").replace(
        "generate: {scenario: conflicting_site2, exemplars: 100}", "generate: {scenario: edges}")
    found = problems(text)
    find(found, "stages.task.fenns[0]", line_of(text, "fenns: [rf]"), "reads modality 'range'", "lacks")


# ------------------------------------------------------------------------------------------------
# Reuse
# ------------------------------------------------------------------------------------------------
REUSE = BASE.replace("fenns: [rf]", "fenns:\n      - rf\n      - reuse: {run: run-1, net: old/900-5-11/lr0.002/r0, inputs: [colour]}")


def test_reuse_reads_layers_from_the_net_id():
    loaded = loads(REUSE)
    stage = loaded.stage("task")
    assert isinstance(stage, TaskNetStage)
    ref = stage.fenns[1]
    assert isinstance(ref, ReuseEntry) and ref.reuse.layers == (900, 5, 11)
    assert [s.label for s in loaded.fenn_sources("task")] == ["rf", "run-1:old/900-5-11/lr0.002/r0"]


@pytest.mark.parametrize(("old", "new", "path", "words"), [
    ("net: old/900-5-11/lr0.002/r0", "net: winner-3", "stages.task.fenns[1].reuse", ["does not name its layers", "spec"]),
    ("inputs: [colour]", "inputs: [range]", "stages.task.fenns[1].reuse.inputs", ["1024 wide", "takes 900"]),
    ("inputs: [colour]", "inputs: [colour], spec: 900-11", "stages.task.fenns[1].reuse", ["no hidden layer"]),
    ("run: run-1", "run: 'run 1'", "stages.task.fenns[1].reuse", ["not a run id"]),
    ("inputs: [colour]", "inputs: [colour], extra: 1", "stages.task.fenns[1].reuse.extra", ["unknown field"]),
])
def test_reuse_problems(old: str, new: str, path: str, words: list[str]):
    text = REUSE.replace(old, new)
    find(problems(text), path, line_of(text, "reuse:"), *words)


# ------------------------------------------------------------------------------------------------
# Files and the CLI
# ------------------------------------------------------------------------------------------------
def test_load_file_problems(tmp_path: Path):
    with pytest.raises(DescriptorError, match="no such file"):
        load(tmp_path / "nope.yaml")
    with pytest.raises(DescriptorError, match="directory"):
        load(tmp_path)
    (tmp_path / "bin.yaml").write_bytes(b"\xff\xfe\x00junk")
    with pytest.raises(DescriptorError, match="UTF-8"):
        load(tmp_path / "bin.yaml")
    (tmp_path / "big.yaml").write_text("#" * 1_000_001)
    with pytest.raises(DescriptorError, match="at most"):
        load(tmp_path / "big.yaml")


def test_alias_bomb_is_refused():
    text = "a: &a [x, x, x, x, x, x, x, x, x, x]\n"
    for i in range(1, 8):
        text += f"{'abcdefgh'[i]}: &{'abcdefgh'[i]} [" + ", ".join([f"*{'abcdefgh'[i - 1]}"] * 10) + "]\n"
    found = problems(text)
    assert any("YAML nodes" in p.message for p in found)


def test_cli_validate_ok(tmp_path: Path):
    f = tmp_path / "ok.yaml"
    f.write_text(BASE)
    result = runner.invoke(app, ["validate", str(f)])
    assert result.exit_code == 0, result.output
    assert result.stdout.startswith(f"ok: {f}: t, 3 stages, 11 nets")


def test_cli_validate_reports_every_problem(tmp_path: Path):
    f = tmp_path / "bad.yaml"
    text = BASE.replace("repeats: 2", "repeats: 2000000").replace("fenns: [rf]", "fenns: [nope]")
    f.write_text(text)
    result = runner.invoke(app, ["validate", str(f)])
    assert result.exit_code == 2
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert lines == [
        f"error: {f}:{line_of(text, 'repeats: 2000000')}: stages.rf.repeats: 2000000 is more than the maximum, 100",
        f"error: {f}:{line_of(text, 'fenns: [nope]')}: stages.task.fenns[0]: no stage 'nope'; the descriptor "
        "defines mono, rf, task",
        f"{f}: 2 problems",
    ]
    assert "Traceback" not in result.output


def test_cli_validate_json_and_several_files(tmp_path: Path):
    good, bad = tmp_path / "good.yaml", tmp_path / "bad.yaml"
    good.write_text(BASE)
    bad.write_text("data: [\n")
    result = runner.invoke(app, ["validate", str(good), str(bad), "--json"])
    assert result.exit_code == 2
    out = json.loads(result.stdout)
    assert [r["ok"] for r in out] == [True, False]
    assert out[0]["nets"] == 11
    assert out[1]["problems"][0]["line"] == 2 and "YAML syntax" in out[1]["problems"][0]["message"]


def test_cli_validate_missing_file():
    result = runner.invoke(app, ["validate", "/nonexistent/d.yaml"])
    assert result.exit_code == 2
    assert "error: /nonexistent/d.yaml: no such file" in result.stderr
    assert "Traceback" not in result.output


# ------------------------------------------------------------------------------------------------
# Validation
# ------------------------------------------------------------------------------------------------
def test_a_stage_may_carve_a_validation_set() -> None:
    text = BASE.replace("    repeats: 2\n", "    repeats: 2\n    validation: 0.2\n")
    loaded = loads(text, file="d.yaml")
    assert loaded.stage("rf").validation == 0.2 and loaded.stage("mono").validation is None


@pytest.mark.parametrize(("value", "words"), [("0", ["more than 0"]), ("1", ["less than 1"]),
                                              ("-0.5", ["more than 0"]), (".nan", ["finite"]),
                                              ("0.001", ["leaves 0 for validation", "both need some"]),
                                              ("0.999", ["leaves 100 for validation and 0 for training"])])
def test_a_validation_fraction_must_leave_both_sets_some(value: str, words: list[str]) -> None:
    text = BASE.replace("    repeats: 2\n", f"    repeats: 2\n    validation: {value}\n")
    find(problems(text), "stages.rf.validation", line_of(text, "validation:"), *words)


def test_a_data_file_with_its_own_validation_split_needs_no_carve(tmp_path: Path) -> None:
    import torch

    (tmp_path / "data").mkdir()
    g = torch.Generator().manual_seed(0)
    ds = Dataset(torch.rand(8, 1024, generator=g), torch.rand(8, 11, generator=g), torch.rand(6, 1024, generator=g),
                 torch.rand(6, 11, generator=g), name="dirt", modalities=(Modality("range", 1024),),
                 validation_inputs=torch.rand(3, 1024, generator=g), validation_targets=torch.rand(3, 11, generator=g))
    save_npz(ds, tmp_path / "data" / "dirt.npz")
    assert loads(FILE_BASE, file="d.yaml", base_dir=tmp_path).data["dirt"].n_validation == 3
    text = FILE_BASE.replace("    repeats: 2\n", "    repeats: 2\n    validation: 0.25\n")
    find(problems(text, tmp_path), "stages.rf.validation", line_of(text, "validation:"),
         "has a validation split of its own (3 exemplars)")


def test_a_task_net_selects_on_what_its_fenns_selected_on() -> None:
    same = BASE.replace("data: dirt", "data: site2").replace("generate: {scenario: conflicting_site2, exemplars: 100}",
                                                            "generate: {scenario: conflicting_site2, exemplars: 100}")
    text = same.replace("    repeats: 2\n", "    repeats: 2\n    validation: 0.2\n")
    find(problems(text), "stages.task.validation", line_of(text, "  task:"), "validation none",
         "FeNN stage 'rf' on the same data set carves 0.2")
    ok = text.replace("    fenns: [rf]\n", "    fenns: [rf]\n    validation: 0.2\n")
    assert loads(ok, file="d.yaml").stage("task").validation == 0.2
    # on other data than its FeNNs' (their exemplars are not its), the Task Net chooses its own
    assert loads(BASE.replace("    repeats: 2\n", "    repeats: 2\n    validation: 0.2\n"), file="d.yaml")


# ------------------------------------------------------------------------------------------------
# Optimizers
# ------------------------------------------------------------------------------------------------
def test_a_stage_may_train_with_adam() -> None:
    text = BASE.replace("learning_rate: 0.002", "learning_rate: 0.01\n      optimizer: adam\n      betas: [0.8, 0.99]")
    t = loads(text, file="d.yaml").stage("rf").train
    assert (t.optimizer, t.betas, t.eps) == ("adam", [0.8, 0.99], 1e-8)
    from angel.netmaker.maker import Maker
    from angel.netmaker import StagedChooser, History

    loaded = loads(text, file="d.yaml")
    made = Maker(loaded).make_all(StagedChooser(loaded).propose(History(), 100))
    cfg = next(m.job.config for m in made if m.stage == "rf")
    assert (cfg.optimizer, cfg.beta1, cfg.beta2, cfg.eps) == ("adam", 0.8, 0.99, 1e-8)


@pytest.mark.parametrize(("extra", "words"), [
    ("optimizer: adam\n      precision: bf16", ["fp32 only"]),
    ("optimizer: adam\n      engine: dual", ["dual engine cannot"]),
    ("optimizer: adam\n      momentum: 0.9", ["momentum does not apply to adam"]),
    ("optimizer: adam\n      lr_scale: none", ["lr_scale does not apply to adam"]),
    ("betas: [0.9, 0.99]", ["adam's", "trains with sgd"]),
    ("optimizer: adam\n      betas: [1.0, 0.99]", ["less than 1"]),
    ("optimizer: adam\n      eps: 0", ["more than 0"]),
    ("optimizer: rmsprop", ["'sgd' or 'adam'"]),
    ("schedule: step", ["needs step_every"]),
    ("step_every: 10", ["schedule step's"]),
    ("batch: 8\n      engine: dual", ["primal engine"]),
    ("weight_decay: 0.1\n      engine: dual", ["primal engine"]),
    ("batch: 8\n      precision: bf16", ["fp32"]),
    ("shuffle_seed: 3", ["orders mini-batches"]),
    ("batch: 0", ["less than the minimum, 1"]),
    ("weight_decay: -1", ["less than the minimum, 0"]),
    ("schedule: linear", ["'constant', 'cosine' or 'step'"]),
    ("loss: hinge", ["'sse' or 'cross_entropy'"]),
])
def test_what_adam_and_the_other_training_rules_cannot_do_is_said_before_a_run(extra: str, words: list[str]) -> None:
    text = BASE.replace("learning_rate: 0.002", f"learning_rate: 0.002\n      {extra}")
    found = problems(text)
    assert any(p.path.startswith("stages.rf.train") and all(w in p.message for w in words) for p in found), found


# ------------------------------------------------------------------------------------------------
# Loss, mini-batches, weight decay, schedules
# ------------------------------------------------------------------------------------------------
def _classes_npz(path: Path, one_hot: bool, n: int = 12) -> Path:
    import torch

    g = torch.Generator().manual_seed(0)
    t = (torch.nn.functional.one_hot(torch.arange(n) % 3, 3).float() if one_hot else torch.rand(n, 3, generator=g))
    ds = Dataset(torch.rand(n, 5, generator=g), t, torch.rand(n, 5, generator=g), t.clone(), name=path.stem)
    return save_npz(ds, path)


CE_STAGE = textwrap.dedent("""\
    name: c
    data:
      d: {path: d.npz}
    stages:
      s:
        kind: plain
        data: d
        hidden: [3]
        train: {loss: cross_entropy, batch: 4, weight_decay: 0.01, schedule: step, step_every: 10, step_gamma: 0.5,
                optimizer: adam, learning_rate: 0.01}
    """)


def test_a_stage_trains_cross_entropy_on_mini_batches_with_decay_and_a_schedule(tmp_path: Path) -> None:
    from angel.netmaker import History, StagedChooser
    from angel.netmaker.maker import Maker

    _classes_npz(tmp_path / "d.npz", one_hot=True)
    (tmp_path / "d.yaml").write_text(CE_STAGE)
    loaded = load(tmp_path / "d.yaml", verify_data=True)
    stage = loaded.stage("s")
    assert stage.activations.output == "softmax"  # cross_entropy's default output
    made = Maker(loaded).make_all(StagedChooser(loaded).propose(History(), 100))[0]
    c = made.job.config
    assert (c.loss, c.batch, c.weight_decay, c.schedule, c.step_every, c.step_gamma) == (
        "cross_entropy", 4, 0.01, "step", 10, 0.5)
    assert made.job.spec.activations == ("sigmoid", "softmax")
    full = loads(CE_STAGE.replace("batch: 4", "batch: full"), file="d.yaml", base_dir=tmp_path)
    assert full.stage("s").train.batch is None


def test_cross_entropy_on_targets_that_are_not_classes_is_refused_before_a_run(tmp_path: Path) -> None:
    _classes_npz(tmp_path / "d.npz", one_hot=False)
    (tmp_path / "d.yaml").write_text(CE_STAGE)
    with pytest.raises(DescriptorError) as info:
        load(tmp_path / "d.yaml", verify_data=True)
    assert any(p.path == "stages.s.train.loss" and "class probabilities" in p.message for p in info.value.problems)
    # the simulator's steering codes are not classes either
    text = BASE.replace("learning_rate: 0.002", "learning_rate: 0.002\n      loss: cross_entropy")
    find(problems(text), "stages.rf.train.loss", line_of(text, "loss: cross_entropy"), "class probabilities")


@pytest.mark.parametrize(("activations", "words"), [
    ("{output: sigmoid}", ["trains softmax outputs"]),
    ("softmax", ["not a hidden one"]),
])
def test_softmax_goes_with_cross_entropy(activations: str, words: list[str]) -> None:
    text = BASE.replace("    hidden: [2, 4]\n", f"    hidden: [2, 4]\n    activations: {activations}\n"
                        "    train: {loss: cross_entropy}\n")
    found = problems(text)
    assert any(p.path.startswith("stages.mono") and all(w in p.message for w in words) for p in found), found
    plain = BASE.replace("    hidden: [2, 4]\n", "    hidden: [2, 4]\n    activations: {output: softmax}\n")
    assert any("with loss cross_entropy" in p.message for p in problems(plain))
