"""Shared test set-up: offline, headless, and a real PostgreSQL server on loopback when asked for."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import glob
import pwd
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from smolmamba_cli.results.records import RolloutRecord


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


def smva(*args: str, cwd=None) -> subprocess.CompletedProcess:
    """`smva ARGS` in a fresh interpreter, through main(), which turns a UserError into one line and exit 2."""
    return subprocess.run([sys.executable, "-m", "smolmamba_cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=120)


# --- a hand-made grid of outcomes (test_stats works its statistics out by hand) ----------------------------

TRIALS = 4
# Successes out of TRIALS: (model, seed, suite, task_id) -> {horizon: successes}.
HAND_TABLE = {
    ("B0", 0, "libero_spatial", 0): {1: 4, 50: 2},
    ("B0", 0, "libero_spatial", 1): {1: 3, 50: 1},
    ("B0", 0, "libero_goal", 0): {1: 4, 50: 3},
    ("B0", 0, "libero_goal", 1): {1: 2, 50: 0},
    ("B0", 1, "libero_spatial", 0): {1: 3, 50: 2},
    ("B0", 1, "libero_spatial", 1): {1: 3, 50: 2},
    ("B0", 1, "libero_goal", 0): {1: 4, 50: 2},
    ("B0", 1, "libero_goal", 1): {1: 3, 50: 1},
    ("M1", 0, "libero_spatial", 0): {1: 4, 50: 3},
    ("M1", 0, "libero_spatial", 1): {1: 3, 50: 2},
    ("M1", 0, "libero_goal", 0): {1: 4, 50: 4},
    ("M1", 0, "libero_goal", 1): {1: 2, 50: 1},
    ("M1", 1, "libero_spatial", 0): {1: 4, 50: 3},
    ("M1", 1, "libero_spatial", 1): {1: 2, 50: 2},
    ("M1", 1, "libero_goal", 0): {1: 3, 50: 3},
    ("M1", 1, "libero_goal", 1): {1: 3, 50: 2},
}


def hand_records(table=HAND_TABLE, trials=TRIALS) -> list[RolloutRecord]:
    return [RolloutRecord(model, seed, suite, task, h, trial, trial < wins)
            for (model, seed, suite, task), by_h in table.items() for h, wins in by_h.items()
            for trial in range(trials)]


# --- files --------------------------------------------------------------------------------------------------

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_size(path) -> tuple[int, int]:
    """(width, height) of a whole PNG file (its signature, header and end chunk checked)."""
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE and data[12:16] == b"IHDR" and data[-8:-4] == b"IEND"
    return struct.unpack(">II", data[16:24])


# --- models and datasets ------------------------------------------------------------------------------------


def build_tiny_checkpoint(path: Path, mixer: str = "mamba", seed: int = 0) -> Path:
    """A random tiny B0/M1 saved the way `smva train` saves, with made-up normalization stats."""
    import torch

    from smolmamba_cli import experts

    torch.manual_seed(seed)
    config = experts.make_config(mixer, preset="tiny")
    stats = {"observation.state": {"mean": torch.zeros(8), "std": torch.ones(8)},
             "action": {"mean": torch.zeros(7), "std": torch.full((7,), 0.3)}}
    pre, post = experts.make_processors(config, stats)
    return experts.save_pretrained(path, experts.make_policy(config), pre, post, {"seed": seed})


@pytest.fixture(scope="session")
def tiny_root():
    """The simulator-recorded tiny dataset (cached across sessions in the smva cache)."""
    from smolmamba_cli.data.tiny_dataset import build_tiny_dataset

    return build_tiny_dataset()


@pytest.fixture(scope="session")
def tiny_config():
    from smolmamba_cli import experts

    return experts.make_config("attention", "tiny", device="cpu")


def write_stateless_dataset(root: Path) -> Path:
    """A 3-frame LeRobot dataset shaped like the tiny one but without observation.state."""
    from lerobot.datasets import LeRobotDataset

    from smolmamba_cli.data.datasets import ACTION, IMAGE, IMAGE2, STATE
    from smolmamba_cli.data.tiny_dataset import FPS, features

    feats = {k: v for k, v in features("lerobot").items() if k != STATE}
    ds = LeRobotDataset.create("local/nostate", fps=FPS, features=feats, root=root, use_videos=True)
    for _ in range(3):
        ds.add_frame({IMAGE: np.zeros((64, 64, 3), np.uint8), IMAGE2: np.zeros((64, 64, 3), np.uint8),
                      ACTION: np.zeros(7, np.float32), "task": "open the middle drawer of the cabinet"})
    ds.save_episode()
    ds.finalize()
    return root
