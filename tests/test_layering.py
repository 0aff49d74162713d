"""Dependency rules between the packages, checked on the source:

* ``mammoth_core`` is pure maths and data: it never imports ``angel``, ``workers`` or ``zenoh``;
* ``workers`` imports ``mammoth_core``, ``angel.protocol`` and ``angel.bus`` only (of ours);
* only ``angel/bus.py`` imports ``zenoh``.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module in ("angel", "workers", "mammoth_core"):  # from angel import protocol
                names.update(f"{node.module}.{a.name}" for a in node.names)
            else:
                names.add(node.module)
    return names


def _files(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def test_mammoth_core_is_pure() -> None:
    for f in _files("mammoth_core"):
        bad = {n for n in _imports(f) if n.split(".")[0] in ("angel", "workers", "zenoh")}
        assert not bad, f"{f.relative_to(ROOT)} imports {sorted(bad)}"


def test_workers_use_only_protocol_and_bus_of_angel() -> None:
    for f in _files("workers"):
        bad = {n for n in _imports(f) if n.split(".")[0] == "angel" and n not in ("angel.protocol", "angel.bus")}
        assert not bad, f"{f.relative_to(ROOT)} imports {sorted(bad)}"


def test_only_the_bus_imports_zenoh() -> None:
    for package in ("angel", "workers", "mammoth_core"):
        for f in _files(package):
            if f == ROOT / "angel" / "bus.py":
                continue
            assert not any(n.split(".")[0] == "zenoh" for n in _imports(f)), f"{f.relative_to(ROOT)} imports zenoh"


def test_denormals_are_flushed_on_every_thread() -> None:
    from mammoth_core._numerics import denormals_flushed

    assert denormals_flushed()


def _top_level_imports(path: Path) -> set[str]:
    """Modules imported at module level (not inside functions): what importing the file costs."""
    names: set[str] = set()
    for node in ast.parse(path.read_text(), str(path)).body:
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_every_mammoth_module_that_imports_torch_flushes_denormals_first() -> None:
    """The package no longer imports torch (so `angel --help` starts without it): each module
    that does imports ``mammoth_core._numerics``, which turns flush-to-zero on before torch's
    worker threads exist."""
    for f in _files("mammoth_core"):
        top = _top_level_imports(f)
        if f.name != "_numerics.py" and ("torch" in top or any(n.startswith("torch.") for n in top)):
            assert "mammoth_core._numerics" in top, f"{f.relative_to(ROOT)} imports torch without _numerics"
    init = _top_level_imports(ROOT / "mammoth_core" / "__init__.py")
    assert not {n for n in init if n.split(".")[0] == "torch" or n == "mammoth_core._numerics"}


def test_checking_and_planning_a_descriptor_imports_no_torch() -> None:
    """`angel validate` and `angel plan` read descriptors and data headers only: they start in a
    fraction of a second, without torch's 1.5-2.5 s import (a data file's values are checked
    without it too)."""
    import subprocess
    import sys

    code = ("import sys; from typer.testing import CliRunner; from angel.cli import app; "
            "codes = [CliRunner().invoke(app, a).exit_code for a in sys.argv[1:]]; print(codes, 'torch' in sys.modules)")
    argv = ["validate descriptors/default.yaml", "plan descriptors/thesis/conflicting_site2.yaml",
            "validate descriptors/examples/own_npz.yaml", "plan --json descriptors/examples/genetic.yaml"]
    out = subprocess.run([sys.executable, "-c", code.replace("sys.argv[1:]", repr([a.split() for a in argv]))],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.stdout.split() == ["[0,", "0,", "0,", "0]", "False"], out.stdout + out.stderr[-2000:]


_IMPORT_CYCLES_ALLOWED: set[frozenset[str]] = set()  # none: every import circle is a bug


def _import_time_statements(body: list[ast.stmt]) -> list[ast.stmt]:
    """The statements that run when the module is imported: the module body, and inside ``if``
    (except ``if TYPE_CHECKING:``), ``try``, ``with`` and class bodies; never function bodies."""
    out: list[ast.stmt] = []
    for node in body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        if isinstance(node, ast.If):
            t = node.test
            type_checking = (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
                isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")
            if not type_checking:
                out += _import_time_statements(node.body)
            out += _import_time_statements(node.orelse)
        elif isinstance(node, ast.Try):
            out += _import_time_statements(node.body)
            for handler in node.handlers:
                out += _import_time_statements(handler.body)
            out += _import_time_statements(node.orelse) + _import_time_statements(node.finalbody)
        elif isinstance(node, (ast.With, ast.ClassDef)):
            out += _import_time_statements(node.body)
        else:
            out.append(node)
    return out


def _import_time_graph(root: Path, packages: tuple[str, ...]) -> dict[str, set[str]]:
    """Module -> the modules of ours it imports while being imported (``from angel import
    protocol`` is an edge to ``angel.protocol``; relative imports are resolved)."""
    paths: dict[str, Path] = {}
    for package in packages:
        for f in sorted((root / package).rglob("*.py")):
            parts = list(f.relative_to(root).with_suffix("").parts)
            paths[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    graph: dict[str, set[str]] = {}
    for module, f in paths.items():
        here = module if f.name == "__init__.py" else module.rpartition(".")[0]
        targets: set[str] = set()
        for node in _import_time_statements(ast.parse(f.read_text(), str(f)).body):
            if isinstance(node, ast.Import):
                targets.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = here.split(".")[: len(here.split(".")) - node.level + 1]
                    source = ".".join(base + ([node.module] if node.module else []))
                else:
                    source = node.module or ""
                for a in node.names:
                    sub = f"{source}.{a.name}"
                    targets.add(sub if sub in paths else source)
        graph[module] = {t for t in targets if t in paths and t != module}
    return graph


def _import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One shortest circle ``[a, b, ..., a]`` per group of modules that import each other."""
    reach: dict[str, set[str]] = {}
    for start in graph:
        seen: set[str] = set()
        todo = [start]
        while todo:
            for nxt in graph[todo.pop()] - seen:
                seen.add(nxt)
                todo.append(nxt)
        reach[start] = seen
    cycles: list[list[str]] = []
    done: set[str] = set()
    for start in sorted(graph):
        if start in done or start not in reach[start]:
            continue
        group = {m for m in reach[start] if start in reach[m]}
        done |= group
        parent: dict[str, str] = {}
        frontier = [start]
        while start not in parent:  # breadth first, inside the group, from start back to start
            ahead = []
            for m in frontier:
                for n in sorted(graph[m] & group):
                    if n not in parent:
                        parent[n] = m
                        ahead.append(n)
            frontier = ahead
        path = [start]
        while len(path) == 1 or path[-1] != start:
            path.append(parent[path[-1]])
        cycles.append(path[::-1])
    return cycles


def test_no_import_circles() -> None:
    """No module of ours imports, while it is being imported, a module that imports it back
    (directly or round a longer circle): imports in functions and under ``if TYPE_CHECKING:`` do
    not count, since they do not run at import time."""
    cycles = [c for c in _import_cycles(_import_time_graph(ROOT, ("angel", "workers", "mammoth_core")))
              if frozenset(c) not in _IMPORT_CYCLES_ALLOWED]
    assert not cycles, "import circles: " + "; ".join(" -> ".join(c) for c in cycles)


# --------------------------------------------------------------------------- one atomic-write helper

ATOMIC = ROOT / "mammoth_core" / "atomic.py"


def _renames(source: str, filename: str = "<source>") -> list[int]:
    """Lines that rename a file: ``os.replace/rename/renames``, ``shutil.move``, importing one of
    those, ``<path>.rename(x)``, and ``<path>.replace(x)`` -- one positional argument and no
    keyword, which ``str.replace`` (two or three), ``dataclasses.replace`` and ``datetime.replace``
    (keywords) never are."""
    lines: list[int] = []
    for node in ast.walk(ast.parse(source, filename)):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and (
            (node.module == "os" and any(a.name in ("replace", "rename", "renames") for a in node.names))
            or (node.module == "shutil" and any(a.name == "move" for a in node.names))
        ):
            lines.append(node.lineno)
        if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)):
            continue
        f = node.func
        on = f.value.id if isinstance(f.value, ast.Name) else None
        if ((on == "os" and f.attr in ("replace", "rename", "renames")) or (on == "shutil" and f.attr == "move")
                or (on == "Path" and f.attr in ("replace", "rename"))):  # Path.replace(tmp, path)
            lines.append(node.lineno)
        elif on not in ("os", "shutil", "dataclasses") and (
            f.attr == "rename" or (f.attr == "replace" and len(node.args) == 1 and not node.keywords)
        ):
            lines.append(node.lineno)
    return lines


def test_the_rename_check_sees_every_spelling() -> None:
    renames = """
import os, shutil
from os import replace
os.replace(a, b)
os.rename(a, b)
tmp.replace(path)
Path(tmp).rename(path)
shutil.move(a, b)
Path.replace(tmp, path)
"""
    assert _renames(renames) == [3, 4, 5, 6, 7, 8, 9]
    others = """
import dataclasses
from dataclasses import replace
name.replace("/", ":")
replace(config, epochs=3)
dataclasses.replace(config)
now.replace(microsecond=0)
"""
    assert _renames(others) == []


def test_only_the_atomic_helper_renames_files() -> None:
    """Every write-then-rename goes through ``mammoth_core.atomic.atomic_write`` (one durability
    contract: fsynced data, exact mode, fsynced directory, cleanup on failure)."""
    assert _renames(ATOMIC.read_text()), "the helper itself renames (or this check has gone blind)"
    for package in ("angel", "workers", "mammoth_core"):
        for f in _files(package):
            if f != ATOMIC:
                lines = _renames(f.read_text(), str(f))
                assert not lines, (f"{f.relative_to(ROOT)}:{lines[0]} renames a file by hand: "
                                   "use mammoth_core.atomic.atomic_write")
