"""`smva train --policy pi0|pi05` at the tiny preset: a grid cell trains a few steps on the tiny dataset, its
run and checkpoint name the family and cell, the checkpoint reloads and predicts; bad combinations exit 2."""

import re

import pytest
import torch
from helpers.cli import smva
from helpers.training import tiny_train_options

from smolmamba_cli import experts
from smolmamba_cli.errors import UserError
from smolmamba_cli.results.store import Store
from smolmamba_cli.training.options import validate
from smolmamba_cli.training.train import train

pytestmark = pytest.mark.slow

# (family, mixer, mask, direction, expert only, label): one cell of each family, both training flags.
CELLS = [
    ("pi0", "mamba", "causal", "causal", True, "PI0-causal+M1"),
    ("pi05", "mamba", "none", "bidirectional", None, "PI05-none+M1bi"),
]


@pytest.fixture(scope="module")
def trained(tmp_path_factory, tiny_root):
    out = {}
    for family, mixer, mask, direction, expert_only, _ in CELLS:
        d = tmp_path_factory.mktemp(family)
        opts = tiny_train_options(
            d,
            tiny_root,
            policy=family,
            mixer=mixer,
            action_mask=mask,
            mixer_direction=direction,
            expert_only=expert_only,
            steps=3,
            batch_size=4,
        )
        out[family] = (train(opts), d)
    return out


@pytest.mark.parametrize(("family", "mixer", "mask", "direction", "expert_only", "label"), CELLS)
def test_a_pi_cell_trains_and_its_checkpoint_reloads(trained, family, mixer, mask, direction, expert_only, label):
    result, d = trained[family]
    assert result.status == "done" and result.step == 3 and torch.isfinite(torch.tensor(result.final_loss))
    (run,) = Store(d / "r.db").runs()
    assert (run.label, run.mixer, run.config["family"], run.config["policy"]["action_mask"]) == (
        label,
        mixer,
        family,
        mask,
    )

    found = experts.inspect_checkpoint(result.checkpoint)
    assert (found.family, found.label, found.chunk_size) == (family, label, 10)
    policy, pre, post, info = experts.load_pretrained(result.checkpoint, "cpu")
    assert info["family"] == family and info["step"] == 3
    assert (policy.config.action_mask, policy.config.mixer_direction) == (mask, direction)
    # The counts are pi's (experts.pi.pi_param_counts): the mixer apart, the VLM frozen with --expert-only.
    counts = experts.param_counts(policy)
    assert (run.trainable_params, run.total_params) == (counts["trainable"], counts["total"])
    vlm = counts["components"]["vlm"]
    assert vlm["trainable"] == (0 if expert_only else vlm["total"]) and vlm["total"] > 0
    assert counts["components"][mixer]["trainable"] > 0
    # The mixers' output projections start at zero: trained and saved, they are not any more.
    outs = [t for k, t in policy.state_dict().items() if "action_mixers" in k and k.endswith("out_proj.weight")]
    assert len(outs) == 2 * (2 if direction == "bidirectional" else 1)
    assert all(t.abs().sum() > 0 for t in outs)

    obs = {
        "observation.images.image": torch.rand(3, 64, 64),
        "observation.images.image2": torch.rand(3, 64, 64),
        "observation.state": torch.rand(8),
        "task": "put the bowl on the stove",
    }
    chunk = post(policy.predict_action_chunk(pre(obs)))
    assert chunk.shape == (1, 10, 7) and torch.isfinite(chunk).all()


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"action_mask": "causal"}, "action_mask applies to policy pi0 or pi05 only"),
        ({"policy": "pi05", "action_mask": "diagonal"}, "action_mask must be one of full, causal, none"),
        ({"policy": "pi05", "preset": "paper-arch"}, "the pi05 family has the presets paper, tiny"),
        ({"policy": "pi0", "vlm": "x"}, "vlm names a SmolVLM backbone: not for policy pi0"),
        ({"policy": "pi1"}, "policy must be one of smolvla, pi0, pi05"),
    ],
)
def test_bad_pi_options_are_refused_before_anything_is_written(tmp_path, tiny_root, options, message):
    with pytest.raises(UserError, match=re.escape(message)):
        validate(tiny_train_options(tmp_path, tiny_root, mixer="mamba", **options))
    assert list(tmp_path.iterdir()) == []


def test_the_cli_names_the_flag_in_one_line_and_exits_2(tmp_path):
    argv = ["train", "--mixer", "mamba", "--seed", "0", "--preset", "tiny", "--mixer-direction", "bidirectional"]
    proc = smva(*argv, "--output", str(tmp_path / "out"), "--db", str(tmp_path / "r.db"))
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "--mixer-direction applies to --policy pi0 or pi05 only" in proc.stderr
    assert list(tmp_path.iterdir()) == []
