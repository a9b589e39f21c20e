"""The sweep grid: order, shards, resuming (also after SIGKILL, with worker processes), PostgreSQL."""

import dataclasses
import json
import os
import pickle
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers.checkpoints import build_tiny_checkpoint
from helpers.processes import alive
from sqlalchemy import text

from smolmamba_cli.errors import ParamError, UserError
from smolmamba_cli.evaluation.spec import SweepSpec
from smolmamba_cli.evaluation.sweep import pending, plan, prepare, run_sweep, shard
from smolmamba_cli.experts import inspect_checkpoint
from smolmamba_cli.libero.env import EnvPool, suite_tasks
from smolmamba_cli.results.store import Store
from smolmamba_cli.specs import parse_horizons, parse_shard

SMVA = Path(sys.executable).with_name("smva")


def keys(jobs):
    return [(j.checkpoint, j.task.suite, j.task.task_id, h, k) for j in jobs for h, ks in j.trials for k in ks]


def test_grid_order_and_shards_partition_it():
    tasks = suite_tasks("libero_goal") + suite_tasks("libero_spatial", [2, 7])
    jobs = plan(3, tasks, [1, 25, 50], 10)
    grid = keys(jobs)
    assert len(grid) == len(set(grid)) == 3 * 12 * 3 * 10
    suite_rank = {"libero_goal": 0, "libero_spatial": 1}
    assert grid == sorted(grid, key=lambda k: (k[0], suite_rank[k[1]], *k[2:]))  # checkpoint-major, fixed
    assert keys(plan(3, tasks, [1, 25, 50], 10)) == grid
    for n in (1, 2, 5, 36, 40):
        parts = [keys(shard(jobs, i, n)) for i in range(1, n + 1)]
        assert sorted(k for p in parts for k in p) == sorted(grid)  # together: the grid, each key once
        sizes = [len(p) for p in parts]
        assert max(sizes) - min(sizes) <= 30  # balanced to within one job (3 horizons x 10 trials)


def test_pending_drops_stored_keys():
    job = plan(1, suite_tasks("libero_10", [4]), [1, 50], 3)[0]
    left = pending(
        job,
        {
            ("libero_10", 4, 1, 0, "sync", 0),
            ("libero_10", 4, 1, 0, "sync", 1),
            ("libero_10", 4, 1, 0, "sync", 2),
            ("libero_10", 4, 50, 0, "sync", 1),
            ("libero_10", 5, 50, 0, "sync", 0),
        },
    )
    assert left.trials == ((50, (0, 2)),) and left.size == 2
    assert pending(left, {("libero_10", 4, 50, 0, "sync", 0), ("libero_10", 4, 50, 0, "sync", 2)}) is None


def test_a_spec_keeps_lists_as_tuples_and_reaches_a_worker_whole(tmp_path):
    spec = SweepSpec(
        checkpoints=[str(tmp_path / "b0")],
        suites=["libero_goal"],
        task_ids=[0, 3],
        horizons=[1, 50],
        shard=[2, 4],
        video_dir=str(tmp_path / "videos"),
    )
    assert (spec.checkpoints, spec.suites, spec.task_ids, spec.horizons, spec.shard, spec.video_dir) == (
        (tmp_path / "b0",),
        ("libero_goal",),
        (0, 3),
        (1, 50),
        (2, 4),
        tmp_path / "videos",
    )
    assert pickle.loads(pickle.dumps(spec)) == spec and hash(dataclasses.replace(spec)) == hash(spec)  # spawn
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.trials = 3
    with pytest.raises(TypeError, match="suites: expected a sequence, got the string 'libero_goal'"):
        SweepSpec(checkpoints=[], suites="libero_goal", horizons=[1])


def test_parse_horizons_and_shard():
    assert parse_horizons("1,25,50") == [1, 25, 50]
    assert parse_shard("2/4") == (2, 4) and parse_shard(None) == (1, 1)
    for bad in ("", "1,", "a", "1;25", "1,1"):
        with pytest.raises(UserError):
            parse_horizons(bad)
    for bad in ("0/2", "3/2", "2", "1/2/3", "a/b", "-1/2"):
        with pytest.raises(UserError):
            parse_shard(bad)
    # A job array's 0-based task id: index i of n is part i + 1 of n.
    assert [parse_shard(None, i, 16) for i in range(16)] == [(i, 16) for i in range(1, 17)]
    for bad in ((None, 16, 16), (None, -1, 16), (None, 0, 0), (None, 0, None), (None, None, 4), ("1/2", 0, 2)):
        with pytest.raises(UserError):
            parse_shard(*bad)


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    root = tmp_path_factory.mktemp("ckpts")
    return [build_tiny_checkpoint(root / "b0", "attention", seed=1), build_tiny_checkpoint(root / "m1", "mamba", 1)]


def test_checkpoint_inspection(checkpoints, tmp_path):
    b0 = inspect_checkpoint(checkpoints[0])
    assert (b0.label, b0.seed, b0.mixer, b0.chunk_size, b0.camera_size) == ("B0", 1, "attention", 50, (256, 256))
    with pytest.raises(UserError, match="both B0 seed 1"):
        prepare(SweepSpec(checkpoints=[checkpoints[0], checkpoints[0]], suites=["libero_goal"], horizons=[1]))
    (tmp_path / "x").mkdir()
    with pytest.raises(UserError, match="no checkpoint"):
        inspect_checkpoint(tmp_path / "x")


def _edited_copy(checkpoint: Path, dest: Path, seed: int, **config) -> Path:
    """A copy of a checkpoint with another training seed and some config.json fields changed."""
    shutil.copytree(checkpoint, dest)
    for name, changes in (("smva_run.json", {"seed": seed}), ("config.json", config)):
        (dest / name).write_text(json.dumps(json.loads((dest / name).read_text()) | changes))
    return dest


def test_checkpoints_of_one_sweep_need_one_noise_shape(checkpoints, tmp_path, monkeypatch, capsys):
    from smolmamba_cli.cli import main

    assert inspect_checkpoint(checkpoints[0]).max_action_dim == 32
    narrow = _edited_copy(checkpoints[0], tmp_path / "b0-narrow", seed=2, max_action_dim=16)
    short = _edited_copy(checkpoints[0], tmp_path / "b0-short", seed=3, chunk_size=10)
    assert inspect_checkpoint(narrow).max_action_dim == 16
    for other, shape in ((narrow, "50x16"), (short, "10x32")):
        with pytest.raises(ParamError, match=f"checkpoints need one sampler noise shape .*50x32 .*{shape} for"):
            prepare(SweepSpec(checkpoints=[checkpoints[0], other], suites=["libero_goal"], horizons=[1]))
    prepare(SweepSpec(checkpoints=checkpoints, suites=["libero_goal"], horizons=[1]))  # B0 and M1 pair
    run_dir = tmp_path / "cwd"
    run_dir.mkdir()
    monkeypatch.chdir(run_dir)
    db = run_dir / "r.db"
    argv = ["smva", "sweep", "--checkpoints", f"{checkpoints[0]},{narrow}", "--horizons", "1", "--db", str(db)]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit) as exc:
        main()
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2 and err.count("\n") == 0 and "--checkpoints need one sampler noise shape" in err
    assert list(run_dir.iterdir()) == []


def test_param_counts_from_the_config_equal_the_loaded_policy(checkpoints):
    from smolmamba_cli.experts import checkpoint_param_counts, load_pretrained, param_counts

    assert checkpoint_param_counts(checkpoints[1]) == param_counts(load_pretrained(checkpoints[1])[0])


@pytest.mark.parametrize(
    "args, message",
    [
        (["--horizons", "1,x"], "malformed horizons"),
        (["--horizons", "1", "--shard", "5/4"], "need 1 <= I <= N"),
        (["--horizons", "1", "--shard", "1-4"], "malformed shard"),
        (["--horizons", "1", "--shard", "0/16"], "need 1 <= I <= N (or --shard-index from 0)"),
        (["--horizons", "1", "--shard-index", "16", "--shards", "16"], "need 0 <= index < --shards"),
        (["--horizons", "1", "--shard-index", "0"], "--shard-index and --shards go together"),
        (["--horizons", "1", "--shard", "1/2", "--shard-index", "0", "--shards", "2"], "not both"),
        (["--horizons", "1", "--workers", "0"], "--workers must be at least 1"),
        (["--horizons", "1", "--policy-server", "--server-batch", "0"], "--server-batch must be at least 1 row"),
        (["--horizons", "1", "--policy-server", "--server-wait-ms", "inf"], "--server-wait-ms must be a finite time"),
        (["--horizons", "1", "--policy-server", "--server-wait-ms", "nan"], "--server-wait-ms must be a finite time"),
        (["--horizons", "1", "--policy-server", "--server-wait-ms", "-1"], "--server-wait-ms must be a finite time"),
        (["--horizons", "1", "--server-batch", "4"], "--server-batch goes with --policy-server"),
        (["--horizons", "1", "--server-wait-ms", "10"], "--server-wait-ms goes with --policy-server"),
        (["--horizons", "1", "--suites", "all,libero_9"], "unknown suite 'libero_9'"),
        (["--horizons", "1", "--suites", "all,libero_goal_env"], "suite libero_goal_env is not usable here: BDDL"),
        (["--horizons", "1", "--suites", "pro:env"], "group pro:env has no usable suite here"),
        (
            ["--horizons", "1", "--suites", "pro:lan,libero_goal_with_milk", "--trials", "11"],
            "libero_goal_with_milk task 0 has 10 init states, fewer than 11 trials",
        ),
        (["--horizons", "1", "--suites", "libero_study_table"], "no step limit known for libero_study_table"),
    ],
)
def test_sweep_bad_input(checkpoints, tmp_path, monkeypatch, capsys, args, message):
    from smolmamba_cli.cli import main

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(
        sys,
        "argv",
        ["smva", "sweep", "--checkpoints", ",".join(map(str, checkpoints)), "--db", str(tmp_path / "r.db"), *args],
    )
    with pytest.raises(SystemExit) as exc:
        main()
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2 and message in err and len(err.splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def _rows(db: Path) -> list[tuple]:
    try:
        with sqlite3.connect(db, timeout=30) as c:
            return c.execute(
                "SELECT label, seed, suite, task_id, horizon, trial, rollouts.id, rollouts.created_at "
                "FROM rollouts JOIN runs ON runs.id = run_id"
            ).fetchall()
    except sqlite3.OperationalError:  # not created yet
        return []


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.timeout(600)
def test_sigkilled_sweep_completes_on_rerun_exactly_once(checkpoints, tmp_path):
    db = tmp_path / "r.db"
    cmd = [
        str(SMVA),
        "sweep",
        "--checkpoints",
        ",".join(map(str, checkpoints)),
        "--suites",
        "libero_object",
        "--tasks",
        "0",
        "--horizons",
        "1,2",
        "--trials",
        "1",
        "--max-steps",
        "3",
        "--db",
        str(db),
    ]
    proc = subprocess.Popen([*cmd, "--workers", "2"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 400
        while not _rows(db) and time.time() < deadline and proc.poll() is None:
            time.sleep(0.5)
        workers = _children(proc.pid)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    before = _rows(db)
    assert 1 <= len(before) < 4, "the sweep should have been killed mid-way"
    for _ in range(40):  # the workers die with their parent instead of storing more rows
        if not any(map(alive, workers)):
            break
        time.sleep(0.25)
    assert workers and not any(map(alive, workers))  # a zombie has exited: the dead parent cannot reap it

    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=400)
    assert rerun.returncode == 0, rerun.stderr
    assert f"{4 - len(before)} rollouts run (0 errors), {len(before)} already stored" in rerun.stdout
    after = _rows(db)
    grid = {(label, 1, "libero_object", 0, h, 0) for label in ("B0", "M1") for h in (1, 2)}
    assert len(after) == 4 and {r[:6] for r in after} == grid
    assert set(before) <= set(after)  # stored rows were kept as they were, not redone


@pytest.mark.sim
@pytest.mark.slow
def test_sweep_on_postgres(checkpoints, postgres_url):
    store, pool = Store(postgres_url), EnvPool()
    try:
        spec = SweepSpec(
            checkpoints=checkpoints[:1], suites=["libero_object"], task_ids=[1], horizons=[2, 50], trials=1, max_steps=3
        )
        summary = run_sweep(store, spec, env_pool=pool)
        assert (summary.total, summary.ran, summary.stored, summary.errors) == (2, 2, 2, 0)
        assert summary.outcomes == {("B0", 1, 2, 0, "sync"): [0, 1], ("B0", 1, 50, 0, "sync"): [0, 1]}
        rows = store.records(models=["B0"])
        assert [(r.suite, r.task_id, r.horizon, r.trial, r.steps, r.policy_calls) for r in rows] == [
            ("libero_object", 1, 2, 0, 3, 2),
            ("libero_object", 1, 50, 0, 3, 1),
        ]
        assert run_sweep(store, spec, env_pool=pool).skipped == 2
    finally:
        pool.close()
        with store.engine.begin() as c:
            c.execute(text("TRUNCATE rollouts, runs, info RESTART IDENTITY CASCADE"))
        store.close()
