"""benchmarks/bench_flips.py's comparison of two runs of one grid (issue 24: how often --batching fast
changes a rollout against exact), on constructed rollouts: each kind of change is counted as its own kind,
and the largest differences are the largest."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_flips as bench  # noqa: E402

KEY, OTHER = ("B0", 0, 1, 0), ("M1", 0, 25, 1)


def rollout(success=False, steps=3, state=(0.0, 1.0), actions=None) -> "bench.Rollout":
    actions = np.zeros((steps, 7), np.float32) if actions is None else np.asarray(actions, np.float32)
    return bench.Rollout(success, steps, np.array(state), actions)


def counts(flips) -> tuple:
    return flips.rollouts, flips.success_flips, flips.step_changes, flips.state_changes, flips.action_changes


def test_the_same_rollouts_differ_in_nothing():
    run = {KEY: rollout(), OTHER: rollout(True, 2)}
    flips = bench.compare(run, dict(run))
    assert counts(flips) == (2, 0, 0, 0, 0)
    assert (flips.actions, flips.state_max, flips.action_max) == (5, 0.0, 0.0)


def test_a_changed_success_is_a_flip_and_a_changed_step_count_a_step_change():
    base = {KEY: rollout(), OTHER: rollout()}
    assert counts(bench.compare(base, {KEY: rollout(success=True), OTHER: rollout()})) == (2, 1, 0, 0, 0)
    shorter = bench.compare(base, {KEY: rollout(), OTHER: rollout(steps=2)})
    assert counts(shorter) == (2, 0, 1, 0, 0)
    assert shorter.actions == 3 + 2  # the common prefix of each pair


def test_states_and_actions_count_the_rollouts_and_actions_that_differ_and_the_largest_difference():
    moved = np.zeros((3, 7))
    moved[1, 4], moved[2, 0] = -2e-7, 3e-5
    a = {KEY: rollout(), OTHER: rollout()}
    b = {KEY: rollout(state=(-4e-6, 1.0), actions=moved), OTHER: rollout(state=(0.0, 1.0 + 1e-6))}
    flips = bench.compare(a, b)
    assert counts(flips) == (2, 0, 0, 2, 2)
    assert flips.state_max == pytest.approx(4e-6) and flips.action_max == pytest.approx(3e-5)


def test_runs_of_different_grids_are_refused():
    with pytest.raises(ValueError, match="different rollouts"):
        bench.compare({KEY: rollout()}, {OTHER: rollout()})


def test_the_robot_state_is_every_array_of_the_observations_robot_state():
    obs = {
        "pixels": {"image": np.ones((2, 2, 3))},
        "robot_state": {"eef": {"pos": np.array([1.0, 2.0]), "mat": None}, "gripper": {"qpos": np.array([3.0])}},
    }
    assert bench.robot_state(obs).tolist() == [1.0, 2.0, 3.0]  # keys sorted: eef before gripper
