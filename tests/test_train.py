"""`smva train` at the tiny preset on the CPU: learning, exact resume, checkpoints, the run row, refusals."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers.datasets import write_stateless_dataset
from helpers.training import tiny_train_options
from typer.testing import CliRunner

from smolmamba_cli import experts
from smolmamba_cli.cli import app
from smolmamba_cli.data.tiny_dataset import default_tiny_dataset_dir
from smolmamba_cli.errors import UserError
from smolmamba_cli.results.store import Store
from smolmamba_cli.training.log import read_log
from smolmamba_cli.training.train import TrainOptions, train

SMVA = str(Path(sys.executable).with_name("smva"))
pytestmark = pytest.mark.slow


def tiny(tmp_path, tiny_root, **kw) -> TrainOptions:
    return tiny_train_options(tmp_path, tiny_root, **kw)


@pytest.fixture(scope="module")
def trained(tmp_path_factory, tiny_root):
    """20 steps of each expert, trained once for the tests below."""
    out = {}
    for mixer in ("attention", "mamba"):
        d = tmp_path_factory.mktemp(mixer)
        out[mixer] = (train(tiny(d, tiny_root, mixer=mixer, db=str(d / "r.db"))), d)
    return out


@pytest.mark.parametrize("mixer", ["attention", "mamba"])
def test_twenty_steps_lower_the_loss(trained, mixer):
    result, _ = trained[mixer]
    losses = [r["loss"] for r in read_log(result.output_dir)]
    assert len(losses) == 20 and result.status == "done" and result.final_loss == losses[-1]
    assert np.mean(losses[-5:]) < np.mean(losses[:5]) - 0.05, losses


@pytest.mark.parametrize("mixer", ["attention", "mamba"])
def test_run_row_and_checkpoint(trained, mixer):
    result, d = trained[mixer]
    (run,) = Store(d / "r.db").runs()
    assert (run.id, run.label, run.mixer, run.seed, run.status, run.steps) == (
        result.run_id,
        experts.LABELS[mixer],
        mixer,
        0,
        "done",
        20,
    )
    assert Path(run.checkpoint) == result.checkpoint and result.checkpoint.name == "pretrained_model"
    assert (result.output_dir / "checkpoints" / "last").resolve() == result.checkpoint.parent
    assert {"torch", "lerobot", "transformers", "smva"} <= set(run.versions)
    assert run.config["policy"]["temporal_mixer"] == mixer and run.config["train"]["batch_size"] == 8
    assert run.dataset == str(default_tiny_dataset_dir()) and run.dataset_revision is None

    policy, pre, post, info = experts.load_pretrained(result.checkpoint, "cpu")
    counts = experts.param_counts(policy)
    assert (run.trainable_params, run.total_params) == (counts["trainable"], counts["total"])
    assert info["step"] == 20 and info["seed"] == 0 and info["mixer"] == mixer
    # The default precision is lerobot-train's: with the tiny (random) backbone, every weight fp32.
    frozen = run.total_params - run.trainable_params
    assert run.precision == info["precision"] == run.config["train"]["precision"] == "lerobot"
    assert (
        run.param_dtypes
        == info["param_dtypes"]
        == {"trainable": {"float32": run.trainable_params}, "frozen": {"float32": frozen}}
    )
    assert info.get("scan_path") == ("torch" if mixer == "mamba" else None)  # the selective scan M1 trained with
    if mixer == "mamba":
        assert run.trainable_params < Store(trained["attention"][1] / "r.db").runs()[0].trainable_params
    batch = pre(
        {
            "observation.images.image": torch.rand(3, 64, 64),
            "observation.images.image2": torch.rand(3, 64, 64),
            "observation.state": torch.zeros(8),
            "task": "pick up the alphabet soup and place it in the basket",
        }
    )
    with torch.no_grad():
        chunk = post(policy.predict_action_chunk(batch))
    assert chunk.shape == (1, 50, 7) and torch.isfinite(chunk).all()


def test_resume_equals_an_uninterrupted_run(tmp_path, tiny_root):
    # 24 steps of batch 8 over 120 frames cross an epoch (15 batches): the data order must resume there too.
    full = train(tiny(tmp_path / "a", tiny_root, steps=24, save_every=9, db=str(tmp_path / "a.db")))
    ckpts = full.output_dir / "checkpoints"
    assert sorted(p.name for p in ckpts.iterdir()) == ["000009", "000018", "000024", "last"]

    # The same run killed after its step-18 checkpoint (with log lines past it), then resumed.
    cut = tmp_path / "b" / "out"
    shutil.copytree(full.output_dir, cut, symlinks=True)
    shutil.rmtree(cut / "checkpoints" / "000024")
    (cut / "checkpoints" / "last").unlink()
    (cut / "checkpoints" / "last").symlink_to("000018")
    lines = (cut / "train_log.jsonl").read_text().splitlines()
    (cut / "train_log.jsonl").write_text("\n".join(lines[:21]) + "\n")
    resumed = train(
        tiny(tmp_path / "b", tiny_root, steps=24, save_every=9, resume=True, num_workers=2, db=str(tmp_path / "b.db"))
    )

    a, b = read_log(full.output_dir), read_log(resumed.output_dir)
    assert [r["step"] for r in b] == list(range(1, 25))
    assert [r["loss"] for r in b] == [r["loss"] for r in a]  # identical, not merely close
    assert resumed.final_loss == full.final_loss and resumed.step == 24
    sd_a = experts.load_pretrained(full.checkpoint)[0].state_dict()
    sd_b = experts.load_pretrained(resumed.checkpoint)[0].state_dict()
    assert all(torch.equal(sd_a[k], sd_b[k]) for k in sd_a)


def test_output_and_resume_guards(trained, tiny_root):
    result, d = trained["attention"]
    with pytest.raises(UserError, match="already holds checkpoints: resume that run"):
        train(tiny(d, tiny_root))
    with pytest.raises(UserError, match="cannot resume .* seed 0 \\(asked 1\\)"):
        train(tiny(d, tiny_root, seed=1, resume=True))
    with pytest.raises(UserError, match="cannot resume .* precision 'lerobot' \\(asked 'bf16-mixed'\\)"):
        train(tiny(d, tiny_root, precision="bf16-mixed", resume=True))
    with pytest.raises(UserError, match="at step 20 to 10 steps: that is behind it"):
        train(tiny(d, tiny_root, steps=10, resume=True))
    with pytest.raises(UserError, match="nothing to resume"):
        train(tiny(d, tiny_root, output=d / "elsewhere", resume=True))
    with pytest.raises(UserError, match="B0 seed 0 is already recorded .*: choose another name or seed$"):
        train(tiny(d, tiny_root, output=d / "elsewhere"))  # the library names its options, `smva train` the flags:
    args = ["train", "--mixer", "attention", "--seed", "0", "--preset", "tiny", "--dataset", str(tiny_root)]
    refused = CliRunner().invoke(app, [*args, "--output", str(d / "elsewhere"), "--db", str(d / "r.db")])
    assert str(refused.exception).endswith("choose another --name or --seed") and not (d / "elsewhere").exists()
    with pytest.raises(UserError, match=r"backbone /nonexistent/vlm is not available .*\): pass vlm=DIR$"):
        train(tiny(d, tiny_root, output=d / "paper", preset="paper", vlm="/nonexistent/vlm"))
    # Resuming a finished run is a no-op that reports it again.
    again = train(tiny(d, tiny_root, resume=True))
    assert (again.step, again.status, again.checkpoint, again.final_loss) == (
        20,
        "done",
        result.checkpoint,
        result.final_loss,
    )


def _smva(*args, env=None, **kw):
    return subprocess.run([SMVA, *args], capture_output=True, text=True, env={**os.environ, **(env or {})}, **kw)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--steps", "0"], "--steps must be at least 1"),
        (["--mixer", "transformer"], "unknown mixer 'transformer'"),
        (["--batch-size", "0"], "--batch-size must be at least 1"),
        (["--precision", "fp16"], "unknown precision 'fp16'"),
        (["--dataset", "/nonexistent/libero"], "dataset directory /nonexistent/libero does not exist"),
        (["--preset", "paper", "--vlm", "/nonexistent/vlm"], "hub unreachable): pass --vlm DIR"),
    ],
)
def test_bad_input_exits_2_and_writes_nothing(tmp_path, args, message):
    base = {
        "--mixer": "attention",
        "--seed": "0",
        "--preset": "tiny",
        "--output": str(tmp_path / "out"),
        "--db": str(tmp_path / "r.db"),
    }
    given = dict(zip(args[::2], args[1::2]))
    argv = [x for k, v in {**base, **given}.items() for x in (k, v)]
    proc = _smva("train", *argv)
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_dataset_without_state_exits_2(tmp_path):
    write_stateless_dataset(tmp_path / "nostate")
    proc = _smva(
        "train",
        "--mixer",
        "mamba",
        "--seed",
        "0",
        "--preset",
        "tiny",
        "--dataset",
        str(tmp_path / "nostate"),
        "--db",
        str(tmp_path / "r.db"),
        "--output",
        str(tmp_path / "out"),
    )
    assert proc.returncode == 2 and "has no 'observation.state' feature" in proc.stderr, proc.stderr
    assert not (tmp_path / "r.db").exists() and not (tmp_path / "out").exists()


def test_ctrl_c_saves_a_checkpoint_and_runs_lists_it(tmp_path, tiny_root):
    out, db = tmp_path / "out", str(tmp_path / "r.db")
    proc = subprocess.Popen(
        [
            SMVA,
            "train",
            "--mixer",
            "mamba",
            "--seed",
            "3",
            "--name",
            "M1-test",
            "--preset",
            "tiny",
            "--steps",
            "500",
            "--batch-size",
            "4",
            "--num-workers",
            "2",
            "--dataset",
            str(tiny_root),
            "--output",
            str(out),
            "--db",
            db,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    log = out / "train_log.jsonl"
    deadline = time.time() + 240
    while not (log.is_file() and len(log.read_text().splitlines()) >= 3):
        assert proc.poll() is None and time.time() < deadline, proc.communicate()
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGINT)  # like Ctrl-C in a terminal: the DataLoader workers get it too
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted at step" in err and "Traceback" not in err, err

    step = read_log(log)[-1]["step"]
    assert 3 <= step < 500
    last = (out / "checkpoints" / "last").resolve()
    assert last.name == f"{step:06d}" and (last / "training_state" / "training_step.json").is_file()
    assert json.loads((last / "training_state" / "training_step.json").read_text())["step"] == step

    listed = json.loads(_smva("runs", "--db", db, "--json").stdout)
    assert [(r["label"], r["mixer"], r["seed"], r["status"], r["steps"]) for r in listed] == [
        ("M1-test", "mamba", 3, "interrupted", step)
    ]
    assert listed[0]["checkpoint"] == str(out / "checkpoints" / last.name / "pretrained_model")
    assert listed[0]["precision"] == "lerobot" and listed[0]["param_dtypes"]["trainable"]["float32"] > 0
    table = _smva("runs", "--db", db, env={"COLUMNS": "250"})
    assert table.returncode == 0 and "M1-test" in table.stdout and "interrupted" in table.stdout
    assert "lerobot (trainable float32" in table.stdout


def test_loss_curves_plot(trained, tmp_path):
    from smolmamba_cli.training.log import plot_loss_curves

    png = plot_loss_curves(
        [trained[m][0].output_dir for m in ("attention", "mamba")], tmp_path / "loss.png", labels=["B0", "M1"], smooth=5
    )
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(UserError, match="does not exist"):
        plot_loss_curves([tmp_path / "nowhere"], tmp_path / "x.png")
