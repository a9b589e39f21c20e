"""The same store against a real PostgreSQL server on loopback."""

import dataclasses
import datetime as dt

import pytest
from helpers.records import make_records
from sqlalchemy import text

from smolmamba_cli.results.connection import current_revision, head_revision
from smolmamba_cli.results.csvio import import_csv, write_csv
from smolmamba_cli.results.store import Store


@pytest.fixture
def pg(postgres_url):
    with Store(postgres_url) as store:
        yield store
        with store.engine.begin() as c:
            c.execute(text("TRUNCATE rollouts, runs, info RESTART IDENTITY CASCADE"))


def test_postgres_upgrades_and_stores(pg):
    assert current_revision(pg.engine) == head_revision()
    run = pg.ensure_run("M1", 0, mixer="mamba", config={"chunk": 50})
    assert pg.add_rollout(run.id, suite="libero_object", task_id=1, horizon=50, trial=0, success=True)
    assert not pg.add_rollout(run.id, suite="libero_object", task_id=1, horizon=50, trial=0, success=False)
    assert pg.done_keys(run.id) == {("libero_object", 1, 50, 0, "sync", 0)}
    assert pg.find_run("M1", 0).config == {"chunk": 50}


def test_postgres_stores_the_longest_registered_suite_name(pg):
    from smolmamba_cli.libero.suites import registry_names

    longest = max(registry_names(), key=len)
    assert len(longest) > 32  # what the 0004 migration widened the column for
    run = pg.ensure_run("M1", 0)
    assert pg.add_rollout(run.id, suite=longest, task_id=0, horizon=1, trial=0, success=True)
    assert pg.suites() == [longest]


def test_postgres_import_is_one_transaction(pg, tmp_path):
    pg.add_records(make_records(trials=(0,)))
    path = tmp_path / "x.csv"
    with open(path, "w") as f:
        write_csv(make_records(trials=(0, 1)), f)  # trial 0 clashes with the stored rows
    with pytest.raises(Exception, match="already in the database"):
        import_csv(pg, path)
    assert len(pg.records()) == 2
    with open(path, "w") as f:
        write_csv(make_records(trials=(1, 2)), f)
    assert import_csv(pg, path) == 4
    assert len(pg.records()) == 6


def test_postgres_import_writes_nothing_when_the_database_fails_mid_way(pg, tmp_path):
    """A failure inside the database after every check (a trigger refusing trial 3): no row, no run."""
    from smolmamba_cli.results.store import StoreError

    pg.add_records(make_records(trials=(0,)))
    before = (pg.records(), pg.runs())
    path = tmp_path / "more.csv"
    with open(path, "w") as f:  # a new model (a new run) and trials 1-4
        write_csv(make_records(models=("B0", "M9"), trials=(1, 2, 3, 4)), f)
    with pg.engine.begin() as c:
        c.execute(
            text(
                "CREATE FUNCTION refuse() RETURNS trigger LANGUAGE plpgsql AS $$ BEGIN "
                "IF NEW.trial = 3 THEN RAISE EXCEPTION 'injected failure'; END IF; RETURN NEW; END $$"
            )
        )
        c.execute(text("CREATE TRIGGER refuse BEFORE INSERT ON rollouts FOR EACH ROW EXECUTE FUNCTION refuse()"))
    try:
        with pytest.raises(StoreError, match="the database refused a row, nothing imported: injected failure"):
            import_csv(pg, path)
    finally:
        with pg.engine.begin() as c:
            c.execute(text("DROP TRIGGER refuse ON rollouts"))
            c.execute(text("DROP FUNCTION refuse()"))
    assert (pg.records(), pg.runs()) == before


def test_postgres_reads_the_provenance(pg):
    assert pg.provenance() is None
    pg.set_info(provenance="SYNTHETIC")
    assert pg.provenance() == "SYNTHETIC"


def test_postgres_protocols(pg):
    from smolmamba_cli.results.protocols import PROTOCOL_FIELDS

    fields = dict.fromkeys(PROTOCOL_FIELDS) | {
        "versions": {"mujoco": "3.3.2"},
        "max_steps": {"libero_10": 520},
        "noise_seed": 0,
        "noise_scheme": "crn-v1",
    }
    pid = pg.ensure_protocol(fields)
    assert pg.ensure_protocol(dict(fields)) == pid != pg.unknown_protocol_id()
    run = pg.ensure_run("B0", 0, precision="lerobot", param_dtypes={"float32": 10})
    assert pg.add_rollout(run.id, suite="libero_10", task_id=0, horizon=1, trial=0, success=True, protocol_id=pid)
    assert pg.add_rollout(run.id, suite="libero_10", task_id=0, horizon=1, trial=1, success=True)
    assert pg.run_protocols(run.id) == {pid, pg.unknown_protocol_id()}
    assert pg.protocol_fields()[pid] == fields and pg.find_run("B0", 0).param_dtypes == {"float32": 10}


def _fresh_database(postgres_url: str, name: str):
    """A new empty database `name` on the test server: its URL's base, and an engine on it."""
    from sqlalchemy import create_engine

    base, _, _ = postgres_url.rpartition("/")
    admin = create_engine(f"{base}/postgres", isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f"DROP DATABASE IF EXISTS {name}"))
        c.execute(text(f"CREATE DATABASE {name}"))
    admin.dispose()
    return base, create_engine(f"{base}/{name}")


def test_postgres_upgrade_from_0003_with_data(postgres_url):

    from smolmamba_cli.results.connection import upgrade

    base, engine = _fresh_database(postgres_url, "smva_v3")
    upgrade(engine, "0003")
    with engine.begin() as c:
        c.execute(text("INSERT INTO runs (label, seed, status, created_at) VALUES ('B0', 0, 'done', now())"))
        c.execute(
            text(
                "INSERT INTO rollouts (run_id, suite, task_id, horizon, trial, success, created_at) "
                "VALUES (1, 'libero_goal', 0, 1, 0, true, now())"
            )
        )
    engine.dispose()
    with Store(f"{base}/smva_v3") as store:
        assert current_revision(store.engine) == head_revision()
        (rec,) = store.records()
        assert rec.protocol_id == store.unknown_protocol_id()
        assert store.protocol_counts() == {rec.protocol_id: 1}


def test_postgres_reads_decode_like_the_sqlite3_reader(pg, tmp_path):
    """The reads are SQL text for both drivers: PostgreSQL's values (bool, aware datetimes, JSON objects)
    and SQLite's (0/1, naive text, JSON text) must come out as the same records."""
    when = dt.datetime(2026, 1, 2, 3, 4, 5, tzinfo=dt.UTC)
    recs = [dataclasses.replace(r, created_at=when) for r in make_records(models=("B0", "M1"), horizons=(1, 50))]
    with Store(tmp_path / "r.db") as w:
        w.add_records(recs)
        w.ensure_run("M1", 0, config={"chunk": 50})
    pg.add_records(recs)
    pg.ensure_run("M1", 0, config={"chunk": 50})
    with Store(tmp_path / "r.db", read_only=True) as r:
        assert pg.records() == r.records()
        assert pg.records(models=["M1"], horizons=[50]) == r.records(models=["M1"], horizons=[50])
        assert pg.find_run("M1", 0).config == r.find_run("M1", 0).config == {"chunk": 50}
    assert pg.records()[0].success is True and pg.records()[0].created_at == when


def test_postgres_0008_keys_by_delay_and_execution_and_downgrades(postgres_url):
    """0008 on PostgreSQL: stored rows become sync at d = 0, the key takes the delay and the mode, and the
    downgrade refuses while a delayed row would collide, then restores the old key."""
    from alembic import command
    from sqlalchemy import inspect

    from smolmamba_cli.results.connection import _alembic_config, upgrade

    base, engine = _fresh_database(postgres_url, "smva_v7")
    upgrade(engine, "0007")
    with engine.begin() as c:
        c.execute(text("INSERT INTO runs (label, seed, status, created_at) VALUES ('B0', 0, 'done', now())"))
        c.execute(
            text(
                "INSERT INTO rollouts (run_id, suite, task_id, horizon, trial, success, created_at, protocol_id) "
                "VALUES (1, 'libero_goal', 0, 8, 0, true, now(), 1)"
            )
        )
    engine.dispose()
    with Store(f"{base}/smva_v7") as store:
        (rec,) = store.records()
        assert (rec.delay, rec.execution, rec.flops_per_call) == (0, "sync", None)
        key = dict(suite="libero_goal", task_id=0, horizon=8, trial=0)
        assert store.add_rollout(1, **key, delay=4, execution="naive", success=False, flops_per_call=3 * 10**12)
        assert not store.add_rollout(1, **key, success=False)
        assert store.records(delays=[4])[0].flops_per_call == 3 * 10**12  # BIGINT
        with store.engine.begin() as c, pytest.raises(RuntimeError, match="1 rollouts are not sync at d = 0"):
            command.downgrade(_alembic_config(c), "0007")
        with store.engine.begin() as c:
            c.execute(text("DELETE FROM rollouts WHERE delay != 0"))
            command.downgrade(_alembic_config(c), "0007")
        (unique,) = inspect(store.engine).get_unique_constraints("rollouts")
        assert unique["column_names"] == ["run_id", "suite", "task_id", "horizon", "trial"]
        upgrade(store.engine)
        assert current_revision(store.engine) == head_revision()


def test_postgres_0009_adds_policy_batch_and_downgrades(postgres_url):
    """0009 on PostgreSQL: a row stored at 0008 reads back with no policy batch, a new one keeps its batch, and
    the downgrade drops the column and keeps both rows."""
    from alembic import command
    from sqlalchemy import inspect

    from smolmamba_cli.results.connection import _alembic_config, upgrade

    base, engine = _fresh_database(postgres_url, "smva_v8")
    upgrade(engine, "0008")
    with engine.begin() as c:
        c.execute(text("INSERT INTO runs (label, seed, status, created_at) VALUES ('B0', 0, 'done', now())"))
        c.execute(
            text(
                "INSERT INTO rollouts (run_id, suite, task_id, horizon, delay, execution, trial, success, "
                "created_at, protocol_id) VALUES (1, 'libero_goal', 0, 8, 2, 'naive', 0, true, now(), 1)"
            )
        )
    engine.dispose()
    with Store(f"{base}/smva_v8") as store:
        (rec,) = store.records()
        assert (rec.delay, rec.execution, rec.policy_batch) == (2, "naive", None)
        assert store.add_rollout(1, suite="libero_goal", task_id=1, horizon=8, trial=0, success=True, policy_batch=7.4)
        assert [r.policy_batch for r in store.records()] == [None, 7.4]
        with store.engine.begin() as c:
            command.downgrade(_alembic_config(c), "0008")
        assert "policy_batch" not in {col["name"] for col in inspect(store.engine).get_columns("rollouts")}
        with store.engine.connect() as c:
            assert c.execute(text("SELECT COUNT(*) FROM rollouts")).scalar() == 2
        upgrade(store.engine)
        assert [r.policy_batch for r in store.records()] == [None, None]
