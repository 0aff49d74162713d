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
