"""`smva import csv` and `smva export ...`: move rollouts in and out of the database, and export the
aggregated tables."""

from __future__ import annotations

from pathlib import Path

import typer

from .analysis import SUMMARY_FLAGS, OutFileOption, SummaryOptions, stats_by_delay
from .common import DbOption, console, flag_errors, note_provenance, open_store, option_group

IMPORT_HELP = "Bring rollouts from any LIBERO harness into the database."
EXPORT_HELP = "Write rollouts, or the tables aggregated from them, out of the database."


def import_csv_cmd(
    file: Path = typer.Argument(
        ..., help="CSV with a header; required columns: model, seed, suite, task_id, horizon, trial, success."
    ),
    db: DbOption = None,
):
    """Import a rollout CSV. Every row is checked first; on any problem nothing is written."""
    from ..results.csvio import import_csv
    from ..results.store import all_or_nothing

    with all_or_nothing(db) as store:
        n = import_csv(store, file)
    console.print(f"imported {n} rollouts from {file}")


def export_rollouts_cmd(
    fmt: str = typer.Option("csv", "--format", "-f", help="csv, jsonl or parquet."),
    out: Path = typer.Option(None, "--out", "-o", help="Output file (default: stdout; parquet needs a file)."),
    db: DbOption = None,
):
    """Export every rollout with all its columns as CSV, JSON Lines or Parquet."""
    _export(db, fmt, out)


def export_csv_cmd(
    out: Path = typer.Option(None, "--out", "-o", help="Output file (default: stdout)."), db: DbOption = None
):
    """Export every rollout as CSV; `smva import csv` of the file reproduces the rows."""
    _export(db, "csv", out)


@flag_errors(**SUMMARY_FLAGS)
@option_group(SummaryOptions)
def export_stats_cmd(
    fmt: str = typer.Option("json", "--format", "-f", help="json, csv (one long table) or latex."),
    out: OutFileOption = None,
    db: DbOption = None,
    options: SummaryOptions = SummaryOptions(),
):
    """Export the aggregated tables of `smva stats` (cells, paired differences and tests, drops, intervals)."""
    from ..report.formats import FORMATS
    from ..report.output import check_summary_format, show_summary

    if options.by_delay:
        stats_by_delay(db, options, fmt, out)
        return
    check_summary_format(fmt, FORMATS)  # `smva stats` draws the tables
    show_summary(console, options.load(db), fmt, out)


def _export(db: str | None, fmt: str, out: Path | None) -> None:
    from ..errors import UserError
    from ..results.csvio import export_records

    if fmt == "parquet" and out is None:
        raise UserError("parquet needs --out FILE")

    with open_store(db, read_only=True) as store:
        n = export_records(store.records(), fmt, out, store.protocol_fields())
    note_provenance(db)
    if out is not None:
        console.print(f"wrote {n} rollouts to {out}")
