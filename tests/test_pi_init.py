"""`smva train --init`: a pretrained pi model's weights loaded into a converted cell (experts.init_weights). An
unmodified tiny pi0.5 stands for the pretrained one: converted to a mixer cell, its chunk equals the masked
pretrained model's (the mixers' output projections start at zero); a key that does not fit is one error."""

import re

import pytest
import torch
from helpers.training import tiny_train_options
from safetensors.torch import load_file, save_file

from smolmamba_cli import experts
from smolmamba_cli.errors import UserError
from smolmamba_cli.experts.init_weights import init_file, load_init

STATS = {
    k: {"mean": torch.zeros(n), "std": torch.ones(n), "q01": -torch.ones(n), "q99": torch.ones(n)}
    for k, n in (("observation.state", 8), ("action", 7))
}


def _tiny(mixer="attention", family="pi05", seed=0, **axes):
    torch.manual_seed(seed)
    return experts.make_policy(experts.make_config(mixer, "tiny", policy=family, device="cpu", **axes))


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
    """An unmodified tiny pi0.5 saved as a checkpoint. Its vocabulary head holds the token embeddings, as a
    released PaliGemma's does (tied): lerobot's key fix-up, which --init applies, copies one to the other."""
    policy = _tiny(seed=5)
    pg = policy.model.paligemma_with_expert.paligemma
    with torch.no_grad():
        pg.lm_head.weight.copy_(pg.model.language_model.embed_tokens.weight)
    pre, post = experts.make_processors(policy.config, STATS)
    ckpt = experts.save_pretrained(tmp_path_factory.mktemp("pretrained"), policy, pre, post, {"seed": 5})
    return policy, ckpt


def _chunk(policy):
    g = torch.Generator().manual_seed(0)
    batch = {
        "observation.images.image": torch.rand(2, 3, 32, 32, generator=g),
        "observation.images.image2": torch.rand(2, 3, 32, 32, generator=g),
        "observation.state": torch.rand(2, 8, generator=g),
        "observation.language.tokens": torch.randint(0, 500, (2, 5), generator=g),
        "observation.language.attention_mask": torch.ones(2, 5, dtype=torch.bool),
    }
    torch.manual_seed(1)
    return policy.eval().predict_action_chunk(batch)


@pytest.mark.parametrize(("mask", "direction"), [("causal", "bidirectional"), ("full", "causal")])
def test_a_converted_cell_starts_out_as_the_masked_pretrained_model(pretrained, mask, direction):
    source, ckpt = pretrained
    cell = _tiny("mamba", seed=9, action_mask=mask, mixer_direction=direction)
    load_init(cell, init_file(str(ckpt)))
    masked = _tiny(seed=9, action_mask=mask)
    masked.load_state_dict(source.state_dict(), strict=True)
    got, want = _chunk(cell), _chunk(masked)
    assert torch.equal(got, want)
    # ... and the weights did load: the same cell, not initialised from the checkpoint, predicts otherwise.
    assert not torch.allclose(_chunk(_tiny("mamba", seed=9, action_mask=mask, mixer_direction=direction)), want)


def _rewrite(ckpt, tmp_path, edit):
    state = load_file(str(ckpt / "model.safetensors"))
    edit(state)
    (tmp_path / "w").mkdir()
    for f in ("config.json",):
        (tmp_path / "w" / f).write_text((ckpt / f).read_text())
    save_file(state, str(tmp_path / "w" / "model.safetensors"))
    return tmp_path / "w"


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda s: s.pop("model.action_in_proj.weight"), "1 missing key(s) (model.action_in_proj.weight, ...)"),
        (lambda s: s.update({"model.extra.weight": torch.zeros(2)}), "1 unexpected key(s) (model.extra.weight"),
        (
            lambda s: s.update({"model.action_in_proj.weight": torch.zeros(3, 3)}),
            "size mismatch for model.action_in_proj.weight",
        ),
    ],
)
def test_a_key_that_does_not_fit_is_one_error(pretrained, tmp_path, edit, message):
    weights = _rewrite(pretrained[1], tmp_path, edit)
    with pytest.raises(UserError, match=re.escape(message)) as err:
        load_init(_tiny("mamba"), init_file(str(weights)))
    assert len(str(err.value).splitlines()) == 1


def test_another_family_and_a_missing_source_are_refused(pretrained):
    with pytest.raises(UserError, match=r"missing key\(s\) .*: not a pi0 checkpoint of this size"):
        load_init(_tiny("mamba", family="pi0"), init_file(str(pretrained[1])))
    with pytest.raises(UserError, match="init nobody/no-such-model: no model.safetensors"):
        init_file("nobody/no-such-model")


@pytest.mark.slow
def test_train_init_starts_from_the_pretrained_weights(pretrained, tmp_path, tiny_root):
    from smolmamba_cli.training.train import train

    source, ckpt = pretrained
    opts = tiny_train_options(
        tmp_path, tiny_root, policy="pi05", mixer="mamba", init=str(ckpt), expert_only=True, steps=1, batch_size=2
    )
    result = train(opts)
    policy, _, _, info = experts.load_pretrained(result.checkpoint)
    assert info["init"] == str(ckpt)
    # --expert-only froze the VLM: after a step it is still the pretrained one.
    vlm = {k: v for k, v in source.state_dict().items() if ".paligemma." in k and "lm_head" not in k}
    assert vlm and all(torch.equal(policy.state_dict()[k], v) for k, v in vlm.items())
    with pytest.raises(UserError, match="init applies to policy pi0 or pi05"):
        train(tiny_train_options(tmp_path / "b", tiny_root, init=str(ckpt)))
