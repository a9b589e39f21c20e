"""The results database: one small layer over SQLAlchemy that every command reads and writes through.

`--db` / `SMVA_DB` take a file path (SQLite, the default `results.db`) or any SQLAlchemy URL.
Opening a database for writing creates it and upgrades it to the newest Alembic revision; opening it
read-only never creates or changes a file. Every write is one transaction.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib.util
import os
import re
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy import Engine, create_engine, delete, event, func, insert, inspect, make_url, select, text, tuple_
from sqlalchemy.exc import DBAPIError, IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from ..errors import UserError
from .protocols import PROTOCOL_FIELDS, UNKNOWN_FINGERPRINT, fingerprint, pooling_conflict
from .records import PROBE_COLUMNS, RECORD_FIELDS, ROLLOUT_COLUMNS, TRIAL_KEY, ProbeRecord, RolloutRecord, Task
from .schema import Info, ProbeError, Protocol, Rollout, Run, utcnow

DEFAULT_DB = "results.db"
# The Alembic scripts: the top-level migrations/ of a checkout, shipped as this package in a wheel.
CHECKOUT_MIGRATIONS = Path(__file__).resolve().parents[2] / "migrations"
MIGRATIONS_PACKAGE = "smolmamba_cli.migrations"
SQLITE_BUSY_TIMEOUT_MS = 60_000


class StoreError(UserError):
    """A database problem worth one clear line to the user."""


def protocol_dict(row: Protocol) -> dict | None:
    """A stored protocol's fields as a dict (results.protocols' form); None for the unknown protocol."""
    if row.fingerprint == UNKNOWN_FINGERPRINT:
        return None
    return {f: getattr(row, f) for f in PROTOCOL_FIELDS}


def _get_or_add_protocol(s: Session, fields: dict) -> int:
    fp = fingerprint(fields)
    found = s.scalar(select(Protocol.id).where(Protocol.fingerprint == fp))
    if found is not None:
        return found
    row = Protocol(fingerprint=fp, **{f: fields[f] for f in PROTOCOL_FIELDS})
    s.add(row)
    s.flush()
    return row.id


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

    _check_known(current_revision(engine), _where(engine.url))
    # One transaction (BEGIN IMMEDIATE on SQLite), so processes opening a new file at once
    # upgrade it one after the other and the later ones find nothing left to do.
    with engine.begin() as conn:
        command.upgrade(_alembic_config(conn), revision)


def _sqlite_path(url: str) -> Path | None:
    return Path(url.removeprefix("sqlite:///")) if url.startswith("sqlite:///") else None


def _where(url) -> str:
    """The database as the user named it, without a password."""
    url = make_url(url)
    path = _sqlite_path(str(url))
    return f"the database {path if path is not None else url.render_as_string(hide_password=True)}"


def _upgraded_copy(path: Path) -> Engine:
    """An in-memory copy of an SQLite file, upgraded to the head: reading an older file never changes it."""
    import sqlite3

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


class Store:
    """Runs and rollouts in one database. `Store(db)` opens it, creating and upgrading it as needed.

    `read_only=True` (the reading commands) never creates or changes a file: a missing database is an
    error, and an SQLite file at an older revision is read through an upgraded in-memory copy."""

    def __init__(self, db: str | os.PathLike | None = None, *, migrate: bool = True, read_only: bool = False):
        self.url = resolve_url(db)
        path = _sqlite_path(self.url)
        if path is not None:
            if read_only and not path.is_file():
                raise StoreError(f"no database at {path}")
            if not path.parent.is_dir():
                raise StoreError(f"cannot create database: directory {path.parent} does not exist")
        where = _where(self.url)
        self.engine = make_engine(self.url, wal=not read_only)
        try:
            self.revision = current_revision(self.engine)
        except DBAPIError as exc:
            self.engine.dispose()
            if path is not None and "not a database" in str(exc.orig):
                raise StoreError(f"{path} is not an SQLite database") from None
            raise StoreError(f"cannot open {where}: {str(exc.orig).strip().splitlines()[0]}") from None
        if migrate:
            _check_known(self.revision, where)
            if self.revision != head_revision():  # also for readers: the queries expect the newest schema
                if not read_only:
                    upgrade(self.engine)
                elif path is not None:
                    self.engine.dispose()
                    self.engine = _upgraded_copy(path)
                else:
                    raise StoreError(
                        f"{where} is at revision {self.revision or '(empty)'}, older than this smva's "
                        f"{head_revision()}: run `smva db upgrade` first"
                    )
        self._sessions = sessionmaker(self.engine, expire_on_commit=False)
        self._unknown_id: int | None = None

    def close(self) -> None:
        self.engine.dispose()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @contextmanager
    def transaction(self) -> Iterator[Session]:
        with self._sessions.begin() as session:
            yield session

    # --- runs -------------------------------------------------------------------------------

    def find_run(self, label: str, seed: int) -> Run | None:
        with self.transaction() as s:
            return s.scalar(select(Run).where(Run.label == label, Run.seed == seed))

    def ensure_run(self, label: str, seed: int, **fields) -> Run:
        """The run for (label, seed), created if new; given fields that are not None are updated."""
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
                    return run
            except IntegrityError:
                if attempt:  # another process created it between our read and insert
                    raise
        raise AssertionError("unreachable")

    def update_run(self, run_id: int, **fields) -> Run:
        with self.transaction() as s:
            run = s.get(Run, run_id)
            if run is None:
                raise StoreError(f"no run with id {run_id}")
            for k, v in fields.items():
                setattr(run, k, v)
            return run

    def runs(self) -> list[Run]:
        with self.transaction() as s:
            return list(s.scalars(select(Run).order_by(Run.label, Run.seed)))

    # --- protocols --------------------------------------------------------------------------

    def ensure_protocol(self, fields: dict) -> int:
        """The id of the protocol with exactly these fields (see results.protocols), created if new."""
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
            with self.transaction() as s:
                self._unknown_id = s.scalar(select(Protocol.id).where(Protocol.fingerprint == UNKNOWN_FINGERPRINT))
        return self._unknown_id

    def protocols(self) -> list[Protocol]:
        with self.transaction() as s:
            return list(s.scalars(select(Protocol).order_by(Protocol.id)))

    def protocol_fields(self) -> dict[int, dict | None]:
        """protocol id -> its fields; None for the unknown protocol."""
        return {p.id: protocol_dict(p) for p in self.protocols()}

    def protocol_counts(self) -> dict[int, int]:
        """protocol id -> number of rollouts stored under it."""
        q = select(Rollout.protocol_id, func.count()).group_by(Rollout.protocol_id)
        with self.transaction() as s:
            return {pid: n for pid, n in s.execute(q)}

    def run_protocols(self, run_id: int) -> set[int]:
        """The protocols the run's stored rollouts were made under."""
        with self.transaction() as s:
            return set(s.scalars(select(Rollout.protocol_id).where(Rollout.run_id == run_id).distinct()))

    # --- rollouts ---------------------------------------------------------------------------

    def add_rollout(self, run_id: int, *, replace_error: bool = False, **fields) -> bool:
        """Store one rollout in its own transaction. False if its key is already stored.

        With `replace_error`, a stored error row with the same key is replaced (a retry).
        Without a `protocol_id` the rollout gets the unknown protocol."""
        if fields.get("protocol_id") is None:
            fields["protocol_id"] = self.unknown_protocol_id()
        try:
            with self.transaction() as s:
                if replace_error:
                    s.execute(delete(Rollout).where(*self._key_clause(run_id, fields), Rollout.error.is_not(None)))
                s.add(Rollout(run_id=run_id, **fields))
            return True
        except IntegrityError:
            return False

    def add_record(self, run_id: int, record: RolloutRecord, *, replace_error: bool = False) -> bool:
        """add_rollout of a record (its model and seed are the run's)."""
        fields = {k: getattr(record, k) for k in ROLLOUT_COLUMNS if k != "created_at" or record.created_at}
        return self.add_rollout(run_id, replace_error=replace_error, **fields)

    @staticmethod
    def _key_clause(run_id: int, f: dict):
        return (Rollout.run_id == run_id, *(getattr(Rollout, k) == f[k] for k in TRIAL_KEY))

    def done_keys(self, run_id: int, *, include_errors: bool = True) -> set[tuple[str, int, int, int]]:
        """The trial key (records.TRIAL_KEY: suite, task_id, horizon, trial) of every rollout stored for the run."""
        q = select(*(getattr(Rollout, k) for k in TRIAL_KEY)).where(Rollout.run_id == run_id)
        if not include_errors:
            q = q.where(Rollout.error.is_(None))
        with self.transaction() as s:
            return {tuple(row) for row in s.execute(q)}

    def existing_keys(self, keys: Iterable[tuple]) -> set[tuple]:
        """Which of these (model, seed, suite, task_id, horizon, trial) keys are already stored."""
        wanted = set(keys)
        found: set[tuple] = set()
        if not wanted:
            return found
        with self.transaction() as s:
            pairs = {(k[0], k[1]) for k in wanted}
            runs = s.execute(select(Run.id, Run.label, Run.seed).where(tuple_(Run.label, Run.seed).in_(pairs)))
            for run_id, label, seed in runs:
                q = select(*(getattr(Rollout, k) for k in TRIAL_KEY)).where(Rollout.run_id == run_id)
                found |= {(label, seed, *row) for row in s.execute(q)} & wanted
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
        q = select(Run.label, Run.seed, *(getattr(Rollout, c) for c in ROLLOUT_COLUMNS)).join(Run)
        if protocol is not None:
            q = q.where(Rollout.protocol_id == protocol)
        if models is not None:
            q = q.where(Run.label.in_(list(models)))
        if suites is not None:
            q = q.where(Rollout.suite.in_(list(suites)))
        if horizons is not None:
            q = q.where(Rollout.horizon.in_(list(horizons)))
        q = q.order_by(Run.label, Run.seed, Rollout.suite, Rollout.task_id, Rollout.horizon, Rollout.trial)
        with self.transaction() as s:
            return [RolloutRecord(*row) for row in s.execute(q)]

    def suites(self) -> list[str]:
        """Every suite with a stored rollout."""
        with self.transaction() as s:
            return list(s.scalars(select(Rollout.suite).distinct().order_by(Rollout.suite)))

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
                f"with --protocol ID (see smva protocols)"
            )
        return records

    def task_names(self) -> dict[Task, str]:
        """(suite, task_id) -> the task's instruction, for tasks whose rollouts recorded one."""
        q = select(Rollout.suite, Rollout.task_id, Rollout.task_name).where(Rollout.task_name.is_not(None)).distinct()
        with self.transaction() as s:
            return {
                Task(suite, task, name): name
                for suite, task, name in s.execute(q.order_by(Rollout.suite, Rollout.task_id))
            }

    # --- chunk-error probe ------------------------------------------------------------------

    def replace_probe(self, run_id: int, dataset: str, split: str, rows: Iterable[dict]) -> int:
        """Replace the run's probe curve on (dataset, split) by `rows` in ONE transaction.

        Each row holds the ProbeRecord fields from position on; a re-run never mixes with an old one."""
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
        q = select(Run.label, Run.seed, *(getattr(ProbeError, c) for c in PROBE_COLUMNS)).join(Run)
        if models is not None:
            q = q.where(Run.label.in_(list(models)))
        if dataset is not None:
            q = q.where(ProbeError.dataset == dataset)
        if split is not None:
            q = q.where(ProbeError.split == split)
        q = q.order_by(
            Run.label, Run.seed, ProbeError.dataset, ProbeError.split, ProbeError.metric, ProbeError.position
        )
        with self.transaction() as s:
            return [ProbeRecord(*row) for row in s.execute(q)]

    # --- provenance -------------------------------------------------------------------------

    def set_info(self, **values: str) -> None:
        with self.transaction() as s:
            for k, v in values.items():
                s.merge(Info(key=k, value=str(v)))

    def info(self) -> dict[str, str]:
        with self.transaction() as s:
            return {i.key: i.value for i in s.scalars(select(Info).order_by(Info.key))}

    def tables(self) -> list[str]:
        return inspect(self.engine).get_table_names()


__all__ = [
    "DEFAULT_DB",
    "PROBE_COLUMNS",
    "RECORD_FIELDS",
    "ROLLOUT_COLUMNS",
    "ProbeRecord",
    "RolloutRecord",
    "Task",
    "Store",
    "StoreError",
    "current_revision",
    "head_revision",
    "known_revisions",
    "migrations_dir",
    "protocol_dict",
    "resolve_url",
    "upgrade",
]
