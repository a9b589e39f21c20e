"""Rollout files: CSV import (validated, all or nothing) and export as CSV, JSON Lines or Parquet."""

from __future__ import annotations

import csv
import datetime as dt
import io
from collections.abc import Iterable
from pathlib import Path

from ..errors import UserError
from .schema import SUITES
from .store import RECORD_FIELDS, RolloutRecord, Store

REQUIRED = ("model", "seed", "suite", "task_id", "horizon", "trial", "success")
INT_FIELDS = {"seed", "task_id", "horizon", "trial", "init_state", "steps", "policy_calls"}
MAX_REPORTED = 20


class ImportErrors(UserError):
    """Every problem found in a file, one per line, each with its line number."""

    def __init__(self, path: str, problems: list[str]):
        self.problems = problems
        shown = problems[:MAX_REPORTED]
        more = f"\n  ... and {len(problems) - MAX_REPORTED} more" if len(problems) > MAX_REPORTED else ""
        super().__init__(f"{path}: {len(problems)} problem(s), nothing imported\n  " + "\n  ".join(shown) + more)


def _parse_int(value: str) -> int:
    if value.strip().lstrip("-").isdigit():
        return int(value)
    raise ValueError


def _parse_row(row: dict[str, str]) -> tuple[RolloutRecord | None, list[str]]:
    problems: list[str] = []
    values: dict = {}
    for name in RECORD_FIELDS:
        raw = (row.get(name) or "").strip()
        if raw == "":
            if name in REQUIRED:
                problems.append(f"missing {name}")
            continue
        try:
            if name in INT_FIELDS:
                values[name] = _parse_int(raw)
            elif name == "success":
                if raw not in ("0", "1"):
                    raise ValueError
                values[name] = raw == "1"
            elif name == "wall_seconds":
                values[name] = float(raw)
            elif name == "created_at":
                values[name] = dt.datetime.fromisoformat(raw)
            else:
                values[name] = raw
        except ValueError:
            expected = {"success": "0 or 1", "wall_seconds": "a number", "created_at": "an ISO time"}
            problems.append(f"{name} must be {expected.get(name, 'an integer')}, got {raw!r}")
    if "suite" in values and values["suite"] not in SUITES:
        problems.append(f"unknown suite {values['suite']!r} (known: {', '.join(SUITES)})")
    if values.get("horizon", 1) < 1:
        problems.append(f"horizon must be >= 1, got {values['horizon']}")
    for name in ("task_id", "trial"):
        if values.get(name, 0) < 0:
            problems.append(f"{name} must be >= 0, got {values[name]}")
    return (None if problems else RolloutRecord(**values)), problems


def read_records(path: str | Path) -> dict[tuple, tuple[int, RolloutRecord]]:
    """Parse and validate a rollout CSV into {key: (line, record)}; raise ImportErrors listing every bad line."""
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise UserError(f"cannot read {path}: {exc.strerror}") from None
    reader = csv.DictReader(io.StringIO(text))
    header = reader.fieldnames or []
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise UserError(f"{path}: header lacks required column(s): {', '.join(missing)}")
    records: dict[tuple, tuple[int, RolloutRecord]] = {}
    problems: list[str] = []
    for row in reader:
        line = reader.line_num
        rec, row_problems = _parse_row(row)
        problems += [f"line {line}: {p}" for p in row_problems]
        if rec is None:
            continue
        if rec.key in records:
            problems.append(f"line {line}: duplicate key {_fmt_key(rec.key)} (first on line {records[rec.key][0]})")
            continue
        records[rec.key] = (line, rec)
    if problems:
        raise ImportErrors(str(path), problems)
    return records


def _fmt_key(key: tuple) -> str:
    return "model={} seed={} suite={} task_id={} horizon={} trial={}".format(*key)


def import_csv(store: Store, path: str | Path) -> int:
    """Validate the whole file, then store it in one transaction. Returns the number of rows."""
    records = read_records(path)
    clash = sorted(records[key] for key in store.existing_keys(records))
    if clash:
        raise ImportErrors(str(path), [f"line {line}: {_fmt_key(rec.key)} is already in the database"
                                       for line, rec in clash])
    return store.add_records(rec for _, rec in records.values())


def _plain(value):
    """A JSON/CSV-friendly value: times as ISO strings, everything else unchanged."""
    return value.isoformat() if isinstance(value, dt.datetime) else value


def write_csv(records: Iterable[RolloutRecord], out) -> int:
    """Write records with every column; `out` is a text stream."""
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(RECORD_FIELDS)
    n = 0
    for rec in records:
        values = (_plain(getattr(rec, name)) for name in RECORD_FIELDS)
        writer.writerow(["" if v is None else int(v) if isinstance(v, bool) else v for v in values])
        n += 1
    return n


def write_jsonl(records: Iterable[RolloutRecord], out) -> int:
    """One JSON object per rollout, every column, `success` as true/false."""
    import json

    n = 0
    for rec in records:
        out.write(json.dumps({name: _plain(getattr(rec, name)) for name in RECORD_FIELDS}) + "\n")
        n += 1
    return n


def write_parquet(records: list[RolloutRecord], path: str | Path) -> int:
    """A typed Parquet table (pyarrow comes with lerobot's dataset stack)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    int_type = pa.int64()
    types = {name: int_type for name in INT_FIELDS} | {
        "model": pa.string(), "suite": pa.string(), "task_name": pa.string(), "error": pa.string(),
        "success": pa.bool_(), "wall_seconds": pa.float64(), "created_at": pa.timestamp("us", tz="UTC")}
    schema = pa.schema([(name, types[name]) for name in RECORD_FIELDS])
    columns = {name: [getattr(r, name) for r in records] for name in RECORD_FIELDS}
    pq.write_table(pa.table(columns, schema=schema), path)
    return len(records)


EXPORT_FORMATS = ("csv", "jsonl", "parquet")


def export_records(records: list[RolloutRecord], fmt: str, out: str | Path | None) -> int:
    """Write records in a format to a file (atomically) or, for text formats, to stdout."""
    import sys

    from ..fileio import atomic_path, atomic_text

    if fmt not in EXPORT_FORMATS:
        raise UserError(f"unknown format {fmt!r} (known: {', '.join(EXPORT_FORMATS)})")
    if fmt == "parquet":
        if out is None:
            raise UserError("parquet needs --out FILE")
        with atomic_path(out) as tmp:
            return write_parquet(records, tmp)
    writer = write_csv if fmt == "csv" else write_jsonl
    if out is None:
        return writer(records, sys.stdout)
    with atomic_text(out) as f:
        return writer(records, f)
