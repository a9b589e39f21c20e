"""analysis.intervals and analysis.inference against independent computations: scipy's binomtest,
hand values, and plain-loop versions of the bootstrap and the permutation test."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from helpers.records import HAND_TABLE, hand_records
from scipy.stats import binomtest

from smolmamba_cli.analysis.inference import (
    EXACT_MAX_TASKS,
    contrast,
    contrast_ci,
    holm,
    mcnemar_p,
    sign_flip_test,
    trial_pairs,
)
from smolmamba_cli.analysis.intervals import clopper_pearson, proportions, wilson
from smolmamba_cli.analysis.spec import InferenceSpec
from smolmamba_cli.analysis.stats import TaskRate, interaction, summarize, task_rates
from smolmamba_cli.errors import UserError
from smolmamba_cli.report.formats import to_json
from smolmamba_cli.report.paper import horizon_table
from smolmamba_cli.report.tables import plain
from smolmamba_cli.results.store import RolloutRecord

# --- intervals -----------------------------------------------------------------------------------


def test_wilson_matches_hand_values():
    # By hand, z = 1.959964: 8/10 -> centre (0.8 + z^2/20) / (1 + z^2/10) = 0.716740,
    # half z / (1 + z^2/10) * sqrt(0.016 + z^2/400) = 0.226578; 0/10 -> centre = half = 0.138766.
    low, high = wilson([8, 0, 10], [10, 10, 10])
    assert low == pytest.approx([0.490163, 0.0, 0.722467], abs=1e-6)
    assert high == pytest.approx([0.943318, 0.277533, 1.0], abs=1e-6)
    # scipy's own Wilson interval, another implementation
    ci = binomtest(37, 52).proportion_ci(0.9, method="wilson")
    assert wilson(37, 52, 0.9) == pytest.approx((ci.low, ci.high))


@pytest.mark.parametrize("x, n", [(0, 10), (1, 10), (7, 10), (10, 10), (917, 1200), (3, 7)])
@pytest.mark.parametrize("level", [0.95, 0.8])
def test_clopper_pearson_matches_binomtest(x, n, level):
    ci = binomtest(x, n).proportion_ci(level, method="exact")
    assert clopper_pearson(x, n, level) == pytest.approx((ci.low, ci.high), abs=1e-12)


def test_proportions_in_percent():
    out = proportions({"a": (8, 10), "b": (0, 10)}, 0.95, "wilson")
    assert out["a"].rate == 80.0 and (out["a"].low, out["a"].high) == pytest.approx((49.0162, 94.3318), abs=1e-4)
    assert out["b"].successes == 0 and out["b"].trials == 10
    with pytest.raises(UserError, match="interval must be one of wilson, exact"):
        proportions({"a": (1, 2)}, 0.95, "agresti")


# --- McNemar and Holm ----------------------------------------------------------------------------


@pytest.mark.parametrize("b, c", [(0, 1), (1, 0), (3, 3), (5, 12), (12, 5), (0, 9), (151, 148), (193, 283)])
def test_mcnemar_exact_matches_binomtest(b, c):
    assert mcnemar_p(b, c) == pytest.approx(binomtest(b, b + c, 0.5).pvalue, rel=1e-12)


def test_mcnemar_without_discordant_pairs_is_one():
    assert mcnemar_p(0, 0) == 1.0


def test_holm_matches_hand_values():
    # sorted 0.01 x3 = 0.03, 0.03 x2 = 0.06, 0.04 x1 = 0.04 -> kept monotone at 0.06
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])
    assert holm([0.2]) == [0.2]


def _trial(model, seed, task, trial, success, *, horizon=1, init=None, error=None):
    return RolloutRecord(model, seed, "libero_goal", task, horizon, trial, success, init_state=init, error=error)


def test_trial_pairs_match_seed_index_task_and_trial():
    # B0 seeds 0, 1 pair with M1 seeds 3, 5 (the i-th of each, ascending).
    records = [
        _trial("B0", 0, 0, 0, True),
        _trial("M1", 3, 0, 0, False),  # b
        _trial("B0", 0, 0, 1, True),
        _trial("M1", 3, 0, 1, True),  # concordant
        _trial("B0", 1, 0, 0, False),
        _trial("M1", 5, 0, 0, True, init=2),  # c
        _trial("B0", 1, 1, 0, False, init=1),
        _trial("M1", 5, 1, 0, True, init=2),  # c, init states differ
        _trial("B0", 1, 1, 1, True),
        _trial("M1", 5, 1, 1, False, error="crash"),  # crashed: no pair
        _trial("B0", 1, 2, 0, True),  # no partner
    ]
    pairs = trial_pairs(records, "B0", "M1")
    assert pairs.counts == {("libero_goal", 1): (1, 2, 4)} and pairs.init_mismatch == 1


def test_pairs_with_different_init_states_are_warned_about():
    records = [_trial("B0", 0, 0, k, True, init=k) for k in range(3)]
    records += [_trial("M1", 0, 0, k, False, init=(k + 1) % 3) for k in range(3)]
    summary = summarize(records, pair=("B0", "M1"))
    assert summary.mcnemar[1].b == 3
    assert any(
        "3 matched trial pair(s) of B0 and M1 have different recorded init states" in w for w in summary.warnings
    )


def test_summary_mcnemar_with_holm_over_horizons_and_suites():
    summary = summarize(hand_records(), pair=("B0", "M1"), by_suite=True)
    # Trials t < wins succeed, so per (seed, task) the discordant pairs are |wins_B0 - wins_M1| trials.
    expected = {}
    for h in (1, 50):
        b = c = 0
        for (model, seed, suite, task), by_h in HAND_TABLE.items():
            if model == "B0":
                diff = by_h[h] - HAND_TABLE[("M1", seed, suite, task)][h]
                b, c = b + max(diff, 0), c + max(-diff, 0)
        expected[h] = (b, c)
    raw = [binomtest(expected[h][0], sum(expected[h]), 0.5).pvalue if sum(expected[h]) else 1.0 for h in (1, 50)]
    for h, p, adj in zip((1, 50), raw, holm(raw)):
        m = summary.mcnemar[h]
        assert (m.b, m.c, m.n_pairs) == (*expected[h], 32) and m.p == pytest.approx(p) and m.p_holm == adj
    by_suite = summary.mcnemar_by_suite
    assert list(by_suite) == ["libero_spatial", "libero_goal"]
    flat = [by_suite[s][h] for s in by_suite for h in (1, 50)]
    assert [t.p_holm for t in flat] == pytest.approx(holm([t.p for t in flat]))
    assert sum(by_suite[s][50].b for s in by_suite) == summary.mcnemar[50].b


# --- sign-flip permutation test ------------------------------------------------------------------


def _loop_sign_flip(values) -> float:
    observed = abs(sum(values))
    hits = sum(
        abs(sum(s * v for s, v in zip(signs, values))) >= observed - 1e-9
        for signs in itertools.product((1, -1), repeat=len(values))
    )
    return hits / 2 ** len(values)


@pytest.mark.parametrize(
    "values",
    [
        [-12.5, -25, -37.5, -25],
        [3.0, -1.0, 2.5, 0.0, 4.0, -2.0, 1.5],
        list(np.random.default_rng(1).normal(1.0, 3.0, size=12)),
    ],
)
def test_sign_flip_exact_matches_a_plain_enumeration(values):
    test = sign_flip_test(np.array(values), np.random.default_rng(0))
    assert test.exact and test.permutations == 2 ** len(values)
    assert test.p == pytest.approx(_loop_sign_flip(values))


def test_sign_flip_random_flips_beyond_the_exact_bound():
    values = list(np.random.default_rng(2).normal(0.8, 3.0, size=EXACT_MAX_TASKS + 1))
    test = sign_flip_test(np.array(values), np.random.default_rng(0), flips=20_000)
    assert not test.exact and test.permutations == 20_000
    assert test.p == pytest.approx(_loop_sign_flip(values), abs=0.01)  # Monte Carlo error ~0.003


# --- bootstrap of contrasts ----------------------------------------------------------------------


def _quantile(sorted_values: list[float], q: float) -> float:
    """numpy's default (linear) quantile, by hand."""
    pos = q * (len(sorted_values) - 1)
    lo = math.floor(pos)
    hi = min(lo + 1, len(sorted_values) - 1)
    return sorted_values[lo] + (pos - lo) * (sorted_values[hi] - sorted_values[lo])


def _loop_two_level(rates: list[TaskRate], weights: dict[int, float], resamples: int, seed: int):
    """The two-level bootstrap with loops: the same draws as contrast_ci (tasks, then the candidate's
    seeds, then the baseline's), each replicate built value by value from the drawn seeds that ran the
    task at every horizon."""
    rate = {(r.model, r.horizon, r.task, r.seed): r.rate for r in rates}
    tasks = sorted({r.task for r in rates})
    seeds = {m: sorted({r.seed for r in rates if r.model == m}) for m in ("B0", "M1")}
    rng = np.random.default_rng(seed)
    task_idx = rng.integers(0, len(tasks), size=(resamples, len(tasks)))
    seed_idx = {m: rng.integers(0, len(seeds[m]), size=(resamples, len(seeds[m]))) for m in ("M1", "B0")}
    means = []
    for r in range(resamples):
        values = []
        for t in task_idx[r]:
            value, ok = 0.0, True
            for model, sign in (("M1", 1), ("B0", -1)):
                # A seed counts for a task only where it ran every weighted horizon.
                ran = [
                    s for s in seed_idx[model][r] if all((model, h, tasks[t], seeds[model][s]) in rate for h in weights)
                ]
                for h, w in weights.items():
                    got = [rate[(model, h, tasks[t], seeds[model][s])] for s in ran]
                    if not got:
                        ok = False
                        break
                    value += sign * w * sum(got) / len(got)
            if ok:
                values.append(value)
        if values:  # else every drawn task was dropped: the replicate is left out (nanquantile)
            means.append(sum(values) / len(values))
    means.sort()
    return _quantile(means, 0.025), _quantile(means, 0.975)


@pytest.mark.parametrize("weights", [{50: 1.0}, {1: 1.0, 50: -1.0}])
def test_two_level_bootstrap_matches_a_plain_loop(weights):
    records = hand_records()
    # B0 seed 1 did not run goal task 1 at N=50: a NaN in its grid, left out where it is drawn alone.
    records = [
        r
        for r in records
        if not (r.model == "B0" and r.seed == 1 and r.suite == "libero_goal" and r.task_id == 1 and r.horizon == 50)
    ]
    rates = task_rates(records)
    c = contrast(rates, "B0", "M1", weights)
    got = contrast_ci(c, 2000, 0.95, "tasks+seeds", np.random.default_rng(5))
    assert got == pytest.approx(_loop_two_level(rates, weights, 2000, 5), abs=1e-9)


def test_tasks_bootstrap_matches_a_plain_loop():
    rates = task_rates(hand_records())
    c = contrast(rates, "B0", "M1", {1: 1.0, 50: -1.0})
    values = list(c.per_task)
    rng = np.random.default_rng(9)
    idx = rng.integers(0, len(values), size=(3000, len(values)))
    means = sorted(sum(values[i] for i in row) / len(row) for row in idx)
    got = contrast_ci(c, 3000, 0.95, "tasks", np.random.default_rng(9))
    assert got == pytest.approx((_quantile(means, 0.025), _quantile(means, 0.975)))


def test_two_level_interval_carries_seed_variance():
    # Each seed shifts all of a model's tasks by a common offset: invisible to the tasks bootstrap.
    rng = np.random.default_rng(0)
    rates = []
    for model in ("B0", "M1"):
        for seed in range(3):
            offset = rng.normal(0, 8)
            for task in range(30):
                p = np.clip(0.5 + (task % 5 - 2) * 0.05 + offset / 100, 0, 1)
                rates.append(TaskRate(model, seed, "libero_goal", task, 50, round(100 * p), 100))
    c = contrast(rates, "B0", "M1", {50: 1.0})
    tasks = contrast_ci(c, 4000, 0.95, "tasks", np.random.default_rng(1))
    both = contrast_ci(c, 4000, 0.95, "tasks+seeds", np.random.default_rng(1))
    assert both[1] - both[0] > 2 * (tasks[1] - tasks[0])


# --- the interaction -----------------------------------------------------------------------------


def test_interaction_matches_hand_values():
    # Per task (goal 0, goal 1, spatial 0, spatial 1), seeds averaged, N=1 minus N=50:
    #   B0 drops (37.5, 50, 37.5, 37.5) -> 40.625; M1 drops (0, 25, 25, 12.5) -> 15.625
    #   contrasts (-37.5, -25, -12.5, -25) -> -25. Sign flips: only all-+ and all-- reach |sum| 100: p = 2/16.
    #   Bootstrap: a resample mean is -25 + 3.125 (k_a - k_c), k_a / k_c the draws of -12.5 / -37.5;
    #   P(k_c - k_a = 4) = 0.4%, P(= 3) = 3.1%, so the 2.5% quantile is -34.375, and by symmetry -15.625.
    result = interaction(task_rates(hand_records()), "B0", "M1", (1, 50), InferenceSpec(resamples=10_000, seed=3))
    assert (result.baseline_drop, result.candidate_drop, result.diff) == pytest.approx((40.625, 15.625, -25.0))
    assert (result.ci_low, result.ci_high) == pytest.approx((-34.375, -15.625))
    assert result.p == pytest.approx(0.125) and result.exact and result.permutations == 16
    assert result.n_tasks == 4 and result.bootstrap == "tasks" and result.resamples == 10_000


def test_default_interaction_is_skipped_when_no_task_has_both_horizons():
    records = [r for r in hand_records() if not (r.model == "M1" and r.horizon == 50)]
    records += [RolloutRecord("M1", 0, "libero_goal", 9, 50, 0, True)]  # M1 at N=50 only on a task B0 lacks
    summary = summarize(records, pair=("B0", "M1"))
    assert summary.interaction is None and set(summary.paired) == {1}
    assert any(
        w.startswith("no interaction: B0 and M1 have no task run at both N=1 and N=50") for w in summary.warnings
    )
    with pytest.raises(UserError, match="no task run at both"):
        summarize(records, pair=("B0", "M1"), interaction_at=(1, 50))


def test_interaction_horizons_are_checked():
    with pytest.raises(UserError, match="A < B"):
        summarize(hand_records(), pair=("B0", "M1"), interaction_at=(50, 1))
    with pytest.raises(UserError, match="25 not in the selected data"):
        summarize(hand_records(), pair=("B0", "M1"), interaction_at=(1, 25))
    with pytest.raises(UserError, match="interaction needs a baseline/candidate pair"):
        summarize(hand_records(), interaction_at=(1, 50))
    with pytest.raises(UserError, match="bootstrap must be one of tasks, tasks.seeds"):
        summarize(hand_records(), InferenceSpec(bootstrap="seeds"), pair=("B0", "M1"))


# --- holes in the grid ---------------------------------------------------------------------------


def _interrupted_sweep() -> list[RolloutRecord]:
    """Both models: seeds 0 and 1 with the same 40-point drop on every task (20 trials, N=1 -> N=50). M1 has
    a seed 2 too, which ran only N=1, at 0% (the sweep was interrupted)."""
    records = []
    for task in range(6):
        wins = {1: 12 + task % 5, 50: 4 + task % 5}
        for model, seed in (("B0", 0), ("B0", 1), ("M1", 0), ("M1", 1)):
            records += [
                RolloutRecord(model, seed, "libero_goal", task, h, k, k < w) for h, w in wins.items() for k in range(20)
            ]
        records += [RolloutRecord("M1", 2, "libero_goal", task, 1, k, False) for k in range(20)]
    return records


@pytest.mark.parametrize("bootstrap", ["tasks", "tasks+seeds"])
def test_a_seed_missing_a_horizon_is_left_out_of_the_interaction_and_the_drops(bootstrap):
    summary = summarize(
        _interrupted_sweep(), InferenceSpec(resamples=2000, seed=0, bootstrap=bootstrap), pair=("B0", "M1")
    )
    it = summary.interaction[(1, 50)]
    # Averaging M1's N=1 over seeds 0-2 but N=50 over seeds 0-1 gave M1 drop 13.3 and an interaction of -26.7.
    assert (it.baseline_drop, it.candidate_drop, it.diff) == pytest.approx((40.0, 40.0, 0.0))
    assert (it.ci_low, it.ci_high) == pytest.approx((0.0, 0.0)) and it.p == 1.0
    assert it.left_out == 6 and it.n_tasks == 6  # M1 seed 2 on each of the 6 tasks
    assert summary.drop == pytest.approx({"B0": 40.0, "M1": 40.0}) and summary.drop_left_out == {"M1": 6}
    assert summary.drop_difference is it
    warnings = "\n".join(summary.warnings)
    assert "the N=1→50 interaction leaves out 6 (model, task, seed) cell(s)" in warnings
    assert "drops leave out the (task, seed) cells that ran only one of the two horizons: 6 of M1" in warnings
    # The paired difference at one horizon still uses every seed that ran it.
    assert summary.paired[1].candidate == pytest.approx((2 * summary.paired[1].baseline) / 3)
    out = to_json(summary)
    assert out["interaction"]["1-50"]["left_out"] == 6 and out["methods"]["drop_left_out"] == {"M1": 6}
    drop_row = horizon_table(summary).sections[1][0]
    assert [plain(c) for c in drop_row[1:]] == ["40.0", "40.0", "+0.0"]


def test_a_task_the_other_model_lacks_counts_as_left_out():
    rates = task_rates(_interrupted_sweep() + [RolloutRecord("B0", 0, "libero_goal", 9, h, 0, True) for h in (1, 50)])
    c = contrast(rates, "B0", "M1", {1: 1.0, 50: -1.0})
    assert len(c.tasks) == 6 and c.left_out == 6 + 1
    assert c.cand.shape == (2, 6, 2)  # seed 2 of M1 ran no task at both horizons: not in the grid
    assert contrast(rates, "B0", "M1", {1: 1.0}).left_out == 1  # at N=1 only B0's task 9
