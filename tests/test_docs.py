"""Fast checks that keep the documentation honest.

* docs/protocol.md names every key constant (with its value) and every model of angel/protocol.py,
  its field tables list exactly each model's fields (required ones marked), and every JSON
  example in it validates against the model its ``kind`` names;
* every CLI verb (walked from the Typer app) appears as ``angel VERB`` in at least one doc;
* docker/compose.yaml parses and has the coordinator and worker services as documented, and the
  Dockerfile installs the project the documented way;
* relative links between the docs resolve, and no doc mentions a path on the machine that wrote it
  (its work or temporary folders, ``_MACHINE_ROOTS``).
"""

from __future__ import annotations

import inspect
import json
import re
from pathlib import Path

import pytest
import typer
import yaml  # type: ignore[import-untyped]
from pydantic import BaseModel
from typer.main import get_command_name

from angel import protocol as P
from angel.cli import app

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
DOCKER = ROOT / "docker"
PROTOCOL = DOCS / "protocol.md"
OWN_DOCS = [PROTOCOL, DOCS / "workers.md", DOCS / "architecture.md", DOCKER / "README.md"]


def _all_docs() -> list[Path]:
    return sorted(DOCS.glob("*.md")) + [ROOT / "README.md", DOCKER / "README.md"]


def _text(path: Path) -> str:
    return path.read_text(encoding="utf-8")


def _models() -> dict[str, type[BaseModel]]:
    """Every pydantic model defined in angel/protocol.py."""
    return {
        name: obj
        for name, obj in vars(P).items()
        if inspect.isclass(obj) and issubclass(obj, BaseModel) and obj.__module__ == P.__name__
    }


def _key_constants() -> dict[str, str]:
    return {
        name: value
        for name, value in vars(P).items()
        if name.startswith("K_") and isinstance(value, str)
    }


# ----------------------------------------------------------------------------------------------
# docs/protocol.md against angel/protocol.py
# ----------------------------------------------------------------------------------------------
def test_own_docs_exist() -> None:
    for path in OWN_DOCS:
        assert path.is_file(), f"{path.relative_to(ROOT)} is missing"


@pytest.mark.parametrize("name", sorted(_key_constants()))
def test_every_key_constant_and_its_value_is_documented(name: str) -> None:
    text = _text(PROTOCOL)
    value = _key_constants()[name]
    assert re.search(rf"\b{name}\b", text), f"{name} is not mentioned in docs/protocol.md"
    assert f"`{value}`" in text, f"{name}'s key expression `{value}` is not in docs/protocol.md"


@pytest.mark.parametrize("name", sorted(_models()))
def test_every_message_class_is_documented(name: str) -> None:
    assert re.search(rf"\b{name}\b", _text(PROTOCOL)), (
        f"{name} is not mentioned in docs/protocol.md"
    )


def test_the_unions_are_documented() -> None:
    text = _text(PROTOCOL)
    for name in ("CoordRequest", "WorkerRequest", "ReportRequest", "MAX_MESSAGE_BYTES"):
        assert name in text, name


def _field_table(text: str, name: str) -> list[list[str]]:
    """Rows (cells) of the first table after the heading ``#### `name```."""
    m = re.search(rf"^#### `{name}`\s*$", text, flags=re.MULTILINE)
    assert m is not None, f"docs/protocol.md has no '#### `{name}`' section"
    rest = text[m.end() :]
    nxt = re.search(r"^#{1,4} ", rest, flags=re.MULTILINE)
    section = rest[: nxt.start()] if nxt else rest
    rows: list[list[str]] = []
    for line in section.splitlines():
        line = line.strip()
        if not line.startswith("|"):
            if rows:
                break
            continue
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip("|"))]
        if cells[0] in ("field", "") or set(cells[0]) <= set("-: "):
            continue
        rows.append(cells)
    return rows


@pytest.mark.parametrize("name", sorted(_models()))
def test_field_tables_match_the_models(name: str) -> None:
    model = _models()[name]
    inherited = (
        set(P.Msg.model_fields) if issubclass(model, P.Msg) and model is not P.Msg else set()
    )
    expected = {
        f: info.is_required() for f, info in model.model_fields.items() if f not in inherited
    }
    rows = _field_table(_text(PROTOCOL), name)
    documented = {}
    for cells in rows:
        m = re.fullmatch(r"`(\w+)`", cells[0])
        assert m is not None, f"{name}: a field cell should be `name`, got {cells[0]!r}"
        documented[m.group(1)] = "required" in cells[2]
    assert set(documented) == set(expected), (
        f"{name}: fields in docs {sorted(documented)} != code {sorted(expected)}"
    )
    for field, required in expected.items():
        assert documented[field] == required, f"{name}.{field}: required is {required} in the code"


def _json_blocks(text: str) -> list[str]:
    return re.findall(r"^```json\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL)


def _kinds() -> dict[str, type[BaseModel]]:
    out: dict[str, type[BaseModel]] = {}
    for model in _models().values():
        field = model.model_fields.get("kind")
        if field is not None and isinstance(field.default, str) and field.default:
            out[field.default] = model
    out["dataset"] = out["checkpoint"] = P.BlobMeta
    return out


def test_protocol_json_examples_validate() -> None:
    blocks = _json_blocks(_text(PROTOCOL))
    assert len(blocks) >= 20, "docs/protocol.md should show a JSON example of every interaction"
    kinds = _kinds()
    seen = set()
    for block in blocks:
        data = json.loads(block)  # every example must be valid JSON
        assert isinstance(data, dict) and "kind" in data, f"example without a kind: {block[:80]}"
        model = kinds.get(data["kind"])
        assert model is not None, f"unknown kind {data['kind']!r} in an example"
        model.model_validate_json(block)  # unknown or missing fields fail here
        seen.add(model.__name__)
    top_level = {m.__name__ for m in _models().values() if issubclass(m, P.Msg) and m is not P.Msg}
    missing = top_level - seen - {"WorkerStatusRequest"}  # a request with no fields of its own
    assert not missing, f"no JSON example of {sorted(missing)}"


# ----------------------------------------------------------------------------------------------
# the command line
# ----------------------------------------------------------------------------------------------
def _verbs(t: typer.Typer, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out = []
    for c in t.registered_commands:
        if c.hidden:
            continue
        name = c.name or get_command_name(c.callback.__name__)  # type: ignore[union-attr]
        out.append((*prefix, name))
    for g in t.registered_groups:
        sub = g.typer_instance
        assert sub is not None
        gname = g.name or sub.info.name
        assert isinstance(gname, str)
        out.append((*prefix, gname))
        out += _verbs(sub, (*prefix, gname))
    return out


def test_the_cli_walk_finds_the_verbs() -> None:
    verbs = {" ".join(v) for v in _verbs(app)}
    assert {
        "up",
        "worker",
        "worker pause",
        "worker resume",
        "submit",
        "run",
        "bench sweep",
        "data make",
    } <= verbs


@pytest.mark.parametrize("verb", [" ".join(v) for v in _verbs(app)])
def test_every_cli_verb_is_documented(verb: str) -> None:
    pattern = r"\bangel\s+" + r"\s+".join(re.escape(w) for w in verb.split()) + r"(?![\w-])"
    docs = [p for p in _all_docs() if p.exists() and re.search(pattern, _text(p))]
    assert docs, f"`angel {verb}` appears in no doc"


# ----------------------------------------------------------------------------------------------
# docker/
# ----------------------------------------------------------------------------------------------
def test_compose_file_parses_and_names_the_services() -> None:
    compose = yaml.safe_load(_text(DOCKER / "compose.yaml"))
    services = compose["services"]
    assert {"coordinator", "worker"} <= set(services)
    coord, worker = services["coordinator"], services["worker"]
    assert coord["command"] == ["up", "--listen", "tcp/0.0.0.0:7447", "--runs", "/runs"]
    assert any(str(p).endswith("7447:7447") for p in coord["ports"])
    assert any(str(v).endswith(":/runs") for v in coord["volumes"])
    assert any(str(v).split(":")[0] in compose["volumes"] for v in coord["volumes"])
    assert worker["command"][:3] == ["worker", "--connect", "tcp/coordinator:7447"]
    assert isinstance(worker["deploy"]["replicas"], int)
    for svc in (coord, worker):
        assert svc["build"]["dockerfile"] == "docker/Dockerfile"
        assert (DOCKER / svc["build"]["context"] / svc["build"]["dockerfile"]).resolve().is_file()
        _parses(svc["command"])


def _parses(command: list[object]) -> None:
    """A compose service's command line is one the CLI takes: its verb, and every option with a
    value it accepts (parsed, not run; ``${VAR:-default}`` stands for what compose substitutes)."""
    from typer.main import get_command

    from angel.cli import app

    verbs = get_command(app).commands  # type: ignore[attr-defined]
    cmd = [re.sub(r"\$\{[A-Z_]+:-([^}]*)\}", r"\1", str(a)) for a in command]
    assert cmd[0] in verbs, cmd
    verbs[cmd[0]].make_context(cmd[0], cmd[1:])


def test_the_modules_compose_file_runs_each_module_as_a_service() -> None:
    """compose.modules.yaml: router, monitor, netmaker, executor and workers, each a service,
    meeting at the router service; each module's command is a verb the CLI has."""
    from typer.main import get_command

    from angel.cli import app

    compose = yaml.safe_load(_text(DOCKER / "compose.modules.yaml"))
    services = compose["services"]
    assert set(services) == {"router", "monitor", "netmaker", "executor", "worker"}
    assert services["router"]["entrypoint"] == ["python", "-m", "angel.router"]
    assert services["router"]["command"] == ["--listen", "tcp/0.0.0.0:7447"]
    for name in ("monitor", "netmaker", "executor", "worker"):
        cmd = services[name]["command"]
        assert cmd[0] == name, cmd
        _parses(cmd)
        assert cmd[1:3] == ["--connect", "tcp/router:7447"], cmd
        assert services[name]["depends_on"] == ["router"]
    assert any(str(v).split(":")[:2] == ["runs", "/runs"] for v in services["monitor"]["volumes"])
    assert any(str(v).startswith("runs:/runs") for v in services["netmaker"]["volumes"])
    for svc in services.values():
        assert svc["build"]["dockerfile"] == "docker/Dockerfile" and svc["restart"] == "unless-stopped"


def test_dockerfile_installs_the_documented_way() -> None:
    text = _text(DOCKER / "Dockerfile")
    lines = [
        ln.strip() for ln in text.splitlines() if ln.strip() and not ln.strip().startswith("#")
    ]
    assert lines[0] == "FROM python:3.11-slim"
    torch = next(
        i
        for i, ln in enumerate(lines)
        if "pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu" in ln
    )
    project = next(i for i, ln in enumerate(lines) if re.search(r"pip install \.(\s|$)", ln))
    assert torch < project, "torch must come from the CPU index before the project is installed"
    assert 'ENTRYPOINT ["angel"]' in lines
    pinned = re.search(r'"torch==([^"]+)"', _text(ROOT / "pyproject.toml"))
    assert pinned is not None and f"torch=={pinned.group(1)}" in text, (
        "the Dockerfile's torch must be pyproject's pin"
    )
    for path in re.findall(r"^COPY (\S+) ", text, flags=re.MULTILINE):
        assert (ROOT / path).exists(), f"the Dockerfile copies {path}, which does not exist"


# ----------------------------------------------------------------------------------------------
# all docs
# ----------------------------------------------------------------------------------------------
_MACHINE_ROOTS = ("work", "tmp")  # top-level folders of the machine the project is written on
_MACHINE_PATH = re.compile(r"(?<![\w.~-])/(?:" + "|".join(_MACHINE_ROOTS) + r")(?![\w-])")


@pytest.mark.parametrize(
    "path",
    _all_docs() + [DOCKER / "compose.yaml", DOCKER / "Dockerfile"],
    ids=lambda p: str(p.relative_to(ROOT)),
)
def test_no_doc_mentions_machine_paths(path: Path) -> None:
    if not path.exists():
        pytest.skip(f"{path.name} does not exist")
    hits = [ln for ln in _text(path).splitlines() if _MACHINE_PATH.search(ln)]
    assert not hits, f"{path.relative_to(ROOT)} mentions a machine path: {hits[:3]}"


def test_machine_path_pattern() -> None:
    assert all(_MACHINE_PATH.search(f"cd /{root}/x") for root in _MACHINE_ROOTS)
    assert not _MACHINE_PATH.search("angel/worker/w1/rpc") and not _MACHINE_PATH.search("a/tmpfile")


def _anchors(path: Path) -> set[str]:
    """GitHub's heading anchors of a Markdown file (and explicit ``<a id=...>`` ones)."""
    text = re.sub(r"^```.*?^```", "", _text(path), flags=re.MULTILINE | re.DOTALL)
    out = set(re.findall(r'<a id="([^"]+)"', text))
    for heading in re.findall(r"^#{1,6} (.+)$", text, flags=re.MULTILINE):
        slug = re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
        out.add(slug)
    return out


@pytest.mark.parametrize("path", OWN_DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(path: Path) -> None:
    text = re.sub(r"^```.*?^```", "", _text(path), flags=re.MULTILINE | re.DOTALL)
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+:", target):
            continue
        file, _, anchor = target.partition("#")
        dest = path.parent / file if file else path
        assert dest.exists(), f"{path.relative_to(ROOT)} links to missing {target}"
        if anchor and dest.suffix == ".md":
            assert anchor in _anchors(dest), (
                f"{path.relative_to(ROOT)} links to missing anchor {target}"
            )
