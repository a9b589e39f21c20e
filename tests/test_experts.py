"""B0 (attention) and M1 (Mamba) action experts at the tiny preset: causality, KV cache, gradients,
training, checkpoints, action selection, API errors."""

import json
import shutil

import pytest
import torch

from smolmamba_cli import experts as E
from smolmamba_cli.errors import UserError
from smolmamba_cli.experts.tiny_backbone import build_tiny_backbone
from smolmamba_cli.policies.smolmamba import MambaMixerLayer, SmolMambaConfig, SmolMambaPolicy

MIXERS = ("attention", "mamba")
B = 2
CHUNK = 50


def _stats():
    return {
        "observation.state": {
            "mean": torch.zeros(8),
            "std": torch.full((8,), 2.0),
            "min": -torch.ones(8),
            "max": torch.ones(8),
        },
        "action": {
            "mean": torch.full((7,), 0.1),
            "std": torch.full((7,), 0.5),
            "min": -torch.ones(7),
            "max": torch.ones(7),
        },
    }


def _raw_batch(seed=0, with_action=True):
    g = torch.Generator().manual_seed(seed)
    batch = {
        "observation.images.image": torch.rand(B, 3, 256, 256, generator=g),
        "observation.images.image2": torch.rand(B, 3, 256, 256, generator=g),
        "observation.state": torch.randn(B, 8, generator=g),
        # Different lengths: the language tokens are padded, which the masks must handle.
        "task": ["pick up the black bowl and place it on the plate", "open the middle drawer"],
    }
    if with_action:
        batch["action"] = torch.randn(B, CHUNK, 7, generator=g)
    return batch


@pytest.fixture(scope="module")
def backbone(tmp_path_factory):
    return build_tiny_backbone(tmp_path_factory.mktemp("smva") / "tiny")


@pytest.fixture(scope="module")
def configs(backbone):
    return {m: E.make_config(m, "tiny", vlm=str(backbone), device="cpu") for m in MIXERS}


@pytest.fixture(scope="module")
def policies(configs):
    out = {}
    for m in MIXERS:
        torch.manual_seed(0)
        out[m] = E.make_policy(configs[m]).eval()
    return out


@pytest.fixture(scope="module")
def batch(configs):
    pre, _ = E.make_processors(configs["attention"], _stats())
    return pre(_raw_batch())


def _inputs(policy, batch):
    images, img_masks = policy.prepare_images(batch)
    return (
        images,
        img_masks,
        batch["observation.language.tokens"],
        batch["observation.language.attention_mask"],
        policy.prepare_state(batch),
    )


def _velocity_full(model, inputs, x_t, t):
    """v(x_t, t) from one uncached forward over [prefix, suffix] (the training computation)."""
    from lerobot.policies.common.vla_utils import make_att_2d_masks

    images, img_masks, tokens, masks, state = inputs
    prefix, prefix_pad, prefix_att = model.embed_prefix(images, img_masks, tokens, masks, state=state)
    suffix, suffix_pad, suffix_att = model.embed_suffix(x_t, t)
    pad = torch.cat([prefix_pad, suffix_pad], dim=1)
    att = torch.cat([prefix_att, suffix_att], dim=1)
    (_, out), _ = model.vlm_with_expert.forward(
        attention_mask=make_att_2d_masks(pad, att),
        position_ids=torch.cumsum(pad, dim=1) - 1,
        past_key_values=None,
        inputs_embeds=[prefix, suffix],
        use_cache=False,
    )
    return model.action_out_proj(out[:, -CHUNK:].float())


def _prefill(model, inputs):
    from lerobot.policies.common.vla_utils import make_att_2d_masks

    images, img_masks, tokens, masks, state = inputs
    prefix, prefix_pad, prefix_att = model.embed_prefix(images, img_masks, tokens, masks, state=state)
    _, cache = model.vlm_with_expert.forward(
        attention_mask=make_att_2d_masks(prefix_pad, prefix_att),
        position_ids=torch.cumsum(prefix_pad, dim=1) - 1,
        past_key_values=None,
        inputs_embeds=[prefix, None],
        use_cache=True,
    )
    return prefix_pad, cache


def _x_t(seed=1):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(B, CHUNK, 32, generator=g), torch.tensor([0.3, 0.8])


# ------------------------------------------------------------------------------------------ structure


def test_structure(policies, configs):
    assert configs["attention"].type == "smolmamba" and isinstance(configs["mamba"], SmolMambaConfig)
    b0 = policies["attention"].model.vlm_with_expert
    m1 = policies["mamba"].model.vlm_with_expert
    assert type(b0).__name__ == "SmolVLMWithExpertModel"
    assert type(m1).__name__ == "SmolVLMWithMixerExpertModel"
    kinds = [type(layer).__name__ for layer in m1.lm_expert.layers]
    assert kinds == ["MambaMixerLayer", "LlamaDecoderLayer", "MambaMixerLayer", "LlamaDecoderLayer"]
    assert m1.mixer_layers == {0: 0, 2: 2}
    assert not any(isinstance(layer, MambaMixerLayer) for layer in b0.lm_expert.layers)


def test_param_counts(policies):
    c0, c1 = E.param_counts(policies["attention"]), E.param_counts(policies["mamba"])
    for c in (c0, c1):
        assert sum(v["total"] for v in c["components"].values()) == c["total"]
        assert sum(v["trainable"] for v in c["components"].values()) == c["trainable"]
    assert c1["components"]["mamba"]["layers"] == 2 and c1["components"]["self_attn"]["layers"] == 0
    assert c0["components"]["cross_attn"] == c1["components"]["cross_attn"]
    sa, mb = c0["components"]["self_attn"]["total"], c1["components"]["mamba"]["total"]
    assert c0["trainable"] - c1["trainable"] == sa - mb > 0
    assert c0["components"]["vlm"]["trainable"] == 0


@pytest.mark.parametrize("mixer", MIXERS)
def test_only_expert_and_projections_train(policies, mixer):
    trainable = {n for n, p in policies[mixer].named_parameters() if p.requires_grad}
    allowed = (
        "model.vlm_with_expert.lm_expert.",
        "model.state_proj.",
        "model.action_in_proj.",
        "model.action_out_proj.",
        "model.action_time_mlp_in.",
        "model.action_time_mlp_out.",
    )
    assert trainable and all(n.startswith(allowed) for n in trainable)
    assert not any(p.requires_grad for p in policies[mixer].model.vlm_with_expert.vlm.parameters())
    assert all(p.requires_grad for p in policies[mixer].model.vlm_with_expert.lm_expert.parameters())
    assert "model.state_proj.weight" in trainable


def test_state_proj_follows_config(backbone):
    cfg = E.make_config("mamba", "tiny", vlm=str(backbone), device="cpu", train_state_proj=False)
    policy = E.make_policy(cfg)
    assert not policy.model.state_proj.weight.requires_grad
    assert policy.model.action_in_proj.weight.requires_grad


# ------------------------------------------------------------------------------------ computation


@pytest.mark.parametrize("mixer", MIXERS)
def test_causal_over_action_positions(policies, batch, mixer):
    model = policies[mixer].model
    inputs = _inputs(policies[mixer], batch)
    x_t, t = _x_t()
    j = 20
    x2 = x_t.clone()
    x2[:, j] += 1.0
    with torch.no_grad():
        v1, v2 = _velocity_full(model, inputs, x_t, t), _velocity_full(model, inputs, x2, t)
    torch.testing.assert_close(v1[:, :j], v2[:, :j], rtol=0, atol=1e-6)
    assert (v1[:, j] - v2[:, j]).abs().max() > 1e-4  # position j itself does see the change
    assert (v1[:, j + 1 :] - v2[:, j + 1 :]).abs().max() > 1e-4


@pytest.mark.parametrize("mixer", MIXERS)
def test_training_forward_loss_is_causal(policies, batch, mixer):
    """Through the public training forward: changing the action at position j leaves earlier losses."""
    model = policies[mixer].model
    inputs = _inputs(policies[mixer], batch)
    actions = policies[mixer].prepare_action(batch)
    noise, t = _x_t(seed=2)
    j = 31
    a2 = actions.clone()
    a2[:, j] += 0.5
    with torch.no_grad():
        l1 = model.forward(*inputs, actions, noise=noise, time=t)
        l2 = model.forward(*inputs, a2, noise=noise, time=t)
    assert l1.shape == (B, CHUNK, 32)
    torch.testing.assert_close(l1[:, :j], l2[:, :j], rtol=0, atol=1e-6)
    assert (l1[:, j:] - l2[:, j:]).abs().max() > 1e-4


@pytest.mark.parametrize("mixer", MIXERS)
def test_cached_denoising_equals_uncached(policies, batch, mixer):
    model = policies[mixer].model
    inputs = _inputs(policies[mixer], batch)
    x_t, t = _x_t()
    with torch.no_grad():
        full = _velocity_full(model, inputs, x_t, t)
        prefix_pad, cache = _prefill(model, inputs)
        first = model.denoise_step(prefix_pad_masks=prefix_pad, past_key_values=cache, x_t=x_t, timestep=t)
        # the cache is cropped back to the prefix after each step: a second step gives the same result
        again = model.denoise_step(prefix_pad_masks=prefix_pad, past_key_values=cache, x_t=x_t, timestep=t)
    torch.testing.assert_close(first, full, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(again, first, rtol=0, atol=0)


def test_prefix_kv_cache_same_as_b0(policies, configs, batch):
    """Given the same VLM (and state projection), M1's prefix KV cache equals B0's at every layer."""
    b0 = policies["attention"]
    torch.manual_seed(123)
    m1 = E.make_policy(configs["mamba"]).eval()
    m1.model.vlm_with_expert.vlm.load_state_dict(b0.model.vlm_with_expert.vlm.state_dict())
    m1.model.state_proj.load_state_dict(b0.model.state_proj.state_dict())
    with torch.no_grad():
        _, c0 = _prefill(b0.model, _inputs(b0, batch))
        _, c1 = _prefill(m1.model, _inputs(m1, batch))
    assert len(c0.layers) == len(c1.layers) == b0.model.vlm_with_expert.num_vlm_layers
    for l0, l1 in zip(c0.layers, c1.layers, strict=True):
        assert torch.equal(l0.keys, l1.keys) and torch.equal(l0.values, l1.values)


@pytest.mark.parametrize("mixer", MIXERS)
def test_adamw_lowers_the_loss(configs, batch, mixer):
    torch.manual_seed(0)
    policy = E.make_policy(configs[mixer])
    policy.train()
    noise, t = _x_t(seed=3)
    params = [p for p in policy.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-3, betas=(0.9, 0.95))
    losses = []
    for _ in range(6):
        loss, info = policy.forward(dict(batch), noise=noise, time=t)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.8 * losses[0], losses
    grads = [p.grad for p in policy.model.vlm_with_expert.lm_expert.parameters()]
    assert all(g is not None for g in grads)


@pytest.mark.parametrize("mixer", MIXERS)
def test_predict_action_chunk_shape(policies, batch, mixer):
    actions = policies[mixer].predict_action_chunk(dict(batch))
    assert actions.shape == (B, CHUNK, 7) and torch.isfinite(actions).all()


@pytest.mark.parametrize("mixer", MIXERS)
def test_select_action_with_n_action_steps(policies, backbone, batch, mixer, monkeypatch):
    cfg = E.make_config(mixer, "tiny", vlm=str(backbone), device="cpu", n_action_steps=5, num_steps=3)
    policy = E.make_policy(cfg)
    policy.load_state_dict(policies[mixer].state_dict())
    policy.eval()
    noise = torch.randn(B, CHUNK, 32, generator=torch.Generator().manual_seed(4))
    chunk = policy.predict_action_chunk(dict(batch), noise=noise)
    calls = []
    orig = policy.model.sample_actions
    monkeypatch.setattr(policy.model, "sample_actions", lambda *a, **k: calls.append(1) or orig(*a, **k))
    policy.reset()
    got = [policy.select_action(dict(batch), noise=noise) for _ in range(7)]
    assert len(calls) == 2  # a new chunk after every 5 actions
    assert all(a.shape == (B, 7) for a in got)
    torch.testing.assert_close(torch.stack(got[:5], dim=1), chunk[:, :5], rtol=0, atol=0)


# ------------------------------------------------------------------------------------- checkpoints


@pytest.mark.parametrize("mixer", MIXERS)
def test_save_load_round_trip(policies, configs, mixer, tmp_path):
    policy = policies[mixer]
    pre, post = E.make_processors(configs[mixer], _stats())
    out = tmp_path / "run"
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    E.save_pretrained(ckpt, policy, pre, post, {"seed": 7, "dataset": "tiny"})
    for f in (
        "config.json",
        "model.safetensors",
        "policy_preprocessor.json",
        "policy_postprocessor.json",
        "smva_run.json",
    ):
        assert (ckpt / f).is_file(), f
    assert json.loads((ckpt / "config.json").read_text())["type"] == "smolmamba"
    assert json.loads((ckpt / "config.json").read_text())["temporal_mixer"] == mixer
    policy2, pre2, post2, info = E.load_pretrained(out)  # a training output dir resolves to the checkpoint
    assert isinstance(policy2, SmolMambaPolicy) and not policy2.training
    assert info == {
        "seed": 7,
        "dataset": "tiny",
        "mixer": mixer,
        "label": E.label_of(mixer),
        "vlm_model_name": configs[mixer].vlm_model_name,
        "family": "smolvla",  # the policy family (issue 33): SmolVLA's, as against pi0/pi0.5
    }
    noise = torch.randn(B, CHUNK, 32, generator=torch.Generator().manual_seed(5))
    raw = _raw_batch(seed=9, with_action=False)
    a1 = post(policy.predict_action_chunk(pre(dict(raw)), noise=noise))
    a2 = post2(policy2.predict_action_chunk(pre2(dict(raw)), noise=noise))
    assert torch.equal(a1, a2)
    sd1, sd2 = policy.state_dict(), policy2.state_dict()
    assert sd1.keys() == sd2.keys() and all(torch.equal(sd1[k], sd2[k]) for k in sd1)


def test_load_without_original_backbone(tmp_path):
    """The checkpoint keeps the VLM's config/tokenizer: it loads after the backbone dir is gone."""
    bb = build_tiny_backbone(tmp_path / "gone")
    cfg = E.make_config("mamba", "tiny", vlm=str(bb), device="cpu")
    torch.manual_seed(0)
    policy = E.make_policy(cfg).eval()
    pre, post = E.make_processors(cfg, _stats())
    E.save_pretrained(tmp_path / "ck", policy, pre, post, {})
    shutil.rmtree(bb)
    policy2, pre2, post2, _ = E.load_pretrained(tmp_path / "ck")
    assert policy2.config.vlm_model_name == str(tmp_path / "ck" / E.BACKBONE_SUBDIR)
    noise = torch.randn(B, CHUNK, 32, generator=torch.Generator().manual_seed(6))
    raw = _raw_batch(seed=2, with_action=False)
    a1 = post(policy.predict_action_chunk(pre(dict(raw)), noise=noise))  # tokenizer loaded before removal
    a2 = post2(policy2.predict_action_chunk(pre2(dict(raw)), noise=noise))
    assert torch.equal(a1, a2)


def test_resolve_checkpoint_and_errors(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        E.load_pretrained(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="no checkpoint"):
        E.resolve_checkpoint(tmp_path / "empty")
    ck = tmp_path / "out" / "checkpoints" / "last" / "pretrained_model"
    ck.mkdir(parents=True)
    (ck / "config.json").write_text("{not json")
    (ck / "model.safetensors").write_bytes(b"")
    assert E.resolve_checkpoint(tmp_path / "out") == ck
    assert E.resolve_checkpoint(ck.parent) == ck
    assert E.resolve_checkpoint(ck) == ck
    with pytest.raises(UserError) as exc:
        E.load_pretrained(tmp_path / "out")
    assert "\n" not in str(exc.value)


def test_make_config_errors_and_presets(backbone):
    with pytest.raises(UserError):
        E.make_config("lstm", "tiny", vlm=str(backbone))
    with pytest.raises(UserError):
        E.make_config("mamba", "huge")
    with pytest.raises(UserError):
        E.make_config("mamba", "tiny", vlm=str(backbone), no_such_field=1)
    with pytest.raises(UserError):
        E.make_config("mamba", "tiny", vlm=str(backbone), n_action_steps=60)
    paper = E.make_config("M1", "paper")
    assert paper.temporal_mixer == "mamba" and paper.vlm_model_name == E.PAPER_VLM and paper.load_vlm_weights
    assert paper.chunk_size == 50 and paper.resize_imgs_with_padding == (512, 512)
    assert E.make_config("B0", "paper", vlm="/some/dir").vlm_model_name == "/some/dir"
    assert set(paper.input_features) == {"observation.images.image", "observation.images.image2", "observation.state"}
    assert paper.output_features["action"].shape == (7,)
    assert set(E.LIBERO_FEATURES) == set(paper.input_features) | {"action"}
    with pytest.raises(ValueError):
        SmolMambaConfig(temporal_mixer="rnn")


def test_load_keeps_saved_dtypes(configs, tmp_path):
    """A checkpoint trained with a bf16 VLM and expert (what load_vlm_weights=True gives with
    transformers 5) loads with the same dtypes, although loading builds the VLM without its weights."""
    torch.manual_seed(0)
    policy = E.make_policy(configs["mamba"]).eval()
    vwe = policy.model.vlm_with_expert
    vwe.vlm.to(torch.bfloat16)
    for name, p in vwe.lm_expert.named_parameters():
        if not name.endswith(("A_log", ".D")):
            p.data = p.data.to(torch.bfloat16)
    pre, post = E.make_processors(configs["mamba"], _stats())
    E.save_pretrained(tmp_path / "ck", policy, pre, post, {})
    policy2, pre2, post2, _ = E.load_pretrained(tmp_path / "ck")
    dtypes = lambda p: {n: t.dtype for n, t in p.state_dict().items()}  # noqa: E731
    assert dtypes(policy2) == dtypes(policy)
    assert policy2.model.vlm_with_expert.lm_expert.layers[0].mixer.A_log.dtype == torch.float32
    noise = torch.randn(B, CHUNK, 32, generator=torch.Generator().manual_seed(8))
    raw = _raw_batch(seed=3, with_action=False)
    assert torch.equal(
        post(policy.predict_action_chunk(pre(dict(raw)), noise=noise)),
        post2(policy2.predict_action_chunk(pre2(dict(raw)), noise=noise)),
    )
