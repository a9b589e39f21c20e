"""smolmamba_cli.report.tables, the one table model every renderer draws; the paper's tables in it (report.paper)."""

from __future__ import annotations

from helpers.records import hand_records

from smolmamba_cli.analysis.spec import InferenceSpec
from smolmamba_cli.analysis.stats import summarize
from smolmamba_cli.report.paper import horizon_table, suite_table
from smolmamba_cli.report.tables import Drop, Horizon, Mean, MeanStd, Signed, Text, plain


def test_horizon_table_cells_and_bold():
    table = horizon_table(summarize(hand_records(), InferenceSpec(resamples=2_000, seed=1), pair=("B0", "M1")))
    assert [plain(c.label) for c in table.columns] == ["Horizon", "B0", "M1", "M1−B0 [95% CI]"]
    rows, (drop,) = table.sections
    assert rows[1][:3] == [Horizon(50), MeanStd(40.625, 3.125, False), MeanStd(62.5, 0.0, True)]
    assert rows[1][3] == Signed(21.875, (15.625, 25.0))
    assert drop == [Drop(1, 50), Mean(40.625, False), Mean(15.625, True), Signed(-25.0)]  # the smallest drop wins
    assert "over the 4 tasks" in table.notes[0] and table.caption == "mean ± std over 2 seeds (ddof=0)"


def test_suite_table_groups_and_average_row():
    table = suite_table(summarize(hand_records(), InferenceSpec(resamples=100, seed=1), pair=("B0", "M1")))
    assert [(plain(g.label) if g.label else None, g.span, g.rule) for g in table.groups] == [
        (None, 1, False),
        ("N=1", 2, True),
        ("N=50", 2, True),
        ("gap", 1, False),
    ]
    assert table.group_of(3).label == Horizon(50) and table.columns[-1].label == Horizon(50, at=True)
    suites, (average,) = table.sections
    assert [row[0] for row in suites] == [Text("Spatial"), Text("Goal")]
    assert suites[0][1].bold and suites[0][2].bold  # a tie is bold on both sides
    assert [plain(c) for c in average] == ["Average", "81.2", "78.1", "40.6", "62.5", "+21.9"]
    assert table.notes == ["Gap: M1 minus B0 at N=50."] and table.wide


def test_a_single_model_is_never_bold_and_missing_cells_are_none():
    records = [r for r in hand_records() if r.model == "M1" and (r.suite, r.horizon) != ("libero_goal", 50)]
    table = suite_table(summarize(records))
    cells = [c for section in table.sections for row in section for c in row[1:]]
    assert None in cells and not any(getattr(c, "bold", False) for c in cells)
    assert plain(None) == "—"
