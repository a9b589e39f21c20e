"""The shipped results.db.example: opens, is the paper-sized grid, says it is synthetic, rebuilds identically."""

from __future__ import annotations

import contextlib
import importlib.util
import shutil
import sqlite3
from pathlib import Path

import pytest

from smolmamba_cli.analysis.stats import summarize
from smolmamba_cli.results.connection import head_revision
from smolmamba_cli.results.store import Store

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "results.db.example"


def load_builder():
    spec = importlib.util.spec_from_file_location("build_example_db", ROOT / "scripts" / "build_example_db.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def copy(tmp_path_factory) -> Path:
    # Opening a database switches it to WAL and may migrate it: never touch the shipped file itself.
    path = tmp_path_factory.mktemp("example") / "results.db"
    shutil.copyfile(SHIPPED, path)
    return path


def test_shipped_file_is_one_self_contained_file():
    assert not list(ROOT.glob("results.db.example-*"))
    header = SHIPPED.read_bytes()[:100]
    assert header.startswith(b"SQLite format 3\x00")
    assert header[18:20] == b"\x01\x01"  # rollback journal, not WAL: no -wal file is needed


def test_shipped_file_is_at_the_newest_revision():
    # A new migration rebuilds it (make example-db): readers would otherwise upgrade a copy on every open.
    with contextlib.closing(sqlite3.connect(SHIPPED)) as conn:
        assert conn.execute("SELECT version_num FROM alembic_version").fetchall() == [(head_revision(),)]


def test_shipped_file_opens_and_has_the_grid(copy):
    with Store(copy) as store:
        records = store.records()
        info = store.info()
    assert len(records) == 7_200 and not any(r.error for r in records)
    assert {r.model for r in records} == {"B0", "M1"} and {r.seed for r in records} == {0, 1, 2}
    assert {r.horizon for r in records} == {1, 25, 50} and {r.trial for r in records} == set(range(10))
    assert info["synthetic"] == "true" and info["generator"] == "scripts/build_example_db.py"
    assert "SYNTHETIC" in info["provenance"] and "NOT real" in info["provenance"]
    assert all(r.task_name for r in records)
    with Store(copy) as store:
        (protocol,) = [p for p in store.protocols() if p.fingerprint != "unknown"]
        assert store.protocol_counts() == {protocol.id: 7_200}
    assert protocol.sim_check == "synthetic: not simulated" and protocol.noise_scheme.startswith("synthetic")


def test_suite_means_land_near_the_papers_table2(copy):
    with Store(copy) as store:
        summary = summarize(store.records())
    assert summary.warnings == []
    for suite, by_h in load_builder().TABLE2.items():
        for h, by_model in by_h.items():
            for model, (mean, _std) in by_model.items():
                assert summary.suites[suite][model][h].mean == pytest.approx(mean, abs=3.0)


def _rows(path: Path) -> dict[str, list[tuple]]:
    with contextlib.closing(sqlite3.connect(f"file:{path}?mode=ro", uri=True)) as conn:
        return {t: conn.execute(f"SELECT * FROM {t} ORDER BY 1").fetchall() for t in ("runs", "rollouts", "info")}


def test_rebuilding_gives_identical_rows(tmp_path):
    rebuilt = tmp_path / "rebuilt.db"
    assert load_builder().build(rebuilt) == 7_200
    assert not list(tmp_path.glob("*-wal"))
    assert _rows(rebuilt) == _rows(SHIPPED)


def test_reading_commands_leave_a_database_file_unchanged(copy):
    import subprocess
    import sys

    before = copy.read_bytes()
    for args in (["stats", "--paired", "--json"], ["export", "csv"], ["db", "current"], ["runs"]):
        r = subprocess.run(
            [sys.executable, "-m", "smolmamba_cli", *args, "--db", str(copy)], capture_output=True, text=True
        )
        assert r.returncode == 0, r.stderr
    assert copy.read_bytes() == before


def test_the_shipped_file_is_in_rollback_journal_mode():
    """A WAL-mode file (as an upgrade in place through the Store leaves it) makes every reader write -wal and
    -shm files beside it, and fails to open on a read-only checkout."""
    header = SHIPPED.read_bytes()[:100]
    assert header[18:20] == b"\x01\x01", "run PRAGMA journal_mode=DELETE on results.db.example"
