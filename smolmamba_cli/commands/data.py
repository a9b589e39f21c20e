"""`smva import csv` and `smva export csv`: move rollouts in and out of the database."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from .common import DbOption, console, open_store


def register(app: typer.Typer) -> None:
    import_app = typer.Typer(help="Bring rollouts from any LIBERO harness into the database.", no_args_is_help=True)
    export_app = typer.Typer(help="Write rollouts out of the database.", no_args_is_help=True)
    app.add_typer(import_app, name="import")
    app.add_typer(export_app, name="export")

    @import_app.command("csv")
    def import_csv_cmd(file: Path = typer.Argument(..., help="CSV with a header; required columns: "
                                                   "model, seed, suite, task_id, horizon, trial, success."),
                       db: DbOption = None):
        """Import a rollout CSV. Every row is checked first; on any problem nothing is written."""
        from ..csvio import import_csv

        n = import_csv(open_store(db), file)
        console.print(f"imported {n} rollouts from {file}")

    @export_app.command("rollouts")
    def export_rollouts_cmd(fmt: str = typer.Option("csv", "--format", "-f", help="csv, jsonl or parquet."),
                            out: Path = typer.Option(None, "--out", "-o", help="Output file (default: stdout; "
                                                     "parquet needs a file)."),
                            db: DbOption = None):
        """Export every rollout with all its columns as CSV, JSON Lines or Parquet."""
        _export(db, fmt, out)

    @export_app.command("csv")
    def export_csv_cmd(out: Path = typer.Option(None, "--out", "-o", help="Output file (default: stdout)."),
                       db: DbOption = None):
        """Export every rollout as CSV; `smva import csv` of the file reproduces the rows."""
        _export(db, "csv", out)


def _export(db: str | None, fmt: str, out: Path | None) -> None:
    from ..csvio import export_records

    n = export_records(open_store(db).records(), fmt, out)
    if out is not None:
        console.print(f"wrote {n} rollouts to {out}")
