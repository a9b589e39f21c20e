"""Several candidates against one baseline (issue 23): `smva stats --paired --candidates`, Holm over every
candidate and horizon, the nested JSON, and the report's figures of every model. THREE is a 3-model grid
whose McNemar counts are worked out by hand below."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest
from helpers.latex import assert_latex_compiles
from helpers.png import png_size
from helpers.records import PAIRED_JSON_KEYS, make_records
from typer.testing import CliRunner

from smolmamba_cli.analysis.spec import InferenceSpec
from smolmamba_cli.analysis.stats import summarize
from smolmamba_cli.cli import app
from smolmamba_cli.errors import UserError
from smolmamba_cli.report import latex, page
from smolmamba_cli.report.figures import overall_figure, suites_figure
from smolmamba_cli.report.formats import csv_rows, to_json
from smolmamba_cli.report.heatmap import plot_per_task
from smolmamba_cli.report.inference import comparison_table, suite_comparison_table

ROOT = Path(__file__).resolve().parent.parent
# `smva stats --db results.db.example --paired --by-suite --resamples 200 --json`, written by the code before
# --candidates existed (commit 319aab9): one candidate's JSON must stay byte for byte what it was.
GOLDEN = Path(__file__).resolve().parent / "data" / "example_paired_by_suite.json"
SMALL = InferenceSpec(resamples=200, seed=3)
MODELS = ("B0", "M1", "MLP")
SUITES = ("libero_goal", "libero_spatial")


def _wins(model, seed, suite, task, horizon, trial):
    """Trials 0-9 of every task. B0 succeeds on k < 5 everywhere. Per task, against B0:
    M1  N=1: k < 7         -> c = 2 (k = 5, 6)                 N=50: all k   -> c = 5
    MLP N=1: 1 <= k < 5    -> b = 1 (k = 0)                    N=50: 3 <= k < 8 -> b = 3, c = 3
    MLP is worse at N=1 on libero_spatial only by one more trial (k < 4 there: b = 2), so suites differ."""
    if model == "B0":
        return trial < 5
    if model == "M1":
        return trial < 7 if horizon == 1 else True
    if horizon == 1:
        return 1 <= trial < (4 if suite == "libero_spatial" else 5)
    return 3 <= trial < 8


THREE = make_records(
    models=MODELS, suites=SUITES, tasks=(0, 1), horizons=(1, 50), trials=tuple(range(10)), success=_wins
)
# Summed over 2 suites x 2 tasks, per horizon (b, c): M1 N=1 (0, 8), N=50 (0, 20); MLP N=1 (6, 0),
# N=50 (12, 12). Exact McNemar p = min(1, 2 * P(Binomial(b + c, 1/2) <= min(b, c))):
RAW = {
    ("M1", 1): 2 / 2**8,
    ("M1", 50): 2 / 2**20,
    ("MLP", 1): 2 / 2**6,
    ("MLP", 50): 1.0,
}
# Holm over the 4 tests as one family: sorted M1@50, M1@1, MLP@1, MLP@50, multiplied by 4, 3, 2, 1 and made
# monotone. Per candidate (the family it must not be) M1@1 would be 2/2**8 * 1 and M1@50 2/2**20 * 2.
HOLM = {
    ("M1", 50): 4 * 2 / 2**20,
    ("M1", 1): 3 * 2 / 2**8,
    ("MLP", 1): 2 * 2 / 2**6,
    ("MLP", 50): 1.0,
}


def _mcnemar(b: int, c: int) -> float:
    n = b + c
    return 1.0 if n == 0 else min(1.0, 2 * sum(math.comb(n, k) for k in range(min(b, c) + 1)) / 2**n)


def _holm(p: dict) -> dict:
    """Holm's step-down adjustment, written out again (not analysis.inference.holm)."""
    out, running = {}, 0.0
    for rank, key in enumerate(sorted(p, key=p.get)):
        running = max(running, min(1.0, (len(p) - rank) * p[key]))
        out[key] = running
    return out


@pytest.fixture(scope="module")
def three_db(db_of):
    return db_of(THREE)


def test_holm_runs_over_every_candidate_and_horizon():
    summary = summarize(THREE, SMALL, pair=("B0", "M1", "MLP"))
    assert summary.candidates == ["M1", "MLP"]
    for (cand, h), p in RAW.items():
        m = summary.comparisons[cand].mcnemar[h]
        assert m.p == pytest.approx(p, rel=1e-12)
        assert m.p_holm == pytest.approx(HOLM[(cand, h)], rel=1e-12), (cand, h)
    assert summary.comparisons["M1"].mcnemar[1].p_holm > summarize(THREE, SMALL, pair=("B0", "M1")).mcnemar[1].p_holm


def test_holm_by_suite_runs_over_every_candidate_suite_and_horizon():
    summary = summarize(THREE, SMALL, pair=("B0", "M1", "MLP"), by_suite=True)
    tests = {
        (cand, s, h): m
        for cand, c in summary.comparisons.items()
        for s, by_h in c.mcnemar_by_suite.items()
        for h, m in by_h.items()
    }
    assert len(tests) == 2 * 2 * 2
    raw = {key: _mcnemar(m.b, m.c) for key, m in tests.items()}
    assert (tests[("MLP", "libero_spatial", 1)].b, tests[("MLP", "libero_goal", 1)].b) == (4, 2)
    for key, adjusted in _holm(raw).items():
        assert tests[key].p == pytest.approx(raw[key], rel=1e-12)
        assert tests[key].p_holm == pytest.approx(adjusted, rel=1e-12), key
    note = suite_comparison_table(summary).notes[0]
    assert "Holm-adjusted over all 8 candidate, suite and horizon tests" in note


def test_a_candidate_reads_as_it_does_alone_but_for_holm():
    """Each candidate's differences, intervals and interaction are those of its own one-candidate comparison."""
    several = summarize(THREE, SMALL, pair=("B0", "M1", "MLP"))
    for cand in ("M1", "MLP"):
        alone = summarize(THREE, SMALL, pair=("B0", cand))
        mine = several.comparisons[cand]
        assert mine.paired == alone.paired and mine.interaction == alone.interaction
        assert mine.drop_difference == alone.drop_difference
        assert [(m.b, m.c, m.n_pairs, m.p) for m in mine.mcnemar.values()] == [
            (m.b, m.c, m.n_pairs, m.p) for m in alone.mcnemar.values()
        ]
    with pytest.raises(AttributeError, match="2 candidates"):
        several.paired  # noqa: B018 (one candidate's view refuses several, rather than show only one)


def test_json_nests_each_candidate_under_its_label():
    several = to_json(summarize(THREE, SMALL, pair=("B0", "M1", "MLP")))
    assert list(several) == PAIRED_JSON_KEYS
    for key in ("paired", "interaction", "mcnemar"):
        assert list(several[key]) == ["M1", "MLP"]
    alone = to_json(summarize(THREE, SMALL, pair=("B0", "MLP")))
    assert several["paired"]["MLP"] == alone["paired"] and several["interaction"]["MLP"] == alone["interaction"]
    assert list(several["mcnemar"]["MLP"]) == list(alone["mcnemar"]) == ["1", "50"]
    assert several["mcnemar"]["M1"]["50"]["p_holm"] == pytest.approx(HOLM[("M1", 50)], rel=1e-12)
    methods = several["methods"]
    assert methods["candidates"] == ["M1", "MLP"] and "candidate" not in methods
    assert methods["holm"] == "across candidates x horizons"
    by_suite = to_json(summarize(THREE, SMALL, pair=("B0", "M1", "MLP"), by_suite=True))
    assert list(by_suite["mcnemar_by_suite"]) == ["M1", "MLP"]
    assert list(by_suite["mcnemar_by_suite"]["M1"]) == ["libero_spatial", "libero_goal"]
    assert {
        r["model"] for r in csv_rows(summarize(THREE, SMALL, pair=("B0", "M1", "MLP"))) if r["table"] == "mcnemar"
    } == {
        "M1-B0",
        "MLP-B0",
    }


def test_one_candidate_json_is_byte_identical_to_before(tmp_path):
    db = tmp_path / "results.db"
    shutil.copyfile(ROOT / "results.db.example", db)
    args = ["stats", "--db", str(db), "--paired", "--by-suite", "--resamples", "200", "--json"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert result.stdout == GOLDEN.read_text()


def test_the_tables_gain_a_column_or_block_per_candidate():
    summary = summarize(THREE, SMALL, pair=("B0", "M1", "MLP"))
    table = comparison_table(summary)
    assert [c.label.text for c in table.columns[:2]] == ["Candidate", "Comparison"]
    labels = [row[0].text for section in table.sections for row in section]
    assert labels == ["M1", "M1", "M1", "MLP", "MLP", "MLP"]  # two horizons and the drop row each
    assert "Holm-adjusted over all 4 candidate and horizon tests" in " ".join(table.notes)
    one = comparison_table(summarize(THREE, SMALL, pair=("B0", "M1")))
    assert one.columns[0].label.text == "Comparison" and "over the 2 horizons" in " ".join(one.notes)


def test_several_candidates_latex_compiles(tmp_path):
    tex = latex.render(summarize(THREE, SMALL, pair=("B0", "M1", "MLP"), by_suite=True))
    assert "Candidate & Comparison & candidate$-$B0 [95\\% CI]" in tex and "Candidate & Suite & Horizon" in tex
    (tmp_path / "tables.tex").write_text(tex)
    assert_latex_compiles(tmp_path, "tables.tex")


def test_cli_candidates(three_db):
    base = ["stats", "--db", three_db, "--paired", "--resamples", "200", "--seed", "3"]
    result = CliRunner().invoke(app, [*base, "--candidates", "M1,MLP", "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert list(out["paired"]) == ["M1", "MLP"]
    assert out["mcnemar"]["MLP"]["1"]["p_holm"] == pytest.approx(HOLM[("MLP", 1)], rel=1e-12)
    # --baseline/--candidate as before: the top-level keys of one candidate.
    one = json.loads(CliRunner().invoke(app, [*base, "--candidate", "MLP", "--json"]).stdout)
    assert list(one["paired"]) == ["1", "50"] and one["methods"]["candidate"] == "MLP"
    text = CliRunner().invoke(app, [*base, "--candidates", "M1,MLP", "--format", "markdown"]).stdout
    assert "| M1−B0 [95% CI] | MLP−B0 [95% CI] |" in text and "| gap M1 | gap MLP |" in text


@pytest.mark.parametrize(
    "args, message",
    [
        (["--candidates", "M1,MLP"], "--candidates needs --paired"),
        (["--paired", "--candidates", "M1,M1"], "--candidates names M1 twice"),
        (["--paired", "--candidates", "B0,M1"], "--candidates names the baseline B0"),
        (["--paired", "--candidate", "MLP", "--candidates", "M1"], "give --candidate or --candidates, not both"),
        (["--paired", "--candidates", "M1,XX"], "paired comparison needs XX, not in the selected data"),
        (["--robustness", "--candidates", "M1,MLP"], "--robustness compares one --candidate, not --candidates"),
        (["--sequential", "--candidates", "M1,MLP"], "--sequential compares one --candidate, not --candidates"),
    ],
)
def test_cli_refuses_bad_candidates(three_db, args, message):
    result = CliRunner().invoke(app, ["stats", "--db", three_db, *args])  # main() makes it one line, exit 2
    assert isinstance(result.exception, UserError) and message in str(result.exception), result.output


def test_summarize_refuses_a_repeated_label():
    with pytest.raises(UserError, match="M1 named more than once"):
        summarize(THREE, SMALL, pair=("B0", "M1", "M1"))


def test_every_model_has_a_line_on_one_figure():
    summary = summarize(THREE, SMALL, pair=("B0", "M1", "MLP"))
    for fig in (overall_figure(summary), suites_figure(summary)):
        for ax in fig.axes:
            assert [line.get_label() for line in ax.get_lines()] == list(MODELS)
        assert [t.get_text() for t in fig.legends[0].get_texts()] == list(MODELS)


def test_report_compares_every_candidate_and_draws_every_model(three_db, tmp_path):
    opts = page.ReportOptions(db=three_db, candidates=["M1", "MLP"], spec=SMALL)
    report = page.build(opts, tmp_path)
    tests = next(t for t in report.tables if t.name == "tests")
    assert {row[0].text for section in tests.sections for row in section} == {"M1", "MLP"}
    assert "--candidates M1,MLP" in report.tables_command
    assert all("--candidates M1,MLP" in f.command for f in report.figures[:3])
    # The heatmap holds every model's columns and a difference panel per candidate: wider than with one.
    wide = png_size(tmp_path / "success_per_task.png")[0]
    one = plot_per_task(summarize(THREE, SMALL), {}, tmp_path / "one.png", ("B0", "M1"))
    assert wide > png_size(one)[0] + 100


def test_plot_candidates(three_db, tmp_path):
    out = tmp_path / "figures"
    args = ["plot", "--db", three_db, "--candidates", "M1,MLP", "--per-task", "--out", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.glob("*.png")) == [
        "success_per_task.png",
        "success_vs_horizon.png",
        "success_vs_horizon_per_suite.png",
    ]
    both = CliRunner().invoke(app, [*args, "--candidate", "M1"])
    assert "give --candidate or --candidates, not both" in str(both.exception)
