"""The rollout loop's timing under an inference delay (issue 21), and what each rollout records of its policy calls,
on fake envs: a scripted policy's actions say which call, which chunk position and which observation step ran at
each step, so the executed sequence shows the timing exactly."""

import math
import sys
import types

import numpy as np
import pytest
import torch
from helpers.fake_env import FakeEnv, tiny_policy_inputs

from smolmamba_cli.evaluation import rollout
from smolmamba_cli.evaluation.noise import chunk_noise
from smolmamba_cli.evaluation.spec import Rtc
from smolmamba_cli.libero.env import observation_hash
from smolmamba_cli.libero.suites import Task

TASK = Task("libero_goal", 0, "open_the_drawer", "open the drawer")
CHUNK = 10


class StepEnv(FakeEnv):
    """A FakeEnv whose observations say the step they were taken at."""

    def reset_to(self, k, seed=None):
        return {**super().reset_to(k, seed), "step": 0}

    def step(self, action):
        obs, *rest = super().step(action)
        return {**obs, "step": len(self.actions)}, *rest


class ScriptedPolicy:
    """Entry j of the chunk of an episode's call c, observing at step s, is the action [c, j, s, 0, 0, 0, 0];
    keeps each call's trials, observation steps and noise rows."""

    def __init__(self, chunk_size=CHUNK):
        self.chunk_size, self.noise_shape = chunk_size, (chunk_size, 7)
        self.calls, self.batches, self.noise = {}, [], {}

    def __call__(self, batch, noise):
        self.batches.append([(o["trial"], o["step"]) for o in batch])
        chunk = np.zeros((len(batch), self.chunk_size, 7), np.float32)
        for row, obs in enumerate(batch):
            c = self.calls[obs["trial"]] = self.calls.get(obs["trial"], -1) + 1
            self.noise[obs["trial"], c] = noise[row].clone()
            chunk[row, :, 0], chunk[row, :, 1], chunk[row, :, 2] = c, np.arange(self.chunk_size), obs["step"]
        return chunk


@pytest.fixture(autouse=True)
def fake_inputs(monkeypatch):
    monkeypatch.setattr(rollout, "policy_inputs", lambda obs, language: list(obs))


def executed(env):
    """(call, chunk position, observation step) of each action the env was given."""
    return [tuple(int(x) for x in a[:3]) for a in env.actions]


def expected(steps, n, d):
    """The timing of issue 21: call 0 observes at 0 and runs 0..N-1; call k observes at kN-d and runs d..d+N-1."""
    return [(0, t, 0) if t < n else (t // n, d + t % n, (t // n) * n - d) for t in range(steps)]


def run(envs, policy, trials, n, steps, **kw):
    return rollout.run_trials(envs, policy, TASK, trials, n, max_steps=steps, **kw)


# ----------------------------------------------------------------------------- timing


@pytest.mark.parametrize("n", [1, 3, 5])
def test_sync_executes_the_first_n_actions_of_chunks_observed_at_kn(n):
    envs, policy = [StepEnv(), StepEnv(succeed_at=4)], ScriptedPolicy()
    records = run(envs, policy, [0, 1], n, 11)
    assert executed(envs[0]) == [(t // n, t % n, (t // n) * n) for t in range(11)] == expected(11, n, 0)
    assert [(r.steps, r.policy_calls, r.delay, r.execution) for r in records] == [
        (11, math.ceil(11 / n), 0, "sync"),
        (4, math.ceil(4 / n), 0, "sync"),
    ]


@pytest.mark.parametrize(("n", "d"), [(5, 2), (5, 5), (3, 1), (1, 1), (4, 3)])
@pytest.mark.parametrize("mode", ["naive", "rtc"])
def test_delayed_call_observes_at_kn_minus_d_and_runs_actions_d_on(fake_rtc, mode, n, d):
    envs, policy = [StepEnv(), StepEnv(succeed_at=7)], ScriptedPolicy()
    records = run(envs, policy, [0, 1], n, 13, delay=d, execution=mode)
    assert executed(envs[0]) == expected(13, n, d)
    assert executed(envs[1]) == expected(7, n, d)
    # Every call is batched at its observation step, both episodes in lockstep until one ends.
    observed = sorted({s for batch in policy.batches for _trial, s in batch})
    assert observed == sorted({0} | {k * n - d for k in range(1, math.ceil(13 / n) + 1) if k * n - d < 13})
    assert all(len({s for _t, s in batch}) == 1 for batch in policy.batches)
    assert [(r.delay, r.execution) for r in records] == [(d, mode)] * 2


def test_naive_at_delay_0_is_sync_bit_for_bit():
    class NoisePolicy(ScriptedPolicy):
        """Actions that depend on each call's noise: a sync and a naive rollout agree only with the same draws."""

        def __call__(self, batch, noise):
            return super().__call__(batch, noise) + noise[:, :, :7].numpy()

    out = {}
    for mode in ("sync", "naive"):
        envs = [StepEnv(succeed_at=5), StepEnv(), StepEnv(fail_at=6)]
        policy = NoisePolicy()
        records = run(envs, policy, [3, 1, 2], 3, 10, execution=mode)
        facts = [(r.trial, r.success, r.steps, r.policy_calls, r.error, r.chunk_jump) for r in records]
        out[mode] = facts, [np.stack(e.actions) for e in envs], policy.batches
    (sync_facts, sync_actions, sync_batches), (naive_facts, naive_actions, naive_batches) = out["sync"], out["naive"]
    assert naive_facts == sync_facts and naive_batches == sync_batches
    assert all(np.array_equal(a, b) for a, b in zip(sync_actions, naive_actions))


def test_a_call_counts_when_its_episode_ends_before_its_chunk_runs():
    # N=3, d=1: call 1 observes at step 2; the episode succeeds at step 3, before call 1's chunk is due.
    env, policy = StepEnv(succeed_at=3), ScriptedPolicy()
    (record,) = run([env], policy, [0], 3, 10, delay=1, execution="naive")
    assert (record.steps, record.policy_calls, record.success) == (3, 2, True)
    assert policy.batches == [[(0, 0)], [(0, 2)]]
    (sync,) = run([StepEnv(succeed_at=3)], ScriptedPolicy(), [0], 3, 10)
    assert sync.policy_calls == 1


@pytest.mark.parametrize(
    ("mode", "d", "n", "problem"),
    [
        ("naive", 4, 3, "outside 0..N=3"),
        ("rtc", -1, 3, "outside 0..N=3"),
        ("naive", 4, 7, "exceeds the chunk size 10"),
        ("sync", 2, 3, "sync execution waits for every chunk"),
        ("async", 0, 3, "execution must be one of sync, naive, rtc"),
    ],
)
def test_impossible_cells_are_refused_before_anything_runs(mode, d, n, problem):
    env = StepEnv()
    with pytest.raises(ValueError, match=problem):
        run([env], ScriptedPolicy(), [0], n, 10, delay=d, execution=mode)
    assert env.resets == []


# ----------------------------------------------------------------------------- rtc's guidance and the noise


@pytest.fixture
def fake_rtc(monkeypatch):
    """evaluation.rtc.rtc_chunks as a stand-in: the scripted chunk, a raw chunk whose entry j is [trial, call, j],
    and each call's left-over rows, delay and settings kept."""
    seen = []

    def rtc_chunks(policy, batch, noise, left_over, delay, settings):
        chunk = policy(batch, noise)
        raws = [torch.tensor([[o["trial"], chunk[row, 0, 0], j] for j in range(CHUNK)]) for row, o in enumerate(batch)]
        seen.append([(o["trial"], lo, delay, settings) for o, lo in zip(batch, left_over)])
        return chunk, raws

    monkeypatch.setitem(sys.modules, "smolmamba_cli.evaluation.rtc", types.SimpleNamespace(rtc_chunks=rtc_chunks))
    return seen


@pytest.mark.parametrize(("n", "d"), [(5, 2), (4, 0), (3, 3)])
def test_rtc_is_guided_by_the_previous_raw_chunk_from_the_observation_step_on(fake_rtc, n, d):
    settings = object()
    run([StepEnv(), StepEnv(succeed_at=6)], ScriptedPolicy(), [0, 1], n, 12, delay=d, execution="rtc", rtc=settings)
    assert [[(trial, lo is None) for trial, lo, *_ in call] for call in fake_rtc[:1]] == [[(0, True), (1, True)]]
    for k, call in enumerate(fake_rtc[1:], start=1):
        for trial, left_over, delay, got in call:
            # prev_raw[s_k - s_{k-1}:]: from N-d for call 1 (s_0 = 0), from N after.
            start = n - d if k == 1 else n
            assert torch.equal(left_over, torch.tensor([[trial, k - 1, j] for j in range(start, CHUNK)]))
            assert (delay, got) == (d, settings)


@pytest.mark.parametrize("mode", ["naive", "rtc"])
def test_a_call_index_gets_the_same_noise_at_every_delay(fake_rtc, mode):
    draws = {}
    for d in (0, 1, 3):
        policy = ScriptedPolicy()
        run([StepEnv(), StepEnv()], policy, [4, 9], 3, 12, delay=d, execution=mode, noise_seed=5)
        draws[d] = policy.noise
    assert draws[0].keys() <= draws[3].keys()  # a delay can add a call at the end
    for d, noise in draws.items():
        for (trial, c), row in noise.items():
            assert torch.equal(row, chunk_noise(5, TASK.suite, TASK.task_id, trial, 3, c, (CHUNK, 7))), (d, trial, c)
            assert torch.equal(row, draws[3][trial, c])


# ----------------------------------------------------------------------------- what each rollout records


def test_chunk_jump_is_the_mean_distance_between_chunks_consecutive_executed_actions():
    # N=3, d=1, 9 steps: chunk 0 runs (0,j,0) for j=0..2, chunk 1 (1,j,2) for j=1..3, chunk 2 (2,j,5) for j=1..3.
    (naive,) = run([StepEnv()], ScriptedPolicy(), [0], 3, 9, delay=1, execution="naive")
    jump_01 = math.dist((0, 2, 0), (1, 1, 2))  # sqrt(6)
    jump_12 = math.dist((1, 3, 2), (2, 1, 5))  # sqrt(14)
    assert naive.chunk_jump == pytest.approx((jump_01 + jump_12) / 2, abs=1e-12)
    (sync,) = run([StepEnv()], ScriptedPolicy(), [0], 3, 6)
    assert sync.chunk_jump == pytest.approx(math.dist((0, 2, 0), (1, 0, 3)), abs=1e-12)
    # One chunk executed (the second call's never ran): no jump.
    (one,) = run([StepEnv(succeed_at=3)], ScriptedPolicy(), [0], 3, 9, delay=1, execution="naive")
    assert one.policy_calls == 2 and one.chunk_jump is None


def test_obs_hash_is_of_the_first_observation_only():
    class LaterEnv(StepEnv):
        """The same first observation, different later ones."""

        def step(self, action):
            obs, *rest = super().step(action)
            return {**obs, "extra": np.ones(3)}, *rest

    a, b, other = (
        run([env], ScriptedPolicy(), [k], 2, 4)[0] for env, k in ((StepEnv(), 0), (LaterEnv(), 0), (StepEnv(), 1))
    )
    assert a.obs_hash == b.obs_hash == observation_hash({"trial": 0, "step": 0})
    assert other.obs_hash != a.obs_hash and len(a.obs_hash) == 16


def test_observation_hash_covers_images_and_state_in_a_fixed_order():
    image = np.zeros((4, 4, 3), np.uint8)
    obs = {"pixels": {"image": image, "image2": image + 1}, "robot_state": {"eef": {"pos": np.zeros(3)}}}
    reordered = {"robot_state": obs["robot_state"], "pixels": {"image2": image + 1, "image": image}}
    assert observation_hash(obs) == observation_hash(reordered)
    pixel = {**obs, "pixels": {"image": image, "image2": (image + 1).copy()}}
    pixel["pixels"]["image2"][0, 0, 0] = 7
    state = {**obs, "robot_state": {"eef": {"pos": np.array([0.0, 0.0, 1e-9])}}}
    dtype = {**obs, "robot_state": {"eef": {"pos": np.zeros(3, np.float32)}}}
    hashes = {observation_hash(o) for o in (obs, pixel, state, dtype)}
    assert len(hashes) == 4


def test_instruction_is_the_language_the_policy_was_given(monkeypatch):
    from smolmamba_cli.libero.env import suite_tasks

    task = suite_tasks("libero_object_lan", [0])[0]  # the perturbed words are in the BDDL file, not its name
    given = []
    monkeypatch.setattr(rollout, "policy_inputs", lambda obs, language: given.append(language) or list(obs))
    (record,) = rollout.run_trials([StepEnv()], ScriptedPolicy(), task, [0], 2, max_steps=4)
    assert given == [task.language] * 2 and record.instruction == "grab alphabet soup and put it into basket"

    class BadReset(FakeEnv):
        def reset_to(self, k, seed=None):
            raise ValueError("bad state")

    (failed,) = rollout.run_trials([BadReset()], ScriptedPolicy(), task, [0], 2, max_steps=4)
    assert (failed.instruction, failed.obs_hash, failed.policy_calls, failed.latency_ms_p50) == (None, None, 0, None)


class FakeClock:
    """perf_counter for the rollout module: time moves only while the policy computes."""

    def __init__(self):
        self.now = 0.0

    def perf_counter(self):
        return self.now


@pytest.mark.parametrize(("batching", "row_ms"), [("exact", 10.0), ("fast", 20.0)])
def test_policy_seconds_and_latency_are_each_rollouts_share(monkeypatch, batching, row_ms):
    clock = FakeClock()
    monkeypatch.setattr(rollout, "time", clock)

    class TimedPolicy(ScriptedPolicy):
        def __call__(self, batch, noise):
            clock.now += 0.01 * len(batch)  # 10 ms a row
            return super().__call__(batch, noise)

    policy = TimedPolicy()
    policy.batching = batching
    # Two episodes share every call: exact rows take 10 ms each, one after another; a fast call's rows all
    # wait for its 20 ms. Either way a rollout's share of the policy's time is half of each call.
    records = run([StepEnv(), StepEnv()], policy, [0, 1], 2, 6)
    for r in records:
        assert r.policy_calls == 3 and r.policy_seconds == pytest.approx(0.03)
        assert (r.latency_ms_p50, r.latency_ms_p90) == (pytest.approx(row_ms), pytest.approx(row_ms))
        assert r.wall_seconds == pytest.approx(0.03, abs=1e-3)


def test_rtc_rows_latency_is_their_own_under_fast_batching(monkeypatch, fake_rtc):
    """rtc_chunks computes its rows one after another whatever the batching: a row's latency is its share."""
    clock = FakeClock()
    monkeypatch.setattr(rollout, "time", clock)

    class TimedPolicy(ScriptedPolicy):
        def __call__(self, batch, noise):
            clock.now += 0.01 * len(batch)
            return super().__call__(batch, noise)

    policy = TimedPolicy()
    policy.batching = "fast"
    records = run([StepEnv(), StepEnv(), StepEnv()], policy, [0, 1, 2], 2, 6, delay=1, execution="rtc")
    assert [r.latency_ms_p50 for r in records] == pytest.approx([10.0] * 3)


def test_latency_percentiles_are_over_the_rollouts_calls(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr(rollout, "time", clock)
    costs = iter([0.001, 0.002, 0.003, 0.004, 0.010])

    class TimedPolicy(ScriptedPolicy):
        def __call__(self, batch, noise):
            clock.now += next(costs)
            return super().__call__(batch, noise)

    (record,) = run([StepEnv()], TimedPolicy(), [0], 1, 5)
    assert record.latency_ms_p50 == pytest.approx(3.0) and record.latency_ms_p90 == pytest.approx(7.6)
    assert record.policy_seconds == pytest.approx(0.020)


def test_flops_per_call_counted_on_the_first_row_once_per_policy_and_kind_of_input(monkeypatch):
    counted = []

    def call_flops(policy, batch_one, noise_one):
        counted.append((batch_one, noise_one.clone()))
        return types.SimpleNamespace(prefix=1, expert=2, total=100 + len(counted))

    monkeypatch.setitem(sys.modules, "smolmamba_cli.experts.flops", types.SimpleNamespace(call_flops=call_flops))

    class LoadedPolicy(rollout.ChunkPolicy):
        """A ChunkPolicy (the kind whose FLOPs are counted) that computes nothing."""

        def __init__(self):
            self.noise_shape = (CHUNK, 7)

        def __call__(self, batch, noise):
            return np.zeros((len(noise), CHUNK, 7), np.float32)

    # A stand-in policy has no FLOPs to count.
    assert run([StepEnv()], ScriptedPolicy(), [0], 2, 4)[0].flops_per_call is None and not counted

    def inputs(obs, language):
        return {
            "observation.state": torch.tensor([[o["trial"], o["step"]] for o in obs]),
            "task": [language] * len(obs),
        }

    monkeypatch.setattr(rollout, "policy_inputs", inputs)
    policy = LoadedPolicy()
    records = run([StepEnv(), StepEnv()], policy, [3, 1], 2, 6)
    assert [r.flops_per_call for r in records] == [101, 101] and len(counted) == 1
    batch_one, noise_one = counted[0]
    assert torch.equal(batch_one["observation.state"], torch.tensor([[3, 0]])) and batch_one["task"] == [TASK.language]
    assert torch.equal(noise_one[0], chunk_noise(0, TASK.suite, TASK.task_id, 3, 2, 0, (CHUNK, 7)))
    # Other values of the same shapes and words: not counted again; other words, or another policy: counted.
    assert run([StepEnv()], policy, [5], 2, 4)[0].flops_per_call == 101 and len(counted) == 1
    other = Task(TASK.suite, 1, "close_the_drawer", "close the drawer")
    assert rollout.run_trials([StepEnv()], policy, other, [0], 2, max_steps=4)[0].flops_per_call == 102
    assert run([StepEnv()], LoadedPolicy(), [0], 2, 4)[0].flops_per_call == 103


# ----------------------------------------------------------------------------- a tiny real policy


def tensor_inputs(observations, language):
    """Policy inputs that differ with each observation's trial and step, for the tiny policies."""
    return tiny_policy_inputs(len(observations), language, sum(100 * o["trial"] + o["step"] for o in observations))


@pytest.mark.slow  # a minute on a loaded 2-core box: the first calls and the FLOP count of a real forward
def test_tiny_m1_rolls_out_delayed_under_rtc_and_counts_its_flops(tiny_b0_m1, monkeypatch):
    """M1 under RTC (its guidance takes a gradient through the expert), through the loop: the left-over slices
    of real chunks, FLOPs counted on the first row's real inputs."""
    from smolmamba_cli import experts
    from smolmamba_cli.experts.flops import call_flops

    policy = rollout.ChunkPolicy(*experts.load_pretrained(tiny_b0_m1[1])[:3])
    monkeypatch.setattr(rollout, "policy_inputs", tensor_inputs)
    # d=1, N=2: calls observe steps 0, 1 and 3.
    env = StepEnv()
    (record,) = run([env], policy, [0], 2, 5, delay=1, execution="rtc", rtc=Rtc(rtc_overlap=3))
    first = rollout.batch_row(tensor_inputs([{"trial": 0, "step": 0}], TASK.language), 0)
    total = call_flops(policy, first, chunk_noise(0, TASK.suite, TASK.task_id, 0, 2, 0, policy.noise_shape)[None]).total
    assert (record.steps, record.policy_calls, record.delay, record.execution, record.error) == (5, 3, 1, "rtc", None)
    assert record.flops_per_call == total > 0 and record.chunk_jump > 0
    assert record.latency_ms_p90 >= record.latency_ms_p50 > 0 and np.isfinite(np.stack(env.actions)).all()
