"""The thesis's printed arithmetic against its architectures: exactly the real discrepancies flagged."""

from __future__ import annotations

from pathlib import Path

import pytest

from angel.descriptor import load
from angel.report import thesis_drive, thesis_experiment, thesis_experiments, thesis_stages

ROOT = Path(__file__).resolve().parents[3]

# every printed figure that does not follow: (experiment, section, figure) -> (computed, printed)
EXPECTED = {
    ("additive", "7.6.1.5", "monolith weight adjustments"): (10_158_750, 10_587_500),
    ("additive", "7.6.1.5", "Task Net weight adjustments"): (131_250, 120_750),
    ("additive", "7.6.1.5", "MAMMOTH weight adjustments"): (3_753_750, 3_743_250),
    ("additive", "7.7, Figure 46", "monolithic weight adjustments"): (10_158_750, 10.5e6),
    ("additive", "7.7, Figure 46", "time to train 25 monolithic networks"): (25.396875, 26.25),
    ("additive", "7.7, Figure 46", "time savings, hours"): (25.396875 - 9.384375 - 2, 14.25),
    ("conflicting_site2", "7.6.2.7", "MAMMOTH weight adjustments"): (1_926_250, 1.85e6),
    ("conflicting_site2", "7.7, Figure 46", "time savings, percent"): (86.0, 90),
    ("conflicting_site2", "7.7, Figure 46", "time savings, hours"): (52.003125 - 4.815625 - 2, 45),
    ("conflicting_random", "7.6.2.9.1", "monolith weight adjustments"): (23_220_000, 22_320_000),
    ("conflicting_random", "7.6.2.9.1", "Task Net weight adjustments"): (598_000, 621_000),
    ("conflicting_random", "7.6.2.9.1", "MAMMOTH weight adjustments"): (3_877_600, 3_900_600),
    ("conflicting_random", "7.7, Figure 46", "time savings, percent"): (100 * 43 / 55, 82),
    ("conflicting_random", "7.7, Figure 46", "time savings, hours"): (58.05 - 9.694 - 2, 45),
}


def test_exactly_the_real_discrepancies_are_flagged() -> None:
    found = {}
    for t in thesis_experiments():
        for c in t.discrepancies:
            found[(t.key, c.section, c.what)] = (c.computed, c.printed_value)
            assert c.note, f"{t.key} {c.what}: a flag says why"
    assert found.keys() == EXPECTED.keys()
    for key, (computed, printed) in EXPECTED.items():
        assert found[key][0] == pytest.approx(computed), key
        assert found[key][1] == pytest.approx(printed), key


def test_what_follows_is_not_flagged() -> None:
    road = thesis_experiment("road_obstacles")
    assert road is not None and road.discrepancies == []
    assert (road.monolith, road.mammoth_sequential) == (6_772_500, 4_427_500)
    assert road.ratio == pytest.approx(4_427_500 / 6_772_500) and road.slowest_fenn == "range_fenn"
    site2 = thesis_experiment("conflicting_site2")
    assert site2 is not None
    ok = {c.what for c in site2.checks if c.holds}
    assert {"hypothetical MAMMOTH", "hypothetical monolith 1924-7-11 x 1000", "Task Net connections",
            "monolith weight adjustments"} <= ok


def test_the_reasons_name_the_cause() -> None:
    additive = thesis_experiment("additive")
    random = thesis_experiment("conflicting_random")
    site2 = thesis_experiment("conflicting_site2")
    assert additive and random and site2
    notes = {c.what: c.note or "" for c in additive.discrepancies if c.section == "7.6.1.5"}
    assert "not a whole number" in notes["monolith weight adjustments"]
    assert "161 x 750" in notes["Task Net weight adjustments"] and "7 + 7 = 14" in notes["Task Net weight adjustments"]
    rnotes = {c.what: c.note or "" for c in random.discrepancies if c.section == "7.6.2.9.1"}
    assert "11,610" in rnotes["monolith weight adjustments"]
    assert "6 + 9" in rnotes["Task Net weight adjustments"] and "260" in rnotes["Task Net weight adjustments"]
    pct = next(c for c in site2.discrepancies if c.what == "time savings, percent")
    assert "overhead" in (pct.note or "") and "43 h" in (pct.note or "")


def test_figure_46_rows_recomputed() -> None:
    rows = {t.key: t.figure46 for t in thesis_experiments()}
    assert rows["road"] is not None and rows["road"].computed.monolith_hours == pytest.approx(16.93125)
    assert rows["conflicting_random"] is not None
    assert rows["conflicting_random"].computed.mammoth_weight_adjustments == 3_877_600
    assert rows["conflicting_random"].monolith_printed == "> 22 million"


def test_every_thesis_descriptor_maps_to_its_stages() -> None:
    for path in sorted((ROOT / "descriptors" / "thesis").glob("*.yaml")):
        loaded = load(path)
        refs = thesis_stages(loaded.descriptor.name)
        assert set(refs) <= set(loaded.descriptor.stages), path.name
        exp = thesis_experiment(loaded.descriptor.name)
        if exp is not None:
            assert {n.stage for n in exp.nets} <= set(loaded.descriptor.stages), path.name
    assert thesis_stages("figure4_range_fenn")["range_fenn"].hidden == 9
    assert thesis_experiment("road_coloured") is not None and thesis_experiment("edge_fenn") is None
    assert thesis_experiment(None) is None and thesis_stages("nope") == {}


def test_the_thesis_z_value_checks_out() -> None:
    (d,) = thesis_drive("conflicting_random")
    assert d.z == 35.35 and d.checks[0].holds and d.checks[0].computed == pytest.approx(35.35, abs=0.005)
    assert [r.driver for r in d.rows] == ["monolith", "mammoth", "ioda"]
    assert thesis_drive("x", ["conflicting_site2"])[0].rows[0].mean_deviation == 6.5
