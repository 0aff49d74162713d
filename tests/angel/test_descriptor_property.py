"""Random malformed documents never give a traceback: only a loaded descriptor or a DescriptorError."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from angel.cli import app
from angel.descriptor import loads
from angel.descriptor._models import FIELD_NAMES as MODEL_FIELDS
from angel.exceptions import DescriptorError
from angel.planning import make_plan

from .test_descriptor import BASE

KEYS = sorted(MODEL_FIELDS | {"mono", "rf", "task", "site2", "dirt", "kind", "from", "to", "reuse", "<<"})
VALID = yaml.safe_load(BASE)

scalars = (st.none() | st.booleans() | st.integers(-(10**15), 10**15)
           | st.floats(allow_subnormal=False) | st.text(max_size=12)
           | st.sampled_from(["fenn", "tasknet", "monolith", "plain", "grid", "random", "genetic", "sse", "rf",
                              "mono", "site2", "dirt", "range", "colour", "edges", "best", "consistent"]))
structures = st.recursive(
    scalars,
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.sampled_from(KEYS) | st.text(max_size=6),
                                                                        children, max_size=4),
    max_leaves=20,
)

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def check(text: str, base_dir: Path) -> None:
    try:
        loaded = loads(text, file="fuzz.yaml", base_dir=base_dir)
    except DescriptorError as e:
        assert e.problems
        for p in e.problems:
            assert p.file == "fuzz.yaml" and isinstance(p.message, str) and p.message
            assert p.line is None or p.line >= 1
        return
    plan = make_plan(loaded) if sum(1 for _ in loaded.order) < 10 else None
    assert plan is None or plan.nets >= 0


@SETTINGS
@given(doc=st.dictionaries(st.sampled_from(KEYS) | st.text(max_size=6), structures, max_size=6))
def test_random_documents(doc: dict[str, Any], tmp_path_factory: Any) -> None:
    check(yaml.safe_dump(doc), tmp_path_factory.getbasetemp())


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix]
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, (*prefix, i))
    return out


def _get(node: Any, path: tuple[Any, ...]) -> Any:
    for p in path:
        node = node[p]
    return node


@st.composite
def mutated(draw: st.DrawFn) -> Any:
    doc = copy.deepcopy(VALID)
    for _ in range(draw(st.integers(1, 4))):
        paths = _paths(doc)[1:]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = _get(doc, path[:-1])
        key = path[-1]
        op = draw(st.sampled_from(["delete", "replace", "rename", "insert", "wrap"]))
        if op == "delete":
            del parent[key]
        elif op == "replace":
            parent[key] = draw(structures)
        elif op == "wrap":
            parent[key] = [parent[key]] if draw(st.booleans()) else {"kind": parent[key]}
        elif op == "rename" and isinstance(parent, dict):
            parent[draw(st.sampled_from(KEYS))] = parent.pop(key)
        elif op == "insert" and isinstance(parent, dict):
            parent[draw(st.sampled_from(KEYS))] = draw(structures)
    return doc


@SETTINGS
@given(doc=mutated())
def test_mutations_of_a_valid_descriptor(doc: Any, tmp_path_factory: Any) -> None:
    check(yaml.safe_dump(doc), tmp_path_factory.getbasetemp())


@SETTINGS
@given(edits=st.lists(st.tuples(st.integers(0, len(BASE)), st.integers(0, 3),
                                st.sampled_from(["", " ", "\n", ":", "-", "[", "]", "{", "}", "&a", "*a", "!!",
                                                 "'", '"', "#", "0", "1e9", ".nan", "\t", "\x00", "é", "<<: "])),
                      min_size=1, max_size=4))
def test_text_edits_of_a_valid_descriptor(edits: list[tuple[int, int, str]], tmp_path_factory: Any) -> None:
    text = BASE
    for at, cut, insert in edits:
        at = min(at, len(text))
        text = text[:at] + insert + text[at + cut:]
    check(text, tmp_path_factory.getbasetemp())


def test_cli_never_shows_a_traceback(tmp_path: Path) -> None:
    runner = CliRunner()
    for i, text in enumerate(["{", "data: 1", BASE.replace("repeats: 2", "repeats: [2]"), "\x00", "stages: {a: {}}"]):
        f = tmp_path / f"{i}.yaml"
        f.write_text(text)
        for verb in ("validate", "plan"):
            result = runner.invoke(app, [verb, str(f)])
            assert result.exit_code == 2, result.output
            assert "Traceback" not in result.output
            assert result.exception is None or isinstance(result.exception, SystemExit)
            assert result.stderr.startswith("error: ")


def test_field_names_cover_the_models() -> None:
    assert {"hidden", "from", "to", "winners", "fenns", "reuse", "generate", "population"} <= MODEL_FIELDS
