"""`smva sweep --dry-run` (evaluation.estimate): the arithmetic by hand, its call counts against run_trials', and
dry runs of the tiny checkpoints that write nothing. The simulator is faked (helpers.fake_env.FakeEnv) except in
the one sim test; the policies, the grid and the store are real."""

import functools
import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers.fake_env import FakeEnv, tiny_policy_inputs

from smolmamba_cli.evaluation import estimate, rollout, sim_gate
from smolmamba_cli.evaluation.estimate import Costs, policy_calls, rounds_order, seconds
from smolmamba_cli.evaluation.sweep import Job
from smolmamba_cli.libero.suites import Task
from smolmamba_cli.results.records import RolloutRecord
from smolmamba_cli.results.store import Store

GOAL, OBJECT = Task("libero_goal", 0, "a", "a"), Task("libero_object", 0, "b", "b")
# Steps cost the same rendering or not here: the by-hand sums below count steps alone.
A = Costs(camera=(64, 64), build=2.0, reset=0.5, step=0.01, blind=0.01, row=0.1, batched={2: 0.15, 3: 0.2}, rtc_row=0.3)
B = Costs(camera=(64, 64), build=4.0, reset=1.0, step=0.02, blind=0.02, row=0.2, batched={3: 0.5}, rtc_row=0.6)
JOBS = [
    Job(0, GOAL, ((1, (0, 1)), (50, (0, 1, 2)))),
    Job(0, GOAL, ((10, (0, 1, 2)),), delay=4, execution="naive"),
    Job(0, GOAL, ((10, (0, 1)),), delay=2, execution="rtc"),
    Job(1, OBJECT, ((3, (0, 1, 2)),)),
]
LIMITS = {"libero_goal": 100, "libero_object": 10}


@pytest.mark.parametrize(
    ("batching", "workers", "expected"),
    [
        # exact. Job 1, N=1: 2 envs built (4), 2 x (0.5 + 100 x 0.01) = 3, 100 calls x 2 rows x 0.1 = 20;
        # N=50: 1 more env (2), 3 x 1.5 = 4.5, 2 calls x 0.3 = 0.6: 34.1. Job 2 (same task: no env built):
        # 4.5 + 11 calls (the last block runs past N - d = 6) x 0.3 = 7.8. Job 3, rtc: 3 + 11 x 2 x 0.3 = 9.6.
        # Job 4, a new task: 3 envs (12) + 3 x (1 + 10 x 0.02) = 3.6 + 4 calls x 3 x 0.2 = 2.4: 18. In all 69.5.
        ("exact", 1, 69.5),
        ("exact", 2, 69.5 / 2),
        ("exact", 10, 69.5 / 4),  # 4 jobs keep at most 4 workers busy
        # fast: job 1 100 x 0.15 + 2 x 0.2 = 15.4 for 20.6; job 2 11 x 0.2 = 2.2 for 3.3; rtc as before; job 4 4 x
        # 0.5 = 2 for 2.4: 69.5 - 5.2 - 1.1 - 0.4 = 62.8.
        ("fast", 1, 62.8),
    ],
)
def test_seconds_by_hand(batching, workers, expected):
    assert seconds(JOBS, [A, B], batching=batching, step_limits=LIMITS, workers=workers) == pytest.approx(expected)


def test_a_policy_servers_calls_are_one_process_and_not_divided():
    # exact's calls by hand (test_seconds_by_hand): 20.6 + 3.3 + 6.6 + 2.4 = 32.9 of the 69.5; the envs' 36.6
    # are divided over the 2 workers, the one server's calls are not.
    served = seconds(JOBS, [A, B], batching="exact", step_limits=LIMITS, workers=2, policy_server=True)
    assert served == pytest.approx(36.6 / 2 + 32.9)


def test_a_sequential_sweep_is_costed_in_rounds_of_one_trial_a_job():
    jobs = [Job(0, GOAL, ((1, (0, 1)), (50, (0, 1, 2)))), Job(1, OBJECT, ((3, (1,)),))]
    assert rounds_order(jobs) == [
        Job(0, GOAL, ((1, (0,)), (50, (0,)))),
        Job(0, GOAL, ((1, (1,)), (50, (1,)))),
        Job(1, OBJECT, ((3, (1,)),)),
        Job(0, GOAL, ((50, (2,)),)),
    ]


def test_envs_are_built_again_for_another_camera_size():
    other = Costs(camera=(32, 32), build=4.0, reset=1.0, step=0.0, blind=0.0, row=0.0)
    jobs = [Job(0, GOAL, ((5, (0, 1)),)), Job(1, GOAL, ((5, (0, 1)),))]
    # A: 2 envs (4) + 2 x (0.5 + 10 x 0.01) + 2 calls x 2 rows x 0.1 = 5.6; the other camera: 2 envs again (8)
    # + 2 x 1 = 10.
    assert seconds(jobs, [A, other], batching="exact", step_limits={"libero_goal": 10}, workers=1) == pytest.approx(
        15.6
    )


class ZeroPolicy:
    """Zero actions for every row, in chunks of 10."""

    noise_shape = (10, 7)

    def __call__(self, batch, noise):
        return np.zeros((len(batch), 10, 7), np.float32)


@pytest.mark.parametrize(
    ("steps", "horizon", "delay"),
    [(7, 1, 0), (7, 3, 0), (9, 3, 0), (10, 4, 2), (11, 4, 2), (12, 4, 2), (13, 4, 3), (9, 5, 5), (10, 5, 5)],
)
def test_policy_calls_are_run_trials(monkeypatch, steps, horizon, delay):
    """The calls of a rollout that runs to its limit, as run_trials makes them (FakeEnv never succeeds)."""
    monkeypatch.setattr(rollout, "policy_inputs", lambda obs, language: list(obs))
    execution = "naive" if delay else "sync"
    (record,) = rollout.run_trials(
        [FakeEnv()], ZeroPolicy(), GOAL, [0], horizon, steps, delay=delay, execution=execution
    )
    assert record.steps == steps and record.policy_calls == policy_calls(steps, horizon, delay)


class RenderLog(FakeEnv):
    """A FakeEnv that notes, at each step, whether the cameras would render (libero.env.camera_renders)."""

    def __init__(self):
        super().__init__()
        self.rendered = []

    def step(self, action):
        from smolmamba_cli.libero import env as libero_env

        self.rendered.append(not getattr(libero_env._RENDERS, "skip", False))
        return super().step(action)


@pytest.mark.parametrize(
    ("steps", "horizon", "delay"),
    [(7, 1, 0), (7, 3, 0), (9, 3, 0), (10, 4, 2), (11, 4, 2), (12, 4, 1), (13, 4, 3), (9, 5, 5), (10, 5, 5)],
)
def test_rendered_steps_are_run_trials(monkeypatch, steps, horizon, delay):
    """The steps that render, as run_trials renders them; with a video, every one."""
    monkeypatch.setattr(rollout, "policy_inputs", lambda obs, language: list(obs))
    execution = "naive" if delay else "sync"
    env = RenderLog()
    rollout.run_trials([env], ZeroPolicy(), GOAL, [0], horizon, steps, delay=delay, execution=execution)
    assert len(env.rendered) == steps and sum(env.rendered) == estimate.rendered_steps(steps, horizon, delay)
    video = type("Video", (), {"add": lambda self, frame: None, "close": lambda self: None})()
    monkeypatch.setattr(rollout, "view_frame", lambda obs: None)
    env = RenderLog()
    rollout.run_trials(
        [env], ZeroPolicy(), GOAL, [0], horizon, steps, delay=delay, execution=execution, videos={0: video}
    )
    assert env.rendered == [True] * steps


def test_only_the_observed_steps_are_costed_as_rendering():
    # One job of 2 trials at N=5, limit 10: per rollout 2 steps render (positions 4 and 9), 8 do not. A step that
    # renders costs 0.2 s, one that does not 0.01: 2 x (0.5 reset + 2 x 0.2 + 8 x 0.01) = 1.96, 2 envs 4, 2 calls
    # x 2 rows x 0.1 = 0.4: 6.36; with videos every step renders: 2 x (0.5 + 10 x 0.2) + 4 + 0.4 = 9.4.
    cost = Costs(camera=(64, 64), build=2.0, reset=0.5, step=0.2, blind=0.01, row=0.1)
    jobs, limits = [Job(0, GOAL, ((5, (0, 1)),))], {"libero_goal": 10}
    assert seconds(jobs, [cost], batching="exact", step_limits=limits, workers=1) == pytest.approx(6.36)
    assert seconds(jobs, [cost], batching="exact", step_limits=limits, workers=1, videos=True) == pytest.approx(9.4)


class FakePool:
    """Stands in for EnvPool: fake envs; `built` counts them."""

    built = 0

    def get(self, task, camera_size, n):
        FakePool.built += n
        return [FakeEnv() for _ in range(n)]

    def close(self):
        pass


@pytest.fixture
def fake_sim(monkeypatch):
    """Dry runs on fake envs, with the tiny policies' inputs, fewer timings, and no simulator check; the last
    estimate made is kept in the list returned."""
    made, FakePool.built = [], 0
    real = functools.partial(estimate.estimate, steps=2, calls=1, resets=1)

    def keep(*args, **kwargs):
        made.append(real(*args, **kwargs))
        return made[-1]

    monkeypatch.setattr(estimate, "estimate", keep)
    monkeypatch.setattr(estimate, "EnvPool", FakePool)
    monkeypatch.setattr(estimate, "policy_inputs", lambda obs, language: tiny_policy_inputs(len(obs), language, 0))
    monkeypatch.setattr(sim_gate, "gate", lambda *a, **k: pytest.fail("a dry run ran the simulator check"))
    return made


def sweep(monkeypatch, capsys, *args) -> tuple[int, str, str]:
    from smolmamba_cli.cli import main

    monkeypatch.setattr(sys, "argv", ["smva", "sweep", "--dry-run", *args])
    with pytest.raises(SystemExit) as exc:
        main()
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


def grid(checkpoints, db) -> tuple[str, ...]:
    return (
        *("--checkpoints", ",".join(map(str, checkpoints)), "--suites", "libero_object", "--tasks", "0"),
        *("--horizons", "1,2", "--trials", "2", "--max-steps", "3", "--db", str(db)),
    )


def store_one(db: Path, checkpoint: Path, max_steps: int = 3, verdict: str = sim_gate.PASS) -> None:
    """Store trial 1 of grid's B0 seed 1, N=2, under the protocol of a sweep of `max_steps` (the grid's: 3)."""
    from smolmamba_cli.evaluation.protocol import sweep_protocol
    from smolmamba_cli.experts import inspect_checkpoint

    fields = sweep_protocol(inspect_checkpoint(checkpoint), ["libero_object"], max_steps, 0, verdict)
    with Store(db) as store:
        pid = store.ensure_protocol(fields)
        store.add_records([RolloutRecord("B0", 1, "libero_object", 0, 2, 1, True, init_state=1, protocol_id=pid)])


def listing(root: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.iterdir())}


def test_dry_run_reads_the_store_and_writes_nothing(tiny_b0_m1, tmp_path, monkeypatch, capsys, fake_sim):
    db = tmp_path / "r.db"
    store_one(db, tiny_b0_m1[0])  # one of the grid's 4 rollouts is stored
    before = listing(tmp_path)
    code, out, err = sweep(monkeypatch, capsys, *grid(tiny_b0_m1[:1], db))
    assert code == 0, err
    assert listing(tmp_path) == before  # no run, protocol or rollout added, no journal left
    (est,) = fake_sim
    assert (est.to_run, est.stored, est.total) == (3, 1, 4)
    assert "3 rollouts to run, 1 already stored, 4 in the grid" in out
    assert "B0 seed 1: load" in out and "ms a row" in out
    assert est.seconds > 0 and f"estimate: {est.seconds / 3600:.2f} h, {est.per_hour:,.0f} rollouts/h" in out
    assert "upper bound from 2 measured steps" in out and "libero_object 3 steps" in out
    left = [Job(0, OBJECT, ((1, (0, 1)), (2, (0,))))]  # to 3 steps each
    assert est.seconds == seconds(left, est.costs, batching="exact", step_limits={"libero_object": 3}, workers=1)


def test_dry_run_refuses_what_the_sweep_would_refuse_but_the_simulator_verdict(
    tiny_b0_m1, tmp_path, monkeypatch, capsys, fake_sim
):
    """A run stored under another step limit stops the dry run as it stops the sweep; a stored verdict of the
    simulator check, which a dry run does not run, is not compared."""
    for steps, verdict, refused in ((9, sim_gate.PASS, True), (3, "drift allowed: 1 scene", False)):
        db = tmp_path / f"r{steps}.db"
        store_one(db, tiny_b0_m1[0], steps, verdict)
        code, out, err = sweep(monkeypatch, capsys, *grid(tiny_b0_m1[:1], db))
        if refused:
            assert code == 2 and "differs in max_steps" in err and len(err.strip().splitlines()) == 1, err
        else:
            assert code == 0 and "3 rollouts to run, 1 already stored" in out, err


def test_dry_run_without_a_database_creates_none(tiny_b0_m1, tmp_path, monkeypatch, capsys, fake_sim):
    monkeypatch.chdir(tmp_path)
    code, out, err = sweep(monkeypatch, capsys, *grid(tiny_b0_m1[:1], tmp_path / "r.db"), "--workers", "2")
    assert code == 0, err
    assert list(tmp_path.iterdir()) == []
    assert "4 rollouts to run, 0 already stored, 4 in the grid" in out and "on 1 worker" in out  # 1 job
    assert FakePool.built == 1  # the env measured once


def test_fast_batching_is_timed_at_its_batch_sizes_and_rtc_apart(tiny_b0_m1, fake_sim):
    """A fast grid with an rtc cell, through the library: one batched call timed per batch size the sync jobs
    call with, an rtc row for the rtc cell, and the policy server's batching said to be left out."""
    from smolmamba_cli.evaluation.spec import SweepSpec

    spec = SweepSpec(
        checkpoints=tiny_b0_m1[:1],
        suites=("libero_object",),
        task_ids=(0,),
        horizons=(2,),
        executions=("sync", "rtc"),
        delays=(1,),
        trials=3,
        max_steps=3,
        batching="fast",
        policy_server=True,
    )
    est = estimate.estimate(spec)
    (cost,) = est.costs
    assert set(cost.batched) == {3} and cost.rtc_row > 0 and cost.row is None and est.batching == "fast"
    jobs = [Job(0, OBJECT, ((2, (0, 1, 2)),)), Job(0, OBJECT, ((2, (0, 1, 2)),), delay=1, execution="rtc")]
    assert est.seconds == seconds(jobs, [cost], batching="fast", step_limits={"libero_object": 3}, workers=1)
    assert "ms at 3 rows, rtc " in estimate.describe(est) and "policy server" in estimate.describe(est)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--horizons", "99"), "horizon N=99 is outside 1..50"),
        (("--horizons", "1", "--workers", "0"), "--workers must be at least 1"),
    ],
)
def test_dry_run_bad_input_is_one_line(tiny_b0_m1, tmp_path, monkeypatch, capsys, fake_sim, args, message):
    monkeypatch.chdir(tmp_path)
    code, out, err = sweep(monkeypatch, capsys, "--checkpoints", str(tiny_b0_m1[0]), "--suites", "libero_object", *args)
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert list(tmp_path.iterdir()) == [] and not fake_sim


@pytest.mark.sim
@pytest.mark.slow  # minutes on a loaded 2-core box: a real simulator built and reset, a real policy's calls
def test_dry_run_in_the_simulator(tiny_b0_m1, tmp_path):
    args = grid(tiny_b0_m1[:1], tmp_path / "r.db")
    done = subprocess.run(
        [sys.executable, "-m", "smolmamba_cli", "sweep", "--dry-run", *args],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr
    assert "4 rollouts to run, 0 already stored, 4 in the grid" in done.stdout and "estimate: " in done.stdout
    assert list(tmp_path.iterdir()) == []
