"""The delay x execution grid (issue 21): its cells, the plan over them, impossible cells refused before anything
runs, resume and the "K of M stored" line counted per cell, and the statistics' default slice (sync, d = 0).

The simulator and the loaded policy are faked (helpers.fake_env); the grid, store, noise and timing are real.
"""

import dataclasses
import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers.cli import smva as smva_process
from helpers.fake_env import FakeEnv, fake_sweep

from smolmamba_cli.analysis.selection import Selection, select_records
from smolmamba_cli.errors import UserError
from smolmamba_cli.evaluation import sim_gate
from smolmamba_cli.evaluation.spec import SweepSpec
from smolmamba_cli.evaluation.sweep import cells, pending, plan, prepare, run_sweep
from smolmamba_cli.libero.suites import Task
from smolmamba_cli.results.records import RolloutRecord
from smolmamba_cli.results.store import Store

SUITE = "libero_goal"
EXAMPLE = Path(__file__).resolve().parents[1] / "results.db.example"


class Pool:
    """Stands in for EnvPool: fresh fake envs for each request."""

    def get(self, task, camera_size, n):
        return [FakeEnv() for _ in range(n)]

    def close(self):
        pass


class ZeroPolicy:
    """Stands in for a loaded checkpoint: zero actions."""

    chunk_size, noise_shape = 8, (8, 7)

    def __call__(self, batch, noise):
        return np.zeros((len(batch), self.chunk_size, 7), np.float32)


def spec(checkpoints, **grid) -> SweepSpec:
    fields = dict(suites=[SUITE], task_ids=[0], horizons=(2, 3), trials=2, max_steps=3, device="cpu")
    return SweepSpec(checkpoints=checkpoints, **fields | grid)


def test_sync_runs_once_at_d0_and_every_other_mode_at_every_delay():
    assert cells(["sync"], [0, 2, 4]) == [("sync", 0)]
    assert cells(["naive", "sync", "rtc"], [2, 4]) == [("naive", 2), ("naive", 4), ("sync", 0), ("rtc", 2), ("rtc", 4)]


def test_the_plan_expands_each_task_over_the_cells_and_pending_keys_by_cell():
    tasks = [Task(SUITE, 0), Task(SUITE, 1)]
    jobs = plan(2, tasks, [1, 8], 3, cells(["sync", "naive"], [0, 4]))
    keys = [(j.checkpoint, j.task.task_id, h, j.delay, j.execution, k) for j in jobs for h, ks in j.trials for k in ks]
    assert len(keys) == len(set(keys)) == 2 * 2 * 3 * 2 * 3  # checkpoints x tasks x cells x horizons x trials
    assert [(j.checkpoint, j.task.task_id, j.execution, j.delay) for j in jobs[:4]] == [
        (0, 0, "sync", 0),
        (0, 0, "naive", 0),
        (0, 0, "naive", 4),
        (0, 1, "sync", 0),
    ]
    naive4 = jobs[2]
    assert pending(naive4, {(SUITE, 0, 1, 4, "naive", k) for k in range(3)}).trials == ((8, (0, 1, 2)),)
    # The sync rollouts of the same trials are another cell's: naive at d = 0 still runs them all.
    assert pending(jobs[1], {(SUITE, 0, h, 0, "sync", k) for h in (1, 8) for k in range(3)}) == jobs[1]


@pytest.mark.parametrize(
    "grid, message",
    [
        (dict(delays=(0, 3), executions=("naive",)), "cannot run the cell N=2, d=3, naive: delay 3 is outside 0..N=2"),
        (
            dict(horizons=(8, 50), delays=(1,), executions=("rtc",)),
            "cannot run the cell N=50, d=1, rtc: delay 1 + N=50 exceeds the chunk size 50",
        ),
        (dict(executions=("sync", "late")), "executions must be among sync, naive, rtc, got 'late'"),
        (dict(delays=(0, -2), executions=("naive",)), "delays must be one or more steps >= 0, got 0, -2"),
        (dict(delays=(2, 2), executions=("naive",)), "delays repeats a value: 2, 2"),
        (dict(executions=()), "executions is empty"),
        (
            dict(horizons=(20,), delays=(0, 10), executions=("rtc",)),
            "cannot run the rtc cells at d=10: RTC guides only the actions below its overlap (10)",
        ),
    ],
)
def test_an_impossible_cell_is_refused_before_anything_runs(tiny_b0_m1, tmp_path, grid, message):
    with pytest.raises(UserError, match=re.escape(message)):
        prepare(spec(tiny_b0_m1, **grid))
    with Store(tmp_path / "r.db") as store:
        with pytest.raises(UserError, match=re.escape(message)):
            run_sweep(store, spec(tiny_b0_m1, **grid))
        assert store.runs() == [] and store.records() == []


def test_a_sync_cell_ignores_the_delays_that_a_naive_one_refuses(tiny_b0_m1):
    prepare(spec(tiny_b0_m1, horizons=(1,), delays=(0, 8)))  # sync alone: runs once at d = 0
    with pytest.raises(UserError, match=re.escape("cannot run the cell N=1, d=8, naive")):
        prepare(spec(tiny_b0_m1, horizons=(1,), delays=(0, 8), executions=("sync", "naive")))


def test_a_sequential_sweep_runs_sync_alone(tiny_b0_m1):
    from smolmamba_cli.evaluation.spec import Sequential

    with pytest.raises(UserError, match="executions must be sync alone in a sequential sweep"):
        prepare(spec(tiny_b0_m1, executions=("sync", "naive"), sequential=Sequential()))


def test_resume_counts_and_stores_each_delay_and_execution(tiny_b0_m1, monkeypatch, tmp_path):
    fake_sweep(monkeypatch, lambda label: ZeroPolicy(), Pool)
    b0 = tiny_b0_m1[:1]
    with Store(tmp_path / "r.db") as store:
        first = run_sweep(store, spec(b0, executions=("sync", "naive"), delays=(0, 1)), env_pool=Pool())
        assert (first.total, first.skipped, first.ran, first.errors) == (3 * 2 * 2, 0, 12, 0)  # cells x N x trials
        stored = {(r.horizon, r.delay, r.execution, r.trial) for r in store.records()}
        assert stored == {(h, d, m, k) for h in (2, 3) for m, d in cells(["sync", "naive"], [0, 1]) for k in (0, 1)}
        # One more delay: only its cell runs; the stored cells count as stored, per run.
        again = run_sweep(store, spec(b0, executions=("sync", "naive"), delays=(0, 1, 2)), env_pool=Pool())
        assert (again.total, again.skipped, again.ran, again.missing) == (16, 12, 4, {("B0", 1): 4})
        assert {(r.delay, r.execution) for r in store.records()} == {
            (0, "sync"),
            (0, "naive"),
            (1, "naive"),
            (2, "naive"),
        }
        assert set(again.outcomes) == {("B0", 1, h, 2, "naive") for h in (2, 3)}


def _cli(argv, monkeypatch, capsys) -> tuple[int, str, str]:
    from smolmamba_cli.cli import main

    monkeypatch.setattr(sys, "argv", ["smva", *argv])
    with pytest.raises(SystemExit) as exc:
        main()
    out, err = capsys.readouterr()
    return exc.value.code, out, err


def test_the_cli_sweeps_the_delays_and_executions_and_says_what_is_stored(tiny_b0_m1, monkeypatch, capsys, tmp_path):
    fake_sweep(monkeypatch, lambda label: ZeroPolicy(), Pool)
    monkeypatch.setattr(sim_gate, "gate", lambda *args, **kwargs: sim_gate.PASS)  # the simulator check
    argv = ["sweep", "--checkpoints", str(tiny_b0_m1[0]), "--suites", SUITE, "--tasks", "0", "--horizons", "2"]
    argv += ["--trials", "2", "--max-steps", "3", "--db", str(tmp_path / "r.db")]
    code, out, err = _cli([*argv, "--delays", "0,2", "--execution", "naive"], monkeypatch, capsys)
    assert code == 0, err
    assert "0 of 4 rollouts in the grid are stored; 4 missing (B0 seed 1: 4)" in out
    code, out, err = _cli([*argv, "--delays", "0,1,2", "--execution", "sync,naive"], monkeypatch, capsys)
    assert code == 0, err
    assert "4 of 8 rollouts in the grid are stored; 4 missing (B0 seed 1: 4)" in out  # sync and naive d=1 new
    assert "4 rollouts run (0 errors), 4 already stored, 8 in the grid" in out
    code, out, err = _cli([*argv, "--delays", "0,3", "--execution", "naive"], monkeypatch, capsys)
    assert code == 2 and "cannot run the cell N=2, d=3, naive" in err and "Traceback" not in err


def test_the_cli_names_its_flags_in_the_errors(tiny_b0_m1, monkeypatch, capsys, tmp_path):
    base = ["eval", "--checkpoint", str(tiny_b0_m1[0]), "--suite", SUITE, "--horizon", "2", "--db", str(tmp_path / "r")]
    code, _, err = _cli([*base, "--delays", "0,x"], monkeypatch, capsys)
    assert code == 2 and "malformed delays '0,x'" in err, err
    code, _, err = _cli([*base, "--execution", "sync,later"], monkeypatch, capsys)
    assert code == 2 and "--execution must be among sync, naive, rtc, got 'later'" in err, err
    assert not (tmp_path / "r").exists()


def test_the_default_slice_is_sync_at_d0_and_leaves_the_example_tables_unchanged(tmp_path):
    """results.db.example holds sync d = 0 rollouts only: the default slice selects every one of them; with
    delayed rollouts added, the default still selects exactly those, and stats prints the same JSON."""
    import shutil

    db = tmp_path / "e.db"
    shutil.copy(EXAMPLE, db)
    before = smva_process("stats", "--paired", "--json", "--db", str(db))
    assert before.returncode == 0, before.stderr
    records, _ = select_records(db)
    with Store(db) as store:
        assert len(records) == len(store.records(suites=sorted({r.suite for r in records})))
        delayed = [dataclasses.replace(r, delay=2, execution="naive", success=not r.success) for r in records]
        store.add_records(delayed)  # every outcome flipped: any leak into the default slice shows
    assert select_records(db)[0] == records
    after = smva_process("stats", "--paired", "--json", "--db", str(db))
    assert after.returncode == 0 and json.loads(after.stdout) == json.loads(before.stdout), after.stderr
    naive, _ = select_records(db, Selection(delays=[2], executions=["naive"]))
    assert [r.key[:5] + r.key[7:] for r in naive] == [r.key[:5] + r.key[7:] for r in records]
    assert {(r.delay, r.execution) for r in naive} == {(2, "naive")}
    assert len(select_records(db, Selection(delays=None, executions=None))[0]) == 2 * len(records)
    with pytest.raises(UserError, match="no rollouts match the selection"):
        select_records(db, Selection(delays=[4], executions=["naive"]))


def test_records_filter_by_delay_and_execution(tmp_path):
    recs = [
        RolloutRecord("B0", 0, SUITE, 0, 2, k, True, delay=d, execution=m)
        for m, d in cells(["sync", "naive"], [0, 2])
        for k in (0, 1)
    ]
    with Store(tmp_path / "r.db") as store:
        store.add_records(recs)
        assert store.records() == sorted(store.records(), key=lambda r: r.key)
        assert {r.key for r in store.records(delays=[2])} == {r.key for r in recs if r.delay == 2}
        assert {r.key for r in store.records(executions=["sync"])} == {r.key for r in recs[:2]}
        assert len(store.records(delays=[0], executions=["naive"])) == 2
        run = store.find_run("B0", 0)
        assert store.done_keys(run.id) == {r.key[2:] for r in recs}
