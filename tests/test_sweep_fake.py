"""run_sweep on fake environments and a fake policy, in seconds: the scene seed of every reset, alone and in a
batch; rerunning and resuming; the README's job array; workers that die with their parent.

The fakes stand in for the simulator (helpers.fake_env.FakeEnv) and for a loaded checkpoint (zero actions); the grid,
the store, the noise and the worker processes are the real ones.
"""

import os
import re
import shlex
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from helpers.fake_env import FakeEnv, fake_sweep
from helpers.processes import alive

from smolmamba_cli.evaluation import sim_gate, sweep
from smolmamba_cli.evaluation.noise import scene_seed
from smolmamba_cli.evaluation.spec import SweepSpec
from smolmamba_cli.results.store import Store

SUITE, NOISE_SEED, MAX_STEPS = "libero_goal", 5, 3
README = Path(__file__).resolve().parents[1] / "README.md"


class FakePool:
    """Stands in for EnvPool: fresh FakeEnvs for each request, every one kept to read its resets."""

    def __init__(self):
        self.envs = []  # (task, env)

    def get(self, task, camera_size, n):
        envs = [FakeEnv() for _ in range(n)]
        self.envs += [(task, env) for env in envs]
        return envs

    def close(self):
        pass

    def resets(self) -> list[tuple]:
        """(suite, task, init state, scene seed) of every reset, in order."""
        return [(t.suite, t.task_id, k, seed) for t, env in self.envs for k, seed in env.resets]


class FakePolicy:
    """Stands in for a loaded checkpoint: zero actions; `calls` logs (label, trials) of each call."""

    chunk_size, noise_shape = 4, (4, 7)

    def __init__(self, label, calls):
        self.label, self.calls = label, calls

    def __call__(self, batch, noise):
        assert noise.shape == (len(batch), *self.noise_shape)
        self.calls.append((self.label, tuple(obs["trial"] for obs in batch)))
        return np.zeros((len(batch), self.chunk_size, 7), np.float32)


@pytest.fixture
def checkpoints(tiny_b0_m1):
    return tiny_b0_m1


@pytest.fixture
def calls(monkeypatch):
    """The policy calls of every sweep in the test."""
    log = []
    fake_sweep(monkeypatch, lambda label: FakePolicy(label, log), FakePool)
    return log


def key(record) -> tuple:
    return record.model, record.suite, record.task_id, record.horizon, record.trial


def fake_spec(checkpoints, tasks=(0, 1), horizons=(1, 2), trials=3) -> SweepSpec:
    return SweepSpec(
        checkpoints=checkpoints,
        suites=[SUITE],
        task_ids=tasks,
        horizons=horizons,
        trials=trials,
        max_steps=MAX_STEPS,
        noise_seed=NOISE_SEED,
        device="cpu",
    )


def run(store, checkpoints, pool, **grid):
    """run_sweep on the fakes; (summary, keys of the rollouts it ran, in order)."""
    ran = []
    summary = sweep.run_sweep(
        store, fake_spec(checkpoints, **grid), env_pool=pool, on_rollout=lambda record, stored: ran.append(key(record))
    )
    return summary, ran


def grid(tasks=(0, 1), horizons=(1, 2), trials=3) -> set[tuple]:
    return {(m, SUITE, t, h, k) for m in ("B0", "M1") for t in tasks for h in horizons for k in range(trials)}


def test_every_reset_gets_the_scene_seed_of_its_key_alone_and_in_a_batch(checkpoints, calls, tmp_path):
    batched = FakePool()
    run(Store(tmp_path / "a.db"), checkpoints, batched)
    assert {len(trials) for _, trials in calls} == {3}  # each task's three trials ran as one batch
    expected = {(SUITE, t, k): scene_seed(NOISE_SEED, SUITE, t, k) for t in (0, 1) for k in range(3)}
    assert len(set(expected.values())) == len(expected)
    resets = batched.resets()
    assert len(resets) == 2 * 2 * 2 * 3  # checkpoints x tasks x horizons x trials
    assert {(s, t, k): seed for s, t, k, seed in resets} == expected

    # Trial 2 alone: a resumed sweep whose trials 0 and 1 are stored already.
    store, alone = Store(tmp_path / "b.db"), FakePool()
    run(store, checkpoints, FakePool(), trials=2)
    calls.clear()
    run(store, checkpoints, alone)
    assert {trials for _, trials in calls} == {(2,)}
    assert sorted(set(alone.resets())) == [(SUITE, t, 2, expected[SUITE, t, 2]) for t in (0, 1)]


def test_a_rerun_makes_no_policy_call(checkpoints, calls, tmp_path):
    store = Store(tmp_path / "r.db")
    first, ran = run(store, checkpoints, FakePool())
    assert (first.total, first.skipped, first.ran) == (24, 0, 24) and set(ran) == grid() and calls
    rows = store.records()
    calls.clear()
    pool = FakePool()
    again, ran = run(store, checkpoints, pool)
    assert (again.total, again.skipped, again.ran, again.missing) == (24, 24, 0, {})
    assert calls == [] and ran == [] and pool.resets() == []
    assert store.records() == rows


def test_a_resumed_run_runs_exactly_the_missing_keys(checkpoints, calls, tmp_path):
    store = Store(tmp_path / "r.db")
    stored = []

    def interrupt(record, _stored):  # Ctrl-C after the 7th stored rollout
        stored.append(key(record))
        if len(stored) == 7:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(store, fake_spec(checkpoints), env_pool=FakePool(), on_rollout=interrupt)
    assert {key(r) for r in store.records()} == set(stored)
    summary, ran = run(store, checkpoints, FakePool())
    assert sorted(ran) == sorted(grid() - set(stored)) and len(ran) == len(set(ran))
    assert (summary.total, summary.skipped, summary.ran) == (24, 7, 17)
    missing = {m: sum(k[0] == m for k in grid() - set(stored)) for m in ("B0", "M1")}
    assert summary.missing == {(m, 1): n for m, n in missing.items() if n}
    records = store.records()
    assert len(records) == 24 and {key(r) for r in records} == grid()


# ------------------------------------------------------------------------ the README's job array, through the CLI


def readme_job_array() -> tuple[range, list[str]]:
    """The task ids of the README's SLURM job array and its `smva sweep` command line."""
    m = re.search(r"#SBATCH --array=(\d+)-(\d+)\n(smva sweep [^\n]+)\n", README.read_text())
    assert m, "the README's SLURM example"
    return range(int(m[1]), int(m[2]) + 1), shlex.split(m[3])


def smva(argv, monkeypatch, capsys) -> str:
    from smolmamba_cli.cli import main

    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit) as exc:
        main()
    out, err = capsys.readouterr()
    assert exc.value.code == 0, err
    return out


def test_the_readme_job_array_runs_the_grid_once_and_a_whole_run_reports_what_is_missing(
    checkpoints, calls, tmp_path, monkeypatch, capsys
):
    monkeypatch.setattr(sim_gate, "gate", lambda *args, **kwargs: sim_gate.PASS)  # the simulator check
    task_ids, argv = readme_job_array()
    db = tmp_path / "r.db"
    # The README's line with this test's checkpoints and database, and a tiny grid: 2 x 40 tasks x 1 x 1.
    values = {"--checkpoints": ",".join(map(str, checkpoints)), "--db": str(db), "--horizons": "1", "--trials": "1"}
    argv = [values.get(prev, a) for prev, a in zip(["", *argv], argv)] + ["--max-steps", "1"]
    assert "$SLURM_ARRAY_TASK_ID" in argv and "--horizons" in argv and "--trials" in argv

    total = 0
    for i in task_ids:
        out = smva([a.replace("$SLURM_ARRAY_TASK_ID", str(i)) for a in argv], monkeypatch, capsys)
        m = re.search(r"(\d+) rollouts run \(0 errors\), (\d+) already stored, (\d+) in the grid", out)
        assert m and m[1] == m[3] != "0" and m[2] == "0", out  # a shard of its own: nothing run twice
        total += int(m[3])
        if i == task_ids[-2]:  # all but the last shard done: a whole-grid run says what is left
            with sqlite3.connect(db) as source, sqlite3.connect(tmp_path / "before-last.db") as copy:
                source.backup(copy)  # with what is still in the write-ahead log
    assert total == 80
    with Store(db) as store:
        rows = store.records()
    assert len(rows) == 80 and len({key(r) for r in rows}) == 80

    whole = [a for a in argv if a not in ("--shard-index", "$SLURM_ARRAY_TASK_ID", "--shards", "16")]
    out = smva(whole, monkeypatch, capsys)
    assert "80 of 80 rollouts in the grid are stored; 0 missing\n" in out
    assert "0 rollouts run (0 errors), 80 already stored, 80 in the grid" in out
    # The last shard holds jobs 15, 31 (B0's 40 tasks come first), 47, 63 and 79 of the 80.
    out = smva([str(tmp_path / "before-last.db") if a == str(db) else a for a in whole], monkeypatch, capsys)
    assert "75 of 80 rollouts in the grid are stored; 5 missing (B0 seed 1: 2, M1 seed 1: 3)" in out
    assert "5 rollouts run (0 errors), 75 already stored, 80 in the grid" in out


def test_the_simulator_check_verdict_is_the_protocol_of_every_rollout(
    checkpoints, calls, tmp_path, monkeypatch, capsys
):
    verdict, asked = "drift allowed: libero_spatial 5 (a stand-in for the physics check)", []
    monkeypatch.setattr(sim_gate, "gate", lambda allow_sim_drift, **kwargs: asked.append(allow_sim_drift) or verdict)
    db = tmp_path / "r.db"
    grid = ["--suites", SUITE, "--tasks", "0", "--horizons", "1", "--trials", "1", "--max-steps", "1"]
    argv = ["smva", "sweep", "--checkpoints", ",".join(map(str, checkpoints)), *grid, "--allow-sim-drift"]
    smva([*argv, "--db", str(db)], monkeypatch, capsys)
    with Store(db) as store:
        rows, fields = store.records(), store.protocol_fields()
    assert asked == [True] and len(rows) == 2 and {fields[r.protocol_id]["sim_check"] for r in rows} == {verdict}


# ---------------------------------------------------------------------------------------- worker processes

PARENT = textwrap.dedent(
    """
    import os
    import sys
    import time
    from pathlib import Path

    from smolmamba_cli.evaluation import sweep
    from smolmamba_cli.evaluation.spec import SweepSpec
    from smolmamba_cli.libero.suites import Task

    def busy(self, job):  # stands in for a long job: says it started, then works on
        (Path(os.environ["MARKS"]) / str(os.getpid())).touch()
        time.sleep(300)

    sweep._Runner.run = busy  # at the top level: spawned workers import this file too

    if __name__ == "__main__":
        jobs = sweep.plan(1, [Task("libero_goal", t) for t in range(4)], [1], 1)
        spec = SweepSpec(checkpoints=(), suites=["libero_goal"], horizons=[1], trials=1, device="cpu")
        workers = sweep._Processes(2, policy_server=False)
        workers.setup(spec, sweep._Runs(sys.argv[1], (), (), ()), 2)
        workers.run(jobs, lambda *event: None)
    """
)


@pytest.mark.timeout(120)
def test_a_killed_parent_leaves_no_worker_behind(tmp_path):
    db, marks = tmp_path / "r.db", tmp_path / "marks"
    Store(db).close()
    marks.mkdir()
    (tmp_path / "parent.py").write_text(PARENT)
    proc = subprocess.Popen(
        [sys.executable, str(tmp_path / "parent.py"), str(db)], env={**os.environ, "MARKS": str(marks)}
    )
    workers = []
    try:
        deadline = time.time() + 90
        while len(workers) < 2 and time.time() < deadline and proc.poll() is None:
            time.sleep(0.2)
            workers = [int(p.name) for p in marks.iterdir()]
        assert len(workers) == 2, "both workers should have started a job"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    deadline = time.time() + 10
    while any(map(alive, workers)) and time.time() < deadline:
        time.sleep(0.1)
    left = [w for w in workers if alive(w)]
    for w in left:  # do not leave them to the next test either
        os.kill(w, signal.SIGKILL)
    assert left == []


ROUNDS = textwrap.dedent(
    """
    import os
    import sys
    import time
    from pathlib import Path

    from smolmamba_cli.evaluation import sweep
    from smolmamba_cli.evaluation.spec import SweepSpec
    from smolmamba_cli.libero.suites import Task

    def noted(self, job):  # stands in for a job: notes which process ran it, in which batch
        (Path(os.environ["MARKS"]) / f"{job.task.task_id}-{os.getpid()}").touch()
        time.sleep(0.2)

    sweep._Runner.run = noted  # at the top level: spawned workers import this file too

    if __name__ == "__main__":
        spec = SweepSpec(checkpoints=(), suites=["libero_goal"], horizons=[1], trials=1, device="cpu")
        workers = sweep._Processes(2, policy_server=False)
        (Path(os.environ["MARKS"]) / "started").write_text(" ".join(str(proc.pid) for proc in workers.procs))
        workers.setup(spec, sweep._Runs(sys.argv[1], (), (), ()), 2)
        for batch in range(int(sys.argv[2])):  # a sequential sweep's rounds (0: a resume with nothing to run)
            workers.run(sweep.plan(1, [Task("libero_goal", 2 * batch + t) for t in range(2)], [1], 1), print)
        t0 = time.perf_counter()
        workers.close()
        assert time.perf_counter() - t0 < sweep.SERVER_END_SECONDS / 2, "close() waited for the workers"
        if workers.batches:  # they ended on their control, not terminated
            assert all(proc.exitcode == 0 for proc in workers.procs)
    """
)


@pytest.mark.timeout(180)
@pytest.mark.parametrize("batches", [3, 0])
def test_workers_are_started_once_and_kept_from_one_batch_to_the_next(tmp_path, batches):
    """A sequential sweep's rounds run on the two processes started first, which end on their own, at once, once
    the sweep is done; also when it ran no batch (a resume whose cells are all decided)."""
    db, marks = tmp_path / "r.db", tmp_path / "marks"
    Store(db).close()
    marks.mkdir()
    (tmp_path / "parent.py").write_text(ROUNDS)
    subprocess.run(
        [sys.executable, str(tmp_path / "parent.py"), str(db), str(batches)],
        env={**os.environ, "MARKS": str(marks)},
        check=True,
    )
    started = {int(pid) for pid in (marks / "started").read_text().split()}
    ran = [tuple(map(int, p.name.split("-"))) for p in marks.iterdir() if p.name != "started"]
    assert sorted(task for task, _pid in ran) == list(range(2 * batches))  # every job of every batch, once
    assert {pid for _task, pid in ran} <= started and len(started) == 2


LATE_WORKER = textwrap.dedent(
    """
    import multiprocessing as mp
    import os
    import sys
    import time
    from pathlib import Path

    from smolmamba_cli.evaluation import sweep

    def late(marks):  # a worker still starting up (importing torch) when its parent is killed
        marks = Path(marks)
        (marks / "started").write_text(str(os.getpid()))
        while not (marks / "go").exists():
            time.sleep(0.05)
        sweep._die_with_parent()
        (marks / "survived").touch()
        time.sleep(300)

    if __name__ == "__main__":
        worker = mp.get_context("spawn").Process(target=late, args=(sys.argv[1],), daemon=True)
        worker.start()
        worker.join()
    """
)


@pytest.mark.timeout(120)
def test_a_worker_whose_parent_died_while_it_started_exits(tmp_path):
    marks = tmp_path / "marks"
    marks.mkdir()
    (tmp_path / "parent.py").write_text(LATE_WORKER)
    proc = subprocess.Popen([sys.executable, str(tmp_path / "parent.py"), str(marks)])
    try:
        deadline = time.time() + 90
        while not (marks / "started").exists() and time.time() < deadline:
            time.sleep(0.1)
        worker = int((marks / "started").read_text())
    finally:
        proc.kill()
        proc.wait()
    (marks / "go").touch()
    deadline = time.time() + 10
    while alive(worker) and not (marks / "survived").exists() and time.time() < deadline:
        time.sleep(0.05)
    survived = (marks / "survived").exists() or alive(worker)
    if alive(worker):
        os.kill(worker, signal.SIGKILL)
    assert not survived


def test_a_runner_loads_each_policy_once_however_its_jobs_alternate():
    """A sequential sweep's rounds take each worker through the checkpoints again every round: no reload."""
    loads = []
    spec = SweepSpec(checkpoints=(), suites=["libero_goal"], horizons=[1])
    runner = sweep._Runner(spec, None, None, None, None, load=lambda index: loads.append(index) or f"policy {index}")
    assert [runner.policy(i) for i in (0, 1, 0, 1, 0)] == ["policy 0", "policy 1"] * 2 + ["policy 0"]
    assert loads == [0, 1]
