"""The results database's connection: where it is, how it is opened, and its schema's revision.

`--db` / `SMVA_DB` take a file path (SQLite, the default `results.db`) or any SQLAlchemy URL. Opening a
database for writing creates it and upgrades it to the newest Alembic revision; opening it read-only never
creates or changes a file. An SQLite file opened read-only at the newest revision is read through the
standard library's sqlite3: a reading command (`smva stats`, ...) never imports SQLAlchemy, which would cost
more than its whole job (benchmarks/bench_startup.py). So SQLAlchemy and Alembic are imported where needed.

results.store queries what this opens.
"""

from __future__ import annotations

import ast
import functools
import importlib.util
import os
import re
import sqlite3
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import UserError

if TYPE_CHECKING:
    from sqlalchemy import Engine

DEFAULT_DB = "results.db"
# The Alembic scripts: the top-level migrations/ of a checkout, shipped as this package in a wheel.
CHECKOUT_MIGRATIONS = Path(__file__).resolve().parents[2] / "migrations"
MIGRATIONS_PACKAGE = "smolmamba_cli.migrations"
SQLITE_BUSY_TIMEOUT_MS = 60_000


class StoreError(UserError):
    """A database problem worth one clear line to the user."""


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


def sqlite_path(url: str) -> Path | None:
    return Path(url.removeprefix("sqlite:///")) if url.startswith("sqlite:///") else None


def display_url(url: str) -> str:
    """The database as `--db` takes it: an SQLite file's path, any other URL without its password."""
    path = sqlite_path(url)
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


def _engine_revision(engine: Engine, path: Path | None, where: str) -> str | None:
    from sqlalchemy.exc import DBAPIError

    try:
        return current_revision(engine)
    except DBAPIError as exc:
        engine.dispose()
        if path is not None and "not a database" in str(exc.orig):
            raise StoreError(f"{path} is not an SQLite database") from None
        raise StoreError(f"cannot open {where}: {str(exc.orig).strip().splitlines()[0]}") from None


def connect(
    url: str, *, migrate: bool = True, read_only: bool = False
) -> tuple[Engine | None, sqlite3.Connection | None, str | None]:
    """Open the database at `url` (resolve_url's form) as results.store.Store does.

    Args:
        url: an SQLAlchemy URL; `sqlite:///PATH` for a file.
        migrate: bring the schema to the head revision (a writer upgrades the database itself, a reader of
            an older SQLite file reads an upgraded in-memory copy); False opens it as it is (`smva db`).
        read_only: never create or change a file; a missing SQLite file is an error.

    Returns:
        (engine, reader, revision): exactly one of engine (SQLAlchemy) and reader (a query-only sqlite3
        connection, for a read-only SQLite file at the head) is set; revision is the stored Alembic
        revision as found (None for an empty database). The caller closes what is set.

    Raises:
        StoreError: a missing file or directory, a file that is no database, a revision newer than this
            smva knows, or (read-only, not SQLite) a database older than the head.
    """
    path = sqlite_path(url)
    if path is not None:
        if read_only and not path.is_file():
            raise StoreError(f"no database at {path}")
        if not path.parent.is_dir():
            raise StoreError(f"cannot create database: directory {path.parent} does not exist")
    where = _where(url)
    engine: Engine | None = None
    reader: sqlite3.Connection | None = None
    if read_only and path is not None:
        reader, revision = _open_sqlite_read_only(path)
    else:
        engine = make_engine(url, wal=not read_only)
        revision = _engine_revision(engine, path, where)
    if migrate:
        try:
            _check_known(revision, where)
            if revision != head_revision():  # also for readers: the queries expect the newest schema
                if not read_only:
                    upgrade(engine)
                elif path is not None:
                    reader.close()
                    reader, engine = None, _upgraded_copy(path)
                else:
                    raise StoreError(
                        f"{where} is at revision {revision or '(empty)'}, older than this smva's "
                        f"{head_revision()}: run `smva db upgrade` first"
                    )
        except BaseException:  # nothing is left open by a database that cannot be used
            if reader is not None:
                reader.close()
            if engine is not None:
                engine.dispose()
            raise
    return engine, reader, revision


__all__ = [
    "DEFAULT_DB",
    "StoreError",
    "connect",
    "current_revision",
    "display_url",
    "head_revision",
    "known_revisions",
    "make_engine",
    "migrations_dir",
    "resolve_url",
    "sqlite_path",
    "upgrade",
]
