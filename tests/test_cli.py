"""The `smva` entry point: usage errors are one line and exit 2, never a traceback; the libraries' chatter goes
to the log; a hub that does not answer costs one line at once."""

import os
import subprocess
import sys

import pytest
from helpers.cli import smva


@pytest.mark.parametrize(
    "args, message",
    [
        (["stats", "--zzz"], "error: No such option: --zzz (see smva stats --help)"),
        (
            ["stats", "--resamples", "abc"],
            "error: Invalid value for '--resamples': 'abc' is not a valid int (see smva stats --help)",
        ),
        (["nocmd"], "error: No such command 'nocmd' (see smva --help)"),
        (
            ["export", "csv", "--bad"],
            "error: No such option: --bad (Possible options: --db) (see smva export csv --help)",
        ),
    ],
)
def test_a_usage_error_is_one_line_and_exit_2(args, message):
    r = smva(*args)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.splitlines() == [message]


def test_a_group_without_a_command_shows_its_help():
    r = smva("export")
    assert r.returncode == 2 and "Usage: smva export" in r.stderr + r.stdout and "error:" not in r.stderr


def _env(tmp_path, **extra):
    env = {k: v for k, v in os.environ.items() if k not in ("HF_HUB_OFFLINE", "SMVA_VERBOSE")}
    return {**env, "SMVA_CACHE": str(tmp_path / "cache"), **extra}


def test_library_chatter_goes_to_the_log(tmp_path):
    """robosuite's macro-file warnings and torch's CUDA_HOME notice (a toolkit without a GPU) at import."""
    (tmp_path / "cuda").mkdir()
    code = (
        "from pathlib import Path; from smolmamba_cli.output import chatter_to_log; "
        f"chatter_to_log(Path({str(tmp_path / 'smva.log')!r})); "
        "import logging; logging.basicConfig(); import robosuite, torch.utils.cpp_extension"
    )
    env = _env(tmp_path, CUDA_HOME=str(tmp_path / "cuda"), CUDA_VISIBLE_DEVICES="")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "macro" not in r.stderr and "CUDA" not in r.stderr, r.stderr
    log = (tmp_path / "smva.log").read_text()
    assert "robosuite_logs: No private macro file found!" in log
    assert f"No CUDA runtime is found, using CUDA_HOME='{tmp_path / 'cuda'}'" in log


@pytest.mark.parametrize(
    "args, message",
    [
        (  # the paper preset's backbone, a hub id (huggingface_hub retried it for 30 s, a warning per try)
            [],
            "error: backbone HuggingFaceTB/SmolVLM2-500M-Video-Instruct is not available (not a local SmolVLM2 "
            "dir, not in the hub cache, hub unreachable): pass --vlm DIR",
        ),
        (
            ["--preset", "tiny", "--dataset", "lerobot/libero"],
            "error: cannot open dataset lerobot/libero (revision default): not in the local cache, and the hub "
            "http://127.0.0.1:9 does not answer ([Errno 111] Connection refused): pass a local dataset directory",
        ),
    ],
    ids=["backbone", "dataset"],
)
def test_a_hub_id_without_the_hub_is_one_line(tmp_path, args, message):
    """HF_HUB_OFFLINE unset and a hub that does not answer (a closed local port): no retries, one line."""
    env = _env(tmp_path, HF_ENDPOINT="http://127.0.0.1:9", HF_HOME=str(tmp_path / "hf"))
    r = subprocess.run(
        [sys.executable, "-m", "smolmamba_cli", "train", "--mixer", "attention", "--seed", "0", *args]
        + ["--db", str(tmp_path / "r.db")],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert r.returncode == 2
    assert r.stderr.splitlines() == [message]
    assert not (tmp_path / "r.db").exists()


def test_runs_fits_80_columns_and_keeps_each_path_on_one_line(tmp_path):
    """At 80 columns the checkpoint column used to fold a path over 13 lines; now paths follow the table."""
    from smolmamba_cli.results.store import Store

    out = tmp_path / "outputs" / "train" / "B0_seed0"
    checkpoint = out / "checkpoints" / "030000" / "pretrained_model"
    with Store(tmp_path / "r.db") as store:
        store.ensure_run(
            "B0",
            0,
            mixer="attention",
            status="done",
            steps=30000,
            trainable_params=99_880_992,
            precision="lerobot",
            param_dtypes={"trainable": {"bfloat16": 98_245_840, "float32": 1_635_152}},
            checkpoint=str(checkpoint),
            dataset="HuggingFaceVLA/libero",
        )
    env = {**os.environ, "COLUMNS": "80"}
    r = subprocess.run(
        [sys.executable, "-m", "smolmamba_cli", "runs", "--db", "r.db"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert all(len(line) <= 80 for line in lines[:-1]) and len(lines) <= 5, r.stdout
    assert lines[-1] == (
        "B0 seed 0: checkpoint outputs/train/B0_seed0/checkpoints/030000/pretrained_model, "
        "dataset HuggingFaceVLA/libero"
    )


def test_a_commands_library_chatter_goes_to_the_log(tmp_path, tiny_root):
    """`smva probe` of an M1 loads its fused CPU forwards through torch.utils.cpp_extension, which says on
    import that no CUDA runtime is found when a CUDA toolkit (CUDA_HOME) is there and no GPU."""
    from helpers.checkpoints import build_tiny_checkpoint

    checkpoint = build_tiny_checkpoint(tmp_path / "M1")
    (tmp_path / "cuda").mkdir()
    env = _env(tmp_path, CUDA_HOME=str(tmp_path / "cuda"), CUDA_VISIBLE_DEVICES="", HF_HUB_OFFLINE="1")
    args = ["probe", "--checkpoints", str(checkpoint), "--dataset", str(tiny_root), "--frames-per-episode", "2"]
    r = subprocess.run(
        [sys.executable, "-m", "smolmamba_cli", *args, "--resamples", "100", "--db", str(tmp_path / "r.db")],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    assert "CUDA" not in r.stderr, r.stderr
    log = (tmp_path / "cache" / "smva.log").read_text()
    assert f"torch.utils.cpp_extension: No CUDA runtime is found, using CUDA_HOME='{tmp_path / 'cuda'}'" in log
