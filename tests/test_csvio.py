"""`smva import csv` / `smva export csv`: validation, all-or-nothing, round trip."""

from pathlib import Path

import pytest
from helpers.cli import smva
from helpers.records import make_records

from smolmamba_cli.errors import UserError
from smolmamba_cli.results.csvio import ImportErrors, import_csv, read_records, write_csv
from smolmamba_cli.results.records import RolloutRecord
from smolmamba_cli.results.store import Store, protocol_dict

HEADER = "model,seed,suite,task_id,horizon,trial,success\n"


def write(path: Path, body: str, header: str = HEADER) -> Path:
    path.write_text(header + body)
    return path


def test_round_trip_reproduces_every_column(tmp_path):
    with Store(tmp_path / "a.db") as src:
        run = src.ensure_run("M1", 1, mixer="mamba")
        src.add_rollout(
            run.id,
            suite="libero_10",
            task_id=9,
            task_name="put both moka pots on the stove",
            horizon=50,
            trial=3,
            init_state=3,
            success=False,
            steps=520,
            policy_calls=11,
            wall_seconds=61.25,
            error="RuntimeError: boom",
        )
        src.add_records(make_records(models=("B0",), horizons=(1, 25)))
        stored = src.records()
    out = tmp_path / "rollouts.csv"
    r = smva("export", "csv", "--out", str(out), "--db", str(tmp_path / "a.db"))
    assert r.returncode == 0, r.stderr
    r = smva("import", "csv", str(out), "--db", str(tmp_path / "b.db"))
    assert r.returncode == 0, r.stderr
    assert "imported 9 rollouts" in r.stdout
    with Store(tmp_path / "b.db") as dst:
        assert dst.records() == stored


def test_optional_columns_may_be_absent_or_in_any_order(tmp_path):
    path = write(
        tmp_path / "x.csv",
        "1,libero_goal,B0,0,1,0,2,300\n",
        header="success,suite,model,seed,trial,task_id,horizon,steps\n",
    )
    ((line, rec),) = read_records(path).values()
    assert line == 2
    assert (rec.model, rec.seed, rec.suite, rec.task_id, rec.horizon, rec.trial, rec.success, rec.steps) == (
        "B0",
        0,
        "libero_goal",
        0,
        2,
        1,
        True,
        300,
    )
    assert rec.error is None and rec.task_name is None


@pytest.mark.parametrize(
    "row, problem",
    [
        ("B0,0,libero_gol,0,1,0,1", "line 3: unknown suite 'libero_gol'"),
        ("B0,0,libero_object,99,1,0,1", "line 3: libero_object has tasks 0-9; no task 99"),
        ("B0,0,libero_90,90,1,0,1", "line 3: libero_90 has tasks 0-89; no task 90"),
        ("B0,0,libero_goal,0,0,0,1", "line 3: horizon must be >= 1, got 0"),
        ("B0,0,libero_goal,0,1,0,yes", "line 3: success must be 0 or 1, got 'yes'"),
        ("B0,0,libero_goal,0.5,1,0,1", "line 3: task_id must be an integer, got '0.5'"),
        ("B0,zero,libero_goal,0,1,0,1", "line 3: seed must be an integer, got 'zero'"),
        ("B0,0,libero_goal,0,1,,1", "line 3: missing trial"),
        (
            "B0,0,libero_goal,0,1,0,1",
            "line 3: duplicate key model=B0 seed=0 suite=libero_goal task_id=0 horizon=1 delay=0 execution=sync "
            "trial=0 (first on line 2)",
        ),
    ],
)
def test_bad_rows_are_reported_by_line_and_nothing_is_written(tmp_path, row, problem):
    db = tmp_path / "r.db"
    path = write(tmp_path / "bad.csv", f"B0,0,libero_goal,0,1,0,1\n{row}\nB0,0,libero_goal,1,1,0,1\n")
    r = smva("import", "csv", str(path), "--db", str(db))
    assert r.returncode == 2
    assert problem in r.stderr and "nothing imported" in r.stderr
    with Store(db) as store:
        assert store.records() == []


def test_any_registered_suite_is_accepted(tmp_path):
    # libero_90 and LIBERO-PRO suites, even one whose files are not shipped here (results made elsewhere).
    path = write(
        tmp_path / "pro.csv",
        "B0,0,libero_90,89,1,0,1\nB0,0,libero_goal_lan,9,1,0,0\n"
        "B0,0,libero_object_not_matched_two_episodes,1,1,0,1\nB0,0,libero_goal_env,0,1,0,0\n",
    )
    assert sorted(rec.suite for _, rec in read_records(path).values()) == [
        "libero_90",
        "libero_goal_env",
        "libero_goal_lan",
        "libero_object_not_matched_two_episodes",
    ]


def test_every_problem_is_listed(tmp_path):
    path = write(tmp_path / "bad.csv", "B0,0,nope,0,1,0,1\nB0,0,libero_goal,0,-1,0,3\n")
    with pytest.raises(ImportErrors) as exc:
        read_records(path)
    assert [p.split(":")[0] for p in exc.value.problems] == ["line 2", "line 3", "line 3"]


def test_rows_already_in_the_database_are_refused_whole(tmp_path):
    with Store(tmp_path / "r.db") as store:
        store.add_records(make_records(tasks=(0,), trials=(0,)))
        path = write(tmp_path / "more.csv", "B0,0,libero_goal,5,1,0,1\nB0,0,libero_goal,0,1,0,0\n")
        with pytest.raises(ImportErrors, match="line 3: .* is already in the database"):
            import_csv(store, path)
        assert len(store.records()) == 1


def test_header_and_file_problems(tmp_path):
    with pytest.raises(UserError, match="lacks required column.*success"):
        read_records(write(tmp_path / "h.csv", "", header="model,seed,suite,task_id,horizon,trial\n"))
    r = smva("import", "csv", str(tmp_path / "missing.csv"), "--db", str(tmp_path / "r.db"))
    assert r.returncode == 2 and "cannot read" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_export_to_a_missing_directory_fails_cleanly(tmp_path):
    Store(tmp_path / "r.db").close()
    r = smva("export", "csv", "--out", str(tmp_path / "no" / "x.csv"), "--db", str(tmp_path / "r.db"))
    assert r.returncode == 2 and "does not exist" in r.stderr


def test_export_to_stdout(tmp_path):
    import io

    with Store(tmp_path / "r.db") as store:
        store.add_records(make_records(trials=(0,)))
        buf = io.StringIO()
        assert write_csv(store.records(), buf) == 2
    r = smva("export", "csv", "--db", str(tmp_path / "r.db"))
    assert r.stdout.splitlines()[0] == buf.getvalue().splitlines()[0]
    assert len(r.stdout.splitlines()) == 3


def test_jsonl_and_parquet_exports_hold_every_row_and_column(tmp_path):
    import json

    import pyarrow.parquet as pq

    db = str(tmp_path / "r.db")
    with Store(db) as store:
        store.add_records(make_records(tasks=(0, 1, 2), success=lambda *k: k[3] != 1))
    r = smva("export", "rollouts", "--format", "jsonl", "--out", str(tmp_path / "r.jsonl"), "--db", db)
    assert r.returncode == 0, r.stderr
    rows = [json.loads(line) for line in (tmp_path / "r.jsonl").read_text().splitlines()]
    assert [row["success"] for row in rows] == [True, True, False, False, True, True]
    assert set(rows[0]) >= {"model", "seed", "suite", "task_id", "horizon", "trial", "error", "created_at"}
    r = smva("export", "rollouts", "-f", "parquet", "-o", str(tmp_path / "r.parquet"), "--db", db)
    assert r.returncode == 0, r.stderr
    table = pq.read_table(tmp_path / "r.parquet").to_pydict()
    assert table["success"] == [row["success"] for row in rows]
    assert table["task_id"] == [0, 0, 1, 1, 2, 2] and table["model"] == ["B0"] * 6
    for bad, msg in ((["-f", "xml"], "unknown format 'xml'"), (["-f", "parquet"], "parquet needs --out")):
        r = smva("export", "rollouts", *bad, "--db", db)
        assert r.returncode == 2 and msg in r.stderr


EXAMPLE = Path(__file__).resolve().parent.parent / "results.db.example"


def test_the_example_database_survives_export_and_import(tmp_path):
    """Its protocol predates migration 0006 (no device), which the export leaves out of the JSON: the
    import must read the absent field as None and recreate the same protocol (same fingerprint)."""
    import shutil

    src, dst, out = tmp_path / "example.db", tmp_path / "copy.db", tmp_path / "rollouts.csv"
    shutil.copyfile(EXAMPLE, src)
    r = smva("export", "csv", "--out", str(out), "--db", str(src))
    assert r.returncode == 0, r.stderr
    assert '"device"' not in out.read_text()  # what made every line fail before
    r = smva("import", "csv", str(out), "--db", str(dst))
    assert r.returncode == 0, r.stderr
    assert "imported 7200 rollouts" in r.stdout
    with Store(src, read_only=True) as a, Store(dst, read_only=True) as b:
        assert b.records() == a.records()
        assert [(p.fingerprint, protocol_dict(p)) for p in b.protocols()] == [
            (p.fingerprint, protocol_dict(p)) for p in a.protocols()
        ]
    stats = [smva("stats", "--paired", "--json", "--db", str(db)) for db in (src, dst)]
    assert stats[0].returncode == 0, stats[0].stderr
    assert stats[1].stdout == stats[0].stdout


@pytest.mark.parametrize(
    "protocol, problem",
    [
        ("[1, 2]", "a JSON object expected, got list"),
        ('{"versions": null}', "protocol fields: missing ['max_steps',"),
        ("{not json", "Expecting property name"),
    ],
)
def test_a_protocol_column_that_is_no_protocol_is_refused(tmp_path, protocol, problem):
    quoted = '"' + protocol.replace('"', '""') + '"'
    path = write(
        tmp_path / "p.csv", f"B0,0,libero_goal,0,1,0,1,7,{quoted}\n", header=HEADER[:-1] + ",protocol_id,protocol\n"
    )
    with pytest.raises(ImportErrors) as exc:
        read_records(path)
    (line,) = exc.value.problems
    assert line.startswith("line 2: protocol is not an smva protocol record: ") and problem in line


def test_a_failed_import_leaves_no_new_database(tmp_path):
    path = write(tmp_path / "bad.csv", "B0,0,libero_goal,0,1,0,1\nB0,0,nope,0,1,0,1\n")
    r = smva("import", "csv", str(path), "--db", str(tmp_path / "new.db"))
    assert r.returncode == 2 and "nothing imported" in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.csv"]


def _fail_on_trial(db: Path, trial: int) -> None:
    """A trigger that refuses the rollout of one trial: a failure inside the database, after every check."""
    import contextlib
    import sqlite3

    with contextlib.closing(sqlite3.connect(db)) as conn, conn:
        conn.execute(
            f"CREATE TRIGGER refuse BEFORE INSERT ON rollouts WHEN NEW.trial = {trial} "
            "BEGIN SELECT RAISE(ABORT, 'injected failure'); END"
        )


def test_a_database_failure_after_validation_imports_nothing(tmp_path):
    db = tmp_path / "r.db"
    with Store(db) as store:
        store.add_records(make_records(trials=(0,)))
        before = (store.records(), store.runs())
    _fail_on_trial(db, 3)
    path = tmp_path / "more.csv"
    with open(path, "w") as f:  # a new model (a new run) and trials 1-4: trial 3 is refused mid-way
        write_csv(make_records(models=("B0", "M9"), trials=(1, 2, 3, 4)), f)
    r = smva("import", "csv", str(path), "--db", str(db))
    assert r.returncode == 2
    assert r.stderr.strip() == f"error: {path}: the database refused a row, nothing imported: injected failure"
    with Store(db, read_only=True) as store:
        assert (store.records(), store.runs()) == before


def _delayed_records():
    """Rollouts of one trial in three cells, every column of migrations 0008 and 0009 set (or left unmeasured)."""
    import dataclasses

    (base,) = make_records(models=("M1",), tasks=(2,), horizons=(8,), trials=(0,))
    measured = dict(policy_seconds=1.25, latency_ms_p50=41.5, latency_ms_p90=47.0, flops_per_call=3 * 10**12)
    measured |= dict(chunk_jump=0.0625, instruction="open the top drawer, please", obs_hash="0123456789abcdef")
    measured |= dict(policy_batch=7.5)
    return [
        dataclasses.replace(base, **measured),
        dataclasses.replace(base, delay=2, execution="naive", success=False, **measured),
        dataclasses.replace(
            base, delay=2, execution="rtc", chunk_jump=None, instruction='put it, "there"', policy_batch=3.0
        ),
    ]


def test_exports_carry_the_delay_execution_and_what_was_measured_and_given(tmp_path):
    import io
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    from smolmamba_cli.results.csvio import write_jsonl, write_parquet

    with Store(tmp_path / "a.db") as src:
        src.add_records(_delayed_records())
        stored = src.records()
    assert [r.policy_batch for r in stored] == [7.5, 7.5, 3.0]  # the store keeps it (by key order)
    with open(tmp_path / "r.csv", "w") as f:
        write_csv(stored, f)
    with Store(tmp_path / "b.db") as dst:
        assert import_csv(dst, tmp_path / "r.csv") == 3
        assert dst.records() == stored
    text = io.StringIO()
    write_jsonl(stored, text)
    rows = [json.loads(line) for line in text.getvalue().splitlines()]
    assert [(r["delay"], r["execution"], r["flops_per_call"], r["obs_hash"], r["policy_batch"]) for r in rows] == [
        (rec.delay, rec.execution, rec.flops_per_call, rec.obs_hash, rec.policy_batch) for rec in stored
    ]
    write_parquet(stored, tmp_path / "r.parquet")
    table = pq.read_table(tmp_path / "r.parquet")
    assert table.schema.field("flops_per_call").type == pa.int64()
    assert table.schema.field("chunk_jump").type == pa.float64()
    assert table.schema.field("policy_batch").type == pa.float64()
    assert table.column("policy_batch").to_pylist() == [r.policy_batch for r in stored]
    assert table.column("instruction").to_pylist() == [r.instruction for r in stored]


def test_a_file_without_delay_and_execution_imports_as_sync_at_d0(tmp_path):
    path = write(tmp_path / "old.csv", "B0,0,libero_goal,0,8,0,1\nB0,0,libero_goal,0,8,1,0\n")
    with Store(tmp_path / "r.db") as store:
        assert import_csv(store, path) == 2
        assert {(r.delay, r.execution, r.policy_batch) for r in store.records()} == {(0, "sync", None)}


@pytest.mark.parametrize(
    "cell, problem",
    [
        ("2,late,", "line 2: execution must be one of sync, naive, rtc, got 'late'"),
        ("3,sync,", "line 2: a sync rollout waits for its chunks, so its delay is 0, got 3"),
        ("-1,naive,", "line 2: delay must be >= 0, got -1"),
        ("1.5,naive,", "line 2: delay must be an integer, got '1.5'"),
        ("2,naive,wide", "line 2: chunk_jump must be a number, got 'wide'"),
        ("9,naive,", "line 2: delay 9 exceeds N=8: no such rollout can have run"),
    ],
)
def test_a_bad_delay_or_execution_is_reported_by_line(tmp_path, cell, problem):
    path = write(
        tmp_path / "bad.csv", f"B0,0,libero_goal,0,8,0,1,{cell}\n", HEADER.strip() + ",delay,execution,chunk_jump\n"
    )
    with pytest.raises(ImportErrors) as exc:
        read_records(path)
    assert exc.value.problems == [problem]


def test_free_text_survives_the_round_trip_as_written(tmp_path):
    """The instruction is what the policy was given: its spaces are kept (names and numbers are stripped)."""
    rec = RolloutRecord("B0", 0, "libero_goal", 0, 8, 0, True, task_name=" open  the drawer ", instruction=" open it ")
    with open(tmp_path / "r.csv", "w") as f:
        write_csv([rec], f)
    ((_, back),) = read_records(tmp_path / "r.csv").values()
    assert (back.instruction, back.task_name) == (" open it ", " open  the drawer ")
