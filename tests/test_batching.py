"""--batching exact|fast (issue 24) with the tiny B0 and M1: exact computes each episode on its own, so a
rollout's actions and outcome are those it gets alone, bit for bit, whatever batch it ran in; fast runs one
forward for the batch; the sweep resolves the choice where it resolves the device.

The simulator is faked (helpers.fake_env); the policies, the grid, the store and the noise are real.
"""

import dataclasses

import numpy as np
import pytest
import torch
from helpers.fake_env import FakeEnv

from smolmamba_cli import experts
from smolmamba_cli.evaluation import rollout, sweep
from smolmamba_cli.evaluation.protocol import eval_batching
from smolmamba_cli.evaluation.rollout import ChunkPolicy
from smolmamba_cli.evaluation.spec import SweepSpec
from smolmamba_cli.results.store import Store

SUITE, MAX_STEPS, TRIALS = "libero_goal", 6, 3


def fake_inputs(observations, language):
    """Policy inputs of the tiny checkpoints, each env's drawn from its own trial: a row never depends on
    the batch it is in (unlike a real batch, which is built row by row too)."""
    rows = []
    for obs in observations:
        g = torch.Generator().manual_seed(obs["trial"])
        rows.append(
            {
                "observation.images.image": torch.rand(1, 3, 64, 64, generator=g),
                "observation.images.image2": torch.rand(1, 3, 64, 64, generator=g),
                "observation.state": torch.randn(1, 8, generator=g),
            }
        )
    batch = {k: torch.cat([row[k] for row in rows]) for k in rows[0]}
    return batch | {"task": [language] * len(observations)}


class ReachEnv(FakeEnv):
    """Succeeds at the first step whose first action coordinate passes a threshold: outcomes and steps
    follow the actions, so a changed bit that matters shows in the stored rows."""

    def step(self, action):
        obs, _reward, _terminated, truncated, _info = super().step(action)
        done = bool(action[0] > 0.5)
        return obs, float(done), done, truncated, {"is_success": done}


class ReachPool:
    def __init__(self):
        self.envs = []

    def get(self, task, camera_size, n):
        envs = [ReachEnv() for _ in range(n)]
        self.envs += envs
        return envs

    def close(self):
        pass

    def actions(self) -> dict:
        """init state -> the actions of each rollout from it, in the order they ran."""
        out = {}
        for env in self.envs:
            out.setdefault(env.trial, []).append(np.stack(env.actions))
        return out


@pytest.fixture(scope="module")
def loaded(tiny_b0_m1):
    """label -> (policy, preprocessor, postprocessor) of the tiny B0 and M1, computing on one thread: on a
    busy box two threads contend (a tiny call takes seconds instead of a tenth)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    out = {}
    for path in tiny_b0_m1:
        policy, pre, post, _info = experts.load_pretrained(path)
        out[experts.inspect_checkpoint(path).label] = (policy, pre, post)
    yield out
    torch.set_num_threads(threads)


@pytest.fixture
def real_policies(monkeypatch, loaded):
    """The sweep's runner gets the tiny policies with the spec's batching, and the fake inputs."""
    monkeypatch.setattr(rollout, "policy_inputs", fake_inputs)
    monkeypatch.setattr(
        sweep._Runner,
        "policy",
        lambda self, i: ChunkPolicy(*loaded[self.runs.checkpoints[i].label], self.spec.batching),
    )


def batch_and_noise(policy, n=3):
    noise = torch.randn(n, *policy.noise_shape, generator=torch.Generator().manual_seed(7))
    return fake_inputs([{"trial": k} for k in range(n)], "open the drawer"), noise


@pytest.mark.parametrize("label", ["B0", "M1"])
def test_exact_gives_each_row_what_it_gets_alone_and_fast_one_forward_close_to_it(loaded, label, monkeypatch):
    exact, fast = ChunkPolicy(*loaded[label], "exact"), ChunkPolicy(*loaded[label], "fast")
    batch, noise = batch_and_noise(exact)
    alone = np.concatenate(
        [exact(fake_inputs([{"trial": k}], "open the drawer"), noise[k : k + 1]) for k in range(len(noise))]
    )
    forwards = []
    real = type(exact.policy).predict_action_chunk
    monkeypatch.setattr(
        type(exact.policy),
        "predict_action_chunk",
        lambda self, b, **kw: forwards.append(len(b["task"])) or real(self, b, **kw),
    )
    assert np.array_equal(exact(batch, noise), alone)  # bit for bit
    assert forwards == [1, 1, 1]
    forwards.clear()
    batched = fast(batch, noise)
    assert forwards == [3] and batched.shape == alone.shape
    np.testing.assert_allclose(batched, alone, atol=1e-4)


def test_batching_is_checked_and_resolved_by_device():
    with pytest.raises(ValueError, match="batching must be one of exact, fast, got 'quick'"):
        ChunkPolicy(None, None, None, "quick")
    assert [eval_batching(None, device) for device in ("cpu", "cuda", "cuda:1")] == ["exact", "fast", "fast"]
    assert eval_batching("exact", "cuda") == "exact" and eval_batching("fast", "cpu") == "fast"


def spec(checkpoints, trials=TRIALS, **how) -> SweepSpec:
    return SweepSpec(
        checkpoints=checkpoints,
        suites=[SUITE],
        task_ids=[0],
        horizons=(1, 4),
        trials=trials,
        max_steps=MAX_STEPS,
        device="cpu",
        **how,
    )


def rows(store) -> dict:
    return {(r.model, r.horizon, r.trial): (r.success, r.steps, r.policy_calls) for r in store.records()}


def test_an_exact_sweep_stores_what_each_trial_gives_alone(tiny_b0_m1, real_policies, monkeypatch, tmp_path):
    """The sweep runs each horizon's trials as one batch; exact must store, and step, what each trial does
    in a batch of its own."""
    batched = ReachPool()
    monkeypatch.setattr(sweep, "EnvPool", lambda: batched)
    with Store(tmp_path / "a.db") as store:
        sweep.run_sweep(store, spec(tiny_b0_m1), env_pool=batched)
        together = rows(store)
    assert len(together) == 2 * 2 * TRIALS
    assert {s for s, _, _ in together.values()} == {True, False}  # the outcomes depend on the actions

    alone = ReachPool()
    with Store(tmp_path / "b.db") as store:
        for k in range(TRIALS):  # trial k alone: a sweep resumed with trials 0..k-1 stored
            sweep.run_sweep(store, spec(tiny_b0_m1, trials=k + 1), env_pool=alone)
        assert rows(store) == together
    want, got = alone.actions(), batched.actions()
    assert want.keys() == got.keys()
    for k in want:
        assert len(got[k]) == len(want[k]) == 4  # 2 models x 2 horizons, in the same order
        assert all(np.array_equal(a, b) for a, b in zip(got[k], want[k]))


def test_the_spec_picks_the_batching_and_a_bad_one_is_refused(tiny_b0_m1, real_policies, monkeypatch, tmp_path):
    made = []
    real = sweep._Runner.policy
    monkeypatch.setattr(sweep._Runner, "policy", lambda self, i: made.append(self.spec.batching) or real(self, i))
    with Store(tmp_path / "r.db") as store:
        sweep.run_sweep(store, dataclasses.replace(spec(tiny_b0_m1), batching="fast"), env_pool=ReachPool())
        assert set(made) == {"fast"} and len(rows(store)) == 2 * 2 * TRIALS
        fields = store.protocol_fields()
        assert {fields[r.protocol_id].get("batching") for r in store.records()} == {"fast"}
    made.clear()
    with Store(tmp_path / "s.db") as store:
        sweep.run_sweep(store, spec(tiny_b0_m1), env_pool=ReachPool())
        assert set(made) == {"exact"}  # None on the CPU
        fields = store.protocol_fields()  # exact is what every protocol stored before the field ran: unset
        assert {fields[r.protocol_id].get("batching") for r in store.records()} == {None}
        with pytest.raises(sweep.ParamError, match="batching must be one of exact, fast, got 'quick'"):
            sweep.run_sweep(store, spec(tiny_b0_m1, batching="quick"), env_pool=ReachPool())
