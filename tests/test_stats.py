"""smolmamba_cli.analysis.stats and `smva stats`, checked against numbers worked out by hand below."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers.cli import smva as _smva
from helpers.records import HAND_TABLE, PAIRED_JSON_KEYS, hand_records
from typer.testing import CliRunner

from smolmamba_cli.analysis.inference import bootstrap_ci
from smolmamba_cli.analysis.selection import Selection, select_records, summarize_selection
from smolmamba_cli.analysis.spec import InferenceSpec
from smolmamba_cli.analysis.stats import summarize, task_rates
from smolmamba_cli.cli import app
from smolmamba_cli.errors import UserError
from smolmamba_cli.results.records import RolloutRecord

# HAND_TABLE (helpers.records) by hand (rates in %, per seed = mean over the seed's tasks, std over seeds with ddof=0):
#   B0 N=1:  spatial seeds {87.5, 75}   -> 81.25 +- 6.25   goal {75, 87.5}   -> 81.25 +- 6.25
#            overall {81.25, 81.25}     -> 81.25 +- 0
#   B0 N=50: spatial {37.5, 50}         -> 43.75 +- 6.25   goal {37.5, 37.5} -> 37.5 +- 0
#            overall {37.5, 43.75}      -> 40.625 +- 3.125
#   M1 N=1:  spatial {87.5, 75}         -> 81.25 +- 6.25   goal {75, 75}     -> 75 +- 0
#            overall {81.25, 75}        -> 78.125 +- 3.125
#   M1 N=50: spatial, goal, overall all {62.5, 62.5} -> 62.5 +- 0
#   drop: B0 81.25 - 40.625 = 40.625, M1 78.125 - 62.5 = 15.625
#   paired, tasks averaged over seeds (sp0, sp1, g0, g1):
#     N=1:  B0 (87.5, 75, 100, 62.5) M1 (100, 62.5, 87.5, 62.5) diff (12.5, -12.5, -12.5, 0) -> -3.125
#     N=50: B0 (50, 37.5, 62.5, 12.5) M1 (75, 50, 87.5, 37.5)   diff (25, 12.5, 25, 25)      -> 21.875
#     N=50 bootstrap: a resample mean is 25 - 3.125 k, k ~ Binomial(4, 1/4) draws of the 12.5;
#     P(k >= 3) = 5.1% and P(k = 4) = 0.4%, so the 2.5% quantile is k = 3 (15.625); P(k = 0) = 32%
#     so the 97.5% quantile is 25.
EXPECTED_SUITES = {
    "libero_spatial": {"B0": {1: (81.25, 6.25), 50: (43.75, 6.25)}, "M1": {1: (81.25, 6.25), 50: (62.5, 0)}},
    "libero_goal": {"B0": {1: (81.25, 6.25), 50: (37.5, 0)}, "M1": {1: (75, 0), 50: (62.5, 0)}},
}
EXPECTED_OVERALL = {"B0": {1: (81.25, 0), 50: (40.625, 3.125)}, "M1": {1: (78.125, 3.125), 50: (62.5, 0)}}


@pytest.fixture(scope="module")
def summary():
    return summarize(hand_records(), InferenceSpec(resamples=10_000, seed=7), pair=("B0", "M1"))


def test_suite_and_overall_cells_match_hand_values(summary):
    assert summary.models == ["B0", "M1"] and summary.horizons == [1, 50]
    assert list(summary.suites) == ["libero_spatial", "libero_goal"]  # LIBERO's order, not alphabetical
    for suite, models in EXPECTED_SUITES.items():
        for model, cells in models.items():
            for h, (mean, std) in cells.items():
                cell = summary.suites[suite][model][h]
                assert (cell.mean, cell.std, cell.seeds) == pytest.approx((mean, std, 2))
    for model, cells in EXPECTED_OVERALL.items():
        for h, (mean, std) in cells.items():
            assert (summary.overall[model][h].mean, summary.overall[model][h].std) == pytest.approx((mean, std))
    assert summary.drop == pytest.approx({"B0": 40.625, "M1": 15.625})
    assert summary.warnings == []


def test_std_is_population_std_like_the_paper():
    # The paper's Object B0 N=1: seeds {90, 93, 93} is reported as 92.0 +- 1.4.
    records = [
        RolloutRecord("B0", seed, "libero_object", 0, 1, t, t < wins)
        for seed, wins in enumerate((90, 93, 93))
        for t in range(100)
    ]
    cell = summarize(records).suites["libero_object"]["B0"][1]
    assert cell.mean == pytest.approx(92.0)
    assert cell.std == pytest.approx(np.sqrt(2)) and round(cell.std, 1) == 1.4


def test_paired_difference_and_bootstrap_ci(summary):
    p1, p50 = summary.paired[1], summary.paired[50]
    assert (p1.baseline, p1.candidate, p1.diff, p1.n_tasks) == pytest.approx((81.25, 78.125, -3.125, 4))
    assert (p50.baseline, p50.candidate, p50.diff) == pytest.approx((40.625, 62.5, 21.875))
    assert (p50.ci_low, p50.ci_high) == pytest.approx((15.625, 25.0))
    assert p1.ci_low <= p1.diff <= p1.ci_high and p1.resamples == 10_000


def test_bootstrap_is_reproducible_with_a_seed():
    values = np.random.default_rng(0).normal(2.0, 10.0, size=40)  # 40 task differences
    ci = bootstrap_ci(values, 10_000, 0.95, np.random.default_rng(3))
    assert ci == bootstrap_ci(values, 10_000, 0.95, np.random.default_rng(3))
    assert ci[0] < values.mean() < ci[1]
    assert ci != bootstrap_ci(values, 10_000, 0.95, np.random.default_rng(4))


def test_identical_models_give_zero_ci():
    copy = {("M1", *key[1:]): v for key, v in HAND_TABLE.items() if key[0] == "B0"}
    records = hand_records({k: v for k, v in HAND_TABLE.items() if k[0] == "B0"} | copy)
    for p in summarize(records, InferenceSpec(seed=0), pair=("B0", "M1")).paired.values():
        assert (p.diff, p.ci_low, p.ci_high) == (0.0, 0.0, 0.0)


def test_error_rows_are_excluded_and_counted():
    crashed = [RolloutRecord("B0", 0, "libero_goal", 1, 1, t, False, error="MuJoCo crashed") for t in range(4, 7)]
    summary = summarize(hand_records() + crashed)
    assert summary.suites["libero_goal"]["B0"][1].mean == pytest.approx(81.25)  # as without them
    assert any("3 crashed rollout(s)" in w for w in summary.warnings)


def test_unbalanced_data_is_warned_about():
    table = dict(HAND_TABLE)
    del table[("M1", 1, "libero_goal", 1)]  # a task missing for M1 seed 1 at both horizons
    records = [
        r
        for r in hand_records(table)
        if not (r.model == "B0" and r.seed == 1 and r.suite == "libero_spatial" and r.horizon == 50)
    ]  # B0 spatial N=50: one seed only
    records += [RolloutRecord("B0", 0, "libero_goal", 0, 1, 4, True)]  # a fifth trial
    warnings = "\n".join(summarize(records).warnings)
    assert "different numbers of seeds (most have 2): B0 libero_spatial N=50 has 1" in warnings
    assert "different trial counts (most have 4): B0 seed 0 libero_goal task 0 N=1 has 5" in warnings
    assert "4 (model, seed, horizon, task) combination(s) have no outcomes" in warnings
    assert "M1 seed 1 N=1 libero_goal task 1" in warnings


def test_task_rates_table_keeps_every_task():
    rates = task_rates(hand_records())
    assert len(rates) == len(HAND_TABLE) * 2
    first = rates[0]
    assert (first.model, first.seed, first.suite, first.task_id, first.horizon, first.rate) == (
        "B0",
        0,
        "libero_goal",
        0,
        1,
        100.0,
    )


def test_bad_inputs_raise_user_errors():
    with pytest.raises(UserError, match="M2"):
        summarize(hand_records(), pair=("B0", "M2"))
    with pytest.raises(UserError, match="no rollout outcomes"):
        summarize([])
    with pytest.raises(UserError, match="level must be between 0 and 1"):
        summarize(hand_records(), InferenceSpec(level=1.5), pair=("B0", "M1"))


# --- the command ---------------------------------------------------------------------------------


def test_cli_json_end_to_end(hand_db):
    result = CliRunner().invoke(app, ["stats", "--db", hand_db, "--json", "--paired", "--seed", "7"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert list(out) == PAIRED_JSON_KEYS
    assert out["models"] == ["B0", "M1"] and out["horizons"] == [1, 50]
    assert out["suites"]["libero_goal"]["B0"]["50"] == {"mean": 37.5, "std": 0.0, "seeds": 2}
    assert out["overall"]["B0"]["50"] == {"mean": 40.625, "std": 3.125, "seeds": 2}
    assert out["drop"] == {"B0": 40.625, "M1": 15.625}
    assert out["paired"]["50"] == {
        "baseline": 40.625,
        "candidate": 62.5,
        "diff": 21.875,
        "ci_low": 15.625,
        "ci_high": 25.0,
        "n_tasks": 4,
        "resamples": 10_000,
    }
    # The interaction and its exact sign-flip p as worked out in test_inference.test_interaction_matches_hand_values.
    assert out["interaction"]["1-50"] == {
        "baseline_drop": 40.625,
        "candidate_drop": 15.625,
        "diff": -25.0,
        "ci_low": -34.375,
        "ci_high": -15.625,
        "p": 0.125,
        "resamples": 10_000,
        "bootstrap": "tasks",
        "n_tasks": 4,
        "permutations": 16,
        "exact": True,
        "left_out": 0,
    }
    # Trials t < wins succeed, so a (seed, task) has |wins_B0 - wins_M1| discordant pairs. N=1: seed 1 spatial 1
    # and goal 0 give b = 1 each, seed 1 spatial 0 gives c = 1; N=50: M1 wins one more on 7 of the 8.
    assert {h: (m["b"], m["c"], m["n_pairs"]) for h, m in out["mcnemar"].items()} == {"1": (2, 1, 32), "50": (0, 7, 32)}
    assert out["pooled"]["overall"]["B0"]["50"] == {
        "successes": 13,
        "trials": 32,
        "rate": 40.625,
        "low": pytest.approx(25.5, abs=0.1),
        "high": pytest.approx(57.7, abs=0.1),
    }
    assert out["methods"]["bootstrap"] == "tasks" and out["methods"]["seed"] == 7 and out["methods"]["level"] == 0.95


def test_cli_filters(hand_db):
    result = CliRunner().invoke(
        app, ["stats", "--db", hand_db, "--json", "--models", "M1", "--suites", "libero_goal", "--horizons", "50"]
    )
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["models"] == ["M1"] and list(out["suites"]) == ["libero_goal"] and out["horizons"] == [50]
    assert "paired" not in out and out["drop"] == {}


def test_cli_seed_makes_the_ci_reproducible(hand_db):
    def intervals(seed: str) -> list:
        # The two-level bootstrap over 2 seeds per model: its intervals move with almost any draw.
        args = ["stats", "--db", hand_db, "--json", "--paired", "--bootstrap", "tasks+seeds", "--resamples", "300"]
        out = json.loads(CliRunner().invoke(app, [*args, "--seed", seed]).stdout)
        return [(p["ci_low"], p["ci_high"]) for p in [*out["paired"].values(), *out["interaction"].values()]]

    assert intervals("11") == intervals("11")
    assert intervals("11") != intervals("12") and intervals("12") != intervals("13")


def test_a_horizon_without_rollouts_is_named(hand_db):
    proc = _smva("stats", "--db", hand_db, "--horizons", "1,30,7")
    assert proc.returncode == 0, proc.stderr
    assert "warning: no rollouts at N=30, N=7 in the selection, left out: the tables show N=1" in proc.stderr
    assert "N=30" not in proc.stdout and "N=1" in proc.stdout
    assert not any("no rollouts at" in w for w in summarize_selection(hand_db, Selection(horizons=[1, 50]))[0].warnings)


def test_cli_tables(hand_db):
    result = CliRunner().invoke(app, ["stats", "--db", hand_db, "--paired", "--seed", "7"])
    assert result.exit_code == 0, result.output
    assert "+21.9 [+15.6, +25.0]" in result.stdout and "Average" in result.stdout


@pytest.mark.parametrize(
    "args, message",
    [
        (["--models", "B0,X9"], "error: unknown model(s) X9 (known: B0, M1)"),
        (
            ["--paired", "--baseline", "Z0"],
            "error: paired comparison needs Z0, not in the selected data (models: B0, M1)",
        ),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(hand_db, args, message):
    proc = _smva("stats", "--db", hand_db, *args)
    assert proc.returncode == 2
    assert proc.stderr.strip() == message and proc.stdout == ""


def test_cli_names_the_flag_of_a_bad_parameter(hand_db):
    proc = _smva("stats", "--db", hand_db, "--paired", "--ci", "1.5")
    assert proc.returncode == 2
    assert proc.stderr.strip() == "error: --ci must be between 0 and 1 (exclusive), got 1.5"


def test_selection_is_checked_against_the_database(hand_db):
    summary, left_out = summarize_selection(hand_db, Selection(["M1"], ["libero_goal"], [50]))
    assert summary.models == ["M1"] and list(summary.suites) == ["libero_goal"] and summary.horizons == [50]
    assert select_records(hand_db)[1] == [] and left_out == []  # only the base suites are stored
    with pytest.raises(UserError, match=r"unknown model\(s\) X9"):
        select_records(hand_db, Selection(models=["X9"]))
    with pytest.raises(UserError, match="no rollouts match the selection"):
        select_records(hand_db, Selection(horizons=[7]))


def test_cli_missing_default_candidate_is_named(hand_db):
    with pytest.raises(UserError, match="needs M1"):
        CliRunner().invoke(app, ["stats", "--db", hand_db, "--models", "B0", "--paired"], catch_exceptions=False)
