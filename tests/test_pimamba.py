"""pi0 / pi0.5 with the study's axes (policies/pimamba): lerobot's policy bit for bit in the no-mixer,
full-mask cell; the receptive field of every mask and direction; the tiny build against lerobot's."""

import copy

import pytest
import torch

CHUNK = 6
B = 2


def _config(family: str, **axes):
    from smolmamba_cli.experts.factory import LIBERO_INPUT_FEATURES, LIBERO_OUTPUT_FEATURES
    from smolmamba_cli.policies.pimamba import PI0MambaConfig, PI05MambaConfig

    cls = PI0MambaConfig if family == "pi0" else PI05MambaConfig
    return cls(
        input_features=copy.deepcopy(LIBERO_INPUT_FEATURES),
        output_features=copy.deepcopy(LIBERO_OUTPUT_FEATURES),
        image_resolution=(32, 32),
        chunk_size=CHUNK,
        n_action_steps=CHUNK,
        size="tiny",
        device="cpu",
        **axes,
    )


def _batch(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return {
        "observation.images.image": torch.rand(B, 3, 32, 32, generator=g),
        "observation.images.image2": torch.rand(B, 3, 32, 32, generator=g),
        "observation.state": torch.rand(B, 8, generator=g),
        "action": torch.rand(B, CHUNK, 7, generator=g),
        "observation.language.tokens": torch.randint(0, 500, (B, 5), generator=g),
        "observation.language.attention_mask": torch.ones(B, 5, dtype=torch.bool),
    }


def _policy(family: str, seed: int = 0, **axes):
    from smolmamba_cli.policies.pimamba import PI0MambaPolicy, PI05MambaPolicy

    torch.manual_seed(seed)
    return (PI0MambaPolicy if family == "pi0" else PI05MambaPolicy)(_config(family, **axes))


def _lerobot(family: str, state_dict):
    from lerobot.policies.pi0.configuration_pi0 import PI0Config
    from lerobot.policies.pi0.modeling_pi0 import PI0Policy
    from lerobot.policies.pi05.configuration_pi05 import PI05Config
    from lerobot.policies.pi05.modeling_pi05 import PI05Policy

    from smolmamba_cli.policies.pimamba.tiny import tiny_lerobot_policy

    mine = _config(family)
    config_cls, policy_cls = (PI0Config, PI0Policy) if family == "pi0" else (PI05Config, PI05Policy)
    fields = {k: getattr(mine, k) for k in config_cls.__dataclass_fields__ if k != "type"}
    ref = tiny_lerobot_policy(policy_cls, config_cls(**fields))
    ref.load_state_dict(state_dict, strict=True)
    return ref


def _loss_grads_chunk(policy):
    torch.manual_seed(7)
    loss, _ = policy.forward(_batch())
    loss.backward()
    grads = {n: p.grad.clone() for n, p in policy.named_parameters() if p.grad is not None}
    torch.manual_seed(8)
    return loss.detach(), grads, policy.predict_action_chunk(_batch(1))


@pytest.mark.parametrize("family", ["pi0", "pi05"])
def test_no_mixer_full_mask_is_lerobots_policy_bit_for_bit(family):
    mine = _policy(family)
    ref = _lerobot(family, mine.state_dict())
    loss, grads, chunk = _loss_grads_chunk(mine)
    ref_loss, ref_grads, ref_chunk = _loss_grads_chunk(ref)
    assert torch.equal(loss, ref_loss)
    assert grads.keys() == ref_grads.keys() and len(grads) > 20
    assert all(torch.equal(grads[k], ref_grads[k]) for k in grads)
    assert torch.equal(chunk, ref_chunk)


@pytest.mark.parametrize("family", ["pi0", "pi05"])
def test_a_new_mixer_starts_out_equal_to_the_masked_model(family):
    # Each mixer's output projection starts at zero: converting a model does not change what it computes.
    base = _policy(family, action_mask="causal")
    mixed = _policy(family, action_mask="causal", temporal_mixer="mamba", mixer_direction="bidirectional")
    missing, unexpected = mixed.load_state_dict(base.state_dict(), strict=False)
    assert (
        not unexpected and missing and all(k.startswith("model.paligemma_with_expert.action_mixers.") for k in missing)
    )
    torch.manual_seed(3)
    a = base.predict_action_chunk(_batch())
    torch.manual_seed(3)
    assert torch.equal(a, mixed.predict_action_chunk(_batch()))


def _randomize_mixers(policy):
    with torch.no_grad():
        for name, p in policy.named_parameters():
            if "action_mixers" in name:
                p.normal_(0, 0.3)


def receptive_field(policy, cached: bool) -> torch.Tensor:
    """(chunk, chunk) bool: whether output action i depends on input action j, by autograd through the
    joint training forward (cached=False) or one KV-cached denoising step (cached=True)."""
    model = policy.model
    batch = _batch()
    images, img_masks = policy._preprocess_images(batch)
    tokens, masks = batch["observation.language.tokens"], batch["observation.language.attention_mask"]
    x = torch.randn(1, CHUNK, model.config.max_action_dim)
    t = torch.full((1,), 0.5)
    args = (images[0][:1], img_masks[0][:1]), (images[1][:1], img_masks[1][:1])
    imgs, img_m = [a[0] for a in args], [a[1] for a in args]
    state = [policy.prepare_state(batch)[:1]] if hasattr(policy, "prepare_state") else []
    rows = []
    for i in range(CHUNK):
        x_i = x.clone().requires_grad_(True)
        if cached:
            out = _denoise(model, imgs, img_m, tokens[:1], masks[:1], state, x_i, t)
        else:
            # The loss's prediction v_t: d loss / d v_t is 2 (v_t - u_t)/N; pick output i by a one-hot target.
            losses = model.forward(imgs, img_m, tokens[:1], masks[:1], *state, x_i, torch.zeros_like(x_i), t)
            out = losses
        (grad,) = torch.autograd.grad(out[0, i].sum(), x_i)
        rows.append(grad[0].abs().sum(-1) > 0)
    return torch.stack(rows)


def _denoise(model, imgs, img_m, tokens, masks, state, x, t):
    from lerobot.policies.common.vla_utils import make_att_2d_masks, prepare_attention_masks_4d

    embs, pad, att = model.embed_prefix(imgs, img_m, tokens, masks)
    _, cache = model.paligemma_with_expert.forward(
        attention_mask=prepare_attention_masks_4d(make_att_2d_masks(pad, att)),
        position_ids=torch.cumsum(pad, dim=1) - 1,
        past_key_values=None,
        inputs_embeds=[embs, None],
        use_cache=True,
    )
    return model.denoise_step(*state, pad, cache, x, t) if state else model.denoise_step(pad, cache, x, t)


EXPECTED = {  # action_mask, mixer -> what action i sees of action j
    ("full", None): lambda i, j: True,
    ("causal", None): lambda i, j: j <= i,
    ("none", None): lambda i, j: i == j,
    ("none", "causal"): lambda i, j: j <= i,
    ("none", "bidirectional"): lambda i, j: True,
    ("causal", "bidirectional"): lambda i, j: True,
}


@pytest.mark.parametrize("family", ["pi0", "pi05"])
@pytest.mark.parametrize(("mask", "direction"), list(EXPECTED))
def test_receptive_field_of_each_mask_and_direction(family, mask, direction):
    axes = {"action_mask": mask}
    if direction:
        axes |= {"temporal_mixer": "mamba", "mixer_direction": direction}
    policy = _policy(family, **axes)
    _randomize_mixers(policy)
    want = torch.tensor([[EXPECTED[(mask, direction)](i, j) for j in range(CHUNK)] for i in range(CHUNK)])
    for cached in (False, True):
        assert torch.equal(receptive_field(policy, cached), want), (family, mask, direction, cached)


def test_the_plugin_registers_both_families_for_lerobots_factory():
    import lerobot_policy_smolmamba  # noqa: F401
    from lerobot.policies.factory import get_policy_class

    from smolmamba_cli.policies.pimamba import PI0MambaPolicy, PI05MambaPolicy

    assert get_policy_class("pi0mamba") is PI0MambaPolicy
    assert get_policy_class("pi05mamba") is PI05MambaPolicy


def test_bad_axes_are_rejected():
    for axes in ({"action_mask": "diagonal"}, {"mixer_direction": "both"}, {"temporal_mixer": "none"}):
        with pytest.raises(ValueError):
            _config("pi05", **axes)


@pytest.mark.parametrize("family", ["pi0", "pi05"])
def test_a_tiny_checkpoint_saves_inspects_and_loads(tmp_path, family):
    from smolmamba_cli import experts

    config = experts.make_config("mamba", "tiny", policy=family, action_mask="none", device="cpu")
    stats = {
        k: {"mean": torch.zeros(n), "std": torch.ones(n), "q01": -torch.ones(n), "q99": torch.ones(n)}
        for k, n in (("observation.state", 8), ("action", 7))
    }
    pre, post = experts.make_processors(config, stats)
    policy = experts.make_policy(config)
    ckpt = experts.save_pretrained(tmp_path, policy, pre, post, {"seed": 3})
    found = experts.inspect_checkpoint(ckpt)
    assert (found.family, found.label, found.chunk_size) == (family, f"{family.upper()}-none+M1", 10)
    loaded, pre2, post2, _ = experts.load_pretrained(ckpt)
    assert all(torch.equal(a, b) for a, b in zip(policy.state_dict().values(), loaded.state_dict().values()))
    obs = {
        "observation.images.image": torch.rand(3, 64, 64),
        "observation.images.image2": torch.rand(3, 64, 64),
        "observation.state": torch.rand(8),
        "task": "put the bowl on the stove",
    }
    batch = pre2(obs)
    assert (batch["observation.language.tokens"] > 1).sum() >= 5  # the tiny tokenizer read the prompt
    assert post2(loaded.predict_action_chunk(batch)).shape == (1, 10, 7)
