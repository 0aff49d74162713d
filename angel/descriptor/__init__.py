"""Search descriptors: one YAML file says what ANGEL should train. ``load(path)`` reads and checks it.

A descriptor names its data sets (NPZ files or built-in generators) and its stages (FeNNs, Task
Nets, monoliths, plain nets: hidden units to try, repeats, training parameters, fitness routines),
how nets are chosen (grid, random, genetic), how many train at once and a compute budget. The
reference, with every field and its default, is ``docs/descriptors.md``.

Validation reports *every* problem at once, each with its file, line and field path, as a
:class:`~angel.exceptions.DescriptorError`; nothing else escapes for bad input::

    try:
        loaded = load("descriptors/thesis/conflicting_site2.yaml")
    except DescriptorError as e:
        for p in e.problems:
            print(p)   # descriptors/x.yaml:12: stages.range_fenn.hidden: an empty range: from 5 to 3 ...

How: the YAML is composed with the safe loader keeping each node's line (:mod:`._yaml`); the
top-level fields, each data set and each stage are validated by pydantic separately (so a broken
stage does not hide problems elsewhere) and pydantic's error locations are mapped back to lines;
then cross-field checks run on whatever validated (:mod:`._check`): references, cycles, data files
(their headers; with ``verify_data`` every value too), modalities and outputs, fitness routine
names, sizes.
"""

from __future__ import annotations

import difflib
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import TypeAdapter, ValidationError

from angel.descriptor._check import check_data, check_stages, chooser_points, stage_order
from angel.descriptor._loaded import (
    EDGE_MODALITIES,
    SIMULATOR_MODALITIES,
    DataInfo,
    FennSource,
    LoadedDescriptor,
    generated_info,
)
from angel.descriptor._models import (
    FIELD_NAMES,
    LIMITS,
    MAX_DATA_SETS,
    MAX_STAGES,
    SCENARIOS,
    UNION_TAGS,
    Activations,
    ChooserKind,
    ChooserSpec,
    DataSpec,
    Descriptor,
    FennStage,
    FileData,
    Generate,
    GeneratedData,
    GeneticChooser,
    GridChooser,
    Header,
    HiddenRange,
    MonolithStage,
    OptunaChooser,
    PlainStage,
    PrunerSpec,
    RandomChooser,
    Reuse,
    ReuseEntry,
    Stage,
    StageKind,
    TaskNetStage,
    Train,
    Winners,
    WinnersBy,
    check_name,
)
from angel.descriptor._yaml import Path as DocPath
from angel.descriptor._yaml import Positions, parse
from angel.exceptions import DescriptorError, DescriptorProblem

__all__ = [
    "load", "loads", "format_path", "MAX_FILE_BYTES",
    "LoadedDescriptor", "DataInfo", "FennSource", "generated_info", "SIMULATOR_MODALITIES", "EDGE_MODALITIES",
    "Descriptor", "Header", "DataSpec", "FileData", "GeneratedData", "Generate", "Stage", "StageKind",
    "FennStage", "TaskNetStage", "MonolithStage", "PlainStage", "Reuse", "ReuseEntry", "HiddenRange",
    "Activations", "Train", "Winners", "WinnersBy", "PrunerSpec", "ChooserSpec", "ChooserKind", "GridChooser",
    "RandomChooser", "GeneticChooser", "OptunaChooser", "LIMITS", "SCENARIOS", "chooser_points",
]

MAX_FILE_BYTES = 1_000_000

_DATA = TypeAdapter[Any](DataSpec)
_STAGE = TypeAdapter[Any](Stage)
_STAGE_KINDS = "fenn, tasknet, monolith or plain"
_CHOOSER_KINDS = "grid, random, genetic or optuna"


def load(path: str | os.PathLike[str], *, verify_data: bool = True,
         data_roots: tuple[str | os.PathLike[str], ...] | None = None) -> LoadedDescriptor:
    """Read, validate and resolve a descriptor file; relative data paths resolve against its folder.

    ``verify_data``: read every value of its data files too (NaN, Inf, a file cut short), not just
    their headers; ``data_roots``: the only folders its data files may come from, as a coordinator's
    ``--data-root`` folders; see :func:`loads`.
    """
    p = Path(path)
    file = str(path)
    try:
        size = p.stat().st_size
        if size > MAX_FILE_BYTES:
            raise DescriptorError([DescriptorProblem(file, None, "", f"{size:,} bytes; a descriptor may be "
                                                     f"at most {MAX_FILE_BYTES:,}")])
        raw = p.read_bytes()
    except FileNotFoundError:
        raise DescriptorError([DescriptorProblem(file, None, "", "no such file")]) from None
    except IsADirectoryError:
        raise DescriptorError([DescriptorProblem(file, None, "", "is a directory, not a descriptor file")]) from None
    except (OSError, ValueError) as e:
        raise DescriptorError([DescriptorProblem(file, None, "", f"cannot read: {e}")]) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise DescriptorError([DescriptorProblem(file, None, "", f"not UTF-8 text ({e.reason} at byte {e.start})")]
                              ) from None
    return loads(text, file=file, base_dir=p.parent, verify_data=verify_data, data_roots=data_roots)


def loads(text: str, *, file: str | None = None, base_dir: str | os.PathLike[str] | None = None,
          data_roots: tuple[str | os.PathLike[str], ...] | None = None,
          verify_data: bool = False) -> LoadedDescriptor:
    """Validate descriptor text. ``base_dir`` is where relative data paths resolve (default: cwd);
    ``data_roots``, when given, are the only folders data files may come from.

    Data files are checked from their headers (shapes, sizes, limits), or with ``verify_data``
    value by value as well: seconds per GiB, so off by default here and on in :func:`load`.
    """
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    if len(text) > MAX_FILE_BYTES:
        raise DescriptorError([DescriptorProblem(file, None, "", f"{len(text):,} characters; a descriptor may be "
                                                 f"at most {MAX_FILE_BYTES:,}")])
    doc, positions, yaml_problems = parse(text)
    problems = _Problems(file, positions)
    for yp in yaml_problems:
        problems.add_at(yp.path, yp.mark.line if yp.mark else None, yp.mark.column if yp.mark else None, yp.message)
    if doc is None:
        raise DescriptorError(problems.sorted())
    if not isinstance(doc, dict):
        problems.add((), f"a descriptor is a mapping of fields (data:, stages:, ...), got {_describe(doc)}")
        raise DescriptorError(problems.sorted())

    header = _validate_header(doc, problems)
    data_specs, data_names, _ = _validate_section(doc, "data", _DATA, MAX_DATA_SETS, problems, salvage=False)
    stages, stage_names, broken = _validate_section(doc, "stages", _STAGE, MAX_STAGES, problems, salvage=True)

    roots = None if data_roots is None else tuple(Path(r) for r in data_roots)
    infos = check_data(data_specs, base, problems.add, roots, verify=verify_data)
    check_stages(stages, stage_names, infos, data_names, header.chooser if header else GridChooser(),
                 problems.add, broken)
    if problems:
        raise DescriptorError(problems.sorted())
    try:
        descriptor = Descriptor.model_validate(doc)
    except ValidationError as e:  # every part validated above; this is a safety net
        problems.pydantic(e, ())
        raise DescriptorError(problems.sorted()) from None
    order = stage_order(descriptor.stages, list(descriptor.stages))
    return LoadedDescriptor(descriptor, file, base, infos, order)


def _validate_header(doc: dict[str, Any], problems: _Problems) -> Header | None:
    top = {k: v for k, v in doc.items() if k not in ("data", "stages")}
    for key in ("data", "stages"):
        if key not in doc:
            problems.add((key,), f"missing required field {key!r}")
    try:
        return Header.model_validate(top)
    except ValidationError as e:
        problems.pydantic(e, ())
        return None


def _validate_section(doc: dict[str, Any], key: str, adapter: TypeAdapter[Any], limit: int, problems: _Problems,
                      *, salvage: bool) -> tuple[dict[str, Any], list[str], dict[str, frozenset[str]]]:
    """Validate each entry of a ``name: {...}`` section on its own.

    Returns the entries that validated, every name declared, and -- with ``salvage`` -- for
    entries that did not, the fields that failed: such an entry is validated again without them
    (defaults standing in), so cross-field checks can still look at the rest of it.
    """
    section = doc.get(key)
    if section is None:
        if key in doc:
            problems.add((key,), f"{key} is empty; it needs at least one entry")
        return {}, [], {}
    if not isinstance(section, dict):
        problems.add((key,), f"{key} must be a mapping of names to entries, got {_describe(section)}")
        return {}, [], {}
    if not section:
        problems.add((key,), f"{key} is empty; it needs at least one entry")
    if len(section) > limit:
        problems.add((key,), f"{len(section)} entries; at most {limit}")
    valid: dict[str, Any] = {}
    broken: dict[str, frozenset[str]] = {}
    for name, entry in section.items():
        try:
            check_name(name)
        except ValueError as e:
            problems.add((key, name), str(e))
            continue
        try:
            valid[name] = adapter.validate_python(entry)
        except ValidationError as e:
            problems.pydantic(e, (key, name))
            if salvage:
                rescued = _salvage(adapter, entry, e)
                if rescued is not None:
                    valid[name], broken[name] = rescued
    return valid, list(section), broken


_PLACEHOLDERS: dict[str, Any] = {"hidden": [1], "data": "", "fenns": [""]}


def _salvage(adapter: TypeAdapter[Any], entry: Any, error: ValidationError) -> tuple[Any, frozenset[str]] | None:
    """The entry validated without its failing fields, and those fields; None if that fails too."""
    if not isinstance(entry, dict):
        return None
    bad: set[str] = set()
    for e in error.errors(include_url=False):
        loc = e["loc"]
        if len(loc) < 2 or not isinstance(loc[1], str):
            return None  # the entry as a whole is wrong (no kind, a model-level check)
        bad.add(loc[1])
    trimmed = {k: v for k, v in entry.items() if k not in bad}
    trimmed.update({k: _PLACEHOLDERS[k] for k in bad if k in _PLACEHOLDERS})
    try:
        return adapter.validate_python(trimmed), frozenset(bad)
    except ValidationError:
        return None


# ------------------------------------------------------------------------------------------------
# Problems: positions, paths and readable messages
# ------------------------------------------------------------------------------------------------
def format_path(path: DocPath) -> str:
    """``("stages", "t", "fenns", 0, "reuse")`` -> ``"stages.t.fenns[0].reuse"``."""
    out = ""
    for seg in path:
        out += f"[{seg}]" if isinstance(seg, int) else (f".{seg}" if out else seg)
    return out


class _Problems:
    def __init__(self, file: str | None, positions: Positions) -> None:
        self.file = file
        self.positions = positions
        self._items: list[DescriptorProblem] = []

    def __bool__(self) -> bool:
        return bool(self._items)

    def add_at(self, path: DocPath, line: int | None, column: int | None, message: str) -> None:
        p = DescriptorProblem(self.file, line, format_path(path), message, column)
        if p not in self._items:
            self._items.append(p)

    def add(self, path: DocPath, message: str) -> None:
        """A problem at ``path`` (shown in full), on the line of its deepest part the file has."""
        mark = self.positions.mark(path)
        self.add_at(path, mark.line if mark else None, mark.column if mark else None, message)

    def pydantic(self, error: ValidationError, prefix: DocPath) -> None:
        for e in error.errors(include_url=False):
            loc = (*prefix, *e["loc"])
            kind = e["type"]
            shown, mark = self.positions.resolve(loc, skip=UNION_TAGS, missing=kind == "missing")
            if kind in ("union_tag_not_found", "union_tag_invalid"):
                shown = (*shown, "kind")
                mark = self.positions.mark(shown)
            message = _message(e, shown)
            self.add_at(shown, mark.line if mark else None, mark.column if mark else None, message)

    def sorted(self) -> list[DescriptorProblem]:
        return sorted(self._items, key=lambda p: (p.line is not None, p.line or 0, p.column or 0, p.path))


def _describe(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, (int, float)):
        return f"{v:g}" if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return repr(v if len(v) <= 40 else v[:37] + "...")
    if isinstance(v, dict):
        return "a mapping"
    if isinstance(v, list):
        return "a list"
    return type(v).__name__


_EXPECTED = {
    "int_type": "a whole number", "int_parsing": "a whole number", "int_from_float": "a whole number",
    "float_type": "a number", "float_parsing": "a number", "string_type": "text", "bool_type": "true or false",
    "list_type": "a list", "dict_type": "a mapping", "model_type": "a mapping",
    "model_attributes_type": "a mapping", "literal_error": None, "none_required": "null",
}


def _message(e: Mapping[str, Any], path: DocPath) -> str:
    kind = e["type"]
    ctx = e.get("ctx") or {}
    value = e.get("input")
    if kind == "missing":
        return f"missing required field {path[-1]!r}" if path else "missing required field"
    if kind == "extra_forbidden":
        key = str(path[-1]) if path else "?"
        hint = difflib.get_close_matches(key, sorted(FIELD_NAMES), n=1, cutoff=0.7)
        return f"unknown field {key!r}" + (f" (did you mean {hint[0]!r}?)" if hint else "")
    if kind == "union_tag_not_found":
        kinds = _STAGE_KINDS if len(path) == 3 and path[0] == "stages" else _CHOOSER_KINDS
        return f"missing field 'kind' ({kinds})"
    if kind == "union_tag_invalid":
        return f"unknown kind {ctx.get('tag')!r}; expected {ctx.get('expected_tags')}"
    if kind == "literal_error":
        return f"expected {ctx.get('expected')}, got {_describe(value)}"
    if kind in _EXPECTED:
        return f"expected {_EXPECTED[kind]}, got {_describe(value)}"
    if kind == "less_than_equal":
        return f"{_describe(value)} is more than the maximum, {_num(ctx.get('le'))}"
    if kind == "greater_than_equal":
        return f"{_describe(value)} is less than the minimum, {_num(ctx.get('ge'))}"
    if kind == "greater_than":
        return f"must be more than {_num(ctx.get('gt'))}, got {_describe(value)}"
    if kind == "less_than":
        return f"must be less than {_num(ctx.get('lt'))}, got {_describe(value)}"
    if kind == "too_short":
        n = ctx.get("min_length")
        return f"needs at least {n} entr{'y' if n == 1 else 'ies'}"
    if kind == "too_long":
        return f"has {ctx.get('actual_length')} entries; at most {ctx.get('max_length')}"
    if kind == "string_too_short":
        return "must not be empty"
    if kind == "string_too_long":
        return f"longer than {ctx.get('max_length')} characters"
    if kind == "string_pattern_mismatch":
        return f"{_describe(value)} may not contain spaces"
    msg = str(e.get("msg", kind))
    return msg.removeprefix("Value error, ").removeprefix("Assertion failed, ")


def _num(v: Any) -> str:
    if isinstance(v, int) and not isinstance(v, bool):
        return f"{v:,}"
    return str(v)
