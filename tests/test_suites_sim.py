"""LIBERO-PRO suites (one of each usable family) and libero_90 on the real simulator: 1 task, 1 trial, 5 steps."""

import numpy as np
import pytest

from smolmamba_cli.errors import UserError
from smolmamba_cli.evaluation import rollout
from smolmamba_cli.libero import env as libero_env
from smolmamba_cli.libero import suites
from smolmamba_cli.results.store import Store

STEPS = 5


class ScriptedPolicy:
    """Holds still with the gripper open; remembers the instructions it was given."""

    noise_shape = (4, 7)  # what rollout.run_trials draws the common random numbers for

    def __init__(self):
        self.instructions = []

    def __call__(self, batch, noise):
        self.instructions += batch["task"]
        chunk = np.zeros((len(batch["task"]), 4, 7), np.float32)
        chunk[:, :, 6] = -1.0
        return chunk


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.parametrize(
    "suite",
    [
        "libero_goal_lan",
        "libero_object_object",
        "libero_spatial_swap",
        "libero_10_task",
        "libero_goal_with_milk",
        "libero_90",
    ],
)
def test_suite_runs_in_the_simulator(suite):
    info = suites.check_suite(suite)
    assert info.perturbed or suite == "libero_90"
    task = libero_env.suite_tasks(suite, [0])[0]
    env = libero_env.make_env(task, (64, 64))
    try:
        policy = ScriptedPolicy()
        (result,) = rollout.run_trials([env], policy, task, [0], 4, max_steps=STEPS)
        assert result.error is None and result.steps == STEPS and result.policy_calls == 2
        assert policy.instructions == [suites.instruction(suite, 0)] * 2 == [task.language] * 2
        # The scene is the suite's own BDDL file, and it really ran: settle steps plus ours.
        assert env._task_bddl_file == suites.load_benchmark(suite).get_task_bddl_file_path(0)
        assert f"/{suite}/" in env._task_bddl_file
        assert env._env.env.timestep == libero_env.SETTLE_STEPS + STEPS
        with pytest.raises(UserError, match=f"no init state {info.min_init_states}"):
            env.reset_to(info.min_init_states)  # 10 init states in some LIBERO-PRO suites, 50 elsewhere
    finally:
        env.close()


@pytest.mark.sim
@pytest.mark.slow
def test_sweep_of_a_perturbed_suite_stores_its_rows(tmp_path):
    from helpers.checkpoints import build_tiny_checkpoint

    from smolmamba_cli.evaluation.spec import SweepSpec
    from smolmamba_cli.evaluation.sweep import run_sweep

    checkpoint = build_tiny_checkpoint(tmp_path / "m1")
    store = Store(tmp_path / "r.db")
    spec = SweepSpec(
        checkpoints=[checkpoint],
        suites=suites.parse_suites("pro:lan")[2:3],
        task_ids=[0],
        horizons=[2],
        trials=1,
        max_steps=3,
    )
    summary = run_sweep(store, spec)
    assert (summary.ran, summary.errors) == (1, 0)
    (row,) = store.records()
    assert (row.suite, row.task_id, row.steps, row.error) == ("libero_goal_lan", 0, 3, None)
    assert store.suites() == ["libero_goal_lan"]
