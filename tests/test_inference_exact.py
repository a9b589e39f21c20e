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


def test_a_seed_that_did_not_run_a_task_adds_nothing_to_it():
    """Rates twice as large give an interval twice as wide, in a grid where one seed lacks a task: what a
    resampled seed that did not run the task fills in must weigh nothing."""
    import dataclasses

    from smolmamba_cli.analysis.inference import Contrast, contrast_ci

    nan = float("nan")
    base = np.array([[[50.0, 70.0, 20.0], [30.0, nan, nan]]])  # (H, T, S): seeds 1 and 2 did not run task 1
    cand = np.array([[[60.0, 65.0], [40.0, 45.0]]])
    c = Contrast([("libero_goal", 0), ("libero_goal", 1)], np.array([1.0]), [50], base, cand)
    twice = dataclasses.replace(c, base=2 * base, cand=2 * cand)
    for level in (0.5, 0.95):
        low, high = contrast_ci(c, 400, level, "tasks+seeds", np.random.default_rng(2))
        assert contrast_ci(twice, 400, level, "tasks+seeds", np.random.default_rng(2)) == pytest.approx(
            (2 * low, 2 * high), abs=1e-9
        )


def test_weighted_sums_every_horizon_with_its_weight():
    from smolmamba_cli.analysis.inference import weighted

    x = np.array([[1.0, 2.0], [3.0, 5.0], [7.0, 11.0]])
    assert weighted(np.array([2.0, -1.0, 0.5]), x).tolist() == [2 - 3 + 3.5, 4 - 5 + 5.5]
    assert weighted(np.array([-1.0, 1.0, 0.0]), x).tolist() == [2.0, 3.0]
    assert np.shares_memory(weighted(np.array([1.0]), x[:1]), x)  # a single weight of 1: x itself, bit for bit
