"""Options and helpers shared by the command modules."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.console import Console

console = Console(soft_wrap=True)
err_console = Console(stderr=True, soft_wrap=True)

DbOption = Annotated[
    str | None,
    typer.Option("--db", envvar="SMVA_DB", help="Results database: a file path (SQLite) or an SQLAlchemy URL "
                 "such as postgresql+psycopg://user@host/db. Default: results.db"),
]
JsonOption = Annotated[bool, typer.Option("--json", help="Print JSON instead of tables.")]


def open_store(db: str | None, *, read_only: bool = False):
    """The results database; commands that only read pass read_only (SQLite's journal mode is left alone)."""
    from ..results.store import Store

    return Store(db, read_only=read_only)


def csv_list(value: str | None, cast=str) -> list | None:
    """'a,b,c' -> [a, b, c]; None stays None (no filter)."""
    if value is None:
        return None
    from ..errors import UserError

    try:
        items = [cast(v.strip()) for v in value.split(",") if v.strip()]
    except ValueError:
        raise UserError(f"malformed list {value!r}") from None
    if not items:
        raise UserError(f"empty list {value!r}")
    return items
