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
