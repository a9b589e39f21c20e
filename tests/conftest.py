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
    run(
        str(bindir / "pg_ctl"),
        "-D",
        str(data),
        "-w",
        "-l",
        str(root / "log"),
        "-o",
        f"-p {port} -k {root} -c listen_addresses=127.0.0.1",
        "start",
    )
    try:
        run(str(bindir / "createdb"), "-h", "127.0.0.1", "-p", str(port), "-U", "postgres", "smva_test")
        yield f"postgresql+psycopg://postgres@127.0.0.1:{port}/smva_test"
    finally:
        subprocess.run(
            [*as_user, str(bindir / "pg_ctl"), "-D", str(data), "-m", "immediate", "stop"], capture_output=True
        )
        shutil.rmtree(root, ignore_errors=True)


def make_records(
    models=("B0",),
    seeds=(0,),
    suites=("libero_goal",),
    tasks=(0, 1),
    horizons=(1,),
    trials=(0, 1),
    success=lambda *key: True,
) -> list[RolloutRecord]:
    """A full grid of rollout records; `success(model, seed, suite, task, horizon, trial)` decides outcomes."""
    return [
        RolloutRecord(
            model=m,
            seed=s,
            suite=su,
            task_id=t,
            horizon=h,
            trial=k,
            success=bool(success(m, s, su, t, h, k)),
            init_state=k,
        )
        for m in models
        for s in seeds
        for su in suites
        for t in tasks
        for h in horizons
        for k in trials
    ]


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
    return subprocess.run(
        [sys.executable, "-m", "smolmamba_cli", *args], cwd=cwd, capture_output=True, text=True, timeout=120
    )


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
    return [
        RolloutRecord(model, seed, suite, task, h, trial, trial < wins)
        for (model, seed, suite, task), by_h in table.items()
        for h, wins in by_h.items()
        for trial in range(trials)
    ]


@pytest.fixture(scope="module")
def hand_db(db_of):
    """The path of a SQLite database holding hand_records()."""
    return db_of(hand_records())


# The top-level keys of a paired summary's --json, in order.
PAIRED_JSON_KEYS = "models horizons suites overall drop paired interaction mcnemar pooled methods".split()


# --- files --------------------------------------------------------------------------------------------------

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_size(path) -> tuple[int, int]:
    """(width, height) of a whole PNG file (its signature, header and end chunk checked)."""
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE and data[12:16] == b"IHDR" and data[-8:-4] == b"IEND"
    return struct.unpack(">II", data[16:24])


# --- models and datasets ------------------------------------------------------------------------------------


class FakeEnv:
    """Records its resets, (init state, scene seed), and the actions it is given; succeeds or raises at a
    chosen step."""

    def __init__(self, succeed_at=None, fail_at=None):
        self.succeed_at, self.fail_at = succeed_at, fail_at
        self.actions, self.closed, self.trial, self.resets = [], False, None, []

    def reset_to(self, k, seed=None):
        self.trial, self.actions = k, []
        self.resets.append((k, seed))
        return {"trial": k}

    def step(self, action):
        if len(self.actions) + 1 == self.fail_at:
            raise RuntimeError("MuJoCo exploded\nsecond line")
        self.actions.append(action.copy())
        done = len(self.actions) == self.succeed_at
        return {"trial": self.trial}, float(done), done, False, {"is_success": done}

    def close(self):
        self.closed = True


def build_tiny_checkpoint(path: Path, mixer: str = "mamba", seed: int = 0) -> Path:
    """A random tiny B0/M1 saved the way `smva train` saves, with made-up normalization stats."""
    import torch

    from smolmamba_cli import experts

    torch.manual_seed(seed)
    config = experts.make_config(mixer, preset="tiny")
    stats = {
        "observation.state": {"mean": torch.zeros(8), "std": torch.ones(8)},
        "action": {"mean": torch.zeros(7), "std": torch.full((7,), 0.3)},
    }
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


def assert_latex_compiles(directory: Path, tex_name: str) -> None:
    """`\\input{tex_name}` compiles in an article with booktabs and amsmath: a PDF, no undefined macro."""
    (directory / "doc.tex").write_text(
        "\\documentclass{article}\n\\usepackage{booktabs,amsmath}\n"
        f"\\begin{{document}}\n\\input{{{tex_name}}}\n\\end{{document}}\n"
    )
    proc = subprocess.run(
        ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "doc.tex"],
        cwd=directory,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert (directory / "doc.pdf").read_bytes()[:5] == b"%PDF-"
    log = (directory / "doc.log").read_text(errors="replace")
    assert "Undefined control sequence" not in log and "Missing $" not in log


def tiny_train_options(tmp_path: Path, root: Path, **overrides):
    """TrainOptions of a few-second CPU run on the tiny preset and dataset, into tmp_path."""
    from smolmamba_cli.training.train import TrainOptions

    base = dict(
        mixer="attention",
        seed=0,
        steps=20,
        batch_size=8,
        preset="tiny",
        dataset=str(root),
        output=tmp_path / "out",
        db=str(tmp_path / "r.db"),
    )
    return TrainOptions(**{**base, **overrides})


def write_stateless_dataset(root: Path) -> Path:
    """A 3-frame LeRobot dataset shaped like the tiny one but without observation.state."""
    from lerobot.datasets import LeRobotDataset

    from smolmamba_cli.data.datasets import ACTION, IMAGE, IMAGE2, STATE
    from smolmamba_cli.data.tiny_dataset import FPS, features

    feats = {k: v for k, v in features("lerobot").items() if k != STATE}
    ds = LeRobotDataset.create("local/nostate", fps=FPS, features=feats, root=root, use_videos=True)
    for _ in range(3):
        ds.add_frame(
            {
                IMAGE: np.zeros((64, 64, 3), np.uint8),
                IMAGE2: np.zeros((64, 64, 3), np.uint8),
                ACTION: np.zeros(7, np.float32),
                "task": "open the middle drawer of the cabinet",
            }
        )
    ds.save_episode()
    ds.finalize()
    return root


# --- the selective scan (test_mamba, test_triton_scan) -------------------------------------------------------


def ref_scan(u, delta, A, B, C, D=None, z=None, delta_bias=None, delta_softplus=True):
    """Sequential float64 reference of the selective scan: one position at a time, straight from the recurrence."""
    import torch
    import torch.nn.functional as F

    u, delta, A, B, C = (t.double() for t in (u, delta, A, B, C))
    if delta_bias is not None:
        delta = delta + delta_bias.double()
    if delta_softplus:
        delta = F.softplus(delta)
    h = u.new_zeros(u.shape[0], u.shape[2], A.shape[1])
    ys = []
    for t in range(u.shape[1]):
        dt = delta[:, t, :, None]
        h = torch.exp(dt * A) * h + dt * B[:, t, None, :] * u[:, t, :, None]
        ys.append((h * C[:, t, None, :]).sum(-1))
    y = torch.stack(ys, dim=1)
    if D is not None:
        y = y + u * D.double()
    return y if z is None else y * F.silu(z.double())


def assert_close(actual, expected, tol=1e-4):
    """Max error relative to the reference's largest entry: robust for any random draw."""
    err = (actual.double() - expected.double()).abs().max().item()
    assert err <= tol * expected.abs().max().item() + 1e-7, f"max error {err:.3g}"


def scan_inputs(b, L, d, n, device="cpu", dtype=None):
    """Random scan inputs in realistic ranges (delta_bias ~ inverse softplus of 0.001..0.1)."""
    import torch

    kw = {"device": device, "dtype": dtype or torch.float32}
    return {
        "u": torch.randn(b, L, d, **kw),
        "delta": 0.5 * torch.randn(b, L, d, **kw),
        "A": -torch.rand(d, n, **kw) * n - 0.5,
        "B": torch.randn(b, L, n, **kw),
        "C": torch.randn(b, L, n, **kw),
        "D": torch.randn(d, **kw),
        "z": torch.randn(b, L, d, **kw),
        "delta_bias": torch.empty(d, **kw).uniform_(-7.0, -2.0),
    }


def scan_grads(fn, inputs, grad_out):
    """(output, gradient of each input) of fn(**inputs) for the output gradient grad_out."""
    inputs = {k: v.detach().clone().requires_grad_() for k, v in inputs.items()}
    y = fn(**inputs)
    y.backward(grad_out.to(y))
    return y, {k: v.grad for k, v in inputs.items()}
