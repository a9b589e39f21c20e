"""Edges of analysis.inference and analysis.intervals that the statistics' own tests do not pin: the cluster
bootstrap against a plain loop, the interval functions' arguments, Holm over several families, McNemar's
family. Written against mutation testing (`make mutate`): each assert fails on a mutant that survived."""

from __future__ import annotations

import numpy as np
import pytest

from smolmamba_cli.analysis.inference import bootstrap_ci, cluster_bootstrap_ci


def _plain_cluster_bootstrap(values, clusters, resamples, level, seed):
    """Whole clusters drawn with replacement, each resample's mean over every value of its drawn clusters."""
    names = list(dict.fromkeys(clusters))
    members = {c: [v for v, k in zip(values, clusters) if k == c] for c in names}
    idx = np.random.default_rng(seed).integers(0, len(names), size=(resamples, len(names)))
    means = []
    for row in idx:
        drawn = [v for i in row for v in members[names[i]]]
        means.append(sum(drawn) / len(drawn))
    return tuple(float(q) for q in np.quantile(means, [(1 - level) / 2, (1 + level) / 2]))


def test_cluster_bootstrap_matches_a_plain_loop():
    values = np.array([10.0, 30.0, -5.0, 0.0, 20.0, 40.0, 7.0])
    clusters = ["a", "a", "b", "c", "c", "c", "d"]  # unequal sizes: a mean of means would differ
    for level in (0.9, 0.95):
        got = cluster_bootstrap_ci(values, clusters, 500, level, np.random.default_rng(3))
        assert got == pytest.approx(_plain_cluster_bootstrap(values, clusters, 500, level, 3), abs=1e-12)
    assert got[0] < got[1]


def test_one_value_per_cluster_is_the_plain_bootstrap_draw_for_draw():
    values = np.array([3.0, -1.0, 4.0, 1.0, -5.0, 9.0])
    one = cluster_bootstrap_ci(values, list("uvwxyz"), 300, 0.95, np.random.default_rng(8))
    assert one == bootstrap_ci(values, 300, 0.95, np.random.default_rng(8))


# --- intervals -----------------------------------------------------------------------------------


def test_the_intervals_default_to_95_percent_and_wilson():
    from smolmamba_cli.analysis.intervals import clopper_pearson, rate_interval, wilson

    assert wilson(3, 10) == wilson(3, 10, 0.95) != wilson(3, 10, 0.9)
    assert clopper_pearson(3, 10) == clopper_pearson(3, 10, 0.95) != clopper_pearson(3, 10, 0.9)
    assert rate_interval(3, 10) == wilson(3, 10, 0.95)
    assert rate_interval(3, 10, 0.8) == wilson(3, 10, 0.8)
    assert rate_interval(3, 10, 0.8, "exact") == clopper_pearson(3, 10, 0.8) != wilson(3, 10, 0.8)


def test_wilson_keeps_the_edges_exactly_in_0_1():
    """At 0 or n successes centre -/+ half is 0 or 1 up to rounding (-5.6e-17 at n = 2, 1 + 2.2e-16 at 9)."""
    from smolmamba_cli.analysis.intervals import wilson

    n = np.arange(1, 40)
    low, high = wilson(np.zeros_like(n), n)
    assert (low >= 0.0).all() and (low < 1e-15).all() and (high < 1).all()
    low, high = wilson(n, n)
    assert (high <= 1.0).all() and (high > 1 - 1e-15).all() and (low > 0).all()


def test_wilson_takes_counts_of_any_integer_dtype():
    """int32 counts (a column read elsewhere) as floats: 4 n^2 at n = 32768 is 2^32, 0 in int32."""
    from smolmamba_cli.analysis.intervals import wilson

    got = wilson(np.array([16384], dtype=np.int32), np.array([32768], dtype=np.int32))
    want = wilson(16384.0, 32768.0)
    assert got[0][0] == pytest.approx(want[0], abs=1e-15) and got[1][0] == pytest.approx(want[1], abs=1e-15)
    assert 0.49 < got[0][0] < got[1][0] < 0.51


# --- Holm ----------------------------------------------------------------------------------------


def test_holm_caps_at_1():
    from smolmamba_cli.analysis.inference import holm

    assert holm([0.6, 0.9]) == [1.0, 1.0]  # 2 x 0.6 = 1.2
    assert holm([0.4, 0.5, 0.6]) == [1.0, 1.0, 1.0]  # 1.2, 1.0, 0.6 capped, then kept monotone


def test_holm_array_adjusts_each_family_along_the_last_axis():
    """As the sequential simulations call it: many families at once, each as holm() adjusts it alone."""
    from smolmamba_cli.analysis.inference import holm, holm_array

    families = np.array([[0.01, 0.04, 0.03], [0.3, 0.001, 0.02], [0.5, 0.5, 0.01]])
    got = holm_array(families)
    assert got.shape == families.shape
    assert got.tolist() == [holm(list(row)) for row in families]
    stacked = holm_array(np.stack([families, families[::-1]]))
    assert stacked.tolist() == [got.tolist(), got[::-1].tolist()]


# --- the two-level bootstrap and weighted sums ---------------------------------------------------


def _loop_one_horizon(base, cand, resamples, level, seed):
    """contrast_ci's two-level bootstrap of (1, T, S) grids with loops and its draws (tasks, the candidate's
    seeds, the baseline's): a task counts in a resample if each model's drawn seeds include one that ran it,
    and its value is the mean of those seeds' rates (a seed drawn twice counts twice)."""
    rng = np.random.default_rng(seed)
    n_tasks = base.shape[1]
    task_idx = rng.integers(0, n_tasks, size=(resamples, n_tasks))
    seed_idx = [rng.integers(0, g.shape[2], size=(resamples, g.shape[2])) for g in (cand, base)]
    means = []
    for r in range(resamples):
        values = []
        for t in task_idx[r]:
            got = [[g[0, t, s] for s in idx[r] if not np.isnan(g[0, t, s])] for g, idx in zip((cand, base), seed_idx)]
            if all(got):
                values.append(sum(got[0]) / len(got[0]) - sum(got[1]) / len(got[1]))
        means.append(sum(values) / len(values) if values else float("nan"))
    low, high = np.nanquantile(means, [(1 - level) / 2, (1 + level) / 2])
    return float(low), float(high)


def test_the_two_level_bootstrap_of_a_grid_with_holes_matches_a_plain_loop():
    """Seeds that did not run a task add nothing to it, a task no drawn seed ran drops out of the resample,
    and one drawn seed that ran it is enough; the resamples that drop every task (0/0) raise no warning."""
    import warnings

    from smolmamba_cli.analysis.inference import Contrast, contrast_ci

    nan = float("nan")
    base = np.array([[[50.0, 70.0, 20.0], [30.0, nan, nan]]])  # (H, T, S): seeds 1 and 2 did not run task 1
    cand = np.array([[[60.0, 65.0], [40.0, nan]]])
    c = Contrast([("libero_goal", 0), ("libero_goal", 1)], np.array([1.0]), [50], base, cand)
    for level in (0.5, 0.8, 0.95):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            got = contrast_ci(c, 400, level, "tasks+seeds", np.random.default_rng(2))
        assert got == pytest.approx(_loop_one_horizon(base, cand, 400, level, 2), abs=1e-9)


def test_weighted_sums_every_horizon_with_its_weight():
    from smolmamba_cli.analysis.inference import weighted

    x = np.array([[1.0, 2.0], [3.0, 5.0], [7.0, 11.0]])
    assert weighted(np.array([2.0, -1.0, 0.5]), x).tolist() == [2 - 3 + 3.5, 4 - 5 + 5.5]
    assert weighted(np.array([-1.0, 1.0, 0.0]), x).tolist() == [2.0, 3.0]
    assert np.shares_memory(weighted(np.array([1.0]), x[:1]), x)  # a single weight of 1: x itself, bit for bit


def test_a_contrast_keeps_its_horizons_in_order():
    from smolmamba_cli.analysis.inference import contrast
    from smolmamba_cli.analysis.stats import TaskRate

    rates = [
        TaskRate(m, 0, "libero_goal", 0, h, r, 10)
        for m, h, r in [("B0", 50, 2), ("B0", 1, 9), ("M1", 50, 5), ("M1", 1, 8)]
    ]
    c = contrast(rates, "B0", "M1", {50: -1.0, 1: 1.0})
    assert c.horizons == [1, 50] and c.weights.tolist() == [1.0, -1.0]


# --- the sign-flip test --------------------------------------------------------------------------


def test_sign_flips_are_enumerated_up_to_exact_max_tasks():
    from smolmamba_cli.analysis.inference import EXACT_MAX_TASKS, sign_flip_test

    values = np.arange(1.0, EXACT_MAX_TASKS + 1)
    test = sign_flip_test(values, np.random.default_rng(0))
    assert test.exact and test.permutations == 2**EXACT_MAX_TASKS
    assert test.p == 2 / 2**EXACT_MAX_TASKS  # only all + and all - reach the observed sum


def test_random_flips_never_report_0():
    """(1 + hits) / (1 + flips): 17 equal values, 10 random patterns, none of them all + or all -."""
    from smolmamba_cli.analysis.inference import sign_flip_test

    test = sign_flip_test(np.ones(17), np.random.default_rng(0), flips=10)
    assert not test.exact and test.permutations == 10 and test.p == 1 / 11


@pytest.mark.parametrize(("gap", "tie"), [(1.0e-9, True), (2.5e-9, False)])
def test_the_sign_flip_tolerance_is_1e_9_of_the_absolute_sum_plus_1(gap, tie):
    """Values summing to about 1 in absolute value: a pattern within 1e-9 x (1 + 1) = 2e-9 of the observed
    sum is a tie (another order of the same numbers), one 2.5e-9 away is not."""
    from smolmamba_cli.analysis.inference import sign_flip_test

    test = sign_flip_test(np.array([1.0, gap / 2]), np.random.default_rng(0))
    assert test.p == (1.0 if tie else 0.5)
