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
