"""Common random numbers: noise and scenes depend only on the rollout's place in the grid, bit for bit."""

import dataclasses
import math

import numpy as np
import pytest
import torch
from helpers.checkpoints import build_tiny_checkpoint
from helpers.fake_env import FakeEnv

from smolmamba_cli.evaluation import rollout
from smolmamba_cli.evaluation.noise import NOISE_SCHEME, chunk_noise, draw, noise_key, scene_seed
from smolmamba_cli.evaluation.spec import SweepSpec
from smolmamba_cli.evaluation.sweep import run_sweep
from smolmamba_cli.libero import env as libero_env
from smolmamba_cli.libero.env import EnvPool
from smolmamba_cli.libero.suites import Task, max_steps
from smolmamba_cli.results.store import Store

KEY = dict(noise_seed=0, suite="libero_goal", task_id=0, init_state=3, horizon=25, step=2)


def test_noise_is_a_function_of_its_key_only():
    a = chunk_noise(**KEY, shape=(50, 32))
    assert a.dtype == torch.float32 and a.shape == (50, 32)
    torch.manual_seed(123)  # the global generator plays no part
    assert torch.equal(chunk_noise(**KEY, shape=(50, 32)), a)
    for change in (
        {"noise_seed": 1},
        {"suite": "libero_10"},
        {"task_id": 1},
        {"init_state": 4},
        {"horizon": 50},
        {"step": 3},
    ):
        assert not torch.equal(chunk_noise(**(KEY | change), shape=(50, 32)), a), change
    seed = scene_seed(0, "libero_goal", 0, 3)
    assert seed == scene_seed(0, "libero_goal", 0, 3) != scene_seed(1, "libero_goal", 0, 3)
    assert 0 <= seed < 2**32


def paper_grid_keys():
    """(noise seed, suite, task, init state, horizon, policy call) of every policy call the paper's grid can
    make: 4 suites x 10 tasks x 10 trials x N = 1, 25, 50, up to each suite's step limit."""
    return [
        (0, suite, task, k, n, call)
        for suite in ("libero_spatial", "libero_object", "libero_goal", "libero_10")
        for task in range(10)
        for k in range(10)
        for n in (1, 25, 50)
        for call in range(math.ceil(max_steps(suite) / n))
    ]


def test_the_paper_grid_draws_distinct_noise_and_scenes():
    keys = paper_grid_keys()
    assert len(keys) == 146_600
    # crn-v1 seeded torch's mt19937, which keeps 32 bits of a seed: 4 pairs of these keys drew the same noise.
    assert len({noise_key(*k) for k in keys}) == len(keys)
    scenes = {k[:4] for k in keys}
    assert len({scene_seed(*s) for s in scenes}) == len(scenes) == 400


def test_the_noise_generator_uses_every_bit_of_its_key():
    key = noise_key(**KEY)
    assert 0 <= key < 2**128
    draws = [draw(key ^ (1 << bit), (8,)) for bit in (0, 31, 32, 63, 64, 95, 96, 127)]
    for i, a in enumerate(draws):
        assert not torch.equal(a, draw(key, (8,)))
        assert all(not torch.equal(a, b) for b in draws[i + 1 :])
    assert NOISE_SCHEME == "crn-v2"  # the generator changed: rollouts of crn-v1 must not pool with these


def test_b0_and_m1_draw_the_same_noise(tmp_path):
    """The sampler noise reaches lerobot's sample_actions unchanged, and both experts take the same shape."""
    from lerobot.policies.smolvla.modeling_smolvla import VLAFlowMatching

    from smolmamba_cli import experts

    shapes, seen = set(), []
    real = VLAFlowMatching.sample_actions

    def spy(self, *args, noise=None, **kwargs):
        seen.append(noise.clone())
        return real(self, *args, noise=noise, **kwargs)

    VLAFlowMatching.sample_actions = spy
    try:
        for mixer in ("attention", "mamba"):
            policy = rollout.ChunkPolicy(*experts.load_pretrained(build_tiny_checkpoint(tmp_path / mixer, mixer))[:3])
            shapes.add(policy.noise_shape)
            batch = {
                "observation.state": torch.zeros(1, 8),
                "task": ["x"],
                **{f"observation.images.{k}": torch.zeros(1, 3, 256, 256) for k in ("image", "image2")},
            }
            noise = chunk_noise(**KEY, shape=policy.noise_shape)[None]
            policy(batch, noise)
    finally:
        VLAFlowMatching.sample_actions = real
    assert len(shapes) == 1 and len(seen) == 2 and torch.equal(seen[0], seen[1])
    assert torch.equal(seen[0], chunk_noise(**KEY, shape=shapes.pop())[None])


class NoiseRecorder:
    """A fake policy that keeps each call's noise rows."""

    chunk_size, noise_shape = 4, (4, 7)

    def __init__(self):
        self.calls = []

    def __call__(self, batch, noise):
        self.calls.append(noise.clone())
        return np.zeros((len(batch), self.chunk_size, 7), np.float32)


def test_an_episode_gets_its_own_noise_rows_in_any_batch(monkeypatch):
    monkeypatch.setattr(rollout, "policy_inputs", lambda obs, language: list(obs))
    task = Task("libero_goal", 0, "t", "t")
    batched, alone = NoiseRecorder(), NoiseRecorder()
    envs, env = [FakeEnv(), FakeEnv(), FakeEnv()], FakeEnv()
    rollout.run_trials(envs, batched, task, [0, 1, 2], 2, max_steps=6, noise_seed=7)
    rollout.run_trials([env], alone, task, [1], 2, max_steps=6, noise_seed=7)
    # Each reset gets the scene seed of its own init state, alone or in a batch.
    assert [e.resets for e in envs] == [[(k, scene_seed(7, "libero_goal", 0, k))] for k in (0, 1, 2)]
    assert env.resets == envs[1].resets and len({e.resets[0][1] for e in envs}) == 3
    assert len(batched.calls) == len(alone.calls) == 3
    for step, (b, a) in enumerate(zip(batched.calls, alone.calls)):
        assert torch.equal(b[1], a[0])
        assert torch.equal(a[0], chunk_noise(7, "libero_goal", 0, 1, 2, step, (4, 7)))
        assert not torch.equal(b[0], b[1])


# ------------------------------------------------------------------- the real simulator, tiny policy, bit for bit

TASK_ID, HORIZON, MAX_STEPS = 0, 2, 6  # libero_goal task 0 has a cabinet: a fixture placed at random on reset


@pytest.fixture
def recorded(monkeypatch):
    """Per (horizon, trial) of each sweep: the actions executed and the fixtures' body positions at reset."""
    env_cls = libero_env._libero_env_class()
    real_reset, real_step = env_cls.reset_to, env_cls.step
    log = {}

    def reset_to(self, k, seed=None):
        obs = real_reset(self, k, seed)
        self.trial = k
        log.setdefault("scenes", {})[k] = np.array(self._env.sim.model.body_pos)
        return obs

    def step(self, action):
        log.setdefault("actions", {}).setdefault(self.trial, []).append(np.array(action))
        return real_step(self, action)

    monkeypatch.setattr(env_cls, "reset_to", reset_to)
    monkeypatch.setattr(env_cls, "step", step)
    return log


@pytest.mark.sim
@pytest.mark.slow
def test_rollout_is_the_same_alone_in_a_batch_after_resume_and_in_a_shard(tmp_path, recorded):
    ckpt = build_tiny_checkpoint(tmp_path / "m1", "mamba")
    spec = SweepSpec(
        checkpoints=[ckpt], suites=["libero_goal"], task_ids=[TASK_ID], horizons=[HORIZON], max_steps=MAX_STEPS
    )
    pool = EnvPool()
    try:
        # A: trials 0 and 1 together, in one batch.
        first = Store(tmp_path / "a.db")
        run_sweep(first, dataclasses.replace(spec, trials=2), env_pool=pool)
        a = {k: (recorded["actions"].pop(k), recorded["scenes"].pop(k)) for k in (0, 1)}
        pool.close()  # fresh simulators, and other global generator states
        torch.manual_seed(1234)
        np.random.seed(99)
        # B: a resumed sweep in shard 1 of 2 (task 1 is shard 2's); trial 0 at N=2 is stored already, so
        # trial 1 runs alone, after a batch at N=1 on the same simulators.
        second = Store(tmp_path / "b.db")
        run_sweep(second, dataclasses.replace(spec, trials=1), env_pool=pool)
        alone0 = recorded["actions"].pop(0), recorded["scenes"].pop(0)
        recorded.clear()
        resumed = dataclasses.replace(spec, task_ids=[TASK_ID, 1], horizons=[1, HORIZON], trials=2, shard=(1, 2))
        summary = run_sweep(second, resumed, env_pool=pool)
    finally:
        pool.close()
    assert (summary.total, summary.skipped, summary.ran) == (4, 1, 3)
    actions, scene = recorded["actions"][1][-MAX_STEPS:], recorded["scenes"][1]  # the last reset of trial 1: N=2
    assert len(actions) == len(a[1][0]) == MAX_STEPS
    for step, (x, y) in enumerate(zip(actions, a[1][0])):
        np.testing.assert_array_equal(x, y, err_msg=f"step {step}")
    np.testing.assert_array_equal(scene, a[1][1])
    np.testing.assert_array_equal(np.stack(alone0[0]), np.stack(a[0][0]))  # trial 0: alone vs in the batch
    np.testing.assert_array_equal(alone0[1], a[0][1])
    key = lambda r: (r.horizon, r.trial)  # noqa: E731
    stored_a = {key(r): (r.success, r.steps, r.policy_calls) for r in first.records()}
    stored_b = {key(r): (r.success, r.steps, r.policy_calls) for r in second.records()}
    assert stored_b[(HORIZON, 1)] == stored_a[(HORIZON, 1)] and stored_b[(HORIZON, 0)] == stored_a[(HORIZON, 0)]
