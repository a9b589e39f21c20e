"""`smva db upgrade|current`: the database schema (Alembic)."""

from __future__ import annotations

import typer

from .common import DbOption, console

DB_HELP = "Schema of the results database (Alembic migrations)."


def upgrade_cmd(db: DbOption = None, revision: str = typer.Option("head", help="Target revision.")):
    """Upgrade the database to a revision (default: the newest). Opening a database does this too."""
    from ..results.store import Store, current_revision, upgrade

    store = Store(db, migrate=False)
    upgrade(store.engine, revision)
    console.print(f"{store.url}: at revision {current_revision(store.engine)}")


def current_cmd(db: DbOption = None):
    """Print the database's revision and the newest one this smva knows."""
    from ..results.store import Store, head_revision, known_revisions

    store = Store(db, migrate=False, read_only=True)
    newer = " (written by a newer smva)" if store.revision not in (None, *known_revisions()) else ""
    console.print(f"{store.url}: revision {store.revision or '(empty)'}{newer}, newest {head_revision()}")
