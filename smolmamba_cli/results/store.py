"""The Store: runs, rollouts, protocols and probe curves in the results database, read and written as records.

results.connection opens the database (`--db`); every command reads and writes through a Store.
Every write is one transaction, through SQLAlchemy's ORM (results.schema). Reads are SQL text that runs
unchanged on SQLAlchemy (any backend) and on the standard library's sqlite3, which a reading command on an
SQLite file uses alone (see results.connection). So SQLAlchemy and the schema are imported where a write
needs them.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import os
import sqlite3
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, TypeVar

from ..errors import param
from ..libero.suites import Task
from .connection import StoreError, connect, display_url, resolve_url, sqlite_path
from .protocols import PROTOCOL_FIELDS, UNKNOWN_FINGERPRINT, fingerprint, pooling_conflict, with_later_fields
from .records import (
    PROBE_COLUMNS,
    RECORD_FIELDS,
    ROLLOUT_COLUMNS,
    TRIAL_KEY,
    DesignRecord,
    ProbeRecord,
    ProtocolRecord,
    RolloutRecord,
    RunRecord,
    field_names,
)

if TYPE_CHECKING:
    from sqlalchemy import Engine
    from sqlalchemy.orm import Session

T = TypeVar("T")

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
    "rtc": _json,
    "robot": _json,
    "call_ms": _json,
    "runs": _json,
    "suites": _json,
    "task_ids": _json,
    "horizons": _json,
    "success": _bool,
    "by_suite": _bool,
    "created_at": _utc,
    "updated_at": _utc,
}
# A rollout's fields that an add_rollout may leave out, with the value its row then gets.
ROLLOUT_DEFAULTS = {f.name: f.default for f in dataclasses.fields(RolloutRecord) if f.name in ("delay", "execution")}
RUN_COLUMNS = field_names(RunRecord)
PROTOCOL_COLUMNS = field_names(ProtocolRecord)
DESIGN_COLUMNS = field_names(DesignRecord)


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

    fields = with_later_fields(fields)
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


class Store:
    """Runs and rollouts in one database. `Store(db)` opens it, creating and upgrading it as needed.

    `read_only=True` (the reading commands) never creates or changes a file: a missing database is an
    error, an SQLite file at the newest revision is read through a read-only sqlite3 connection, and one
    at an older revision through an upgraded in-memory copy. Reads return records (results.records)."""

    def __init__(self, db: str | os.PathLike | None = None, *, migrate: bool = True, read_only: bool = False):
        """Open the database; use it as a context manager (`with Store(db) as store:`), which closes it.

        Args:
            db: a file path (SQLite) or an SQLAlchemy URL; None takes `SMVA_DB`, else `results.db`.
            migrate: upgrade the schema to the newest revision (a reader reads an upgraded copy); False
                opens it at its revision (`smva db`).
            read_only: never create or change a file (the reading commands); writes raise StoreError.

        Raises:
            StoreError: the database is missing (read_only), unreadable, or of a newer smva.
        """
        self.url = resolve_url(db)
        self.engine: Engine | None
        self._reader: sqlite3.Connection | None
        self.engine, self._reader, self.revision = connect(self.url, migrate=migrate, read_only=read_only)
        self._unknown_id: int | None = None

    def close(self) -> None:
        """Close the sqlite3 connection or dispose of the engine's pool."""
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
        """An ORM session in one transaction, committed when the block ends, rolled back if it raises.

        Raises:
            StoreError: the Store was opened read-only.
        """
        if self.engine is None:
            raise StoreError(f"the database {display_url(self.url)} was opened read-only")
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

    def _get_or_create(self, find_or_add: Callable[[Session], T]) -> T:
        """find_or_add(session) in a transaction; once more if another process added the same unique row
        between its read and its insert (the insert fails, the second read finds the row)."""
        from sqlalchemy.exc import IntegrityError

        try:
            with self.transaction() as s:
                return find_or_add(s)
        except IntegrityError:
            pass
        with self.transaction() as s:
            return find_or_add(s)

    # --- runs -------------------------------------------------------------------------------

    def find_run(self, label: str, seed: int) -> RunRecord | None:
        rows = self._rows(
            f"SELECT {', '.join(RUN_COLUMNS)} FROM runs WHERE label = :label AND seed = :seed",
            {"label": label, "seed": seed},
        )
        return _decoded(RunRecord, RUN_COLUMNS, rows)[0] if rows else None

    def ensure_run(self, label: str, seed: int, **fields) -> RunRecord:
        """The run for (label, seed), created if new, in one transaction.

        Args:
            label: the run's model label (B0, M1, ...).
            seed: its training seed.
            **fields: other results.schema.Run columns (mixer, status, checkpoint, ...); those that are not
                None are set on the run, new or stored.

        Returns:
            The run as stored after the write.
        """
        from sqlalchemy import select

        from .schema import Run

        fields = {k: v for k, v in fields.items() if v is not None}

        def find_or_add(s: Session) -> RunRecord:
            run = s.scalar(select(Run).where(Run.label == label, Run.seed == seed))
            if run is None:
                run = Run(label=label, seed=seed, **fields)
                s.add(run)
            else:
                for k, v in fields.items():
                    setattr(run, k, v)
            s.flush()
            return _run_record(run)

        return self._get_or_create(find_or_add)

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
        """The id of the protocol with exactly these fields, created if new.

        Args:
            fields: every results.protocols.PROTOCOL_FIELDS name -> its value (a LATER_FIELDS one left out is
                unset).

        Returns:
            The protocol's id; equal fields give the same id (their fingerprint is unique).
        """
        return self._get_or_create(lambda s: _get_or_add_protocol(s, fields))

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
        """Store one rollout in its own transaction.

        Args:
            run_id: the run it belongs to (ensure_run's id).
            replace_error: replace a stored error row with the same trial key (a retry).
            **fields: results.schema.Rollout columns: the trial key (suite, task_id, horizon, trial; delay
                and execution default to 0 and sync), success and the rest; without a `protocol_id` the
                rollout gets the unknown protocol.

        Returns:
            True if stored; False if a rollout with its key is already stored (nothing changes).
        """
        from sqlalchemy import delete
        from sqlalchemy.exc import IntegrityError

        from .schema import Rollout

        if fields.get("protocol_id") is None:
            fields["protocol_id"] = self.unknown_protocol_id()
        try:
            with self.transaction() as s:
                if replace_error:
                    key = (getattr(Rollout, k) == fields.get(k, ROLLOUT_DEFAULTS.get(k)) for k in TRIAL_KEY)
                    s.execute(delete(Rollout).where(Rollout.run_id == run_id, *key, Rollout.error.is_not(None)))
                s.add(Rollout(run_id=run_id, **fields))
            return True
        except IntegrityError:
            return False

    def add_record(self, run_id: int, record: RolloutRecord, *, replace_error: bool = False) -> bool:
        """add_rollout of a record (its model and seed are the run's)."""
        fields = {k: getattr(record, k) for k in ROLLOUT_COLUMNS if k != "created_at" or record.created_at}
        return self.add_rollout(run_id, replace_error=replace_error, **fields)

    def done_keys(self, run_id: int, *, include_errors: bool = True) -> set[tuple[str, int, int, int, str, int]]:
        """The trial key (records.TRIAL_KEY: suite, task_id, horizon, delay, execution, trial) of every rollout
        stored for the run."""
        errors = "" if include_errors else " AND error IS NULL"
        rows = self._rows(f"SELECT {', '.join(TRIAL_KEY)} FROM rollouts WHERE run_id = :run{errors}", {"run": run_id})
        return set(rows)

    def existing_keys(self, keys: Iterable[tuple]) -> set[tuple]:
        """Which of these (model, seed, *TRIAL_KEY) keys are already stored."""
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

        Args:
            records: the rollouts; each one's (model, seed) names its run. A record without a protocol_id
                gets the unknown protocol.
            run_fields: model label -> results.schema.Run columns for the runs this creates.
            protocols: the records' protocol ids in another database -> their fields (None: unknown), as in
                an export; each is found or created here, and a record whose id is not in it gets the
                unknown protocol. Without it, protocol ids are this database's.

        Returns:
            The number of rollouts stored.

        Raises:
            sqlalchemy.exc.IntegrityError: a record's key is already stored (nothing is written).
        """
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
        delays: Iterable[int] | None = None,
        executions: Iterable[str] | None = None,
    ) -> list[RolloutRecord]:
        """Stored rollouts as records, ordered by their key (model, seed, *TRIAL_KEY).

        Args:
            models, suites, horizons, delays, executions: keep only these (None: all; an empty list selects
                nothing).
            protocol: keep only the rollouts made under this protocol id (None: all).

        Returns:
            One RolloutRecord per rollout, error rows included.
        """
        params: dict = {}
        where = []
        if protocol is not None:
            where.append("rollouts.protocol_id = :protocol")
            params["protocol"] = protocol
        filters = (
            ("runs.label", "model", models),
            ("rollouts.suite", "suite", suites),
            ("rollouts.horizon", "horizon", horizons),
            ("rollouts.delay", "delay", delays),
            ("rollouts.execution", "execution", executions),
        )
        where += [_in(column, name, values, params) for column, name, values in filters if values is not None]
        sql = (
            f"SELECT runs.label, runs.seed, {_columns('rollouts', ROLLOUT_COLUMNS)} "
            "FROM rollouts JOIN runs ON runs.id = rollouts.run_id"
            + (f" WHERE {' AND '.join(where)}" if where else "")
            + f" ORDER BY runs.label, runs.seed, {_columns('rollouts', TRIAL_KEY)}"
        )
        return _decoded(RolloutRecord, RECORD_FIELDS, self._rows(sql, params))

    def suites(self) -> list[str]:
        """Every suite with a stored rollout."""
        return [suite for (suite,) in self._rows("SELECT DISTINCT suite FROM rollouts ORDER BY suite")]

    def poolable_records(self, protocol: int | None = None, **filters) -> list[RolloutRecord]:
        """The records a statistic may pool: all made under one protocol.

        Args:
            protocol: the protocol id to select (None: every stored one, which must then not differ).
            **filters: models, suites, horizons, delays, executions, as records takes them.

        Returns:
            records(**filters, protocol=protocol).

        Raises:
            StoreError: an unknown protocol id, or rollouts from protocols that differ (it names them):
                such rollouts are never pooled into one statistic.
        """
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
        """Replace the run's probe curve on (dataset, split) by `rows` in ONE transaction: a re-run never
        mixes with an old one.

        Args:
            run_id: the probed run.
            dataset, split: the dataset and its episodes the curve was measured on.
            rows: one dict per point, with the ProbeRecord fields from `position` on.

        Returns:
            The number of points stored.
        """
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
        """Stored probe points, ordered by model, seed, dataset, split, metric, position.

        Args:
            models, dataset, split: keep only these (None: all).

        Returns:
            One ProbeRecord per point of each curve.
        """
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

    # --- sequential sweeps' designs -----------------------------------------------------------

    def sequential_designs(self) -> list[DesignRecord]:
        """Every recorded design of a sequential sweep (evaluation.rounds), oldest first."""
        rows = self._rows(f"SELECT {', '.join(DESIGN_COLUMNS)} FROM sequential_designs ORDER BY id")
        return _decoded(DesignRecord, DESIGN_COLUMNS, rows)

    def save_design(self, design_id: int | None = None, **fields) -> DesignRecord:
        """Add a sequential sweep's design (design_id None) or update one's fields, in one transaction.

        Args:
            design_id: the design to update; None adds one.
            **fields: results.schema.SequentialDesign columns (all of them for a new design).

        Returns:
            The design as stored after the write.
        """
        from .schema import SequentialDesign

        with self.transaction() as s:
            row = SequentialDesign(**fields) if design_id is None else s.get(SequentialDesign, design_id)
            if row is None:
                raise StoreError(f"no sequential design with id {design_id}")
            if design_id is None:
                s.add(row)
            else:
                for k, v in fields.items():
                    setattr(row, k, v)
            s.flush()
            return DesignRecord(*(getattr(row, c) for c in DESIGN_COLUMNS))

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

    path = sqlite_path(resolve_url(db))
    if path is None or path.exists():
        with Store(db) as store:
            yield store
        return
    if not path.parent.is_dir():
        raise StoreError(f"cannot create database: directory {path.parent} does not exist")
    with atomic_path(path, replace=False) as tmp, Store(tmp) as store:
        yield store


__all__ = [
    "PROBE_COLUMNS",
    "RECORD_FIELDS",
    "DesignRecord",
    "ROLLOUT_COLUMNS",
    "ProbeRecord",
    "ProtocolRecord",
    "RolloutRecord",
    "RunRecord",
    "Task",
    "Store",
    "StoreError",
    "all_or_nothing",
    "protocol_dict",
]
