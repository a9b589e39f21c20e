"""Alembic: a database made at the first revision, holding data, upgrades with nothing lost."""

import pytest
from helpers.cli import smva
from sqlalchemy import text
from sqlalchemy.exc import IntegrityError

from smolmamba_cli.results.connection import current_revision, head_revision, make_engine, resolve_url, upgrade
from smolmamba_cli.results.store import Store


def _old_database(path, revision: str, run: str, rollout: str, rows: list[dict]) -> None:
    """A database at `revision` (not the newest) holding one run and its rollouts, inserted with that revision's
    columns: `run` and `rollout` are its INSERT statements, `rows` the rollout statement's parameters."""
    engine = make_engine(resolve_url(path))
    upgrade(engine, revision)
    assert current_revision(engine) == revision
    with engine.begin() as c:
        c.execute(text(run))
        for row in rows:
            c.execute(text(rollout), row)
    engine.dispose()


def test_upgrade_from_first_revision_keeps_data(tmp_path):
    db = tmp_path / "old.db"
    _old_database(
        db,
        "0001",
        "INSERT INTO runs (id, label, mixer, seed, trainable_params, created_at) "
        "VALUES (1, 'B0', 'attention', 0, 99880992, '2026-01-01 00:00:00')",
        "INSERT INTO rollouts (run_id, suite, task_id, task_name, horizon, trial, success, steps, created_at) "
        "VALUES (1, 'libero_goal', 4, 'open the drawer', 25, :t, :s, 99, '2026-01-01 00:00:00')",
        [{"t": trial, "s": trial % 2} for trial in range(3)],
    )

    with Store(db) as store:  # opening upgrades
        assert current_revision(store.engine) == head_revision() != "0001"
        (run,) = store.runs()
        assert (run.label, run.mixer, run.seed, run.trainable_params, run.status) == (
            "B0",
            "attention",
            0,
            99_880_992,
            "imported",
        )
        recs = store.records()
        assert [(r.trial, r.success, r.steps, r.task_name) for r in recs] == [
            (0, False, 99, "open the drawer"),
            (1, True, 99, "open the drawer"),
            (2, False, 99, "open the drawer"),
        ]
        assert store.info() == {}


def test_suite_column_widened_by_0005(tmp_path):
    from sqlalchemy import inspect

    engine = make_engine(resolve_url(tmp_path / "w.db"))
    upgrade(engine, "0004")
    assert {c["name"]: c for c in inspect(engine).get_columns("rollouts")}["suite"]["type"].length == 32
    upgrade(engine, "0005")
    cols = {c["name"]: c for c in inspect(engine).get_columns("rollouts")}
    assert cols["suite"]["type"].length == 64 and not cols["suite"]["nullable"]
    names = {u["name"] for u in inspect(engine).get_unique_constraints("rollouts")}
    assert "uq_rollouts_key" in names  # batch mode rebuilt the SQLite table with its key


def test_db_commands(tmp_path):
    db = str(tmp_path / "c.db")
    r = smva("db", "upgrade", "--db", db, "--revision", "0001")
    assert r.returncode == 0 and "revision 0001" in r.stdout, r.stderr
    r = smva("db", "current", "--db", db)
    assert f"revision 0001, newest {head_revision()}" in r.stdout
    r = smva("db", "upgrade", "--db", db)
    assert f"revision {head_revision()}" in r.stdout


def test_downgrade_to_first_and_back(tmp_path):
    with Store(tmp_path / "d.db") as store:
        store.set_info(provenance="x")
        upgrade(store.engine, "head")
        from alembic import command

        from smolmamba_cli.results.connection import _alembic_config

        with store.engine.begin() as c:
            command.downgrade(_alembic_config(c), "0001")
        assert current_revision(store.engine) == "0001"
        upgrade(store.engine)
        assert current_revision(store.engine) == head_revision()


def test_upgrade_from_0003_marks_every_rollout_unknown(tmp_path):
    db = tmp_path / "v3.db"
    _old_database(
        db,
        "0003",
        "INSERT INTO runs (id, label, seed, status, created_at) VALUES (1, 'M1', 2, 'done', '2026-01-01 00:00:00')",
        "INSERT INTO rollouts (run_id, suite, task_id, horizon, trial, success, created_at) "
        "VALUES (1, 'libero_10', 3, 50, :t, 1, '2026-01-01 00:00:00')",
        [{"t": trial} for trial in range(2)],
    )

    with Store(db) as store:
        assert current_revision(store.engine) == head_revision()
        (unknown,) = store.protocols()
        assert unknown.fingerprint == "unknown" and unknown.versions is None and unknown.noise_seed is None
        assert store.unknown_protocol_id() == unknown.id
        assert [r.protocol_id for r in store.records()] == [unknown.id, unknown.id]
        assert store.protocol_counts() == {unknown.id: 2}
        (run,) = store.runs()
        assert (run.label, run.precision, run.param_dtypes) == ("M1", None, None)
        with store.engine.begin() as c:  # the column is required now and points at a protocol row
            with pytest.raises(IntegrityError):
                c.execute(
                    text(
                        "INSERT INTO rollouts (run_id, suite, task_id, horizon, trial, success, created_at, "
                        "protocol_id) VALUES (1, 'libero_10', 3, 50, 9, 1, '2026-01-01', 999)"
                    )
                )


def test_protocols_stored_before_0006_keep_their_fingerprints(tmp_path):
    """0006 adds protocols.device; a protocol stored before it reads back with device None, and the same
    fields (device unset) find the same row rather than a copy."""
    from smolmamba_cli.results.protocols import PROTOCOL_FIELDS, fingerprint

    fields = dict.fromkeys(PROTOCOL_FIELDS) | {"versions": {"mujoco": "3.3.2"}, "noise_seed": 0}
    old = {f: v for f, v in fields.items() if f != "device"}
    engine = make_engine(resolve_url(tmp_path / "p.db"))
    upgrade(engine, "0005")
    with engine.begin() as c:
        c.execute(
            text(
                "INSERT INTO protocols (id, fingerprint, versions, noise_seed, created_at) "
                "VALUES (7, :fp, '{\"mujoco\": \"3.3.2\"}', 0, '2026-01-01 00:00:00')"
            ),
            {"fp": fingerprint(fields)},
        )
    engine.dispose()
    with Store(tmp_path / "p.db") as store:
        assert store.protocol_fields()[7] == old | {"device": None}
        assert store.ensure_protocol(fields) == 7
        assert store.ensure_protocol(fields | {"device": "cpu"}) != 7


def test_sequential_designs_added_by_0007_and_dropped_by_its_downgrade(tmp_path):
    """A database from before 0007 holds no design (its rollouts came from fixed sweeps); after it a design is
    written and read back whole, and downgrading to 0006 drops the table."""
    from alembic import command
    from sqlalchemy import inspect

    from smolmamba_cli.results.connection import _alembic_config

    engine = make_engine(resolve_url(tmp_path / "s.db"))
    upgrade(engine, "0006")
    assert "sequential_designs" not in inspect(engine).get_table_names()
    engine.dispose()
    fields = dict(test="paired", alpha=0.05, baseline="B0", candidate="M1", by_suite=False, trials=10, rounds=3)
    fields |= dict(runs=[["B0", 0], ["M1", 0]], suites=["libero_goal"], task_ids=None, horizons=[1, 50])
    with Store(tmp_path / "s.db") as store:
        assert store.sequential_designs() == []
        saved = store.save_design(**fields)
        assert store.save_design(saved.id, rounds=4).rounds == 4
        (design,) = store.sequential_designs()
        assert {k: getattr(design, k) for k in fields} == fields | {"rounds": 4}
        assert design.id == saved.id and design.updated_at is not None
        with store.engine.begin() as c:
            command.downgrade(_alembic_config(c), "0006")
        assert "sequential_designs" not in inspect(store.engine).get_table_names()


def test_0008_keys_rollouts_by_delay_and_execution_and_keeps_every_stored_row_sync_at_d0(tmp_path):
    """A database from before 0008: its rollouts read back sync at d = 0 with nothing measured, its protocols
    keep their fingerprints (batching and rtc unset); after it, the same trial at another delay or mode is
    another rollout, the same key twice is still refused, and a downgrade restores the old key."""
    from alembic import command
    from sqlalchemy import inspect

    from smolmamba_cli.results.connection import _alembic_config
    from smolmamba_cli.results.protocols import PROTOCOL_FIELDS, fingerprint

    fields = {f: None for f in PROTOCOL_FIELDS if f not in ("batching", "rtc")} | {"versions": {"mujoco": "3.3.2"}}
    db = tmp_path / "k.db"
    _old_database(
        db,
        "0007",
        "INSERT INTO runs (id, label, seed, created_at) VALUES (1, 'B0', 0, '2026-01-01 00:00:00')",
        "INSERT INTO rollouts (run_id, suite, task_id, horizon, trial, success, created_at, protocol_id) "
        "VALUES (1, 'libero_goal', 0, 8, :t, 1, '2026-01-01 00:00:00', 1)",
        [{"t": trial} for trial in range(2)],
    )
    engine = make_engine(resolve_url(db))
    with engine.begin() as c:
        c.execute(
            text(
                "INSERT INTO protocols (id, fingerprint, versions, created_at) "
                "VALUES (5, :fp, '{\"mujoco\": \"3.3.2\"}', '2026-01-01 00:00:00')"
            ),
            {"fp": fingerprint(fields)},
        )
    engine.dispose()
    with Store(db) as store:
        assert [(r.delay, r.execution, r.policy_seconds, r.instruction, r.obs_hash) for r in store.records()] == [
            (0, "sync", None, None, None)
        ] * 2
        assert store.protocol_fields()[5] == fields | {"batching": None, "rtc": None}
        assert store.ensure_protocol(fields) == 5  # the same fields, absent later ones: the same row
        assert store.ensure_protocol(fields | {"batching": "exact"}) != 5
        key = dict(suite="libero_goal", task_id=0, horizon=8, trial=0)
        assert store.add_rollout(1, **key, delay=2, execution="naive", success=False, chunk_jump=0.5)
        assert store.add_rollout(1, **key, delay=2, execution="rtc", success=True)
        assert not store.add_rollout(1, **key, delay=2, execution="naive", success=True)
        assert not store.add_rollout(1, **key, success=True)  # the stored sync row
        assert store.done_keys(1) == {
            ("libero_goal", 0, 8, 0, "sync", 0),
            ("libero_goal", 0, 8, 0, "sync", 1),
            ("libero_goal", 0, 8, 2, "naive", 0),
            ("libero_goal", 0, 8, 2, "rtc", 0),
        }
        with store.engine.begin() as c, pytest.raises(RuntimeError, match="2 rollouts are not sync at d = 0"):
            command.downgrade(_alembic_config(c), "0007")
        with store.engine.begin() as c:
            c.execute(text("DELETE FROM rollouts WHERE execution != 'sync'"))
            command.downgrade(_alembic_config(c), "0007")
        assert "delay" not in {col["name"] for col in inspect(store.engine).get_columns("rollouts")}
        assert "rtc" not in {col["name"] for col in inspect(store.engine).get_columns("protocols")}
        (unique,) = inspect(store.engine).get_unique_constraints("rollouts")
        assert (unique["name"], unique["column_names"]) == (
            "uq_rollouts_key",
            ["run_id", "suite", "task_id", "horizon", "trial"],
        )
        upgrade(store.engine)
        assert len(store.records()) == 2


def test_0009_adds_policy_batch_keeping_every_stored_row_and_its_downgrade_drops_it(tmp_path):
    """A database at 0008: its rollouts (a delayed one among them) read back whole with no policy batch; after
    0009 a batch is stored and read back; downgrading to 0008 drops the column and keeps every row."""
    from alembic import command
    from sqlalchemy import inspect

    from smolmamba_cli.results.connection import _alembic_config

    db = tmp_path / "b.db"
    _old_database(
        db,
        "0008",
        "INSERT INTO runs (id, label, seed, created_at) VALUES (1, 'M1', 0, '2026-01-01 00:00:00')",
        "INSERT INTO rollouts (run_id, suite, task_id, horizon, delay, execution, trial, success, obs_hash, "
        "flops_per_call, created_at, protocol_id) VALUES (1, 'libero_goal', 0, 8, :d, :e, 0, 1, 'abc', 5, "
        "'2026-01-01 00:00:00', 1)",
        [{"d": 0, "e": "sync"}, {"d": 2, "e": "naive"}],
    )
    columns = lambda store: {c["name"] for c in inspect(store.engine).get_columns("rollouts")}  # noqa: E731
    with Store(db) as store:
        assert current_revision(store.engine) == head_revision() and "policy_batch" in columns(store)
        before = store.records()
        assert [(r.delay, r.execution, r.obs_hash, r.flops_per_call, r.policy_batch) for r in before] == [
            (0, "sync", "abc", 5, None),
            (2, "naive", "abc", 5, None),
        ]
        key = dict(suite="libero_goal", task_id=1, horizon=8, trial=0)
        assert store.add_rollout(1, **key, success=True, policy_batch=7.5)
        assert [(r.task_id, r.policy_batch) for r in store.records()] == [(0, None), (0, None), (1, 7.5)]
        with store.engine.begin() as c:
            command.downgrade(_alembic_config(c), "0008")
        assert current_revision(store.engine) == "0008" and "policy_batch" not in columns(store)
        (unique,) = inspect(store.engine).get_unique_constraints("rollouts")
        assert unique["column_names"] == ["run_id", "suite", "task_id", "horizon", "delay", "execution", "trial"]
        upgrade(store.engine)
        after = store.records()
        assert after[:2] == before  # the downgrade dropped the batch, not the row
        assert (after[2].task_id, after[2].success, after[2].policy_batch) == (1, True, None)


def test_0010_adds_the_latency_layout_and_run_chunk_size_keeping_every_row_and_its_downgrade_drops_them(tmp_path):
    """A database at 0009: its run and rollout read back with nothing of 0010 recorded; after 0010 the calls'
    latencies (a list), the cold call, threads, engine and the run's chunk size are stored and read back;
    downgrading to 0009 drops the columns and keeps every row."""
    from alembic import command
    from sqlalchemy import inspect

    from smolmamba_cli.results.connection import _alembic_config

    db = tmp_path / "c.db"
    _old_database(
        db,
        "0009",
        "INSERT INTO runs (id, label, seed, created_at) VALUES (1, 'M1', 0, '2026-01-01 00:00:00')",
        "INSERT INTO rollouts (run_id, suite, task_id, horizon, delay, execution, trial, success, policy_batch, "
        "created_at, protocol_id) VALUES (1, 'libero_goal', 0, 8, 0, 'sync', :k, 1, 2.0, '2026-01-01 00:00:00', 1)",
        [{"k": 0}, {"k": 1}],
    )
    new = ("call_ms", "cold_ms", "torch_threads", "engine")
    columns = lambda store, table: {c["name"] for c in inspect(store.engine).get_columns(table)}  # noqa: E731
    with Store(db) as store:
        assert current_revision(store.engine) == head_revision() and set(new) <= columns(store, "rollouts")
        before = store.records()
        assert [(r.trial, r.policy_batch, *(getattr(r, f) for f in new)) for r in before] == [
            (0, 2.0, None, None, None, None),
            (1, 2.0, None, None, None, None),
        ]
        assert store.runs()[0].chunk_size is None
        measured = dict(call_ms=[75.5, 80.0], cold_ms=379.0, torch_threads=1, engine="ray")
        assert store.add_rollout(1, suite="libero_goal", task_id=1, horizon=8, trial=0, success=True, **measured)
        store.update_run(1, chunk_size=50)
        (got,) = [r for r in store.records() if r.task_id == 1]
        assert {f: getattr(got, f) for f in new} == measured and store.runs()[0].chunk_size == 50
        with store.engine.begin() as c:
            command.downgrade(_alembic_config(c), "0009")
        assert current_revision(store.engine) == "0009"
        assert not set(new) & columns(store, "rollouts") and "chunk_size" not in columns(store, "runs")
        upgrade(store.engine)
        after = store.records()
        assert after[:2] == before and after[2].call_ms is None  # the downgrade dropped the columns, not the rows


def test_the_example_database_is_at_the_head_with_every_rollout_sync_at_d0_and_no_policy_batch():
    from pathlib import Path

    from smolmamba_cli.results.protocols import fingerprint

    with Store(Path(__file__).resolve().parents[1] / "results.db.example", read_only=True) as store:
        assert store.revision == head_revision()
        records = store.records()
        assert len(records) == 7200 and {(r.delay, r.execution, r.policy_batch) for r in records} == {(0, "sync", None)}
        fields = {p.id: f for p, f in zip(store.protocols(), store.protocol_fields().values()) if f is not None}
        assert {pid: fingerprint(f) for pid, f in fields.items()} == {
            2: "c8b7381d65aff6a3102d58904db4a70deff43941ca2233f67e4723cd1df34ff0"
        }
