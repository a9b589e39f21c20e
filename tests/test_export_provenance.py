"""The database's recorded provenance (the shipped example: synthetic) as one stderr line of every command that
shows or exports its data, so that stdout and the written files stay clean."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from helpers.cli import smva
from helpers.records import make_records

from smolmamba_cli.results.store import Store

EXAMPLE = Path(__file__).resolve().parent.parent / "results.db.example"
COMMANDS = {
    "stats": ["stats", "--paired", "--json"],
    "plot": ["plot", "--out", "{tmp}/figs"],
    "report": ["report", "--out", "{tmp}/report", "--resamples", "200"],
    "export csv": ["export", "csv"],
    "export rollouts": ["export", "rollouts", "-f", "jsonl", "--out", "{tmp}/r.jsonl"],
    "export stats": ["export", "stats", "--paired", "--resamples", "200"],
}


@pytest.fixture(scope="module")
def example(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("example") / "results.db"
    shutil.copyfile(EXAMPLE, path)
    return path


@pytest.mark.parametrize("name", COMMANDS)
def test_the_example_says_it_is_synthetic_on_stderr(name, example, tmp_path):
    with Store(example, read_only=True) as store:
        provenance = store.provenance()
    assert provenance.startswith("SYNTHETIC example data")
    r = smva(*(a.format(tmp=tmp_path) for a in COMMANDS[name]), "--db", str(example))
    assert r.returncode == 0, r.stderr
    assert r.stderr.splitlines().count(f"note: {provenance}") == 1
    assert "SYNTHETIC" not in r.stdout + "".join(p.read_text() for p in tmp_path.rglob("*.jsonl"))
    if name == "stats":
        assert json.loads(r.stdout)["models"] == ["B0", "M1"]  # stdout is the JSON alone
    if name == "export csv":
        assert r.stdout.startswith("model,seed,suite,") and len(r.stdout.splitlines()) == 7201


def test_a_database_that_records_no_provenance_prints_no_note(tmp_path):
    db = tmp_path / "r.db"
    with Store(db) as store:
        store.add_records(make_records())
    r = smva("export", "csv", "--db", str(db))
    assert r.returncode == 0 and r.stderr == ""


@pytest.mark.parametrize("args", [["stats", "--robustness", "--json"], ["plot", "--robustness", "--out", "{tmp}/fig"]])
def test_robustness_says_it_too(args, tmp_path):
    db = tmp_path / "r.db"
    with Store(db) as store:
        store.add_records(make_records(models=("B0", "M1"), suites=("libero_goal", "libero_goal_lan")))
        store.set_info(provenance="made by hand [for a test]")  # brackets: printed as written, not as markup
    r = smva(*(a.format(tmp=tmp_path) for a in args), "--db", str(db))
    assert r.returncode == 0, r.stderr
    assert r.stderr.splitlines().count("note: made by hand [for a test]") == 1
