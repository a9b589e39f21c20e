"""Task lookup, init states, settle steps and observation conversion against the real simulator."""

import numpy as np
import pytest
import torch

from smolmamba_cli import specs
from smolmamba_cli.errors import UserError
from smolmamba_cli.libero import env as libero_env
from smolmamba_cli.libero.suites import BASE_SUITES


def test_parse_ids():
    assert specs.parse_ids("0-2,5,1", "task") == [0, 1, 2, 5]
    assert specs.parse_ids(None, "task") is None and specs.parse_ids("all", "task") is None
    for bad in ("", "1-", "a", "3-1", "-1", "1,,2"):
        with pytest.raises(UserError):
            specs.parse_ids(bad, "task")


def test_tasks_and_init_states():
    for suite in BASE_SUITES:
        tasks = libero_env.suite_tasks(suite)
        assert [t.task_id for t in tasks] == list(range(10))
        assert len({t.name for t in tasks}) == 10 and all(t.language for t in tasks)
    task = libero_env.suite_tasks("libero_object", [3])[0]
    states = libero_env.init_states(task)
    assert states.shape[0] == 50 and states.ndim == 2
    with pytest.raises(UserError, match="no task 10"):
        libero_env.suite_tasks("libero_goal", [10])


@pytest.fixture(scope="module")
def env(libero_object_env):
    return libero_object_env


@pytest.mark.sim
@pytest.mark.slow
def test_reset_to_init_state_then_settle(env):
    obs = env.reset_to(3)
    sim_env = env._env.env
    assert sim_env.timestep == libero_env.SETTLE_STEPS  # the settle steps ran and are the only ones so far
    again = env.reset_to(3)
    np.testing.assert_allclose(again["robot_state"]["eef"]["pos"], obs["robot_state"]["eef"]["pos"], atol=1e-6)
    objects = sim_env.sim.data.qpos.copy()
    env.reset_to(4)
    assert not np.allclose(sim_env.sim.data.qpos, objects)  # another init state, another layout
    with pytest.raises(UserError, match="no init state 50"):
        env.reset_to(50)


@pytest.mark.sim
@pytest.mark.slow
def test_policy_inputs_match_lerobot_libero_processing(env):
    from robosuite.utils.transform_utils import quat2axisangle

    obs = env.reset_to(0)
    batch = libero_env.policy_inputs([obs, obs], env.spec_task.language)
    assert batch["task"] == [env.spec_task.language] * 2
    for key, cam in (("observation.images.image", "image"), ("observation.images.image2", "image2")):
        img = batch[key]
        assert img.shape == (2, 3, 64, 64) and img.dtype == torch.float32
        raw = obs["pixels"][cam][::-1, ::-1].astype(np.float32) / 255  # upside down in robosuite
        np.testing.assert_allclose(img[0].permute(1, 2, 0).numpy(), raw, atol=1e-6)
    rs = obs["robot_state"]
    want = np.concatenate([rs["eef"]["pos"], quat2axisangle(rs["eef"]["quat"].copy()), rs["gripper"]["qpos"]])
    state = batch["observation.state"]
    assert state.shape == (2, 8) and state.dtype == torch.float32
    np.testing.assert_allclose(state[1].numpy(), want, atol=1e-5)
    frame = libero_env.view_frame(obs)
    assert frame.shape == (64, 128, 3) and frame.dtype == np.uint8
    np.testing.assert_array_equal(frame[:, 64:], obs["pixels"]["image2"][::-1, ::-1])
