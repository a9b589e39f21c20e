"""A rollout renders the cameras only at the steps whose images something reads (issue 32): the step before each
policy call's observation, and every step of a rollout with a video. It is the rollout that renders every step,
bit for bit: success, steps, calls, every executed action, the observation hashes and the final simulator state,
for the tiny B0 and M1 under sync, naive and RTC at several N and delays. The simulator and the policies are
real (libero_object task 0 at 64x64 cameras)."""

import dataclasses

import mujoco
import numpy as np
import pytest
import torch

from smolmamba_cli import experts
from smolmamba_cli.evaluation.rollout import ChunkPolicy, run_trials
from smolmamba_cli.libero import env as libero_env

MAX_STEPS = 6
# (N, d, execution): sync at N=1, 3 and 50; naive and RTC at d = 0 and 2 (d <= N, d + N <= the chunk of 50).
CELLS = [(1, 0, "sync"), (3, 0, "sync"), (50, 0, "sync"), (3, 2, "naive"), (3, 0, "rtc"), (3, 2, "rtc"), (48, 2, "rtc")]


@pytest.fixture(scope="module")
def policies(tiny_b0_m1):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield [ChunkPolicy(*experts.load_pretrained(path)[:3], "exact") for path in tiny_b0_m1]
    torch.set_num_threads(threads)


def rollout(env, policy, n, d, execution, renders):
    """The record, the executed actions, the final simulator state and the camera renders of the env's steps."""
    actions, counted, real = [], [0], mujoco.mjr_render

    def step(action):
        actions.append(np.array(action))
        return type(env).step(env, action)

    def render(*args, **kwargs):
        counted[0] += 1
        return real(*args, **kwargs)

    task = env.spec_task
    env.step = step
    mujoco.mjr_render = render
    try:
        (record,) = run_trials([env], policy, task, [0], n, MAX_STEPS, delay=d, execution=execution, renders=renders)
    finally:
        mujoco.mjr_render = real
        del env.step
    return record, actions, env._env.env.sim.get_state().flatten().tobytes(), counted[0]


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.parametrize("model", [0, 1], ids=["B0", "M1"])
@pytest.mark.parametrize(("n", "d", "execution"), CELLS)
def test_rendering_only_what_is_read_changes_nothing(libero_object_env, policies, model, n, d, execution):
    env, policy = libero_object_env, policies[model]
    every = rollout(env, policy, n, d, execution, "all")
    used = rollout(env, policy, n, d, execution, "used")
    blank = dict(wall_seconds=None, policy_seconds=None, latency_ms_p50=None, latency_ms_p90=None, call_ms=None)
    assert dataclasses.replace(used[0], **blank, cold_ms=None) == dataclasses.replace(every[0], **blank, cold_ms=None)
    assert used[0].steps == MAX_STEPS and used[0].policy_calls >= 1 and used[0].obs_hash == every[0].obs_hash
    assert len(used[1]) == len(every[1]) and all(np.array_equal(a, b) for a, b in zip(used[1], every[1]))
    assert used[2] == every[2]  # the final simulator state
    # Two cameras at the reset's last settle step, and at each step whose observation a call would read: position
    # (N - d - 1) mod N of each N-step block (the loop does not know that the step limit ends the episode).
    read = [t for t in range(MAX_STEPS) if t % n == (n - d - 1) % n]
    assert (every[3], used[3]) == (2 + 2 * MAX_STEPS, 2 + 2 * len(read))


def test_an_unknown_render_mode_is_refused():
    with pytest.raises(ValueError, match="renders must be one of used, all"):
        run_trials([], None, libero_env.suite_tasks("libero_object", [0])[0], [], 1, 1, renders="some")
