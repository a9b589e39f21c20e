"""`smva db upgrade|current`: the database schema (Alembic)."""

from __future__ import annotations

import typer

from .common import DbOption, console

DB_HELP = "Schema of the results database (Alembic migrations)."


def upgrade_cmd(db: DbOption = None, revision: str = typer.Option("head", help="Target revision.")):
    """Upgrade the database to a revision (default: the newest). Opening a database does this too."""
    from ..results.connection import current_revision, upgrade
    from ..results.store import Store

    with Store(db, migrate=False) as store:
        upgrade(store.engine, revision)
        console.print(f"{store.url}: at revision {current_revision(store.engine)}")


def current_cmd(db: DbOption = None):
    """Print the database's revision and the newest one this smva knows."""
    from ..results.connection import head_revision, known_revisions
    from ..results.store import Store

    with Store(db, migrate=False, read_only=True) as store:
        url, revision = store.url, store.revision
    newer = " (written by a newer smva)" if revision not in (None, *known_revisions()) else ""
    console.print(f"{url}: revision {revision or '(empty)'}{newer}, newest {head_revision()}")
