"""``angel count``: weights and weight adjustments for one net, or a MAMMOTH net vs a monolith."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from angel.cli import app

runner = CliRunner()

ROAD_OBSTACLES = [
    "--fenn", "1024-7-11:600",
    "--fenn", "900-5-11:400",
    "--task", "12-7-11:500",
    "--monolith", "1924-7-11:500",
]  # fmt: skip


def count(*args: str):
    return runner.invoke(app, ["count", *args])


def test_single_net_json():
    result = count("1924-7-11", "--epochs", "500", "--json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout) == {
        "net": "1924-7-11",
        "epochs": 500,
        "connections": 13_545,
        "parameters": 13_563,
        "weight_adjustments": 6_772_500,
    }


def test_net_colon_epochs_overrides_epochs():
    result = count("1924-5-11:2150", "--epochs", "500", "--json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["weight_adjustments"] == 20_801_250


def test_several_nets_json_is_a_list():
    result = count("1924-7-11", "12-10-11", "-e", "500", "--json")
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)
    assert [r["weight_adjustments"] for r in rows] == [6_772_500, 115_000]


def test_mammoth_json():
    result = count(*ROAD_OBSTACLES, "--json")
    assert result.exit_code == 0, result.output
    d = json.loads(result.stdout)
    assert [(f["net"], f["connections"], f["weight_adjustments"]) for f in d["fenns"]] == [
        ("1024-7-11", 7_245, 4_347_000),
        ("900-5-11", 4_555, 1_822_000),
    ]
    assert (d["task_net"]["connections"], d["task_net"]["weight_adjustments"]) == (161, 80_500)
    assert d["monolith_net"]["weight_adjustments"] == 6_772_500
    assert d["mammoth_sequential"] == 4_427_500
    assert d["mammoth_total"] == 6_249_500
    assert d["monolith"] == 6_772_500
    assert d["ratio"] == pytest.approx(0.6537, abs=1e-4)


def test_mammoth_without_monolith_has_no_ratio():
    result = count("--fenn", "900-6-11:600", "--fenn", "1024-9-11:250", "--task", "15-10-11:2300",
                   "--json")  # fmt: skip
    assert result.exit_code == 0, result.output
    d = json.loads(result.stdout)
    assert [f["weight_adjustments"] for f in d["fenns"]] == [3_279_600, 2_328_750]
    assert d["monolith"] is None and d["ratio"] is None


def test_additional_inputs():
    result = count("--fenn", "1024-7-11:600", "--fenn", "900-5-11:400", "--task", "14-7-11:500",
                   "--additional-inputs", "2", "--json")  # fmt: skip
    assert result.exit_code == 0, result.output
    d = json.loads(result.stdout)
    assert d["additional_inputs"] == 2
    assert d["task_net"]["connections"] == 14 * 7 + 7 * 11


def test_mammoth_table():
    result = count(*ROAD_OBSTACLES)
    assert result.exit_code == 0, result.output
    out = result.stdout
    for text in ["1024-7-11", "900-5-11", "12-7-11", "1924-7-11", "4,347,000", "1,822,000",
                 "80,500", "6,772,500", "4,427,500", "6,249,500", "65.4%", "slowest"]:  # fmt: skip
        assert text in out
    assert "{" not in out


def test_single_net_table():
    result = count("1924-7-11", "--epochs", "500")
    assert result.exit_code == 0, result.output
    assert "13,545" in result.stdout and "6,772,500" in result.stdout


@pytest.mark.parametrize(
    ("args", "names"),
    [
        (["1924-seven-11", "--epochs", "500"], ["1924-seven-11", "layer sizes"]),
        (["1924-7-11"], ["missing epochs", "--epochs"]),
        (["1924-7-11:abc"], ["1924-7-11:abc", "epochs"]),
        (["1924-7-11", "--epochs", "-5"], ["epochs", "negative"]),
        (["--fenn", "1024-7-11", "--task", "12-7-11:500"], ["--fenn", "missing epochs"]),
        (["--fenn", "1024-7-11:600", "--fenn", "900-5-11:400", "--task", "14-7-11:500"],
         ["Task Net 14-7-11 has 14 inputs", "7 + 5 = 12 hidden units", "+0 additional"]),
        (["1924-7-11", "--epochs", "500", "--fenn", "1024-7-11:600"], ["positional", "--fenn"]),
        (["--fenn", "1024-7-11:600"], ["--task"]),
        (["--task", "7-7-11:600"], ["--fenn"]),
        (["--fenn", "1024-11:600", "--task", "11-7-11:600"], ["no hidden layer"]),
        (["--fenn", "1024-7-11:6", "--task", "7-7-11:6", "--epochs", "5"], ["--epochs"]),
        (["--additional-inputs", "2"], ["--additional-inputs"]),
        ([], ["nothing to count"]),
    ],
)  # fmt: skip
def test_bad_input_is_one_error_line(args: list[str], names: list[str]):
    result = count(*args)
    assert result.exit_code == 2
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    for name in names:
        assert name in lines[0]
    assert "Traceback" not in result.output
