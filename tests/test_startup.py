"""Reading commands import what they need only: no simulator, model, plotting or migration stack, and on
an SQLite file no SQLAlchemy (results.store reads it through sqlite3) and no pydantic (typer 0.29's).

The time this saves is measured by benchmarks/bench_startup.py; here only which modules load is checked."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
HEAVY = (
    "sqlalchemy",
    "pydantic",
    "alembic",
    "scipy",
    "torch",
    "lerobot",
    "transformers",
    "matplotlib",
    "pandas",
    "mujoco",
    "robosuite",
)
RUN = """
import json, os, sys
from smolmamba_cli.cli import main
sys.argv = ["smva", *sys.argv[1:]]
try:
    main()
except SystemExit as exc:
    assert exc.code == 0, exc.code
heavy = sorted({m.split(".")[0] for m in sys.modules} & set(json.loads(os.environ["HEAVY"])))
sys.__stderr__.write("HEAVY=" + json.dumps(heavy) + "\\n")
"""


@pytest.mark.parametrize(
    "args",
    [
        ["stats", "--paired", "--json"],
        ["stats", "--paired"],
        ["runs"],
        ["db", "current"],
        ["export", "csv"],
        ["protocols"],
    ],
)
def test_reading_commands_load_no_heavy_stack(args, tmp_path):
    db = tmp_path / "r.db"
    shutil.copyfile(ROOT / "results.db.example", db)
    r = subprocess.run(
        [sys.executable, "-c", RUN, *args, "--db", str(db)],
        capture_output=True,
        text=True,
        env={**os.environ, "HEAVY": json.dumps(HEAVY)},
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    (line,) = [x for x in r.stderr.splitlines() if x.startswith("HEAVY=")]
    assert json.loads(line.removeprefix("HEAVY=")) == []
