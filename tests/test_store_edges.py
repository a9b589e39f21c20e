"""The store's edges: reading commands never create or change a file; bad and newer databases are one-line errors."""

import hashlib
import sqlite3
import sys

import pytest
from helpers.records import make_records

from smolmamba_cli.cli import main
from smolmamba_cli.results.connection import (
    current_revision,
    head_revision,
    known_revisions,
    make_engine,
    migrations_dir,
    resolve_url,
    upgrade,
)
from smolmamba_cli.results.store import Store, StoreError

# Every command that only reads the database, with what it needs besides --db.
READERS = {
    "stats": ["stats"],
    "stats --paired --json": ["stats", "--paired", "--json"],
    "plot": ["plot", "--out", "{tmp}/figs"],
    "export rollouts": ["export", "rollouts"],
    "export csv": ["export", "csv"],
    "export stats": ["export", "stats"],
    "runs": ["runs"],
    "power": ["power"],
    "stats --robustness": ["stats", "--robustness"],
    "report": ["report", "--out", "{tmp}/report"],
    "db current": ["db", "current"],
}
# Commands that write, cheap enough to run here (train, eval, sweep and probe open the store the same way).
WRITERS = {
    "import csv": ["import", "csv", "{tmp}/in.csv"],
    "db upgrade": ["db", "upgrade"],
}


def smva(monkeypatch, capsys, args, tmp_path):
    """Run `smva ARGS` in this process through its entry point; (exit code, stdout, stderr)."""
    monkeypatch.setattr(sys, "argv", ["smva", *(a.format(tmp=tmp_path) for a in args)])
    with pytest.raises(SystemExit) as exit_info:
        main()
    out, err = capsys.readouterr()
    return exit_info.value.code, out, err


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def rollout_csv(tmp_path):
    (tmp_path / "in.csv").write_text("model,seed,suite,task_id,horizon,trial,success\nB0,0,libero_goal,0,1,0,1\n")


@pytest.mark.parametrize("name", READERS)
def test_a_reader_never_creates_a_database(name, tmp_path, monkeypatch, capsys):
    db = tmp_path / "missing.db"
    code, _, err = smva(monkeypatch, capsys, [*READERS[name], "--db", str(db)], tmp_path)
    assert (code, err.strip()) == (2, f"error: no database at {db}")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", WRITERS)
def test_a_writer_creates_the_database(name, tmp_path, monkeypatch, capsys, rollout_csv):
    db = tmp_path / "new.db"
    code, _, err = smva(monkeypatch, capsys, [*WRITERS[name], "--db", str(db)], tmp_path)
    assert code == 0, err
    assert current_revision(make_engine(resolve_url(db))) == head_revision()


@pytest.mark.parametrize("name", [*READERS, *WRITERS])
def test_a_file_that_is_no_database_is_one_line(name, tmp_path, monkeypatch, capsys, rollout_csv):
    db = tmp_path / "notes.db"
    db.write_text("these are my notes, not a database\n" * 10)
    before = digest(db)
    code, _, err = smva(monkeypatch, capsys, [*{**READERS, **WRITERS}[name], "--db", str(db)], tmp_path)
    assert (code, err.strip()) == (2, f"error: {db} is not an SQLite database")
    assert digest(db) == before


@pytest.fixture
def newer_db(tmp_path):
    """A database at a revision this smva does not know, as a later smva would leave it."""
    db = tmp_path / "newer.db"
    with Store(db) as store:
        store.add_records(make_records())
    with sqlite3.connect(db) as conn:
        conn.execute("UPDATE alembic_version SET version_num = '0999'")
    conn.close()
    return db


@pytest.mark.parametrize("name", [n for n in [*READERS, *WRITERS] if n != "db current"])
def test_a_database_of_a_newer_smva_is_one_line(name, newer_db, tmp_path, monkeypatch, capsys, rollout_csv):
    before = digest(newer_db)
    code, _, err = smva(monkeypatch, capsys, [*{**READERS, **WRITERS}[name], "--db", str(newer_db)], tmp_path)
    assert code == 2
    assert err.strip() == (
        f"error: the database {newer_db} was written by a newer smva (revision 0999; this one "
        f"knows up to {head_revision()}): upgrade smva to use it"
    )
    assert digest(newer_db) == before


def test_db_current_names_a_newer_revision(newer_db, tmp_path, monkeypatch, capsys):
    code, out, _ = smva(monkeypatch, capsys, ["db", "current", "--db", str(newer_db)], tmp_path)
    assert code == 0
    assert f"revision 0999 (written by a newer smva), newest {head_revision()}" in out


def test_a_reader_reads_an_older_database_without_changing_it(tmp_path, monkeypatch, capsys):
    db = tmp_path / "old.db"
    engine = make_engine(resolve_url(db), wal=False)
    upgrade(engine, "0001")
    engine.dispose()
    with sqlite3.connect(db) as conn:
        conn.execute(
            "INSERT INTO runs (id, label, mixer, seed, created_at) VALUES (1, 'B0', 'attention', 0, "
            "'2026-01-01 00:00:00')"
        )
        conn.executemany(
            "INSERT INTO rollouts (run_id, suite, task_id, horizon, trial, success, created_at) "
            "VALUES (1, 'libero_goal', 0, 1, ?, ?, '2026-01-01 00:00:00')",
            [(0, 1), (1, 0)],
        )
    conn.close()
    before = digest(db)
    with Store(db, read_only=True) as store:
        assert [(r.model, r.trial, r.success) for r in store.records()] == [("B0", 0, True), ("B0", 1, False)]
    code, out, err = smva(monkeypatch, capsys, ["stats", "--json", "--db", str(db)], tmp_path)
    assert code == 0, err
    assert '"B0"' in out
    assert digest(db) == before
    assert current_revision(make_engine(resolve_url(db), wal=False)) == "0001"


def test_a_server_it_cannot_reach_is_one_line():
    url = r"postgresql\+psycopg://u:\*\*\*@127\.0\.0\.1:9/x\?connect_timeout=2"  # the password hidden
    with pytest.raises(StoreError, match=rf"^cannot open the database {url}: "):
        Store("postgresql+psycopg://u:secret@127.0.0.1:9/x?connect_timeout=2", read_only=True)


def test_the_cheap_head_is_alembics_head():
    from alembic.config import Config
    from alembic.script import ScriptDirectory

    cfg = Config()
    cfg.set_main_option("script_location", str(migrations_dir()))
    scripts = ScriptDirectory.from_config(cfg)
    assert head_revision() == scripts.get_current_head()
    assert known_revisions() == {s.revision: tuple(s._normalized_down_revisions) for s in scripts.walk_revisions()}


def test_opening_an_up_to_date_database_does_not_load_alembic(tmp_path):
    import subprocess

    db = tmp_path / "r.db"
    Store(db).close()
    code = (
        "import sys; from smolmamba_cli.results.store import Store; Store(sys.argv[1], read_only=True).records(); "
        "Store(sys.argv[1]).records(); assert 'alembic' not in sys.modules, 'alembic was imported'"
    )
    r = subprocess.run([sys.executable, "-c", code, str(db)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("name", [*READERS, "protocols"])
def test_a_reader_closes_every_store_it_opens(name, tmp_path, monkeypatch, capsys):
    db = tmp_path / "r.db"
    with Store(db) as store:  # a base suite and its perturbation, for --robustness
        store.add_records(
            make_records(models=("B0", "M1"), suites=("libero_goal", "libero_goal_lan"), success=lambda *k: k[-1] % 2)
        )
    opened, closed = [], set()
    open_store, close_store = Store.__init__, Store.close

    def tracked_open(self, *args, **kwargs):
        open_store(self, *args, **kwargs)
        opened.append(self)  # held here: no Store is closed by being dropped

    def tracked_close(self):
        close_store(self)
        closed.add(id(self))

    monkeypatch.setattr(Store, "__init__", tracked_open)
    monkeypatch.setattr(Store, "close", tracked_close)
    code, _, err = smva(monkeypatch, capsys, [*READERS.get(name, [name]), "--db", str(db)], tmp_path)
    assert code == 0, err
    assert opened and [id(s) in closed for s in opened] == [True] * len(opened)
