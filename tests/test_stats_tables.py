"""The tables of the paired tests and of the rates' intervals (report.inference), and their `smva stats` options."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from helpers.latex import assert_latex_compiles
from helpers.records import hand_records
from scipy.stats import binomtest
from typer.testing import CliRunner

from smolmamba_cli.analysis.selection import summarize_selection
from smolmamba_cli.analysis.spec import InferenceSpec
from smolmamba_cli.analysis.stats import summarize
from smolmamba_cli.cli import app
from smolmamba_cli.report.inference import (
    comparison_table,
    per_task_table,
    pooled_table,
    suite_comparison_table,
    summary_tables,
)
from smolmamba_cli.report.latex import render
from smolmamba_cli.report.paper import horizon_table
from smolmamba_cli.report.tables import Count, Drop, Horizon, PValue, Rate, Signed, Text, plain


@pytest.fixture(scope="module")
def summary():
    return summarize(
        hand_records(), InferenceSpec(resamples=10_000, seed=7), pair=("B0", "M1"), by_suite=True, per_task=True
    )


def test_comparison_table_rows(summary):
    table = comparison_table(summary)
    assert [plain(c.label) for c in table.columns] == ["Comparison", "M1−B0 [95% CI]", "b", "c", "pairs", "p", "p Holm"]
    rows, (drop,) = table.sections
    m = summary.mcnemar[50]
    assert rows[1] == [
        Horizon(50),
        Signed(21.875, (15.625, 25.0)),
        Count(0),
        Count(7),
        Count(32),
        PValue(m.p),
        PValue(m.p_holm),
    ]
    assert drop == [Drop(1, 50), Signed(-25.0, (-34.375, -15.625)), None, None, None, PValue(0.125), None]
    text = " ".join(table.notes)
    for named in (
        "percentile bootstrap over tasks",
        "10,000 resamples, seed 7",
        "i-th seed",
        "Holm-adjusted over the 2",
        "all 16 sign patterns",
    ):
        assert named in text


def test_p_values_print_with_a_floor():
    assert [plain(PValue(p)) for p in (0.5, 0.0123, 0.00099)] == ["0.500", "0.012", "<0.001"]
    assert plain(Rate(81.25, 70.1, 89.0)) == "81.2 [70.1, 89.0]" and plain(Count(12)) == "12"


def test_suite_comparison_table(summary):
    table = suite_comparison_table(summary)
    assert [row[0] for section in table.sections for row in section] == [Text("Spatial")] * 2 + [Text("Goal")] * 2
    assert "over the 4 suite and horizon tests" in table.notes[0]


def test_pooled_and_per_task_tables(summary):
    pooled = pooled_table(summary)
    assert pooled.title == "Pooled success rate (%) with Wilson score 95% intervals"
    _, (overall,) = pooled.sections
    assert overall[0] == Text("All tasks") and overall[3].value == 40.625  # B0 at N=50: 13 of 32
    assert overall[3].low == pytest.approx(100 * 0.2551, abs=0.01)
    per_task = per_task_table(summary)
    assert [row[0] for section in per_task.sections for row in section] == [
        Text("Spatial 0"),
        Text("Spatial 1"),
        Text("Goal 0"),
        Text("Goal 1"),
    ]
    ci = binomtest(5, 8).proportion_ci(0.95, method="wilson")  # B0, goal task 1, N=1: 2 + 3 of 8 trials
    assert per_task.sections[1][1][1] == Rate(62.5, pytest.approx(100 * ci.low), pytest.approx(100 * ci.high))


def test_exact_intervals_are_wider():
    wilson = summarize(hand_records()).pooled_overall["B0"][50]
    exact = summarize(hand_records(), InferenceSpec(interval="exact")).pooled_overall["B0"][50]
    assert exact.low < wilson.low and exact.high > wilson.high


def test_summary_tables_follow_the_options(summary):
    assert [t.name for t in summary_tables(summary)] == ["horizon", "grid", "tests", "suitetests", "pooled", "pertask"]
    assert [t.name for t in summary_tables(summarize(hand_records()))] == ["horizon", "grid", "pooled"]
    tex = render(summary)
    for label in ("tab:tests", "tab:suitetests", "tab:pooled", "tab:pertask"):
        assert f"\\label{{{label}}}" in tex
    assert r"$N{=}1 \rightarrow 50$ drop & $-25.0$ $[-34.4, -15.6]$ & -- & -- & -- & $0.125$ & -- \\" in tex


def _json(db, *args) -> dict:
    result = CliRunner().invoke(app, ["stats", "--db", db, "--json", *args])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


# Every inference option at a non-default value: stats --json and export stats must both carry them.
INFERENCE_OPTIONS = ["--paired", "--seed", "3", "--bootstrap", "tasks+seeds", "--by-suite", "--per-task"]
INFERENCE_OPTIONS += ["--interval", "exact", "--ci", "0.9"]


def test_cli_options_reach_the_json(hand_db):
    out = _json(hand_db, *INFERENCE_OPTIONS)
    assert out["interaction"]["1-50"]["bootstrap"] == "tasks+seeds"
    assert out["methods"]["bootstrap"] == "tasks+seeds" and out["methods"]["seed"] == 3
    assert out["methods"]["interval"] == "exact" and out["methods"]["level"] == 0.9
    assert set(out["mcnemar_by_suite"]) == {"libero_spatial", "libero_goal"}
    task = out["per_task"]["M1"]["libero_goal"]["1"]["50"]
    assert (task["successes"], task["trials"], task["rate"]) == (3, 8, 37.5)
    assert {seed: t["successes"] for seed, t in task["seeds"].items()} == {"0": 1, "1": 2}
    ci = binomtest(3, 8).proportion_ci(0.9, method="exact")
    assert (task["low"], task["high"]) == pytest.approx((100 * ci.low, 100 * ci.high))
    export = CliRunner().invoke(
        app,
        ["export", "stats", "--db", hand_db, *INFERENCE_OPTIONS],
    )
    assert json.loads(export.stdout) == out


def test_cli_tables_name_their_methods(hand_db):
    result = CliRunner().invoke(
        app, ["stats", "--db", hand_db, "--paired", "--seed", "7", "--bootstrap", "tasks+seeds"]
    )
    assert result.exit_code == 0, result.output
    text = " ".join(result.stdout.split())
    assert "Paired comparison, M1 vs B0" in text and "two-level percentile bootstrap" in text
    assert "10,000 resamples, seed 7" in text and "Wilson score 95% intervals" in text


@pytest.mark.parametrize(
    "args, message",
    [
        (["--interaction", "1,50"], "--interaction needs --paired"),
        (["--paired", "--interaction", "50,1"], "needs A < B"),
        (["--paired", "--interaction", "1"], "needs two horizons"),
        (["--paired", "--bootstrap", "seeds"], "--bootstrap must be one of tasks, tasks.seeds .got 'seeds'."),
        (["--interval", "agresti"], "--interval must be one of wilson, exact .got 'agresti'."),
        (["--by-suite"], "--by-suite needs --paired"),
    ],
)
def test_cli_bad_options(hand_db, args, message):
    from smolmamba_cli.errors import UserError

    with pytest.raises(UserError, match=message):
        CliRunner().invoke(app, ["stats", "--db", hand_db, *args], catch_exceptions=False)


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex not installed (texlive-latex-recommended)")
def test_every_table_compiles_with_pdflatex(tmp_path, summary):
    (tmp_path / "tables.tex").write_text(render(summary))
    assert_latex_compiles(tmp_path, "tables.tex")


def _drop_rows(text: str, label: str, sep: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip(" │\\").split(sep)] for line in text.splitlines() if label in line]


def test_the_drop_difference_is_one_number_in_both_tables(tmp_path):
    # On the example database it is -7.75 in exact arithmetic: differencing the two drops gave
    # -7.750000000000001 and printed -7.8 in Table 1, where the paired table's interaction printed -7.7.
    db = tmp_path / "example.db"
    shutil.copy(Path(__file__).resolve().parent.parent / "results.db.example", db)
    terminal = CliRunner().invoke(app, ["stats", "--db", str(db), "--paired"])
    latex = CliRunner().invoke(app, ["stats", "--db", str(db), "--paired", "--format", "latex"])
    assert terminal.exit_code == 0 and latex.exit_code == 0, terminal.output + latex.output
    for text, label, sep in ((terminal.stdout, "N=1→50 drop", "│"), (latex.stdout, r"50$ drop", "&")):
        table1, tests = _drop_rows(text, label, sep)
        assert len(table1) == 4 and tests[1].startswith(table1[3] + " ")
        assert table1[3].strip("$") in ("-7.7", "-7.8")
    summary = summarize_selection(db, pair=("B0", "M1"))[0]
    assert horizon_table(summary).sections[1][0][3] == Signed(summary.interaction[(1, 50)].diff)
    assert "mean over the 40 tasks of each task's M1 drop minus its B0 drop" in horizon_table(summary).notes[1]
