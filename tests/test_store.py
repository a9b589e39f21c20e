"""The store: opening, runs, rollouts, uniqueness, transactions."""

import dataclasses
import datetime as dt

import pytest
from helpers.records import make_records
from sqlalchemy import text
from sqlalchemy.exc import IntegrityError

from smolmamba_cli.errors import UserError
from smolmamba_cli.results.connection import current_revision, display_url, head_revision, resolve_url
from smolmamba_cli.results.store import Store, StoreError, all_or_nothing


@pytest.fixture
def store(tmp_path):
    with Store(tmp_path / "r.db") as s:
        yield s


def test_path_and_url_resolution(tmp_path, monkeypatch):
    assert resolve_url(tmp_path / "x.db") == f"sqlite:///{tmp_path / 'x.db'}"
    assert display_url(resolve_url(tmp_path / "x.db")) == str(tmp_path / "x.db")  # as --db takes it
    assert display_url("postgresql+psycopg://u:secret@h/db") == "postgresql+psycopg://u:***@h/db"
    assert resolve_url("postgresql+psycopg://u@h/db") == "postgresql+psycopg://u@h/db"
    monkeypatch.setenv("SMVA_DB", str(tmp_path / "env.db"))
    assert resolve_url(None).endswith("env.db")
    monkeypatch.delenv("SMVA_DB")
    monkeypatch.chdir(tmp_path)
    assert resolve_url(None) == f"sqlite:///{tmp_path / 'results.db'}"


def test_open_upgrades_to_head_with_sqlite_pragmas(store):
    assert current_revision(store.engine) == head_revision()
    assert {"runs", "rollouts", "info", "alembic_version"} <= set(store.tables())
    with store.engine.connect() as c:
        assert c.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert c.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert c.exec_driver_sql("PRAGMA busy_timeout").scalar() >= 10_000


def test_missing_directory_is_a_clear_error(tmp_path):
    with pytest.raises(StoreError, match="does not exist"):
        Store(tmp_path / "nope" / "r.db")


def test_run_is_unique_on_label_and_seed_and_updates(store):
    run = store.ensure_run("M1", 2, mixer="mamba", trainable_params=76_293_792, config={"a": 1})
    again = store.ensure_run("M1", 2, checkpoint="/ckpt", status="done")
    assert again.id == run.id
    got = store.find_run("M1", 2)
    assert (got.mixer, got.checkpoint, got.trainable_params, got.config, got.status) == (
        "mamba",
        "/ckpt",
        76_293_792,
        {"a": 1},
        "done",
    )
    assert got.created_at.tzinfo is not None
    assert store.ensure_run("M1", 3).id != run.id
    assert [(r.label, r.seed) for r in store.runs()] == [("M1", 2), ("M1", 3)]
    store.update_run(run.id, steps=30_000)
    assert store.find_run("M1", 2).steps == 30_000
    with pytest.raises(StoreError):
        store.update_run(999, steps=1)


def test_get_or_create_reads_again_after_losing_a_race(store):
    """ensure_run and ensure_protocol's helper: an insert that another writer beat (a unique row
    now there) rolls back, and the second try finds the row; a second failure is raised."""
    from sqlalchemy import select

    from smolmamba_cli.results.schema import Run

    theirs = store.ensure_run("B0", 0)  # what the other writer inserted between our read and insert
    tries = []

    def find_or_add(s):
        tries.append(len(tries))
        found = None if len(tries) == 1 else s.scalar(select(Run.id).where(Run.label == "B0", Run.seed == 0))
        if found is None:  # the first read missed it
            s.add(Run(label="B0", seed=0, mixer="attention"))
            s.flush()
        return found

    assert store._get_or_create(find_or_add) == theirs.id
    assert tries == [0, 1]
    assert [(r.label, r.seed, r.mixer) for r in store.runs()] == [("B0", 0, None)]  # the loser's write undone

    def always_clash(s):
        s.add(Run(label="B0", seed=0))
        s.flush()

    with pytest.raises(IntegrityError):
        store._get_or_create(always_clash)


def test_a_duplicate_rollout_is_never_stored(store):
    run = store.ensure_run("B0", 0)
    key = dict(suite="libero_10", task_id=3, horizon=25, trial=7)
    assert store.add_rollout(run.id, **key, success=True, steps=120, policy_calls=5)
    assert not store.add_rollout(run.id, **key, success=False)
    (rec,) = store.records()
    assert rec.success and rec.steps == 120 and rec.policy_calls == 5
    assert store.done_keys(run.id) == {("libero_10", 3, 25, 0, "sync", 7)}


def test_error_rows_are_kept_apart_and_can_be_retried(store):
    run = store.ensure_run("B0", 0)
    key = dict(suite="libero_goal", task_id=0, horizon=1, trial=0)
    assert store.add_rollout(run.id, **key, success=False, error="MujocoException: unstable")
    assert store.done_keys(run.id, include_errors=False) == set()
    assert store.done_keys(run.id) == {("libero_goal", 0, 1, 0, "sync", 0)}
    assert not store.add_rollout(run.id, **key, success=True)  # a plain rerun does not overwrite
    assert store.add_rollout(run.id, **key, success=True, replace_error=True)
    (rec,) = store.records()
    assert rec.success and rec.error is None
    # A good row is never replaced, even when asked to retry errors.
    assert not store.add_rollout(run.id, **key, success=False, replace_error=True)


def test_add_records_is_all_or_nothing(store):
    recs = make_records(trials=(0, 1, 2))
    assert store.add_records(recs) == 6
    assert len(store.records()) == 6
    with pytest.raises(IntegrityError):
        store.add_records(make_records(tasks=(5,)) + make_records(trials=(2,)))  # the second clashes
    assert len(store.records()) == 6, "the failed batch left rows behind"


def test_records_filter_and_order(store):
    store.add_records(make_records(models=("M1", "B0"), horizons=(50, 1), suites=("libero_object", "libero_10")))
    recs = store.records()
    assert [r.key for r in recs] == sorted(r.key for r in recs)
    assert {r.model for r in store.records(models=["M1"])} == {"M1"}
    assert {r.horizon for r in store.records(horizons=[50])} == {50}
    assert {r.suite for r in store.records(suites=["libero_10"])} == {"libero_10"}
    stored, absent = ("M1", 0, "libero_10", 0, 1, 0, "sync", 0), ("M1", 9, "libero_10", 0, 1, 0, "sync", 0)
    assert store.existing_keys([stored, absent]) == {stored}


def test_deleting_a_run_cascades_to_its_rollouts(store):
    store.add_records(make_records())
    with store.engine.begin() as c:
        c.execute(text("DELETE FROM runs"))
        assert c.execute(text("SELECT COUNT(*) FROM rollouts")).scalar() == 0


def test_info_holds_provenance(store):
    store.set_info(provenance="synthetic", built=dt.date(2026, 1, 2))
    store.set_info(provenance="real")
    assert store.info() == {"built": "2026-01-02", "provenance": "real"}
    assert store.provenance() == "real"


def test_provenance_is_none_when_unsaid(store):
    store.set_info(built="2026-01-02")
    assert store.provenance() is None


def _every_read(store: Store) -> dict:
    """What each read method returns, for comparing two ways of reading one database."""
    run = store.find_run("M1", 1)
    return {
        "runs": store.runs(),
        "find_run": run,
        "protocols": store.protocols(),
        "protocol_fields": store.protocol_fields(),
        "protocol_counts": store.protocol_counts(),
        "run_protocols": store.run_protocols(run.id),
        "records": store.records(),
        "filtered": store.records(
            models=["M1"], suites=["libero_10"], horizons=[50], protocol=store.protocols()[-1].id
        ),
        "none": store.records(models=[]),
        "suites": store.suites(),
        "task_names": store.task_names(),
        "done_keys": store.done_keys(run.id, include_errors=False),
        "probe": store.probe_rows(models=["M1"], dataset="d", split="40-49"),
        "info": store.info(),
        "provenance": store.provenance(),
        "tables": store.tables(),
    }


def test_the_sqlite3_reader_reads_what_sqlalchemy_reads(tmp_path):
    """A read-only store on an SQLite file reads through the standard library's sqlite3 (no SQLAlchemy
    import: bench_startup.py); every read must give the same records, decoded the same way."""
    from smolmamba_cli.results.protocols import PROTOCOL_FIELDS

    db = tmp_path / "r.db"
    with Store(db) as w:
        pid = w.ensure_protocol(dict.fromkeys(PROTOCOL_FIELDS) | {"versions": {"mujoco": "3.3.2"}, "noise_seed": 7})
        recs = make_records(models=("B0", "M1"), seeds=(0, 1), suites=("libero_10", "libero_goal"), horizons=(1, 50))
        w.add_records([dataclasses.replace(r, protocol_id=pid, task_name=f"task {r.task_id}") for r in recs])
        run = w.ensure_run("M1", 1, config={"chunk": 50, "nested": [1, 2]}, param_dtypes={"float32": 10})
        w.add_rollout(run.id, suite="libero_10", task_id=9, horizon=50, trial=0, success=False, error="boom")
        w.replace_probe(
            run.id,
            "d",
            "40-49",
            [
                {
                    "position": 0,
                    "metric": "mse",
                    "value": 0.5,
                    "ci_low": None,
                    "ci_high": None,
                    "frames": 3,
                    "samples": 2,
                    "probe_seed": 0,
                }
            ],
        )
        w.set_info(provenance="test")
        through_sqlalchemy = _every_read(w)
    with Store(db, read_only=True) as r:
        assert r.engine is None and r._reader is not None
        through_sqlite3 = _every_read(r)
    assert through_sqlite3 == through_sqlalchemy
    first = through_sqlite3["records"][0]
    assert first.success is True and first.created_at.tzinfo is dt.UTC
    assert through_sqlite3["find_run"].config == {"chunk": 50, "nested": [1, 2]}
    assert through_sqlite3["protocol_fields"][pid]["versions"] == {"mujoco": "3.3.2"}
    assert through_sqlite3["none"] == [] and len(through_sqlite3["filtered"]) == 8  # 2 seeds x 2 tasks x 2 trials
    assert through_sqlite3["provenance"] == "test"


def test_a_read_only_store_refuses_writes_and_leaves_no_files(tmp_path):
    db = tmp_path / "r.db"
    with Store(db) as w:  # a WAL database, as sweeps write them
        w.add_records(make_records())
    before = sorted(p.name for p in tmp_path.iterdir())
    with Store(db, read_only=True) as r:
        assert len(r.records()) == 4
        with pytest.raises(StoreError, match=f"^the database {db} was opened read-only$"):
            r.add_records(make_records(trials=(5,)))
    assert sorted(p.name for p in tmp_path.iterdir()) == before == ["r.db"]
    with Store(db, read_only=True) as r:
        assert len(r.records()) == 4


# --- all_or_nothing: a failed write into a new file leaves no file ----------------------------------------


def test_all_or_nothing_makes_a_new_file_only_on_success(tmp_path):
    db = tmp_path / "new.db"
    with all_or_nothing(db) as store:
        store.add_records(make_records())
        assert not db.exists()  # built under a temporary name until the block succeeds
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new.db"]
    with Store(db, read_only=True) as r:
        assert r.revision == head_revision()
        assert [x.key for x in r.records()] == [x.key for x in make_records()]


def test_all_or_nothing_leaves_no_file_when_the_block_fails(tmp_path):
    db = tmp_path / "new.db"
    with pytest.raises(RuntimeError, match="after the rows"), all_or_nothing(db) as store:
        store.add_records(make_records())  # committed to the temporary file
        raise RuntimeError("after the rows")
    assert list(tmp_path.iterdir()) == []


def test_all_or_nothing_writes_into_an_existing_file(tmp_path):
    db = tmp_path / "r.db"
    Store(db).close()
    with all_or_nothing(db) as store:
        assert store.url == resolve_url(db)
        store.add_records(make_records())
    with Store(db, read_only=True) as r:
        assert len(r.records()) == 4


def test_all_or_nothing_never_overwrites_a_file_made_meanwhile(tmp_path):
    db = tmp_path / "r.db"
    with pytest.raises(UserError, match="created by another process meanwhile"):
        with all_or_nothing(db) as store:
            store.add_records(make_records())
            with Store(db) as other:  # another process creates the file while the block runs
                other.add_records(make_records(models=("M1",)))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.db"]
    with Store(db, read_only=True) as r:
        assert {x.model for x in r.records()} == {"M1"}
