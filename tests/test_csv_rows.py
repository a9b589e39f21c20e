"""The CSV import's row checks in process, each problem's message exactly (test_csvio checks them through
`smva import csv` in a subprocess, which mutation testing cannot see): every column parsed to its type,
every refusal named by line, the error's summary, and the protocol column. Written against `make mutate`."""

import datetime as dt
import json
from pathlib import Path

import pytest

from smolmamba_cli.errors import UserError
from smolmamba_cli.results.csvio import MAX_REPORTED, ImportErrors, import_csv, read_records
from smolmamba_cli.results.protocols import PROTOCOL_FIELDS
from smolmamba_cli.results.records import RolloutRecord
from smolmamba_cli.results.store import Store, StoreError

HEADER = "model,seed,suite,task_id,horizon,trial,success"
GOOD = "B0,0,libero_goal,0,1,0,1"


def write(path: Path, body: str, header: str = HEADER) -> Path:
    path.write_text(header + "\n" + body)
    return path


def problems_of(tmp_path, *rows, header=HEADER) -> list[str]:
    with pytest.raises(ImportErrors) as e:
        read_records(write(tmp_path / "x.csv", "".join(f"{r}\n" for r in rows), header))
    return e.value.problems


def test_every_column_is_parsed_to_its_type(tmp_path):
    header = (
        "model,seed,suite,task_id,horizon,trial,success,task_name,init_state,steps,policy_calls,wall_seconds,error,"
        "delay,execution,policy_seconds,latency_ms_p50,latency_ms_p90,flops_per_call,chunk_jump,instruction,"
        "obs_hash,policy_batch,created_at,protocol_id"
    )
    row = (
        " M1 , 2 ,libero_10, 9 ,50,3,0,put both pots,-4,520,11,61.25,boom,4,naive,1.5,20.5,30.25,1000,0.125,"
        "go,abc1,7.25,2026-03-01T12:30:05+00:00,"
    )
    ((line, rec),) = read_records(write(tmp_path / "x.csv", row + "\n", header)).values()
    assert line == 2
    assert rec == RolloutRecord(
        "M1",
        2,
        "libero_10",
        9,
        50,
        3,
        False,
        task_name="put both pots",
        init_state=-4,
        steps=520,
        policy_calls=11,
        wall_seconds=61.25,
        error="boom",
        delay=4,
        execution="naive",
        policy_seconds=1.5,
        latency_ms_p50=20.5,
        latency_ms_p90=30.25,
        flops_per_call=1000,
        chunk_jump=0.125,
        instruction="go",
        obs_hash="abc1",
        policy_batch=7.25,
        created_at=dt.datetime(2026, 3, 1, 12, 30, 5, tzinfo=dt.UTC),
        protocol_id=None,
    )
    assert type(rec.seed) is int and rec.success is False and type(rec.wall_seconds) is float
    assert type(rec.policy_batch) is float
    ((_, ok),) = read_records(write(tmp_path / "y.csv", GOOD + "\n")).values()
    assert ok.success is True and (ok.delay, ok.execution, ok.policy_batch) == (0, "sync", None)


@pytest.mark.parametrize(
    ("row", "problem"),
    [
        ("B0,0,libero_gol,0,1,0,1", "unknown suite 'libero_gol' (`smva suites` lists the registered ones)"),
        ("B0,0,libero_object,10,1,0,1", "libero_object has tasks 0-9; no task 10"),
        ("B0,0,libero_goal,0,0,0,1", "horizon must be >= 1, got 0"),
        ("B0,0,libero_goal,-1,1,0,1", "task_id must be >= 0, got -1"),
        ("B0,0,libero_goal,0,1,-2,1", "trial must be >= 0, got -2"),
        ("B0,0,libero_goal,0,1,0,yes", "success must be 0 or 1, got 'yes'"),
        ("B0,0,libero_goal,0,1,0,2", "success must be 0 or 1, got '2'"),
        ("B0,0,libero_goal,0.5,1,0,1", "task_id must be an integer, got '0.5'"),
        ("B0,--1,libero_goal,0,1,0,1", "seed must be an integer, got '--1'"),
        ("B0,,libero_goal,0,1,0,1", "missing seed"),
        (",0,libero_goal,0,1,0,1", "missing model"),
        ("B0,0,libero_goal,0,,0,1", "missing horizon"),  # and no other problem of a horizon
        ("B0,0,libero_goal,,1,0,1", "missing task_id"),
        ("B0,0,libero_100,,1,0,1", "missing task_id"),  # a suite of no tasks here: was a KeyError
    ],
)
def test_a_bad_row_is_named_by_line_exactly(tmp_path, row, problem):
    assert problems_of(tmp_path, GOOD, row) == [f"line 3: {problem}"]


@pytest.mark.parametrize(
    ("extra", "values", "problem"),
    [
        ("wall_seconds", "fast", "wall_seconds must be a number, got 'fast'"),
        ("created_at", "today", "created_at must be an ISO time, got 'today'"),
        ("delay,execution", "-1,naive", "delay must be >= 0, got -1"),
        ("execution", "late", "execution must be one of sync, naive, rtc, got 'late'"),
        ("delay,execution", "2,sync", "a sync rollout waits for its chunks, so its delay is 0, got 2"),
        ("delay", "3", "a sync rollout waits for its chunks, so its delay is 0, got 3"),
        ("policy_batch", "many", "policy_batch must be a number, got 'many'"),
        ("policy_batch", "0.5", "policy_batch must be a finite number >= 1, got 0.5"),
        ("policy_batch", "nan", "policy_batch must be a finite number >= 1, got nan"),
        ("policy_batch", "inf", "policy_batch must be a finite number >= 1, got inf"),
    ],
)
def test_a_bad_optional_column_is_named(tmp_path, extra, values, problem):
    assert problems_of(tmp_path, f"{GOOD},{values}", header=f"{HEADER},{extra}") == [f"line 2: {problem}"]


def test_the_last_task_and_a_naive_delay_are_accepted(tmp_path):
    path = write(tmp_path / "x.csv", "B0,0,libero_goal,9,25,0,1,2,naive\nB0,0,libero_goal,0,1,0,1,0,sync\n")
    path.write_text(f"{HEADER},delay,execution\n" + path.read_text().split("\n", 1)[1])
    assert [(r.task_id, r.delay, r.execution) for _, r in read_records(path).values()] == [
        (9, 2, "naive"),
        (0, 0, "sync"),
    ]


def test_a_row_can_hold_several_problems_and_a_duplicate_names_its_first_line(tmp_path):
    assert problems_of(tmp_path, "B0,x,nope,0,0,-1,1") == [
        "line 2: seed must be an integer, got 'x'",
        "line 2: unknown suite 'nope' (`smva suites` lists the registered ones)",
        "line 2: horizon must be >= 1, got 0",
        "line 2: trial must be >= 0, got -1",
    ]
    assert problems_of(tmp_path, GOOD, "B0,0,libero_goal,1,1,0,1", GOOD, "B0,0,nope,0,1,0,1") == [
        "line 4: duplicate key model=B0 seed=0 suite=libero_goal task_id=0 horizon=1 delay=0 execution=sync "
        "trial=0 (first on line 2)",
        "line 5: unknown suite 'nope' (`smva suites` lists the registered ones)",  # checked past a duplicate
    ]


def test_the_error_counts_every_problem_and_shows_the_first_twenty(tmp_path):
    rows = [f"B0,0,libero_goal,0,0,{k},1" for k in range(MAX_REPORTED + 3)]
    path = write(tmp_path / "x.csv", "".join(f"{r}\n" for r in rows))
    with pytest.raises(ImportErrors) as e:
        read_records(path)
    shown = "\n  ".join(f"line {k + 2}: horizon must be >= 1, got 0" for k in range(MAX_REPORTED))
    assert str(e.value) == f"{path}: 23 problem(s), nothing imported\n  {shown}\n  ... and 3 more"
    assert len(e.value.problems) == 23
    exactly = write(tmp_path / "y.csv", "".join(f"{r}\n" for r in rows[:MAX_REPORTED]))
    with pytest.raises(ImportErrors) as e:
        read_records(exactly)
    assert str(e.value).endswith(f"line {MAX_REPORTED + 1}: horizon must be >= 1, got 0")


def test_header_and_file_problems_are_one_line(tmp_path):
    with pytest.raises(UserError) as e:
        read_records(tmp_path / "none.csv")
    assert str(e.value) == f"cannot read {tmp_path / 'none.csv'}: No such file or directory"
    path = write(tmp_path / "x.csv", "B0,0,1\n", header="model,seed,success")
    with pytest.raises(UserError) as e:
        read_records(path)
    assert str(e.value) == f"{path}: header lacks required column(s): suite, task_id, horizon, trial"
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(UserError, match="header lacks required column"):
        read_records(empty)
    bom = tmp_path / "bom.csv"
    bom.write_text("\ufeff" + HEADER + "\n" + GOOD + "\n")  # a spreadsheet's byte-order mark
    assert len(read_records(bom)) == 1


def _protocol(**changes) -> dict:
    return {f: None for f in PROTOCOL_FIELDS} | {"versions": {"mujoco": "3.3.2"}, "noise_seed": 0} | changes


def _with_protocol(fields) -> str:
    return '"' + json.dumps(fields).replace('"', '""') + '"'


def test_the_protocol_column_is_collected_by_its_id(tmp_path):
    header = f"{HEADER},protocol_id,protocol"
    old = {k: v for k, v in _protocol().items() if k not in ("device", "batching", "rtc")}  # before those fields
    rows = [f"{GOOD},7,{_with_protocol(old)}", f"B0,0,libero_goal,1,1,0,1,7,{_with_protocol(_protocol())}"]
    rows.append("B0,0,libero_goal,2,1,0,1,,")  # the unknown protocol
    rows.append(f"B0,0,libero_goal,3,1,0,1,9,{_with_protocol(_protocol(noise_seed=1))}")
    protocols = {}
    records = read_records(write(tmp_path / "x.csv", "\n".join(rows) + "\n", header), protocols)
    assert protocols == {7: _protocol(), 9: _protocol(noise_seed=1)}
    assert [r.protocol_id for _, r in records.values()] == [7, 7, None, 9]
    assert read_records(write(tmp_path / "y.csv", "\n".join(rows) + "\n", header))  # no dict given: fine too
    clash = [rows[0], f"B0,0,libero_goal,1,1,0,1,7,{_with_protocol(_protocol(noise_seed=1))}"]
    assert problems_of(tmp_path, *clash, header=header) == [
        "line 3: protocol_id 7 has another protocol on an earlier line"
    ]
    assert problems_of(tmp_path, f"{GOOD},7,[1]", header=header) == [
        "line 2: protocol is not an smva protocol record: a JSON object expected, got list"
    ]
    assert problems_of(tmp_path, f"{GOOD},7,{_with_protocol({'colour': 1} | _protocol())}", header=header) == [
        "line 2: protocol is not an smva protocol record: protocol fields: missing [], unexpected ['colour']"
    ]
    unlabelled = write(tmp_path / "z.csv", f"{GOOD},,{_with_protocol(_protocol())}\n", header)
    protocols = {}
    ((_, rec),) = read_records(unlabelled, protocols).values()
    assert rec.protocol_id is None and protocols == {}  # fields without an id: nothing to key them by


def test_an_import_stores_every_row_with_its_protocol_or_refuses_the_rows_already_stored(tmp_path):
    header = f"{HEADER},protocol_id,protocol"
    path = write(tmp_path / "x.csv", f"{GOOD},7,{_with_protocol(_protocol())}\nB0,0,libero_goal,1,1,0,0,,\n", header)
    with Store(tmp_path / "r.db") as store:
        assert import_csv(store, path) == 2
        by_task = {r.task_id: r for r in store.records()}
        assert store.protocol_fields()[by_task[0].protocol_id] == _protocol()
        assert by_task[1].protocol_id != by_task[0].protocol_id
        again = write(tmp_path / "y.csv", "B0,0,libero_goal,5,1,0,1\nB0,0,libero_goal,1,1,0,1\n")
        with pytest.raises(ImportErrors) as e:
            import_csv(store, again)
        assert str(e.value).startswith(f"{again}: 1 problem(s), nothing imported\n  line 3: model=B0 ")
        assert e.value.problems == [
            "line 3: model=B0 seed=0 suite=libero_goal task_id=1 horizon=1 delay=0 execution=sync trial=0 "
            "is already in the database"
        ]
        assert len(store.records()) == 2


def test_a_row_the_database_refuses_imports_nothing_and_says_why(tmp_path, monkeypatch):
    from sqlalchemy.exc import IntegrityError

    path = write(tmp_path / "x.csv", f"{GOOD}\n")
    with Store(tmp_path / "r.db") as store:

        def refuse(records, protocols=None):
            list(records)
            raise IntegrityError("INSERT", {}, Exception("  injected failure\nsecond line"))

        monkeypatch.setattr(store, "add_records", refuse)
        with pytest.raises(StoreError) as e:
            import_csv(store, path)
    assert str(e.value) == f"{path}: the database refused a row, nothing imported: injected failure"
