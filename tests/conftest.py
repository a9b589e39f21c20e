"""Shared test set-up: offline, headless, and a real PostgreSQL server on loopback when asked for."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import glob
import pwd
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path

import pytest

from smolmamba_cli.results.store import RolloutRecord


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def postgres_url():
    """A throw-away PostgreSQL cluster (Debian's server binaries) listening on 127.0.0.1 only."""
    bins = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    if not bins:
        if os.environ.get("CI"):
            pytest.fail("PostgreSQL server binaries missing: `make setup` installs them")
        pytest.skip("PostgreSQL server binaries not installed")
    bindir = Path(bins[-1]).parent
    root = Path(tempfile.mkdtemp(prefix="smva-pg-"))
    # The server refuses to run as root; Debian's package creates the `postgres` user.
    as_user = ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []
    if as_user:
        pw = pwd.getpwnam("postgres")
        os.chown(root, pw.pw_uid, pw.pw_gid)
    data, port = root / "data", _free_port()
    run = lambda *cmd: subprocess.run([*as_user, *cmd], check=True, capture_output=True, text=True)  # noqa: E731
    run(str(bindir / "initdb"), "-D", str(data), "-U", "postgres", "--auth=trust", "-E", "UTF8")
    run(str(bindir / "pg_ctl"), "-D", str(data), "-w", "-l", str(root / "log"), "-o",
        f"-p {port} -k {root} -c listen_addresses=127.0.0.1", "start")
    try:
        run(str(bindir / "createdb"), "-h", "127.0.0.1", "-p", str(port), "-U", "postgres", "smva_test")
        yield f"postgresql+psycopg://postgres@127.0.0.1:{port}/smva_test"
    finally:
        subprocess.run([*as_user, str(bindir / "pg_ctl"), "-D", str(data), "-m", "immediate", "stop"],
                       capture_output=True)
        shutil.rmtree(root, ignore_errors=True)


def make_records(models=("B0",), seeds=(0,), suites=("libero_goal",), tasks=(0, 1), horizons=(1,),
                 trials=(0, 1), success=lambda *key: True) -> list[RolloutRecord]:
    """A full grid of rollout records; `success(model, seed, suite, task, horizon, trial)` decides outcomes."""
    return [RolloutRecord(model=m, seed=s, suite=su, task_id=t, horizon=h, trial=k,
                          success=bool(success(m, s, su, t, h, k)), init_state=k)
            for m in models for s in seeds for su in suites for t in tasks for h in horizons for k in trials]


@pytest.fixture(scope="module")
def db_of(tmp_path_factory):
    """db_of(records): the path of a fresh SQLite database holding them."""
    from smolmamba_cli.results.store import Store

    def make(records) -> str:
        path = tmp_path_factory.mktemp("db") / "results.db"
        with Store(path) as store:
            store.add_records(records)
        return str(path)

    return make
