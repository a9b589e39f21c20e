"""The results database: one small layer that every command reads and writes through.

`--db` / `SMVA_DB` take a file path (SQLite, the default `results.db`) or any SQLAlchemy URL.
Opening a database for writing creates it and upgrades it to the newest Alembic revision; opening it
read-only never creates or changes a file. Every write is one transaction.

Writes go through SQLAlchemy's ORM (results.schema). Reads are SQL text that runs unchanged on
SQLAlchemy (any backend) and on the standard library's sqlite3: a reading command on an SQLite file
(`smva stats`, ...) never imports SQLAlchemy, which would cost more than its whole job
(benchmarks/bench_startup.py). So SQLAlchemy and the schema are imported where a write needs them.
"""

from __future__ import annotations

import ast
import dataclasses
import datetime as dt
import functools
import importlib.util
import json
import os
import re
import sqlite3
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import UserError, param
from .protocols import PROTOCOL_FIELDS, UNKNOWN_FINGERPRINT, fingerprint, pooling_conflict
from .records import (
    PROBE_COLUMNS,
    RECORD_FIELDS,
    ROLLOUT_COLUMNS,
    TRIAL_KEY,
    ProbeRecord,
    ProtocolRecord,
    RolloutRecord,
    RunRecord,
    Task,
    field_names,
)

if TYPE_CHECKING:
    from sqlalchemy import Engine
    from sqlalchemy.orm import Session

DEFAULT_DB = "results.db"
# The Alembic scripts: the top-level migrations/ of a checkout, shipped as this package in a wheel.
CHECKOUT_MIGRATIONS = Path(__file__).resolve().parents[2] / "migrations"
MIGRATIONS_PACKAGE = "smolmamba_cli.migrations"
SQLITE_BUSY_TIMEOUT_MS = 60_000


class StoreError(UserError):
    """A database problem worth one clear line to the user."""


# --- reading rows as records --------------------------------------------------------------------
# Raw values differ by driver: SQLite hands back JSON as text, booleans as 0/1 and datetimes as naive
# text; PostgreSQL's driver hands back Python values. The decoders accept both.


def _json(value):
    return json.loads(value) if isinstance(value, str) else value


def _utc(value):
    if isinstance(value, str):
        value = dt.datetime.fromisoformat(value)
    if value is not None and value.tzinfo is None:
        value = value.replace(tzinfo=dt.UTC)  # stored as UTC (schema.UTCDateTime)
    return value


def _bool(value):
    return None if value is None else bool(value)


_DECODERS: dict[str, Callable] = {
    "config": _json,
    "versions": _json,
    "param_dtypes": _json,
    "max_steps": _json,
    "success": _bool,
    "created_at": _utc,
    "updated_at": _utc,
}
RUN_COLUMNS = field_names(RunRecord)
PROTOCOL_COLUMNS = field_names(ProtocolRecord)


def _decoded(record_type, fields: tuple[str, ...], rows: Iterable[tuple]) -> list:
    """record_type records of the rows (values in `fields` order), each value decoded (_DECODERS)."""
    decode = [(i, _DECODERS[f]) for i, f in enumerate(fields) if f in _DECODERS]
    new = object.__new__
    out = []
    for row in rows:
        values = list(row)
        for i, fn in decode:
            values[i] = fn(values[i])
        # A frozen dataclass's __init__ sets each field through object.__setattr__: 25 ms for the 7,200
        # rollouts of a paper-sized table, a tenth of `smva stats`. The records hold exactly these fields.
        record = new(record_type)
        record.__dict__.update(zip(fields, values))
        out.append(record)
    return out


def _in(column: str, name: str, values: Iterable, params: dict) -> str:
    """`column IN (:name_0, ...)`, its values added to params: one placeholder style for both drivers."""
    values = list(values)
    params.update({f"{name}_{i}": v for i, v in enumerate(values)})
    return f"{column} IN ({', '.join(f':{name}_{i}' for i in range(len(values)))})" if values else "1 = 0"


def _columns(table: str, columns: Iterable[str]) -> str:
    return ", ".join(f"{table}.{c}" for c in columns)


def protocol_dict(row: ProtocolRecord) -> dict | None:
    """A stored protocol's fields as a dict (results.protocols' form); None for the unknown protocol."""
    if row.fingerprint == UNKNOWN_FINGERPRINT:
        return None
    return {f: getattr(row, f) for f in PROTOCOL_FIELDS}


def _get_or_add_protocol(s: Session, fields: dict) -> int:
    from sqlalchemy import select

    from .schema import Protocol

    fp = fingerprint(fields)
    found = s.scalar(select(Protocol.id).where(Protocol.fingerprint == fp))
    if found is not None:
        return found
    row = Protocol(fingerprint=fp, **{f: fields[f] for f in PROTOCOL_FIELDS})
    s.add(row)
    s.flush()
    return row.id


def _run_record(run) -> RunRecord:
    return RunRecord(*(getattr(run, c) for c in RUN_COLUMNS))


def resolve_url(db: str | os.PathLike | None = None) -> str:
    """A path becomes an absolute SQLite URL; anything with '://' is taken as an SQLAlchemy URL."""
    db = str(db or os.environ.get("SMVA_DB") or DEFAULT_DB)
    if "://" in db:
        return db
    return f"sqlite:///{Path(db).expanduser().resolve()}"


def make_engine(url: str, *, wal: bool = True, **engine_args) -> Engine:
    """An engine; for SQLite with the pragmas concurrent writers need.

    `wal=False` leaves the journal mode alone, so reading a file (a shipped example, say) never
    rewrites its header."""
    from sqlalchemy import create_engine, event

    if not url.startswith("sqlite"):
        return create_engine(url, pool_pre_ping=True)
    engine = create_engine(url, connect_args={"timeout": SQLITE_BUSY_TIMEOUT_MS / 1000}, **engine_args)

    @event.listens_for(engine, "connect")
    def _sqlite_pragmas(dbapi_conn, _record):
        dbapi_conn.isolation_level = None  # we issue BEGIN ourselves, below
        cur = dbapi_conn.cursor()
        if wal:
            cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
        cur.close()

    @event.listens_for(engine, "begin")
    def _begin_immediate(conn):
        # Take the write lock up front: a deferred transaction that upgrades from read to write
        # fails at once with SQLITE_BUSY under concurrent writers instead of waiting its turn.
        conn.exec_driver_sql("BEGIN IMMEDIATE")

    return engine


def migrations_dir() -> Path:
    """Where the Alembic scripts are: inside the installed package, else the checkout's migrations/."""
    spec = importlib.util.find_spec(MIGRATIONS_PACKAGE)
    if spec is not None and spec.submodule_search_locations:
        return Path(next(iter(spec.submodule_search_locations)))
    return CHECKOUT_MIGRATIONS


_REVISION_LINE = re.compile(r"^(revision|down_revision)\s*(?::[^=]*)?=\s*(.+?)\s*$", re.M)


@functools.cache  # read once a process: a command may open its database more than once
def known_revisions() -> dict[str, tuple[str, ...]]:
    """Each revision of the scripts -> the revisions it follows, read from the files without Alembic.

    Opening a database only compares its revision with the head: importing Alembic and building its
    script directory would cost more than the query a reading command runs (see bench_startup.py)."""
    versions = migrations_dir() / "versions"
    if not versions.is_dir():
        raise StoreError(f"Alembic migrations not found at {versions.parent}")
    revisions = {}
    for path in sorted(versions.glob("*.py")):
        fields = {k: ast.literal_eval(v) for k, v in _REVISION_LINE.findall(path.read_text())}
        if "revision" in fields:
            down = fields.get("down_revision") or ()
            revisions[fields["revision"]] = tuple(down) if isinstance(down, (tuple, list)) else (down,)
    return revisions


def head_revision() -> str:
    """The newest revision: the one no other revision follows."""
    revisions = known_revisions()
    heads = set(revisions) - {down for downs in revisions.values() for down in downs}
    if len(heads) != 1:
        raise StoreError(f"the migrations in {migrations_dir()} have {len(heads)} heads, not one")
    return heads.pop()


def current_revision(engine: Engine) -> str | None:
    """The database's Alembic revision (None for an empty database), read without Alembic."""
    from sqlalchemy import inspect, text

    with engine.connect() as conn:
        if not inspect(conn).has_table("alembic_version"):
            return None
        return conn.execute(text("SELECT version_num FROM alembic_version")).scalar()


def _alembic_config(connection=None):
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(migrations_dir()))
    cfg.attributes["connection"] = connection
    return cfg


def _check_known(revision: str | None, where: str) -> None:
    if revision is not None and revision not in known_revisions():
        raise StoreError(
            f"{where} was written by a newer smva (revision {revision}; this one knows up to "
            f"{head_revision()}): upgrade smva to use it"
        )


def upgrade(engine: Engine, revision: str = "head") -> None:
    from alembic import command

    _check_known(current_revision(engine), _where(str(engine.url)))
    # One transaction (BEGIN IMMEDIATE on SQLite), so processes opening a new file at once
    # upgrade it one after the other and the later ones find nothing left to do.
    with engine.begin() as conn:
        command.upgrade(_alembic_config(conn), revision)


def _sqlite_path(url: str) -> Path | None:
    return Path(url.removeprefix("sqlite:///")) if url.startswith("sqlite:///") else None


def display_url(url: str) -> str:
    """The database as `--db` takes it: an SQLite file's path, any other URL without its password."""
    path = _sqlite_path(url)
    if path is not None:
        return str(path)
    from sqlalchemy import make_url

    return make_url(url).render_as_string(hide_password=True)


def _where(url: str) -> str:
    return f"the database {display_url(url)}"


def _upgraded_copy(path: Path) -> Engine:
    """An in-memory copy of an SQLite file, upgraded to the head: reading an older file never changes it."""
    from sqlalchemy.pool import StaticPool

    memory = sqlite3.connect(":memory:", check_same_thread=False)
    source = sqlite3.connect(path)
    try:
        source.backup(memory)
    finally:
        source.close()
    engine = make_engine("sqlite://", wal=False, creator=lambda: memory, poolclass=StaticPool)
    upgrade(engine)
    return engine


def _open_sqlite_read_only(path: Path) -> tuple[sqlite3.Connection, str | None]:
    """A read-only stdlib connection to an SQLite file, and the file's Alembic revision.

    Opened read-write (mode=rw never creates the file) but query-only: a read-only connection could not
    remove the -wal and -shm files of a WAL database when it closes, so reading would leave them behind."""
    conn = sqlite3.connect(f"{path.as_uri()}?mode=rw", uri=True, timeout=SQLITE_BUSY_TIMEOUT_MS / 1000)
    try:
        conn.execute("PRAGMA query_only = ON")
        found = conn.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'alembic_version'")
        revision = conn.execute("SELECT version_num FROM alembic_version").fetchone()[0] if found.fetchone() else None
    except sqlite3.DatabaseError as exc:
        conn.close()
        if "not a database" in str(exc):
            raise StoreError(f"{path} is not an SQLite database") from None
        raise StoreError(f"cannot open the database {path}: {str(exc).strip().splitlines()[0]}") from None
    return conn, revision


class Store:
    """Runs and rollouts in one database. `Store(db)` opens it, creating and upgrading it as needed.

    `read_only=True` (the reading commands) never creates or changes a file: a missing database is an
    error, an SQLite file at the newest revision is read through a read-only sqlite3 connection, and one
    at an older revision through an upgraded in-memory copy. Reads return records (results.records)."""

    def __init__(self, db: str | os.PathLike | None = None, *, migrate: bool = True, read_only: bool = False):
        self.url = resolve_url(db)
        path = _sqlite_path(self.url)
        if path is not None:
            if read_only and not path.is_file():
                raise StoreError(f"no database at {path}")
            if not path.parent.is_dir():
                raise StoreError(f"cannot create database: directory {path.parent} does not exist")
        where = _where(self.url)
        self.engine: Engine | None = None
        self._reader: sqlite3.Connection | None = None
        self._unknown_id: int | None = None
        if read_only and path is not None:
            self._reader, self.revision = _open_sqlite_read_only(path)
        else:
            self.engine = make_engine(self.url, wal=not read_only)
            self.revision = self._engine_revision(path, where)
        if migrate:
            _check_known(self.revision, where)
            if self.revision != head_revision():  # also for readers: the queries expect the newest schema
                if not read_only:
                    upgrade(self.engine)
                elif path is not None:
                    self._reader.close()
                    self._reader, self.engine = None, _upgraded_copy(path)
                else:
                    raise StoreError(
                        f"{where} is at revision {self.revision or '(empty)'}, older than this smva's "
                        f"{head_revision()}: run `smva db upgrade` first"
                    )

    def _engine_revision(self, path: Path | None, where: str) -> str | None:
        from sqlalchemy.exc import DBAPIError

        try:
            return current_revision(self.engine)
        except DBAPIError as exc:
            self.engine.dispose()
            if path is not None and "not a database" in str(exc.orig):
                raise StoreError(f"{path} is not an SQLite database") from None
            raise StoreError(f"cannot open {where}: {str(exc.orig).strip().splitlines()[0]}") from None

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
        if self.engine is not None:
            self.engine.dispose()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @contextmanager
    def transaction(self) -> Iterator[Session]:
        if self.engine is None:
            raise StoreError(f"{_where(self.url)} was opened read-only")
        from sqlalchemy.orm import Session

        with Session(self.engine, expire_on_commit=False) as session, session.begin():
            yield session

    def _rows(self, sql: str, params: dict | None = None) -> list[tuple]:
        """The rows of one read (SQL text with :name parameters) on whichever connection is open."""
        if self._reader is not None:
            return self._reader.execute(sql, params or {}).fetchall()
        from sqlalchemy import text

        with self.engine.connect() as conn:
            return [tuple(row) for row in conn.execute(text(sql), params or {})]

    # --- runs -------------------------------------------------------------------------------

    def find_run(self, label: str, seed: int) -> RunRecord | None:
        rows = self._rows(
            f"SELECT {', '.join(RUN_COLUMNS)} FROM runs WHERE label = :label AND seed = :seed",
            {"label": label, "seed": seed},
        )
        return _decoded(RunRecord, RUN_COLUMNS, rows)[0] if rows else None

    def ensure_run(self, label: str, seed: int, **fields) -> RunRecord:
        """The run for (label, seed), created if new; given fields that are not None are updated."""
        from sqlalchemy import select
        from sqlalchemy.exc import IntegrityError

        from .schema import Run

        fields = {k: v for k, v in fields.items() if v is not None}
        for attempt in range(2):
            try:
                with self.transaction() as s:
                    run = s.scalar(select(Run).where(Run.label == label, Run.seed == seed))
                    if run is None:
                        run = Run(label=label, seed=seed, **fields)
                        s.add(run)
                    else:
                        for k, v in fields.items():
                            setattr(run, k, v)
                    s.flush()
                    return _run_record(run)
            except IntegrityError:
                if attempt:  # another process created it between our read and insert
                    raise
        raise AssertionError("unreachable")

    def update_run(self, run_id: int, **fields) -> RunRecord:
        from .schema import Run

        with self.transaction() as s:
            run = s.get(Run, run_id)
            if run is None:
                raise StoreError(f"no run with id {run_id}")
            for k, v in fields.items():
                setattr(run, k, v)
            s.flush()
            return _run_record(run)

    def runs(self) -> list[RunRecord]:
        rows = self._rows(f"SELECT {', '.join(RUN_COLUMNS)} FROM runs ORDER BY label, seed")
        return _decoded(RunRecord, RUN_COLUMNS, rows)

    # --- protocols --------------------------------------------------------------------------

    def ensure_protocol(self, fields: dict) -> int:
        """The id of the protocol with exactly these fields (see results.protocols), created if new."""
        from sqlalchemy.exc import IntegrityError

        for attempt in range(2):
            try:
                with self.transaction() as s:
                    return _get_or_add_protocol(s, fields)
            except IntegrityError:
                if attempt:  # another process created it between our read and insert
                    raise
        raise AssertionError("unreachable")

    def unknown_protocol_id(self) -> int:
        """The protocol of rollouts whose protocol was never recorded (made by migration 0004)."""
        if self._unknown_id is None:
            rows = self._rows("SELECT id FROM protocols WHERE fingerprint = :fp", {"fp": UNKNOWN_FINGERPRINT})
            self._unknown_id = rows[0][0]
        return self._unknown_id

    def protocols(self) -> list[ProtocolRecord]:
        rows = self._rows(f"SELECT {', '.join(PROTOCOL_COLUMNS)} FROM protocols ORDER BY id")
        return _decoded(ProtocolRecord, PROTOCOL_COLUMNS, rows)

    def protocol_fields(self) -> dict[int, dict | None]:
        """protocol id -> its fields; None for the unknown protocol."""
        return {p.id: protocol_dict(p) for p in self.protocols()}

    def protocol_counts(self) -> dict[int, int]:
        """protocol id -> number of rollouts stored under it."""
        return dict(self._rows("SELECT protocol_id, COUNT(*) FROM rollouts GROUP BY protocol_id"))

    def run_protocols(self, run_id: int) -> set[int]:
        """The protocols the run's stored rollouts were made under."""
        rows = self._rows("SELECT DISTINCT protocol_id FROM rollouts WHERE run_id = :run", {"run": run_id})
        return {pid for (pid,) in rows}

    # --- rollouts ---------------------------------------------------------------------------

    def add_rollout(self, run_id: int, *, replace_error: bool = False, **fields) -> bool:
        """Store one rollout in its own transaction. False if its key is already stored.

        With `replace_error`, a stored error row with the same key is replaced (a retry).
        Without a `protocol_id` the rollout gets the unknown protocol."""
        from sqlalchemy import delete
        from sqlalchemy.exc import IntegrityError

        from .schema import Rollout

        if fields.get("protocol_id") is None:
            fields["protocol_id"] = self.unknown_protocol_id()
        try:
            with self.transaction() as s:
                if replace_error:
                    key = (getattr(Rollout, k) == fields[k] for k in TRIAL_KEY)
                    s.execute(delete(Rollout).where(Rollout.run_id == run_id, *key, Rollout.error.is_not(None)))
                s.add(Rollout(run_id=run_id, **fields))
            return True
        except IntegrityError:
            return False

    def add_record(self, run_id: int, record: RolloutRecord, *, replace_error: bool = False) -> bool:
        """add_rollout of a record (its model and seed are the run's)."""
        fields = {k: getattr(record, k) for k in ROLLOUT_COLUMNS if k != "created_at" or record.created_at}
        return self.add_rollout(run_id, replace_error=replace_error, **fields)

    def done_keys(self, run_id: int, *, include_errors: bool = True) -> set[tuple[str, int, int, int]]:
        """The trial key (records.TRIAL_KEY: suite, task_id, horizon, trial) of every rollout stored for the run."""
        errors = "" if include_errors else " AND error IS NULL"
        rows = self._rows(f"SELECT {', '.join(TRIAL_KEY)} FROM rollouts WHERE run_id = :run{errors}", {"run": run_id})
        return set(rows)

    def existing_keys(self, keys: Iterable[tuple]) -> set[tuple]:
        """Which of these (model, seed, suite, task_id, horizon, trial) keys are already stored."""
        wanted = set(keys)
        pairs = {k[:2] for k in wanted}
        found: set[tuple] = set()
        for run in self.runs():
            if (run.label, run.seed) in pairs:
                found |= {(run.label, run.seed, *key) for key in self.done_keys(run.id)} & wanted
        return found

    def add_records(
        self,
        records: Iterable[RolloutRecord],
        run_fields: dict | None = None,
        protocols: dict[int, dict | None] | None = None,
    ) -> int:
        """Store many rollouts in ONE transaction (all or nothing); runs are created as needed.

        A record without a protocol_id gets the unknown protocol. With `protocols` (the records'
        protocol ids in another database -> fields, as in an export), each is found or created here
        and a record whose id is not in it gets the unknown protocol."""
        from sqlalchemy import insert, select

        from .schema import Rollout, Run, utcnow

        rows, unknown = [], self.unknown_protocol_id()
        with self.transaction() as s:
            if protocols is not None:
                mapped = {pid: unknown if f is None else _get_or_add_protocol(s, f) for pid, f in protocols.items()}
                records = (dataclasses.replace(r, protocol_id=mapped.get(r.protocol_id, unknown)) for r in records)
            run_ids = {(r.label, r.seed): r.id for r in s.scalars(select(Run))}
            for rec in records:
                run_id = run_ids.get((rec.model, rec.seed))
                if run_id is None:
                    run = Run(label=rec.model, seed=rec.seed, **(run_fields or {}).get(rec.model, {}))
                    s.add(run)
                    s.flush()
                    run_id = run_ids[(rec.model, rec.seed)] = run.id
                rows.append(
                    {
                        **{k: getattr(rec, k) for k in ROLLOUT_COLUMNS},
                        "run_id": run_id,
                        "created_at": rec.created_at or utcnow(),
                        "protocol_id": rec.protocol_id or unknown,
                    }
                )
            if rows:  # one executemany: ORM objects per row cost 4x more on a paper-sized import
                s.execute(insert(Rollout), rows)
        return len(rows)

    def records(
        self,
        models: Iterable[str] | None = None,
        suites: Iterable[str] | None = None,
        horizons: Iterable[int] | None = None,
        protocol: int | None = None,
    ) -> list[RolloutRecord]:
        """Rollouts as records, ordered by their key; filters are optional."""
        params: dict = {}
        where = []
        if protocol is not None:
            where.append("rollouts.protocol_id = :protocol")
            params["protocol"] = protocol
        filters = (
            ("runs.label", "model", models),
            ("rollouts.suite", "suite", suites),
            ("rollouts.horizon", "horizon", horizons),
        )
        where += [_in(column, name, values, params) for column, name, values in filters if values is not None]
        sql = (
            f"SELECT runs.label, runs.seed, {_columns('rollouts', ROLLOUT_COLUMNS)} "
            "FROM rollouts JOIN runs ON runs.id = rollouts.run_id"
            + (f" WHERE {' AND '.join(where)}" if where else "")
            + " ORDER BY runs.label, runs.seed, rollouts.suite, rollouts.task_id, rollouts.horizon, rollouts.trial"
        )
        return _decoded(RolloutRecord, RECORD_FIELDS, self._rows(sql, params))

    def suites(self) -> list[str]:
        """Every suite with a stored rollout."""
        return [suite for (suite,) in self._rows("SELECT DISTINCT suite FROM rollouts ORDER BY suite")]

    def poolable_records(self, protocol: int | None = None, **filters) -> list[RolloutRecord]:
        """records(**filters) of `protocol` (all if None); StoreError if they come from protocols that
        differ, naming them: such rollouts are never pooled into one statistic."""
        protocols = self.protocol_fields()
        if protocol is not None and protocol not in protocols:
            raise StoreError(f"no protocol {protocol} (known: {', '.join(map(str, protocols))})")
        records = self.records(**filters, protocol=protocol)
        conflict = pooling_conflict({r.protocol_id for r in records}, protocols)
        if conflict:
            raise StoreError(
                f"the selected rollouts were made under different protocols ({conflict}): select one "
                f"with {param('protocol', 'ID')} (see smva protocols)"
            )
        return records

    def task_names(self) -> dict[Task, str]:
        """(suite, task_id) -> the task's instruction, for tasks whose rollouts recorded one."""
        rows = self._rows(
            "SELECT DISTINCT suite, task_id, task_name FROM rollouts WHERE task_name IS NOT NULL "
            "ORDER BY suite, task_id"
        )
        return {Task(suite, task, name): name for suite, task, name in rows}

    # --- chunk-error probe ------------------------------------------------------------------

    def replace_probe(self, run_id: int, dataset: str, split: str, rows: Iterable[dict]) -> int:
        """Replace the run's probe curve on (dataset, split) by `rows` in ONE transaction.

        Each row holds the ProbeRecord fields from position on; a re-run never mixes with an old one."""
        from sqlalchemy import delete

        from .schema import ProbeError

        count = 0
        with self.transaction() as s:
            s.execute(
                delete(ProbeError).where(
                    ProbeError.run_id == run_id, ProbeError.dataset == dataset, ProbeError.split == split
                )
            )
            for row in rows:
                s.add(ProbeError(run_id=run_id, dataset=dataset, split=split, **row))
                count += 1
        return count

    def probe_rows(
        self, models: Iterable[str] | None = None, dataset: str | None = None, split: str | None = None
    ) -> list[ProbeRecord]:
        """Stored probe points, ordered by model, seed, dataset, split, metric, position; filters optional."""
        params: dict = {}
        where = [] if models is None else [_in("runs.label", "model", models, params)]
        for name, value in (("dataset", dataset), ("split", split)):
            if value is not None:
                where.append(f"probe_errors.{name} = :{name}")
                params[name] = value
        sql = (
            f"SELECT runs.label, runs.seed, {_columns('probe_errors', PROBE_COLUMNS)} "
            "FROM probe_errors JOIN runs ON runs.id = probe_errors.run_id"
            + (f" WHERE {' AND '.join(where)}" if where else "")
            + " ORDER BY runs.label, runs.seed, probe_errors.dataset, probe_errors.split, probe_errors.metric, "
            "probe_errors.position"
        )
        return [ProbeRecord(*row) for row in self._rows(sql, params)]

    # --- provenance -------------------------------------------------------------------------

    def set_info(self, **values: str) -> None:
        from .schema import Info

        with self.transaction() as s:
            for k, v in values.items():
                s.merge(Info(key=k, value=str(v)))

    def info(self) -> dict[str, str]:
        return dict(self._rows("SELECT key, value FROM info ORDER BY key"))

    def provenance(self) -> str | None:
        """Where the data come from, as recorded (the shipped example says it is synthetic); None if unsaid."""
        rows = self._rows("SELECT value FROM info WHERE key = :key", {"key": "provenance"})
        return rows[0][0] if rows else None

    def tables(self) -> list[str]:
        if self._reader is not None:
            rows = self._rows("SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%'")
            return sorted(name for (name,) in rows)
        from sqlalchemy import inspect

        return inspect(self.engine).get_table_names()


@contextmanager
def all_or_nothing(db: str | os.PathLike | None = None) -> Iterator[Store]:
    """A writable Store for one write that must happen whole or not at all (an import).

    A transaction undoes the rows of a failed write, but opening a new SQLite file has created it: so a file
    that does not exist yet is built under a temporary name beside it, and appears only if the block succeeds."""
    from ..fileio import atomic_path

    path = _sqlite_path(resolve_url(db))
    if path is None or path.exists():
        with Store(db) as store:
            yield store
        return
    if not path.parent.is_dir():
        raise StoreError(f"cannot create database: directory {path.parent} does not exist")
    with atomic_path(path, replace=False) as tmp, Store(tmp) as store:
        yield store


__all__ = [
    "DEFAULT_DB",
    "PROBE_COLUMNS",
    "RECORD_FIELDS",
    "ROLLOUT_COLUMNS",
    "ProbeRecord",
    "ProtocolRecord",
    "RolloutRecord",
    "RunRecord",
    "Task",
    "Store",
    "StoreError",
    "all_or_nothing",
    "current_revision",
    "display_url",
    "head_revision",
    "known_revisions",
    "migrations_dir",
    "protocol_dict",
    "resolve_url",
    "upgrade",
]
