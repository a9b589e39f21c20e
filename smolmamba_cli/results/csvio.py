"""Rollout files: CSV import (validated, all or nothing) and export as CSV, JSON Lines or Parquet."""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
import math
from collections.abc import Iterable
from pathlib import Path

from .. import benchmarks  # LIBERO's suites and Meta-World's
from ..errors import UserError
from .protocols import canonical_json, with_later_fields
from .records import EXECUTIONS, LAYOUTS, RECORD_FIELDS, RUN_KEY, TRIAL_KEY, RolloutRecord
from .store import Store, StoreError

REQUIRED = ("model", "seed", "suite", "task_id", "horizon", "trial", "success")
INT_FIELDS = {
    "seed",
    "task_id",
    "horizon",
    "delay",
    "trial",
    "init_state",
    "steps",
    "policy_calls",
    "flops_per_call",
    "torch_threads",
    "protocol_id",
}
FLOAT_FIELDS = {
    "wall_seconds",
    "policy_seconds",
    "latency_ms_p50",
    "latency_ms_p90",
    "chunk_jump",
    "policy_batch",
    "cold_ms",
}
# Lists of numbers, written in a CSV cell as JSON text: each warm call's latency.
LIST_FIELDS = {"call_ms"}
MAX_REPORTED = 20
# Exports carry each rollout's protocol twice: its id in the source database, and its fields (canonical
# JSON; empty for the unknown protocol), so an import into another database recreates it.
EXPORT_FIELDS = (*RECORD_FIELDS, "protocol")
Protocols = dict[int, dict | None]  # protocol id -> fields (Store.protocol_fields)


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


# Free text kept as written (the instruction is what the policy was given, spaces and all); other fields are
# names and numbers, read without surrounding spaces.
FREE_TEXT = ("task_name", "error", "instruction")


def _parse_latencies(raw: str) -> list[float]:
    values = json.loads(raw)
    if not isinstance(values, list) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) and 0 <= v < math.inf for v in values
    ):
        raise ValueError
    return [float(v) for v in values]


def _parse_row(row: dict[str, str]) -> tuple[RolloutRecord | None, list[str]]:
    problems: list[str] = []
    values: dict = {}
    for name in RECORD_FIELDS:
        text = row.get(name) or ""
        raw = text.strip()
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
            elif name in FLOAT_FIELDS:
                values[name] = float(raw)
            elif name in LIST_FIELDS:
                values[name] = _parse_latencies(raw)
            elif name == "created_at":
                values[name] = dt.datetime.fromisoformat(raw)
            else:
                values[name] = text if name in FREE_TEXT else raw
        except ValueError:
            expected = (
                {"success": "0 or 1", "created_at": "an ISO time"}
                | dict.fromkeys(FLOAT_FIELDS, "a number")
                | dict.fromkeys(LIST_FIELDS, "a JSON list of latencies >= 0 ms")
            )
            problems.append(f"{name} must be {expected.get(name, 'an integer')}, got {raw!r}")
    if "suite" in values:
        if not benchmarks.known_suite(values["suite"]):
            problems.append(f"unknown suite {values['suite']!r} (`smva suites` lists the registered ones)")
        elif "task_id" in values and values["task_id"] >= (n := benchmarks.suite_info(values["suite"]).n_tasks):
            problems.append(f"{values['suite']} has tasks 0-{n - 1}; no task {values['task_id']}")
    if values.get("horizon", 1) < 1:
        problems.append(f"horizon must be >= 1, got {values['horizon']}")
    for name in ("task_id", "delay", "trial"):
        if values.get(name, 0) < 0:
            problems.append(f"{name} must be >= 0, got {values[name]}")
    if not 1 <= values.get("policy_batch", 1) < math.inf:  # every batch holds the call's own row; NaN too
        problems.append(f"policy_batch must be a finite number >= 1, got {values['policy_batch']}")
    if values.get("torch_threads", 1) < 1:
        problems.append(f"torch_threads must be >= 1, got {values['torch_threads']}")
    if not 0 <= values.get("cold_ms", 0) < math.inf:
        problems.append(f"cold_ms must be a finite time >= 0, got {values['cold_ms']}")
    if values.get("engine", LAYOUTS[0]) not in LAYOUTS:
        problems.append(f"engine must be one of {', '.join(LAYOUTS)}, got {values['engine']!r}")
    # A file written before delays were recorded has no delay or execution: its rollouts ran sync at d = 0.
    execution = values.get("execution", "sync")
    if execution not in EXECUTIONS:
        problems.append(f"execution must be one of {', '.join(EXECUTIONS)}, got {execution!r}")
    elif execution == "sync" and values.get("delay", 0) != 0:
        problems.append(f"a sync rollout waits for its chunks, so its delay is 0, got {values['delay']}")
    elif "delay" in values and "horizon" in values and values["delay"] > values["horizon"] >= 1:
        # A call observes while the chunk before it runs (evaluation.spec.timing_problem): d <= N.
        problems.append(f"delay {values['delay']} exceeds N={values['horizon']}: no such rollout can have run")
    return (None if problems else RolloutRecord(**values)), problems


def _parse_protocol(row: dict[str, str], rec: RolloutRecord, protocols: Protocols) -> list[str]:
    """Collect the row's protocol (an smva export's `protocol` column) into `protocols` by its id."""
    raw = (row.get("protocol") or "").strip()
    if rec.protocol_id is None or not raw:
        return []
    try:
        fields = json.loads(raw)
        if not isinstance(fields, dict):
            raise TypeError(f"a JSON object expected, got {type(fields).__name__}")
        # canonical_json leaves out a field added later while it is None (protocols.LATER_FIELDS): the
        # export of a protocol stored before it has no such key, which reads as None.
        fields = with_later_fields(fields)
        canonical_json(fields)  # checks the field names
    except (ValueError, TypeError) as exc:
        return [f"protocol is not an smva protocol record: {exc}"]
    if protocols.setdefault(rec.protocol_id, fields) != fields:
        return [f"protocol_id {rec.protocol_id} has another protocol on an earlier line"]
    return []


def read_records(path: str | Path, protocols: Protocols | None = None) -> dict[tuple, tuple[int, RolloutRecord]]:
    """Parse and validate a rollout CSV into {key: (line, record)}; raise ImportErrors listing every bad line.

    The protocols of an smva export are collected into `protocols` (id in the file -> fields)."""
    protocols = {} if protocols is None else protocols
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
        if rec is not None:
            row_problems += _parse_protocol(row, rec, protocols)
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
    return " ".join(f"{name}={value}" for name, value in zip(RUN_KEY + TRIAL_KEY, key, strict=True))


def import_csv(store: Store, path: str | Path) -> int:
    """Validate the whole file, then store it in one transaction. Returns the number of rows.

    Rows get the protocol of an smva export's `protocol` column (created here if new); other rows
    get the unknown protocol."""
    from sqlalchemy.exc import DBAPIError

    protocols: Protocols = {}
    records = read_records(path, protocols)
    clash = sorted(records[key] for key in store.existing_keys(records))
    if clash:
        raise ImportErrors(
            str(path), [f"line {line}: {_fmt_key(rec.key)} is already in the database" for line, rec in clash]
        )
    try:
        return store.add_records((rec for _, rec in records.values()), protocols=protocols)
    except DBAPIError as exc:  # the transaction was rolled back
        raise StoreError(
            f"{path}: the database refused a row, nothing imported: {str(exc.orig).strip().splitlines()[0]}"
        ) from None


def _plain(value):
    """A JSON/CSV-friendly value: times as ISO strings, everything else unchanged."""
    return value.isoformat() if isinstance(value, dt.datetime) else value


def _protocol_text(rec: RolloutRecord, protocols: Protocols) -> str | None:
    fields = protocols.get(rec.protocol_id)
    return None if fields is None else canonical_json(fields)


def write_csv(records: Iterable[RolloutRecord], out, protocols: Protocols | None = None) -> int:
    """Write records with every column and their protocol; `out` is a text stream."""
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(EXPORT_FIELDS)
    n = 0
    for rec in records:
        values = [*(_plain(getattr(rec, name)) for name in RECORD_FIELDS), _protocol_text(rec, protocols or {})]
        values = [json.dumps(v) if isinstance(v, list) else v for v in values]
        writer.writerow(["" if v is None else int(v) if isinstance(v, bool) else v for v in values])
        n += 1
    return n


def write_jsonl(records: Iterable[RolloutRecord], out, protocols: Protocols | None = None) -> int:
    """One JSON object per rollout, every column, `success` as true/false, `protocol` as an object."""
    n = 0
    for rec in records:
        row = {name: _plain(getattr(rec, name)) for name in RECORD_FIELDS}
        out.write(json.dumps(row | {"protocol": (protocols or {}).get(rec.protocol_id)}) + "\n")
        n += 1
    return n


def write_parquet(records: list[RolloutRecord], path: str | Path, protocols: Protocols | None = None) -> int:
    """A typed Parquet table (pyarrow comes with lerobot's dataset stack); `protocol` as JSON text."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    int_type = pa.int64()
    types = (
        {name: int_type for name in INT_FIELDS}
        | dict.fromkeys(FLOAT_FIELDS, pa.float64())
        | {
            "model": pa.string(),
            "suite": pa.string(),
            "task_name": pa.string(),
            "error": pa.string(),
            "execution": pa.string(),
            "engine": pa.string(),
            "call_ms": pa.list_(pa.float64()),
            "instruction": pa.string(),
            "obs_hash": pa.string(),
            "success": pa.bool_(),
            "created_at": pa.timestamp("us", tz="UTC"),
            "protocol": pa.string(),
        }
    )
    schema = pa.schema([(name, types[name]) for name in EXPORT_FIELDS])
    columns = {name: [getattr(r, name) for r in records] for name in RECORD_FIELDS}
    columns["protocol"] = [_protocol_text(r, protocols or {}) for r in records]
    pq.write_table(pa.table(columns, schema=schema), path)
    return len(records)


EXPORT_FORMATS = ("csv", "jsonl", "parquet")


def export_records(
    records: list[RolloutRecord], fmt: str, out: str | Path | None, protocols: Protocols | None = None
) -> int:
    """Write records (with their protocols' fields) in a format to a file (atomically) or, for text
    formats, to stdout."""
    import sys

    from ..fileio import atomic_path, atomic_text

    if fmt not in EXPORT_FORMATS:
        raise UserError(f"unknown format {fmt!r} (known: {', '.join(EXPORT_FORMATS)})")
    if fmt == "parquet":
        if out is None:
            raise UserError("parquet needs an output file")
        with atomic_path(out) as tmp:
            return write_parquet(records, tmp, protocols)
    writer = write_csv if fmt == "csv" else write_jsonl
    if out is None:
        return writer(records, sys.stdout, protocols)
    with atomic_text(out) as f:
        return writer(records, f, protocols)
