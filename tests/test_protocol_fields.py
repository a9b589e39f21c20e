"""How a sweep's protocol fields are built (evaluation/protocol.py): the device with the CPU's capability,
the expert's dtype and the training precision; and protocols stored in the former formats read, keep
their fingerprints and pool among themselves as before."""

import dataclasses
import json
import os
import shutil
import subprocess
import sys

import pytest
import torch
from helpers.records import make_records

from smolmamba_cli import experts
from smolmamba_cli.evaluation.protocol import device_label, sweep_protocol
from smolmamba_cli.experts.tiny_backbone import build_tiny_backbone
from smolmamba_cli.results.protocols import (
    canonical_json,
    describe_differences,
    differences,
    fingerprint,
    with_later_fields,
)
from smolmamba_cli.results.store import Store
from smolmamba_cli.training import precision


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """B0 and M1 saved under lerobot and fp32 precision, on a VLM with saved weights (loaded in bf16, as
    SmolVLM2 is), so the saved dtypes are bf16 + fp32 under both."""
    from transformers import AutoConfig, SmolVLMForConditionalGeneration

    tmp = tmp_path_factory.mktemp("protocol_fields")
    vlm = tmp / "vlm"
    shutil.copytree(build_tiny_backbone(), vlm)
    torch.manual_seed(0)
    SmolVLMForConditionalGeneration(AutoConfig.from_pretrained(vlm)).save_pretrained(vlm)
    out = {}
    for label, mixer in (("B0", "attention"), ("M1", "mamba")):
        for name in ("lerobot", "fp32"):
            config = experts.make_config(mixer, "tiny", device="cpu", vlm_model_name=str(vlm), load_vlm_weights=True)
            policy = precision.apply(experts.make_policy(config, "cpu"), name)
            pre, post = experts.make_processors(config, {})
            info = {"label": label, "seed": 0, "precision": name}
            ckpt = experts.save_pretrained(tmp / f"{label}-{name}", policy, pre, post, info)
            out[label, name] = experts.inspect_checkpoint(ckpt)
    return out


def test_policy_dtype_and_precision_tell_lerobot_from_fp32(checkpoints):
    fields = {key: sweep_protocol(c, ["libero_goal"], None, 0) for key, c in checkpoints.items()}
    for label in ("B0", "M1"):
        # what the former field recorded, the set of saved dtypes, is the same under both
        assert {*experts.saved_dtypes(checkpoints[label, "lerobot"].path).values()} == {"bfloat16", "float32"}
        assert {*experts.saved_dtypes(checkpoints[label, "fp32"].path).values()} == {"bfloat16", "float32"}
        assert fields[label, "lerobot"]["policy_dtype"] == "expert bf16, rest bf16+fp32"
        assert fields[label, "fp32"]["policy_dtype"] == "expert fp32, rest bf16+fp32"
        assert fields[label, "lerobot"]["precision"] == "saved-dtypes, trained lerobot"
        assert fields[label, "fp32"]["precision"] == "saved-dtypes, trained fp32"
    # M1's float32 A_log and D do not make its expert read otherwise: B0 and M1 trained alike share a protocol
    for name in ("lerobot", "fp32"):
        assert fields["B0", name] == fields["M1", name]
    assert describe_differences(fields["B0", "lerobot"], fields["B0", "fp32"]) == (
        "policy_dtype (expert bf16, rest bf16+fp32 vs expert fp32, rest bf16+fp32), "
        "precision (saved-dtypes, trained lerobot vs saved-dtypes, trained fp32)"
    )
    # the columns hold 32 characters (results/schema.py); the longest precision fits
    assert all(len(f["policy_dtype"]) <= 32 and len(f["precision"]) <= 32 for f in fields.values())
    assert len("saved-dtypes, trained bf16-mixed") == 32


def test_a_checkpoint_without_its_precision_says_so(checkpoints, tmp_path):
    ckpt = tmp_path / "old"
    shutil.copytree(checkpoints["B0", "lerobot"].path, ckpt)
    info = json.loads((ckpt / experts.RUN_INFO_FILE).read_text())
    del info["precision"]  # written before the run info recorded it
    (ckpt / experts.RUN_INFO_FILE).write_text(json.dumps(info))
    assert sweep_protocol(experts.inspect_checkpoint(ckpt), ["libero_goal"], None, 0)["precision"] == (
        "saved-dtypes, trained unknown"
    )


def test_the_cpu_device_names_the_instruction_set_pytorch_uses():
    capability = torch.backends.cpu.get_cpu_capability().lower()
    assert device_label("cpu") == f"cpu ({capability}), scan cpp"
    # PyTorch's kernels for another capability round differently: another protocol
    code = "from smolmamba_cli.evaluation.protocol import device_label; print(device_label('cpu'))"
    env = {**os.environ, "ATEN_CPU_CAPABILITY": "default"}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "cpu (default), scan cpp"


def former(**changes) -> dict:
    """A CPU sweep's protocol as stored before the capability, the expert's dtype and the precision."""
    base = {
        "versions": {"mujoco": "3.3.2", "torch": "2.7.1"},
        "max_steps": {"libero_goal": 300},
        "settle_steps": 10,
        "camera_size": "256x256",
        "policy_dtype": "bfloat16+float32",
        "precision": "saved-dtypes",
        "device": "cpu, scan cpp",
        "noise_scheme": "crn-v1",
        "noise_seed": 0,
        "sim_check": "pass",
    }
    return base | changes


def test_protocols_stored_in_the_former_formats_read_and_pool_as_before(tmp_path):
    store = Store(tmp_path / "p.db")
    pid = store.ensure_protocol(former())
    records = make_records(models=("B0", "M1"), trials=(0,))
    store.add_records([dataclasses.replace(r, protocol_id=pid) for r in records])
    (row,) = [p for p in store.protocols() if p.id == pid]
    assert store.protocol_fields()[pid] == with_later_fields(former())  # batching, rtc: unset
    assert row.fingerprint == fingerprint(former())
    assert json.loads(canonical_json(former())) == former()  # every field in, as before
    assert len(store.poolable_records()) == len(records)
    new = {"policy_dtype": "expert bf16, rest bf16+fp32", "precision": "saved-dtypes, trained lerobot"}
    new = former(**new, device="cpu (avx2), scan cpp")
    assert [name for name, *_ in differences(former(), new)] == ["policy_dtype", "precision", "device"]
