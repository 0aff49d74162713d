"""YAML with positions: compose with the safe loader, keep every key's and value's line.

PyYAML's ``compose`` gives a node graph with start marks; :func:`parse` turns it into plain Python
data (dicts, lists, scalars) and a :class:`Positions` table from document paths to lines, so a
problem found later -- by pydantic or by a cross-reference check -- can name its line. Nothing
here executes anything: scalars are built by the *safe* constructor, and only the core YAML tags
(null, bool, int, float, str) are accepted.

Two departures from PyYAML's YAML 1.1 defaults, both to spare users a classic trap: ``1e9`` and
``2e-3`` are numbers (as in YAML 1.2), not strings; and mapping keys are always the key's text
(``yes:`` is the key ``"yes"``, not ``True``). Duplicate keys are problems, not silently
overwritten. Merge keys (``<<: *defaults``) work as in PyYAML.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import yaml  # type: ignore[import-untyped]  # no stubs installed; the few calls used are checked here
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode  # type: ignore[import-untyped]

__all__ = ["Mark", "Path", "Positions", "YamlProblem", "parse", "MAX_NODES", "MAX_DEPTH"]

Path = tuple[str | int, ...]

MAX_NODES = 100_000  # a descriptor is a page of text; this also stops alias bombs ("billion laughs")
MAX_DEPTH = 32

_CORE_SCALAR_TAGS = {
    "tag:yaml.org,2002:null", "tag:yaml.org,2002:bool", "tag:yaml.org,2002:int",
    "tag:yaml.org,2002:float", "tag:yaml.org,2002:str",
}
_MAP_TAG = "tag:yaml.org,2002:map"
_SEQ_TAG = "tag:yaml.org,2002:seq"
_MERGE_TAG = "tag:yaml.org,2002:merge"


# libyaml's parser when PyYAML has it (about ten times faster: a 1 MB descriptor is composed in
# about a second, not twenty); the pure-Python one otherwise. Both give the same nodes and marks.
_Safe: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _Loader(_Safe):  # type: ignore[misc]  # (untyped PyYAML)
    """The safe loader, with YAML 1.2 exponent floats (``1e9``, ``2e-3``)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


@dataclass(frozen=True)
class Mark:
    """A 1-based line and column."""

    line: int
    column: int


@dataclass(frozen=True)
class YamlProblem:
    path: Path
    mark: Mark | None
    message: str


def _mark(node: Node) -> Mark:
    return Mark(node.start_mark.line + 1, node.start_mark.column + 1)


class Positions:
    """Where each document path's key (for mapping entries) and value start."""

    def __init__(self) -> None:
        self._key: dict[Path, Mark] = {}
        self._value: dict[Path, Mark] = {}

    def add(self, path: Path, value: Mark, key: Mark | None = None) -> None:
        self._value.setdefault(path, value)
        if key is not None:
            self._key.setdefault(path, key)

    def __contains__(self, path: object) -> bool:
        return path in self._value

    def mark(self, path: Path) -> Mark | None:
        """The key's mark for a mapping entry, else the value's; the nearest enclosing one if absent."""
        while True:
            found = self._key.get(path) or self._value.get(path)
            if found is not None or not path:
                return found
            path = path[:-1]

    def resolve(self, loc: Iterable[str | int], *, skip: frozenset[str] = frozenset(),
                missing: bool = False) -> tuple[Path, Mark | None]:
        """Map a validator's error location onto the document.

        Segments the document lacks are dropped when they are in ``skip`` (pydantic's union tags);
        a missing field keeps its name as the last segment (its mark is its parent's). Otherwise
        the path stops at the deepest part the document has.
        """
        segments = list(loc)
        path: Path = ()
        for i, seg in enumerate(segments):
            here = (*path, seg)
            if here in self._value:
                path = here
                continue
            if isinstance(seg, str) and seg in skip and i < len(segments) - 1:
                continue
            if missing and i == len(segments) - 1:
                return here, self.mark(path)
            break
        return path, self.mark(path)


class _TooBig(Exception):
    pass


class _Builder:
    def __init__(self) -> None:
        self.positions = Positions()
        self.problems: list[YamlProblem] = []
        self.nodes = 0
        self._constructor = _Loader("")
        self._open: set[int] = set()  # collections being built: an alias back into one is a loop

    def build(self, node: Node, path: Path, depth: int) -> Any:
        self.nodes += 1
        if self.nodes > MAX_NODES:
            raise _TooBig
        if id(node) in self._open:
            self.problems.append(YamlProblem(path, _mark(node), "a YAML alias refers to a collection that contains it"))
            return None
        if depth > MAX_DEPTH:
            self.problems.append(YamlProblem(path, _mark(node), f"nested more than {MAX_DEPTH} levels deep"))
            return None
        if isinstance(node, ScalarNode):
            if node.tag not in _CORE_SCALAR_TAGS:
                self.problems.append(YamlProblem(path, _mark(node), f"unsupported YAML tag {node.tag!r}: "
                                                 "a descriptor holds only plain text, numbers, true/false and null"))
                return None
            try:
                return self._constructor.construct_object(node, deep=True)
            except (yaml.YAMLError, ValueError, OverflowError) as e:
                self.problems.append(YamlProblem(path, _mark(node), f"cannot read value {node.value!r} ({e})"))
                return None
        self._open.add(id(node))
        try:
            if isinstance(node, SequenceNode):
                return self._sequence(node, path, depth)
            if isinstance(node, MappingNode):
                return self._mapping(node, path, depth)
        finally:
            self._open.discard(id(node))
        self.problems.append(YamlProblem(path, _mark(node), "unreadable YAML node"))  # pragma: no cover
        return None

    def _sequence(self, node: SequenceNode, path: Path, depth: int) -> Any:
        if node.tag != _SEQ_TAG:
            self.problems.append(YamlProblem(path, _mark(node), f"unsupported YAML tag {node.tag!r}"))
            return None
        out: list[Any] = []
        for i, item in enumerate(node.value):
            self.positions.add((*path, i), _mark(item))
            out.append(self.build(item, (*path, i), depth + 1))
        return out

    def _mapping(self, node: MappingNode, path: Path, depth: int) -> Any:
        if node.tag != _MAP_TAG:
            self.problems.append(YamlProblem(path, _mark(node), f"unsupported YAML tag {node.tag!r}"))
            return None
        seen: dict[str, Mark] = {}
        for key_node, _ in node.value:
            if key_node.tag == _MERGE_TAG or not isinstance(key_node, ScalarNode):
                continue
            if key_node.value in seen:
                first = seen[key_node.value]
                self.problems.append(YamlProblem((*path, key_node.value), _mark(key_node),
                                                 f"duplicate key {key_node.value!r} (first on line {first.line})"))
            else:
                seen[key_node.value] = _mark(key_node)
        try:
            self._constructor.flatten_mapping(node)  # resolves merge keys (<<) in place
        except yaml.YAMLError as e:
            self.problems.append(YamlProblem(path, _mark(node), f"bad merge key: {getattr(e, 'problem', e)}"))
            return None
        out: dict[str, Any] = {}
        for key_node, value_node in node.value:
            if not isinstance(key_node, ScalarNode):
                self.problems.append(YamlProblem(path, _mark(key_node), "a key must be plain text, not a list or mapping"))
                continue
            key = str(key_node.value)
            here = (*path, key)
            self.positions.add(here, _mark(value_node), _mark(key_node))
            out[key] = self.build(value_node, here, depth + 1)
        return out


def parse(text: str) -> tuple[Any, Positions, list[YamlProblem]]:
    """Compose ``text`` and build plain data; syntax errors and unreadable parts become problems.

    Returns ``(data, positions, problems)``; ``data`` is None when nothing could be read.
    """
    try:
        root = yaml.compose(text, Loader=_Loader)
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = None if mark is None else Mark(mark.line + 1, mark.column + 1)
        what = " ".join(p for p in (e.context, e.problem) if p) or str(e)
        start = e.context_mark
        if start is not None and mark is not None and start.line != mark.line:
            what += f" (it began on line {start.line + 1})"
        return None, Positions(), [YamlProblem((), where, f"YAML syntax: {what}")]
    except yaml.YAMLError as e:
        return None, Positions(), [YamlProblem((), None, f"YAML: {e}")]
    except RecursionError:
        return None, Positions(), [YamlProblem((), None, f"YAML nested too deeply (more than {MAX_DEPTH} levels)")]
    if root is None:
        return None, Positions(), [YamlProblem((), None, "the descriptor is empty")]
    builder = _Builder()
    builder.positions.add((), _mark(root))
    try:
        data = builder.build(root, (), 0)
    except _TooBig:
        return None, Positions(), [YamlProblem((), None, f"more than {MAX_NODES} YAML nodes (aliases included)")]
    return data, builder.positions, builder.problems
