"""Options and helpers shared by the command modules."""

from __future__ import annotations

import dataclasses
import functools
import inspect
from typing import Annotated, get_type_hints

import typer
from rich.console import Console

console = Console(soft_wrap=True)
err_console = Console(stderr=True, soft_wrap=True)

DbOption = Annotated[
    str | None,
    typer.Option(
        "--db",
        envvar="SMVA_DB",
        help="Results database: a file path (SQLite) or an SQLAlchemy URL "
        "such as postgresql+psycopg://user@host/db. Default: results.db",
    ),
]
JsonOption = Annotated[bool, typer.Option("--json", help="Print JSON instead of tables.")]


def open_store(db: str | None, *, read_only: bool = False):
    """The results database; commands that only read pass read_only (SQLite's journal mode is left alone)."""
    from ..results.store import Store

    return Store(db, read_only=read_only)


def note_provenance(db: str | None) -> None:
    """The database's recorded provenance as one line on stderr, so that what goes to stdout or a file stays
    clean: the shipped example says there that its data are synthetic. Call it once the data are read."""
    with open_store(db, read_only=True) as store:
        provenance = store.provenance()
    if provenance:
        err_console.print(f"note: {provenance}", markup=False, highlight=False)


def flag_errors(**flags: str):
    """Decorate a command so that library messages raised or written while it runs name the options' flags,
    not the library's parameters (errors.param): `--` + the parameter with dashes (max_steps: --max-steps),
    or as given (level="--ci")."""

    def decorate(command):
        @functools.wraps(command)  # typer reads the options from the wrapped signature
        def run(*args, **kwargs):
            from ..errors import naming_flags

            with naming_flags(flags):
                return command(*args, **kwargs)

        return run

    return decorate


def option_group(group):
    """Decorate a command whose parameter `options` stands for a group of options shared with other commands (a
    dataclass whose fields are typer-annotated and have defaults). typer reads a command's options from its
    signature, so the group's fields go there in place of `options`, and the command gets them back as one
    instance of the dataclass."""
    hints = get_type_hints(group, include_extras=True)
    fields = [
        inspect.Parameter(f.name, inspect.Parameter.POSITIONAL_OR_KEYWORD, default=f.default, annotation=hints[f.name])
        for f in dataclasses.fields(group)
    ]

    def decorate(command):
        signature = inspect.signature(command, eval_str=True)
        params = [q for p in signature.parameters.values() for q in (fields if p.name == "options" else [p])]

        @functools.wraps(command)
        def run(**kwargs):
            options = group(**{f.name: kwargs.pop(f.name) for f in fields})
            return command(**kwargs, options=options)

        run.__signature__ = signature.replace(parameters=params)
        run.__annotations__ = {p.name: p.annotation for p in params}  # typer resolves these too
        return run

    return decorate
