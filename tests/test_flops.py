"""experts.flops: one policy call's FLOPs, the VLM prefix and the expert's denoising steps apart, on tiny B0/M1;
and `smva params`' flops."""

import json

import pytest
import torch
from typer.testing import CliRunner

from smolmamba_cli import experts
from smolmamba_cli.cli import app
from smolmamba_cli.evaluation.rollout import ChunkPolicy
from smolmamba_cli.experts.flops import INSTRUCTION, CallFlops, _counter, architecture_flops, call_flops

STATS = {
    "observation.state": {"mean": torch.zeros(8), "std": torch.ones(8)},
    "action": {"mean": torch.zeros(7), "std": torch.full((7,), 0.3)},
}


def _chunk_policy(mixer: str, **overrides) -> ChunkPolicy:
    torch.manual_seed(0)
    config = experts.make_config(mixer, "tiny", device="cpu", **overrides)
    pre, post = experts.make_processors(config, STATS)
    return ChunkPolicy(experts.make_policy(config, device="cpu").eval(), pre, post)


def _observation(seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {
        "observation.images.image": torch.rand(1, 3, 256, 256, generator=g),
        "observation.images.image2": torch.rand(1, 3, 256, 256, generator=g),
        "observation.state": torch.randn(1, 8, generator=g),
        "task": [INSTRUCTION],
    }


@pytest.fixture(scope="module")
def tiny():
    """{mixer: (ChunkPolicy, its CallFlops on one observation)} for tiny B0 and M1."""
    out = {}
    for mixer in ("attention", "mamba"):
        policy = _chunk_policy(mixer)
        out[mixer] = (policy, call_flops(policy, _observation(), torch.randn(1, *policy.noise_shape)))
    return out


def test_call_is_prefix_plus_expert_and_m1_differs_from_b0_in_the_expert_only(tiny):
    b0, m1 = tiny["attention"][1], tiny["mamba"][1]
    for f in (b0, m1):
        assert isinstance(f, CallFlops) and f.prefix > 0 and f.expert > 0
        assert f.total == f.prefix + f.expert
    assert b0.prefix == m1.prefix  # the same VLM and observation
    assert m1.expert < b0.expert  # Mamba blocks in place of the 8 (here 2) self-attention layers


def test_expert_flops_are_linear_in_the_denoising_steps(tiny):
    policy, ten = tiny["mamba"]
    config = policy.policy.config
    assert config.num_steps == 10
    config.num_steps = 2  # sample_actions reads it at each call
    try:
        two = call_flops(policy, _observation(), torch.zeros(1, *policy.noise_shape))
    finally:
        config.num_steps = 10
    assert two.prefix == ten.prefix
    assert ten.expert == 5 * two.expert


def test_counting_leaves_the_policy_as_it_was(tiny):
    policy, _ = tiny["mamba"]
    obs, noise = _observation(1), torch.randn(1, *policy.noise_shape)
    before = policy(obs, noise)
    call_flops(policy, obs, noise)
    assert "denoise_step" not in vars(policy.policy.model)  # the counting wrapper is gone
    assert (policy(obs, noise) == before).all()
    model = policy.policy.model
    wrapper = model.denoise_step  # another tool's wrapper (a bound method as instance attribute) survives a count
    model.denoise_step = wrapper
    try:
        call_flops(policy, obs, noise)
        assert vars(model)["denoise_step"] is wrapper
    finally:
        del model.denoise_step
    with pytest.raises(ValueError, match="one observation"):
        call_flops(policy, obs, torch.zeros(2, *policy.noise_shape))


def test_architecture_count_equals_a_real_forward(tiny):
    # architecture_flops runs no counted kernel, zero weights, one step times num_steps: the same count.
    for mixer, (policy, real) in tiny.items():
        assert architecture_flops(policy.policy.config) == real, mixer


def test_cpu_attention_kernel_is_counted():
    q = torch.randn(1, 2, 10, 8)
    counter = _counter()
    with counter:
        torch.nn.functional.scaled_dot_product_attention(q, q, q)
    assert counter.get_total_flops() == 2 * (2 * 2 * 10 * 8 * 10)  # QK^T and AV, 2 FLOPs a multiply-add


def test_params_json_flops(tiny, monkeypatch):
    from smolmamba_cli.experts import factory

    monkeypatch.setattr(factory, "LABELS", {"attention": "B0", "mamba": "M1"})  # two mixers: seconds, not a minute
    res = CliRunner().invoke(app, ["params", "--preset", "tiny", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    flops = out.pop("flops")
    assert list(flops) == list(out) == ["B0", "M1"]  # every model, in the same order
    assert flops["B0"] == tiny["attention"][1].as_dict() and flops["M1"] == tiny["mamba"][1].as_dict()
    res = CliRunner().invoke(app, ["params", "--preset", "tiny", "--json", "--no-flops"])
    assert res.exit_code == 0 and "flops" not in json.loads(res.stdout)
