"""Weight-adjustment accounting, checked against the thesis's per-net figures (chapter 7).

Every expected number below is the thesis's own per-net figure; each is recomputed here from the
architecture and epochs alone. Totals the thesis got wrong are deliberately not encoded.
"""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mammoth_core.accounting import (
    MammothCost,
    NetCost,
    connections,
    mammoth_cost,
    net_cost,
    parameters,
    parse_net_epochs,
    weight_adjustments,
)
from mammoth_core.exceptions import SpecError
from mammoth_core.spec import MLPSpec


def net(text: str) -> MLPSpec:
    return MLPSpec.parse(text)


# --- counts -------------------------------------------------------------------------------------


def test_connections_as_the_thesis_counts():
    assert connections([1924, 7, 11]) == 13_545
    assert connections([12, 10, 11]) == 230
    assert connections([1024, 7, 11]) == 7_245
    assert connections([12, 7, 11]) == 161
    assert connections([1924, 5, 11]) == 9_675


def test_parameters_add_one_bias_per_non_input_unit():
    assert parameters([1924, 7, 11]) == 13_545 + 7 + 11
    assert parameters([2, 3]) == 6 + 3


def test_mlpspec_and_sequence_agree():
    spec = net("1924-7-11")
    assert connections(spec) == connections((1924, 7, 11)) == spec.connections
    assert parameters(spec) == spec.parameters
    assert weight_adjustments(spec, 500) == weight_adjustments([1924, 7, 11], 500)


def test_counts_match_torch_linear_layers():
    # oracle: the same layers as torch builds them
    torch = pytest.importorskip("torch")
    layers = [1924, 7, 11]
    linears = [torch.nn.Linear(a, b) for a, b in zip(layers, layers[1:])]
    assert connections(layers) == sum(m.weight.numel() for m in linears)
    assert parameters(layers) == sum(p.numel() for m in linears for p in m.parameters())


def test_counts_are_exact_python_ints_for_huge_nets():
    layers = [10**12, 10**12, 3]
    assert connections(layers) == 10**24 + 3 * 10**12
    assert weight_adjustments(layers, 10**9) == (10**24 + 3 * 10**12) * 10**9


@pytest.mark.parametrize(
    ("layers", "epochs", "expected"),
    [
        ("1024-7-11", 600, 4_347_000),  # range FeNN, road-obstacle experiment
        ("12-7-11", 500, 80_500),  # its Task Net
        ("1924-7-11", 500, 6_772_500),  # its monolith
        ("1924-5-11", 2_150, 20_801_250),  # monolith, 1st simulated conflicting obstacles
        ("12-10-11", 500, 115_000),  # its Task Net
        ("900-6-11", 600, 3_279_600),  # colour FeNN, 2nd simulated conflicting obstacles
        ("1024-9-11", 250, 2_328_750),  # its range FeNN
        ("1024-7-11", 1_000, 7_245_000),  # hypothetical: every net 1000 epochs
        ("14-10-11", 1_000, 250_000),  # hypothetical Task Net (7 + 7 hidden units in)
        ("1924-7-11", 1_000, 13_545_000),  # hypothetical monolith
    ],
)
def test_thesis_per_net_figures(layers: str, epochs: int, expected: int):
    assert weight_adjustments(net(layers), epochs) == expected


@pytest.mark.parametrize(
    "layers", [[], [5], [5, 0, 3], [5, -1, 3], [0, 3], [5, 2.5, 3], [5, True, 3], "1924-7-11"]
)
def test_nonsense_layers_are_spec_errors(layers):
    with pytest.raises(SpecError):
        connections(layers)
    with pytest.raises(SpecError):
        parameters(layers)


@pytest.mark.parametrize("epochs", [-1, 2.5, "500", None])
def test_bad_epochs_are_spec_errors(epochs):
    with pytest.raises(SpecError):
        weight_adjustments([3, 2, 1], epochs)


def test_zero_epochs_cost_nothing():
    assert weight_adjustments([3, 2, 1], 0) == 0


def test_net_cost_row():
    row = net_cost(net("1924-7-11"), 500, "monolith")
    assert row == NetCost("monolith", "1924-7-11", 500, 13_545, 13_563, 6_772_500)
    assert row.to_dict() == {
        "role": "monolith",
        "net": "1924-7-11",
        "epochs": 500,
        "connections": 13_545,
        "parameters": 13_563,
        "weight_adjustments": 6_772_500,
    }
    assert net_cost([2, 3], 4).role == "net"


# --- MAMMOTH ------------------------------------------------------------------------------------


def road_obstacles() -> MammothCost:
    """Chapter 7's road-obstacle experiment: range and colour FeNNs, Task Net, monolith."""
    return mammoth_cost(
        [(net("1024-7-11"), 600), (net("900-5-11"), 400)],
        (net("12-7-11"), 500),
        monolith=(net("1924-7-11"), 500),
    )


def test_road_obstacle_experiment():
    cost = road_obstacles()
    assert cost.slowest_fenn.net == "1024-7-11"
    assert cost.slowest_fenn.weight_adjustments == 4_347_000
    assert cost.task_net.weight_adjustments == 80_500
    assert cost.mammoth_sequential == 4_427_500
    assert cost.mammoth_total == 4_347_000 + 4_555 * 400 + 80_500
    assert cost.monolith == 6_772_500
    assert cost.ratio == pytest.approx(0.65, abs=0.005)
    assert cost.ratio == 4_427_500 / 6_772_500
    assert [c.role for c in cost.nets] == ["fenn", "fenn", "tasknet", "monolith"]


def test_road_obstacle_to_dict():
    d = road_obstacles().to_dict()
    assert d["mammoth_sequential"] == 4_427_500
    assert d["mammoth_total"] == 6_249_500
    assert d["monolith"] == 6_772_500
    assert d["ratio"] == 4_427_500 / 6_772_500
    assert d["slowest_fenn"] == "1024-7-11"
    assert d["additional_inputs"] == 0
    assert [f["weight_adjustments"] for f in d["fenns"]] == [4_347_000, 1_822_000]
    assert d["task_net"]["connections"] == 161
    assert d["monolith_net"]["connections"] == 13_545


def test_hypothetical_every_net_1000_epochs():
    cost = mammoth_cost(
        [(net("1024-7-11"), 1000), (net("900-7-11"), 1000)],
        (net("14-10-11"), 1000),  # 14 inputs: 7 + 7 hidden units
        monolith=(net("1924-7-11"), 1000),
    )
    assert cost.mammoth_sequential == 7_245_000 + 250_000 == 7_495_000
    assert cost.monolith == 13_545_000


def test_second_conflicting_obstacle_fenns():
    cost = mammoth_cost(
        [(net("900-6-11"), 600), (net("1024-9-11"), 250)],
        (net("15-10-11"), 2300),  # 6 + 9 hidden units in
    )
    assert [f.weight_adjustments for f in cost.fenns] == [3_279_600, 2_328_750]
    # the colour FeNN is the slower one here, though the range FeNN has more inputs
    assert cost.slowest_fenn.net == "900-6-11"
    assert cost.monolith is None and cost.ratio is None
    assert cost.to_dict()["monolith_net"] is None


def test_additional_inputs_widen_the_task_net():
    cost = mammoth_cost(
        [(net("1024-7-11"), 600), (net("900-5-11"), 400)], (net("15-7-11"), 500), None, 3
    )
    assert cost.task_net.connections == 15 * 7 + 7 * 11
    assert cost.additional_inputs == 3


def test_task_net_input_mismatch_names_the_numbers():
    with pytest.raises(SpecError) as err:
        mammoth_cost([(net("900-5-11"), 400), (net("1024-7-11"), 600)], (net("14-7-11"), 500))
    assert str(err.value) == (
        "Task Net 14-7-11 has 14 inputs but the FeNNs give 5 + 7 = 12 hidden units "
        "(+0 additional inputs)"
    )


def test_task_net_input_mismatch_counts_additional_inputs():
    with pytest.raises(SpecError, match=r"12 hidden units \(\+1 additional inputs\)"):
        mammoth_cost(
            [(net("900-5-11"), 400), (net("1024-7-11"), 600)], (net("12-7-11"), 500), None, 1
        )


def test_fenn_without_hidden_layer_is_an_error():
    with pytest.raises(SpecError, match="FeNN 900-11 has no hidden layer"):
        mammoth_cost([(net("900-11"), 400)], (net("11-5-11"), 500))


def test_fenn_uses_its_last_hidden_layer():
    cost = mammoth_cost([(net("900-20-6-11"), 400)], (net("6-5-11"), 500))
    assert cost.task_net.connections == 6 * 5 + 5 * 11


@pytest.mark.parametrize(
    ("fenns", "task", "extra"),
    [
        ([], ("3-2-1", 5), 0),
        ([("4-3-2", 5)], ("3-2-1", 5), -1),
        ([("4-3-2", -5)], ("3-2-1", 5), 0),
        ([("4-3-2", 5)], ("3-2-1", -5), 0),
    ],
)
def test_mammoth_nonsense_is_spec_error(fenns, task, extra):
    with pytest.raises(SpecError):
        mammoth_cost([(net(s), e) for s, e in fenns], (net(task[0]), task[1]), None, extra)


# --- NET:EPOCHS ---------------------------------------------------------------------------------


def test_parse_net_epochs():
    assert parse_net_epochs("1024-7-11:600") == (net("1024-7-11"), 600)
    assert parse_net_epochs("1024-7-11", 500) == (net("1024-7-11"), 500)
    assert parse_net_epochs("1024-7-11:600", 500) == (net("1024-7-11"), 600)  # colon wins


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("1024-7-11", "missing epochs"),
        ("1024-7-11:", "cannot read epochs"),
        ("1024-7-11:six", "cannot read epochs"),
        ("1024-7-11:6:7", "cannot read epochs"),
        ("1024-7-11:-6", "cannot be negative"),
        ("1024-seven-11:6", "cannot read layer sizes"),
        ("1024:6", "at least an input and an output"),
    ],
)
def test_parse_net_epochs_errors(text: str, match: str):
    with pytest.raises(SpecError, match=match):
        parse_net_epochs(text)


# --- properties ---------------------------------------------------------------------------------

sizes = st.integers(min_value=1, max_value=2_000)
epoch_counts = st.integers(min_value=0, max_value=10_000)
any_layers = st.lists(sizes, min_size=2, max_size=5)


@given(any_layers, epoch_counts, epoch_counts, st.integers(min_value=0, max_value=50))
def test_weight_adjustments_are_linear_in_epochs(layers, a, b, k):
    assert weight_adjustments(layers, a + b) == (
        weight_adjustments(layers, a) + weight_adjustments(layers, b)
    )
    assert weight_adjustments(layers, k * a) == k * weight_adjustments(layers, a)
    assert weight_adjustments(layers, 1) == connections(layers)


fenn_layers = st.lists(sizes, min_size=3, max_size=5)  # at least one hidden layer


@st.composite
def mammoth_nets(draw):
    fenns = draw(st.lists(st.tuples(fenn_layers, epoch_counts), min_size=1, max_size=6))
    extra = draw(st.integers(min_value=0, max_value=50))
    task_tail = draw(st.lists(sizes, min_size=1, max_size=3))
    task_inputs = sum(layers[-2] for layers, _ in fenns) + extra
    task = (MLPSpec((task_inputs, *task_tail)), draw(epoch_counts))
    monolith = draw(st.none() | st.tuples(any_layers.map(MLPSpec), epoch_counts))
    return [(MLPSpec(tuple(l)), e) for l, e in fenns], task, monolith, extra


@given(mammoth_nets())
def test_sequential_between_task_net_and_total(nets):
    fenns, task, monolith, extra = nets
    cost = mammoth_cost(fenns, task, monolith, extra)
    task_cost = weight_adjustments(*task)
    assert task_cost <= cost.mammoth_sequential <= cost.mammoth_total
    assert cost.mammoth_total == sum(weight_adjustments(*f) for f in fenns) + task_cost
    assert all(f.weight_adjustments <= cost.slowest_fenn.weight_adjustments for f in cost.fenns)
    if monolith is None or weight_adjustments(*monolith) == 0:
        assert cost.ratio is None
    else:
        assert cost.ratio == cost.mammoth_sequential / weight_adjustments(*monolith)
