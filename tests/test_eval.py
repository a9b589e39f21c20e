"""Rollouts: the batch loop on fake envs (exact), then `smva eval` on the real simulator with a tiny policy."""

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers.checkpoints import build_tiny_checkpoint
from helpers.fake_env import FakeEnv

from smolmamba_cli.evaluation import rollout
from smolmamba_cli.evaluation.spec import SweepSpec
from smolmamba_cli.evaluation.sweep import run_sweep
from smolmamba_cli.libero import env as libero_env
from smolmamba_cli.libero.env import EnvPool
from smolmamba_cli.libero.suites import Task
from smolmamba_cli.results.store import Store

SMVA = Path(sys.executable).with_name("smva")
TASK = Task(
    "libero_object",
    0,
    "pick_up_the_alphabet_soup_and_place_it_in_the_basket",
    "pick up the alphabet soup and place it in the basket",
)


# ----------------------------------------------------------------------------- the loop, on fake envs


class CountingPolicy:
    """Chunk entry j of call c is the action [c, j, 0, ...]; remembers the batch size of each call."""

    def __init__(self, chunk_size=6):
        self.chunk_size, self.batches = chunk_size, []
        self.noise_shape = (chunk_size, 7)

    def __call__(self, batch, noise):
        assert noise.shape == (len(batch), *self.noise_shape)
        self.batches.append(len(batch))
        chunk = np.zeros((len(batch), self.chunk_size, 7), np.float32)
        chunk[:, :, 0] = len(self.batches) - 1
        chunk[:, :, 1] = np.arange(self.chunk_size)
        return chunk


@pytest.fixture
def fake_inputs(monkeypatch):
    monkeypatch.setattr(rollout, "policy_inputs", lambda obs, language: list(obs))


@pytest.mark.parametrize("horizon", [1, 3, 6])
def test_executes_first_n_actions_of_each_chunk(fake_inputs, horizon):
    envs, policy, done = [FakeEnv(), FakeEnv(succeed_at=4)], CountingPolicy(), []
    results = rollout.run_trials(envs, policy, TASK, [7, 2], horizon, max_steps=10, on_done=done.append)
    assert [r.trial for r in results] == [2, 7]
    assert sorted(r.trial for r in done) == [2, 7]  # each reported once, as it ended
    by_trial = {r.trial: r for r in results}
    assert (by_trial[7].success, by_trial[7].steps) == (False, 10)
    assert (by_trial[2].success, by_trial[2].steps) == (True, 4)
    for r in results:
        assert r.policy_calls == math.ceil(r.steps / horizon) and r.error is None
    executed = [(int(a[0]), int(a[1])) for a in envs[0].actions]
    assert executed == [(i // horizon, i % horizon) for i in range(10)]
    # One batched call per replanning step, shrinking as rollouts end.
    assert len(policy.batches) == math.ceil(10 / horizon)
    assert policy.batches[0] == 2 and policy.batches[-1] == 1


def test_simulator_exception_ends_only_its_rollout(fake_inputs):
    envs = [FakeEnv(fail_at=3), FakeEnv()]
    results = rollout.run_trials(envs, CountingPolicy(), TASK, [0, 1], 2, max_steps=5)
    assert results[0].error == "RuntimeError: MuJoCo exploded"
    assert (results[0].success, results[0].steps, results[0].policy_calls) == (False, 2, 2)
    assert envs[0].closed and not envs[1].closed  # a failed simulator is rebuilt, not reused
    assert (results[1].error, results[1].steps, results[1].policy_calls) == (None, 5, 3)


def test_reset_failure_is_an_error_row(fake_inputs):
    class BadReset(FakeEnv):
        def reset_to(self, k, seed=None):
            raise ValueError("bad state")

    results = rollout.run_trials([BadReset(), FakeEnv()], CountingPolicy(), TASK, [0, 1], 3, max_steps=3)
    assert results[0].error == "ValueError: bad state" and results[0].steps == 0
    assert results[1].steps == 3


# ------------------------------------------------------------------------- the real simulator, tiny policy


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return build_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "m1", "mamba", seed=0)


@pytest.fixture(scope="module")
def pool():
    p = EnvPool()
    yield p
    p.close()


@pytest.mark.sim
@pytest.mark.slow
def test_eval_stores_rollouts_and_honours_n(checkpoint, pool, tmp_path, monkeypatch):
    calls = []
    real_call = rollout.ChunkPolicy.__call__
    monkeypatch.setattr(
        rollout.ChunkPolicy,
        "__call__",
        lambda self, batch, noise: calls.append(len(batch["task"])) or real_call(self, batch, noise),
    )
    store = Store(tmp_path / "r.db")
    for horizon in (2, 1):
        calls.clear()
        spec = SweepSpec(
            checkpoints=[checkpoint], suites=["libero_object"], task_ids=[0], horizons=[horizon], trials=2, max_steps=5
        )
        summary = run_sweep(store, spec, env_pool=pool)
        assert (summary.ran, summary.stored, summary.errors) == (2, 2, 0)
        # The new policy's untimed one-row warm-up (rollout.warm_up), then one batched call per N steps.
        assert calls == [1] + [2] * math.ceil(5 / horizon)
        envs = pool.get(TASK, (256, 256), 2)
        # measured: each env really stepped `steps` times after its settle steps
        assert [e._env.env.timestep - libero_env.SETTLE_STEPS for e in envs] == [5, 5]
    rows = store.records()
    assert [(r.model, r.seed, r.suite, r.task_id, r.horizon, r.trial) for r in rows] == [
        ("M1", 0, "libero_object", 0, h, k) for h in (1, 2) for k in (0, 1)
    ]
    for r in rows:
        assert r.init_state == r.trial and r.task_name == TASK.name and r.error is None
        assert r.steps == 5 and r.policy_calls == math.ceil(5 / r.horizon) and r.wall_seconds > 0
    run = store.find_run("M1", 0)
    assert run.mixer == "mamba" and run.checkpoint == str(checkpoint.resolve()) and run.trainable_params > 0

    calls.clear()
    spec = SweepSpec(
        checkpoints=[checkpoint], suites=["libero_object"], task_ids=[0], horizons=[1, 2], trials=2, max_steps=5
    )
    again = run_sweep(store, spec, env_pool=pool)
    assert (again.total, again.skipped, again.ran) == (4, 4, 0) and calls == []
    assert len(store.records()) == 4


@pytest.mark.sim
@pytest.mark.slow
def test_error_rows_and_retry(checkpoint, pool, tmp_path, monkeypatch):
    env_cls = libero_env._libero_env_class()
    real_reset, real_step = env_cls.reset_to, env_cls.step

    def reset_to(self, k, seed=None):
        self.trial = k
        return real_reset(self, k, seed)

    def failing_step(self, action):
        if self.trial == 1 and self._env.env.timestep == libero_env.SETTLE_STEPS + 2:
            raise RuntimeError("simulated MuJoCo instability")
        return real_step(self, action)

    monkeypatch.setattr(env_cls, "reset_to", reset_to)
    monkeypatch.setattr(env_cls, "step", failing_step)
    store = Store(tmp_path / "r.db")
    spec = SweepSpec(
        checkpoints=[checkpoint], suites=["libero_object"], task_ids=[0], horizons=[3], trials=2, max_steps=4
    )
    first = run_sweep(store, spec, env_pool=pool)
    assert (first.ran, first.errors) == (2, 1)
    rows = {r.trial: r for r in store.records()}
    assert rows[1].error == "RuntimeError: simulated MuJoCo instability" and not rows[1].success
    assert rows[1].steps == 2 and rows[0].error is None and rows[0].steps == 4
    assert run_sweep(store, spec, env_pool=pool).ran == 0  # errors count as done

    monkeypatch.setattr(env_cls, "step", real_step)
    retry = run_sweep(store, dataclasses.replace(spec, retry_errors=True), env_pool=pool)
    assert (retry.ran, retry.stored, retry.errors) == (1, 1, 0)
    rows = {r.trial: r for r in store.records()}
    assert len(rows) == 2 and rows[1].error is None and rows[1].steps == 4


@pytest.mark.sim
@pytest.mark.slow
def test_video_of_each_rollout(checkpoint, pool, tmp_path):
    import av

    store = Store(tmp_path / "r.db")
    spec = SweepSpec(
        checkpoints=[checkpoint],
        suites=["libero_object"],
        task_ids=[0],
        horizons=[4],
        trials=1,
        max_steps=3,
        video_dir=tmp_path / "videos",
    )
    run_sweep(store, spec, env_pool=pool)
    names = sorted(p.name for p in (tmp_path / "videos").iterdir())
    assert names == ["M1_seed0_libero_object_task0_trial0_N4.mp4"]  # no partial file left
    with av.open(str(tmp_path / "videos" / names[0])) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    assert len(frames) == 1 + 3 and frames[0].shape == (256, 512, 3)  # first observation + each step


# --------------------------------------------------------------------------------------------- bad input


def _smva(*args, cwd):
    return subprocess.run([str(SMVA), *args], cwd=cwd, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--horizon", "0"], "horizon N=0 is outside 1..50"),
        (["--horizon", "51"], "horizon N=51 is outside 1..50"),
        (["--horizon", "1", "--suite", "libero_1000"], "unknown suite 'libero_1000'"),
        (["--horizon", "1", "--suite", "libero_100"], "suite libero_100 is not usable here: no tasks registered"),
        (["--horizon", "1", "--tasks", "10"], "no task 10"),
        (["--horizon", "1", "--tasks", "0-"], "malformed task list"),
        (["--horizon", "1", "--trials", "51"], "fewer than 51 trials"),
        (["--horizon", "1", "--checkpoint", "missing"], "does not exist"),
    ],
)
def test_bad_input_exits_2_and_writes_nothing(checkpoint, tmp_path, monkeypatch, capsys, args, message):
    from smolmamba_cli.cli import main

    argv = [
        "eval",
        "--checkpoint",
        str(checkpoint),
        "--suite",
        "libero_object",
        "--db",
        str(tmp_path / "r.db"),
        "--video",
        str(tmp_path / "videos"),
        *args,
    ]
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", ["smva", *argv])
    with pytest.raises(SystemExit) as exc:
        main()
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2 and message in err and len(err.splitlines()) == 1
    assert list(tmp_path.iterdir()) == []  # no database, no video directory


def test_unreadable_checkpoint_exits_2(tmp_path):
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "config.json").write_text("{not json")
    (broken / "model.safetensors").write_bytes(b"")
    res = _smva(
        "eval",
        "--checkpoint",
        str(broken),
        "--suite",
        "libero_object",
        "--horizon",
        "1",
        "--db",
        str(tmp_path / "r.db"),
        cwd=tmp_path,
    )
    assert res.returncode == 2 and "unreadable" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "r.db").exists()
