"""``angel data make``, ``angel data show`` and ``angel drive`` on tiny data, through a Typer app
that registers them as ``angel.cli`` does."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner, Result

from angel.cli_sim import data_app, drive_command
from angel.experiment import load_driver, save_mammoth
from mammoth_core.checkpoint import save_states
from mammoth_core.data.npz import load_npz
from mammoth_core.sim.driving import drive
from mammoth_core.spec import MLPSpec
from mammoth_core.state import NetJob, NetState, init_state

app = typer.Typer()


@app.callback()
def _root() -> None:
    """Test shell."""


app.add_typer(data_app, name="data")
app.command("drive")(drive_command)
runner = CliRunner()


def run(*args: str | Path) -> Result:
    return runner.invoke(app, [str(a) for a in args])


def one_error(result: Result, *names: str) -> None:
    assert result.exit_code == 2, result.output
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    for name in names:
        assert name in lines[0]
    assert "Traceback" not in result.output


def _state(layers: tuple[int, ...], name: str, seed: int = 1) -> NetState:
    return init_state(NetJob(name, MLPSpec(layers), seed=seed))


@pytest.fixture(scope="module")
def nets(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("nets")
    fenns = [("range_fenn", _state((1024, 3, 11), "r"), ("range",)),
             ("colour_fenn", _state((900, 2, 11), "c"), ("colour",))]
    return {
        "monolith": save_states(d / "mono.safetensors", [_state((1924, 3, 11), "mono")]),
        "mammoth": save_mammoth(d / "mammoth.safetensors", fenns, _state((5, 4, 11), "task")),
        "fenn": save_states(d / "fenn.safetensors", [fenns[0][1]]),
        "two": save_states(d / "two.safetensors", [_state((1924, 3, 11), "a"), _state((1924, 2, 11), "b")]),
        "garbage": (d / "garbage.safetensors"),
    }


# --- data make -----------------------------------------------------------------------------------
def test_data_make_writes_a_balanced_file_and_summarises_it(tmp_path):
    out = tmp_path / "site2.npz"
    result = run("data", "make", "conflicting_site2", "--exemplars", "12", "--test-exemplars", "8",
                 "--seed", "3", "--out", out, "--json")
    assert result.exit_code == 0, result.output
    s = json.loads(result.stdout)
    assert s["exemplars"] == {"train": 12, "test": 8}
    assert s["modalities"] == [{"name": "range", "width": 1024}, {"name": "colour", "width": 900}]
    assert s["balance"] == {"train": {"straight": 6, "left": 3, "right": 3},
                            "test": {"straight": 4, "left": 2, "right": 2}}
    assert s["seed"] == 3 and s["seconds"] > 0
    assert load_npz(out).content_hash() == s["content_hash"]


def test_data_make_prints_a_readable_summary(tmp_path):
    result = run("data", "make", "fenn_dirt", "-n", "8", "--out", tmp_path / "d.npz")
    assert result.exit_code == 0, result.output
    assert "8 train + 8 test exemplars" in result.stdout
    assert "range (1024) + colour (900)" in result.stdout
    assert "balance (straight/left/right): train 4/2/2, test 4/2/2" in result.stdout
    assert "content hash" in result.stdout


def test_data_make_edges(tmp_path):
    result = run("data", "make", "edges", "-n", "20", "--out", tmp_path / "e.npz", "--json")
    assert result.exit_code == 0, result.output
    s = json.loads(result.stdout)
    assert s["inputs"] == 49 and s["outputs"] == 1
    assert sum(s["balance"]["train"].values()) == 20
    assert load_npz(tmp_path / "e.npz").n_train == 20


def test_unknown_scenario_lists_the_known_ones(tmp_path):
    result = run("data", "make", "moon_base", "--out", tmp_path / "x.npz")
    one_error(result, "moon_base", "conflicting_site2", "fenn_vegetation", "edges")
    assert not (tmp_path / "x.npz").exists()


@pytest.mark.parametrize("args, names", [
    (["-n", "0"], ["at least one exemplar"]),
    (["-n", "4", "--test-exemplars", "0"], ["at least one exemplar"]),
])  # fmt: skip
def test_data_make_bad_sizes(tmp_path, args, names):
    one_error(run("data", "make", "fenn_dirt", *args, "--out", tmp_path / "x.npz"), *names)


def test_data_make_unwritable_out(tmp_path):
    one_error(run("data", "make", "edges", "-n", "4", "--out", tmp_path / "no" / "x.npz"), "cannot write")


# --- data show -----------------------------------------------------------------------------------
def test_data_show_draws_a_png(tmp_path):
    assert run("data", "make", "conflicting_site2", "-n", "6", "--out", tmp_path / "d.npz").exit_code == 0
    result = run("data", "show", tmp_path / "d.npz", "--out", tmp_path / "d.png", "--n", "4", "--json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["exemplars"] == 4
    assert (tmp_path / "d.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_data_show_bad_files(tmp_path):
    one_error(run("data", "show", tmp_path / "missing.npz", "--out", tmp_path / "x.png"), "no such file")
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    one_error(run("data", "show", tmp_path / "bad.npz", "--out", tmp_path / "x.png"), "bad.npz", "not a readable")
    assert run("data", "make", "edges", "-n", "4", "--out", tmp_path / "e.npz").exit_code == 0
    one_error(run("data", "show", tmp_path / "e.npz", "--out", tmp_path / "x.png"), "retina", "range, colour")
    one_error(run("data", "show", tmp_path / "e.npz", "--out", tmp_path / "x.png", "--n", "0"), "--n")
    assert not (tmp_path / "x.png").exists()


# --- drive ---------------------------------------------------------------------------------------
def test_drive_a_monolith_against_drive_straight(nets):
    result = run("drive", nets["monolith"], "--cycles", "32", "--seed", "2", "--baseline", "straight", "--json")
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["net"]["kind"] == "monolith" and out["net"]["connections"] == 1924 * 3 + 3 * 11
    net, base = out["results"]
    assert (net["driver"], base["driver"]) == ("monolith", "straight")
    assert net["cycles"] == base["cycles"] == 32
    assert {"mean_deviation", "mean_min_distance", "collisions", "collisions_per_million"} <= set(net)
    assert (out["z"]["sample1"], out["z"]["sample2"]) == ("monolith", "straight")
    # the same figures as the library's drive of the same net
    ref = drive(load_driver(nets["monolith"]).policy, "conflicting_site2", 32, 2)
    assert net["mean_deviation"] == ref.mean_deviation and net["collisions"] == ref.collisions
    assert out["z"]["mean1"] == ref.mean_deviation


def test_drive_a_mammoth_bundle_with_the_ioda_and_a_picture(nets, tmp_path):
    png = tmp_path / "t.png"
    result = run("drive", nets["mammoth"], "--cycles", "16", "--baseline", "ioda", "--record", png)
    assert result.exit_code == 0, result.output
    for text in ("MAMMOTH range_fenn 1024-3-11 + colour_fenn 900-2-11", "Deviation", "Avg minimum distance",
                 "# of collisions", "ioda", "z = "):
        assert text in result.stdout
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_drive_without_baseline_reports_the_net_alone(nets):
    result = run("drive", nets["mammoth"], "--cycles", "16", "--scenario", "conflicting_random", "--json")
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert len(out["results"]) == 1 and out["z"] is None and out["scenario"] == "conflicting_random"


def test_drive_bad_input_is_one_error_line(nets):
    nets["garbage"].write_bytes(b"\x00" * 20)
    one_error(run("drive", nets["garbage"].with_name("missing.st")), "missing.st", "cannot read")
    one_error(run("drive", nets["garbage"]), "garbage.safetensors")
    one_error(run("drive", nets["fenn"]), "holds 1 net", "1024-3-11", "angel drive needs one monolith")
    one_error(run("drive", nets["two"]), "holds 2 nets")
    one_error(run("drive", nets["monolith"], "--scenario", "mars"), "unknown scenario", "conflicting_site2")
    one_error(run("drive", nets["monolith"], "--baseline", "oda"), "--baseline", "straight, ioda")
    one_error(run("drive", nets["monolith"], "--cycles", "0"), "--cycles")


def test_data_digits_makes_the_shipped_example_file(tmp_path):
    """``angel data digits`` (scikit-learn's bundled copy) makes exactly descriptors/examples/digits.npz."""
    out = tmp_path / "digits.npz"
    result = run("data", "digits", "--out", str(out))
    assert result.exit_code == 0, result.output
    made = load_npz(out)
    shipped = load_npz(Path(__file__).resolve().parents[2] / "descriptors" / "examples" / "digits.npz")
    assert made.content_hash() == shipped.content_hash() and made.content_hash() in result.output
    assert (made.n_train, made.n_test, made.n_inputs, made.n_outputs) == (896, 901, 64, 10)
    assert made.train_targets.sum(0).min() >= 87 and float(made.train_inputs.max()) == 1.0  # every class, pixels in [0, 1]
    other = run("data", "digits", "--out", str(tmp_path / "other.npz"), "--seed", "1")
    assert other.exit_code == 0 and load_npz(tmp_path / "other.npz").content_hash() != made.content_hash()
