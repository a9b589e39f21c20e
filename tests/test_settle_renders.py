"""A reset renders the cameras at its last settle step only, and observes and simulates as lerobot's own reset."""

import mujoco
import numpy as np
import pytest

from smolmamba_cli.libero import env as libero_env


@pytest.fixture(scope="module")
def env(libero_object_env):
    return libero_object_env


def rollout(env, reset) -> tuple[list[str], list[bytes], int]:
    """Observation hashes and simulator states of a reset and two steps after it, and the renders of the reset."""
    renders, render = 0, mujoco.mjr_render

    def counted(*args, **kwargs):
        nonlocal renders
        renders += 1
        return render(*args, **kwargs)

    mujoco.mjr_render = counted
    try:
        obs = reset()
    finally:
        mujoco.mjr_render = render
    sim = env._env.env.sim
    hashes, states = [libero_env.observation_hash(obs)], [sim.get_state().flatten().tobytes()]
    for action in np.random.default_rng(0).uniform(-1, 1, (2, 7)):
        hashes.append(libero_env.observation_hash(env.step(action)[0]))
        states.append(sim.get_state().flatten().tobytes())
    return hashes, states, renders


def lerobot_reset(env, k: int, seed: int):
    env.init_state_id = k
    return env.reset(seed=seed)[0]  # lerobot's LiberoEnv.reset, every render done


@pytest.mark.sim
@pytest.mark.slow
def test_reset_skips_discarded_renders_bit_for_bit(env):
    k = 3
    env.reset_to(k)  # the simulator built
    plain = rollout(env, lambda: lerobot_reset(env, k, seed=7))
    fast = rollout(env, lambda: env.reset_to(k, seed=7))
    assert fast[:2] == plain[:2]  # the same images, robot state and physics, after the reset and after steps
    assert fast[2] == 2 and plain[2] >= 2 * libero_env.SETTLE_STEPS  # both cameras once, at the last settle step
    assert env._env.step.__func__ is type(env._env).step  # the settle-step counter is gone
