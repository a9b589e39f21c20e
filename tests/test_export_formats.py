"""The rollout exports in process: JSON Lines and Parquet hold every column of every record, typed, with its
protocol's fields; export_records picks the writer, refuses what it cannot write, and writes to stdout.
test_csvio runs the same through `smva export` in a subprocess."""

import datetime as dt
import io
import json

import pytest

from smolmamba_cli.errors import UserError
from smolmamba_cli.results.csvio import EXPORT_FIELDS, export_records, write_csv, write_jsonl, write_parquet
from smolmamba_cli.results.protocols import canonical_json
from smolmamba_cli.results.records import RECORD_FIELDS, RolloutRecord

WHEN = dt.datetime(2026, 3, 1, 12, 30, 5, 250000, tzinfo=dt.UTC)


def _protocol() -> dict:
    from smolmamba_cli.results.protocols import PROTOCOL_FIELDS, with_later_fields

    return with_later_fields({f: f"{f}-value" for f in PROTOCOL_FIELDS} | {"noise_seed": 7, "versions": {"a": "1"}})


RECORDS = [
    RolloutRecord(
        "M1",
        1,
        "libero_10",
        9,
        50,
        3,
        False,
        task_name="put both moka pots on the stove",
        init_state=3,
        steps=520,
        policy_calls=11,
        wall_seconds=61.25,
        error="RuntimeError: boom",
        created_at=WHEN,
        protocol_id=4,
    ),
    RolloutRecord("B0", 0, "libero_goal", 0, 1, 0, True),  # every optional column unset, the unknown protocol
]


def test_jsonl_holds_every_column_with_times_as_iso_and_the_protocol_as_an_object():
    out = io.StringIO()
    assert write_jsonl(RECORDS, out, {4: _protocol()}) == 2
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and out.getvalue().endswith("\n")
    first, second = (json.loads(line) for line in lines)
    assert list(first) == list(EXPORT_FIELDS)
    assert first == {name: getattr(RECORDS[0], name) for name in RECORD_FIELDS} | {
        "created_at": "2026-03-01T12:30:05.250000+00:00",
        "protocol": _protocol(),
    }
    assert first["success"] is False and second["success"] is True
    assert second == {name: getattr(RECORDS[1], name) for name in RECORD_FIELDS} | {"protocol": None}
    plain = io.StringIO()
    assert write_jsonl(RECORDS[1:], plain) == 1 and json.loads(plain.getvalue())["protocol"] is None


def test_parquet_is_typed_and_holds_every_column(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = tmp_path / "r.parquet"
    assert write_parquet(RECORDS, path, {4: _protocol()}) == 2
    table = pq.read_table(path)
    assert table.column_names == list(EXPORT_FIELDS)
    types = {f.name: f.type for f in table.schema}
    assert types["protocol"] == pa.string() and types["success"] == pa.bool_()
    assert types["wall_seconds"] == pa.float64() and types["created_at"] == pa.timestamp("us", tz="UTC")
    assert all(types[n] == pa.int64() for n in ("seed", "task_id", "horizon", "trial", "steps", "protocol_id"))
    assert all(types[n] == pa.string() for n in ("model", "suite", "task_name", "error"))
    rows = table.to_pylist()
    assert rows[0] == {name: getattr(RECORDS[0], name) for name in RECORD_FIELDS} | {
        "protocol": canonical_json(_protocol())
    }
    assert rows[1] == {name: getattr(RECORDS[1], name) for name in RECORD_FIELDS} | {"protocol": None}
    write_parquet(RECORDS, tmp_path / "bare.parquet")  # no protocols given: every protocol unknown
    assert pq.read_table(tmp_path / "bare.parquet").column("protocol").to_pylist() == [None, None]
    # Typed by the schema, not guessed from the values: a file of unset columns keeps the column types.
    write_parquet(RECORDS[1:], tmp_path / "unset.parquet")
    assert pq.read_table(tmp_path / "unset.parquet").schema == table.schema


@pytest.mark.parametrize("fmt", ["csv", "jsonl", "parquet"])
def test_export_records_writes_each_format_to_a_file(tmp_path, fmt):
    out = tmp_path / f"r.{fmt}"
    assert export_records(RECORDS, fmt, out, {4: _protocol()}) == 2
    if fmt == "parquet":
        import pyarrow.parquet as pq

        assert pq.read_table(out).column("protocol").to_pylist() == [canonical_json(_protocol()), None]
        return
    expected = io.StringIO()
    (write_csv if fmt == "csv" else write_jsonl)(RECORDS, expected, {4: _protocol()})
    assert out.read_text() == expected.getvalue()


@pytest.mark.parametrize("fmt", ["csv", "jsonl"])
def test_export_records_writes_text_formats_to_stdout(capsys, fmt):
    assert export_records(RECORDS, fmt, None, {4: _protocol()}) == 2
    expected = io.StringIO()
    (write_csv if fmt == "csv" else write_jsonl)(RECORDS, expected, {4: _protocol()})
    assert capsys.readouterr().out == expected.getvalue()
    assert "noise_seed" in expected.getvalue()  # the protocol's fields, not the unknown protocol


def test_export_records_refuses_an_unknown_format_and_parquet_to_stdout(tmp_path):
    with pytest.raises(UserError) as e:
        export_records(RECORDS, "xml", tmp_path / "r.xml")
    assert str(e.value) == "unknown format 'xml' (known: csv, jsonl, parquet)"
    with pytest.raises(UserError) as e:
        export_records(RECORDS, "parquet", None)
    assert str(e.value) == "parquet needs an output file"
    assert not (tmp_path / "r.xml").exists()
