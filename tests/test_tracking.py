"""`smva train --wandb / --tensorboard`: what the backends received, read back from their own files."""

import json
import struct
import sys

import pytest
from helpers.training import tiny_train_options
from typer.testing import CliRunner

from smolmamba_cli.cli import app
from smolmamba_cli.errors import UserError
from smolmamba_cli.training.log import read_log
from smolmamba_cli.training.tracking import TrackingOptions, check, wandb_run_id
from smolmamba_cli.training.train import TrainOptions, train


def tiny(tmp_path, root, **kw) -> TrainOptions:
    return tiny_train_options(tmp_path, root, **{"mixer": "mamba", "seed": 3, "steps": 4, "batch_size": 4, **kw})


def wandb_records(path):
    """The protobuf records of a W&B transaction log (run-ID.wandb): a 7-byte header (":W&B", magic,
    version), then LevelDB-log blocks of 32 KiB whose records are crc32, length, type, payload."""
    from wandb.proto import wandb_internal_pb2 as pb

    data = path.read_bytes()
    assert data[:4] == b":W&B"
    pos, block, chunks = 7, 32 * 1024, b""
    while pos + 7 <= len(data):
        if block - pos % block < 7:  # a block's tail too short for a header is zero padding
            pos += block - pos % block
            continue
        _crc, length, kind = struct.unpack("<IHB", data[pos : pos + 7])
        if kind == 0:
            break
        chunks += data[pos + 7 : pos + 7 + length]
        pos += 7 + length
        if kind in (1, 4):  # FULL or LAST: a record is complete
            record = pb.Record()
            record.ParseFromString(chunks)
            yield record
            chunks = b""


def wandb_history(run_dir):
    """step -> {key: value} and the config of an offline W&B run dir."""
    (log,) = run_dir.glob("run-*.wandb")
    history, config, names = {}, {}, set()
    for r in wandb_records(log):
        kind = r.WhichOneof("record_type")
        if kind == "history":
            row = {item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in r.history.item}
            history[row["_step"]] = row
        elif kind in ("config", "run"):  # the config given to wandb.init travels in the run record
            updates = r.config.update if kind == "config" else r.run.config.update
            config.update({item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in updates})
            if kind == "run":
                names.add(r.run.display_name)
    return history, config, names


def test_missing_backends_are_named_before_anything_runs(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "wandb", None)  # makes `import wandb` fail as if it were not installed
    with pytest.raises(UserError, match=r"^wandb=True needs the wandb package, which is not installed \(pip install"):
        check(TrackingOptions(wandb=True))  # the library names its parameter, `smva train` the flag (below)
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)
    with pytest.raises(UserError, match="^tensorboard needs the tensorboard package"):
        train(
            TrainOptions(
                mixer="attention",
                seed=0,
                preset="tiny",
                output=tmp_path / "out",
                db=str(tmp_path / "r.db"),
                tracking=TrackingOptions(tensorboard=tmp_path / "tb"),
            )
        )
    assert not (tmp_path / "out").exists() and not (tmp_path / "r.db").exists()
    with pytest.raises(UserError, match="wandb_mode must be one of online, offline"):
        check(TrackingOptions(wandb=True, wandb_mode="cloud"))
    with pytest.raises(UserError, match="wandb_artifacts needs W&B logging"):
        check(TrackingOptions(wandb_artifacts=True))


@pytest.mark.parametrize(
    "option, message",
    [
        (["--wandb"], "--wandb needs the wandb package, which is not installed"),
        (["--tensorboard", "tb"], "--tensorboard needs the tensorboard package"),
        (["--wandb", "--wandb-mode", "cloud"], "--wandb-mode must be one of online, offline"),
    ],
)
def test_smva_train_names_the_flags(monkeypatch, tmp_path, option, message):
    monkeypatch.setitem(sys.modules, "wandb", None)
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)
    args = ["train", "--mixer", "attention", "--seed", "0", "--preset", "tiny", "--output", str(tmp_path / "out")]
    result = CliRunner().invoke(app, [*args, "--db", str(tmp_path / "r.db"), *option])
    assert result.exit_code != 0 and str(result.exception).startswith(message), result.output
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_wandb_offline_and_tensorboard_get_every_step(tmp_path, tiny_root, monkeypatch):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_DIR", str(tmp_path / "wb"))
    monkeypatch.setenv("WANDB_SILENT", "true")
    (tmp_path / "wb").mkdir()
    tracking = TrackingOptions(
        wandb=True, wandb_project="smva-test", wandb_mode="offline", wandb_artifacts=True, tensorboard=tmp_path / "tb"
    )
    result = train(tiny(tmp_path, tiny_root, save_every=2, tracking=tracking))
    log = read_log(result.output_dir)
    assert [r["step"] for r in log] == [1, 2, 3, 4]

    (run_dir,) = (tmp_path / "wb" / "wandb").glob("offline-run-*")
    assert run_dir.name.endswith(wandb_run_id("M1", 3, result.output_dir))
    history, config, names = wandb_history(run_dir)
    assert names == {"M1_seed3"}
    assert sorted(history) == [1, 2, 3, 4]
    for r in log:
        row = history[r["step"]]
        for key in ("loss", "lr", "grad_norm", "samples_per_s"):
            assert row[f"train/{key}"] == pytest.approx(r[key], rel=1e-12), key
    assert config["params"]["trainable"] > 0 and config["run"]["label"] == "M1"
    assert config["train"]["steps"] == 4 and config["versions"]["lerobot"] == "0.6.1"
    # Two checkpoints (steps 2 and 4) went out as model artifacts.
    records = wandb_records(next(run_dir.glob("run-*.wandb")))
    artifacts = [r for r in records if r.WhichOneof("record_type") == "artifact"]
    assert len(artifacts) == 2 and {a.artifact.type for a in artifacts} == {"model"}

    acc = EventAccumulator(str(tmp_path / "tb" / "M1_seed3")).Reload()
    assert {"train/loss", "train/lr", "train/grad_norm", "train/samples_per_s"} <= set(acc.Tags()["scalars"])
    events = acc.Scalars("train/loss")
    assert [e.step for e in events] == [1, 2, 3, 4]
    assert [e.value for e in events] == pytest.approx([r["loss"] for r in log], rel=1e-6)  # float32 on disk
    assert "config" in "".join(acc.Tags()["tensors"])

    # Resumed to 6 steps: the same W&B run id, TensorBoard holds each step once.
    train(tiny(tmp_path, tiny_root, steps=6, resume=True, tracking=tracking))
    runs = sorted((tmp_path / "wb" / "wandb").glob("offline-run-*"))
    assert len(runs) == 2 and all(r.name.endswith(wandb_run_id("M1", 3, result.output_dir)) for r in runs)
    assert sorted(wandb_history(max(runs, key=lambda r: r.stat().st_mtime))[0]) == [5, 6]
    steps = [e.step for e in EventAccumulator(str(tmp_path / "tb" / "M1_seed3")).Reload().Scalars("train/loss")]
    assert steps == [1, 2, 3, 4, 5, 6]
