"""A built wheel holds the Alembic scripts and every data file, and an install of it opens a database."""

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from smolmamba_cli.results.connection import head_revision

ROOT = Path(__file__).resolve().parent.parent


def _source_files() -> list[str]:
    """The files of the working tree that a release would hold: tracked, or new and not ignored."""
    out = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return [f for f in out.splitlines() if (ROOT / f).is_file()]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    # Build from a copy: an in-tree build leaves build/ and *.egg-info behind, and races other test runs.
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    for f in _source_files():
        (src / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, src / f)
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp / "dist"),
            str(src),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    (whl,) = (tmp / "dist").glob("smolmamba_cli-*.whl")
    return whl


@pytest.mark.slow
def test_wheel_holds_migrations_and_every_data_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    migrations = [
        f"smolmamba_cli/migrations/{p.relative_to(ROOT / 'migrations')}"
        for p in (ROOT / "migrations").rglob("*")
        if p.is_file() and "__pycache__" not in p.parts
    ]
    assert {"smolmamba_cli/migrations/env.py", "smolmamba_cli/migrations/script.py.mako"} <= set(migrations)
    assert any(m.startswith("smolmamba_cli/migrations/versions/0001") for m in migrations)
    assert set(migrations) <= names, sorted(set(migrations) - names)
    package_files = {f for f in _source_files() if f.startswith("smolmamba_cli/")}
    assert any(f.startswith("smolmamba_cli/experts/presets/") and f.endswith(".json") for f in package_files)
    assert package_files <= names, f"not in the wheel: {sorted(package_files - names)}"
    assert not any(n.startswith(("migrations/", "tests/")) for n in names)


@pytest.mark.slow
def test_an_install_of_the_wheel_opens_a_database(wheel, tmp_path):
    site = tmp_path / "site"
    r = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site), str(wheel)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    # Only the install on the path (the project's dependencies come from this interpreter's venv); run
    # outside the checkout so that neither its smolmamba_cli/ nor its migrations/ can be found.
    env = {**os.environ, "PYTHONPATH": str(site)}

    def run(*args):
        return subprocess.run(args, capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300)

    r = run(
        sys.executable,
        "-c",
        "import smolmamba_cli; from smolmamba_cli.results.connection import migrations_dir; "
        "print(smolmamba_cli.__file__); print(migrations_dir())",
    )
    assert r.returncode == 0, r.stderr
    package, migrations = r.stdout.split()
    assert Path(package).is_relative_to(site) and Path(migrations) == site / "smolmamba_cli" / "migrations"

    smva = str(site / "bin" / "smva")  # the console script pip wrote
    db = tmp_path / "r.db"
    r = run(smva, "db", "upgrade", "--db", str(db))
    assert r.returncode == 0, r.stderr
    (tmp_path / "in.csv").write_text(
        "model,seed,suite,task_id,horizon,trial,success\nB0,0,libero_goal,0,1,0,1\nB0,0,libero_goal,0,1,1,0\n"
    )
    r = run(smva, "import", "csv", str(tmp_path / "in.csv"), "--db", str(tmp_path / "fresh.db"))
    assert r.returncode == 0 and "imported 2 rollouts" in r.stdout, r.stderr
    r = run(smva, "stats", "--json", "--db", str(tmp_path / "fresh.db"))
    assert r.returncode == 0 and '"B0"' in r.stdout, r.stderr
    r = run(smva, "db", "current", "--db", str(db))
    assert r.returncode == 0, r.stderr
    assert r.stdout.count(f" {head_revision()}") == 2, r.stdout  # the database's revision is the head
