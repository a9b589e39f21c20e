"""The mixer registry (policies/smolmamba/mixers): every mixer is causal over the action positions, mixes them
or not as it says, trains on the tiny preset, saves, reloads, resumes bit-exactly and runs a capped rollout;
gru against a hand-written loop, conv's window, and the parameter counts at paper size."""

import inspect
import json
import math
import shutil

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from helpers.fake_env import FakeEnv, tiny_policy_inputs
from helpers.training import tiny_train_options
from typer.testing import CliRunner

from smolmamba_cli import experts as E
from smolmamba_cli.cli import app
from smolmamba_cli.commands.train import train_cmd
from smolmamba_cli.errors import UserError
from smolmamba_cli.policies.smolmamba import mixers
from smolmamba_cli.policies.smolmamba.mixers.conv import ConvMixerLayer
from smolmamba_cli.policies.smolmamba.mixers.gated_deltanet import gated_delta_rule
from smolmamba_cli.policies.smolmamba.mixers.gru import GRUMixerLayer
from smolmamba_cli.policies.smolmamba.mixers.mamba2 import Mamba2, ssd_scan
from smolmamba_cli.policies.smolmamba.mixers.mlstm import mlstm_parallel

MIXERS = mixers.MIXERS
B, CHUNK = 2, 50


# ------------------------------------------------------------------------------------------- the registry


def test_registry_names_labels_and_the_train_flag():
    assert MIXERS[:2] == ("attention", "mamba") and {"gru", "conv", "mlp", "none"} <= set(MIXERS)
    labels = [spec.label for spec in mixers.SPECS.values()]
    assert labels[:2] == ["B0", "M1"] and len(set(labels)) == len(labels)
    for name, spec in mixers.SPECS.items():
        assert E.mixer_name(name) == E.mixer_name(spec.label) == E.mixer_name(spec.label.lower()) == name
        assert E.label_of(name) == spec.label
    with pytest.raises(
        UserError,
        match=r"unknown mixer 'lstm' \(choose attention/B0, mamba/M1, mamba2/M2, gated-deltanet/GDN, mlstm, "
        r"gru, conv, mlp, none\)$",
    ):
        E.mixer_name("lstm")
    # `smva train --mixer`'s help is written out (no torch import for `smva runs`): it must name each mixer.
    flag_help = inspect.signature(train_cmd).parameters["mixer"].default.help
    assert all(name in flag_help for name in MIXERS), flag_help


@pytest.mark.parametrize("mixer", [m for m in MIXERS if mixers.SPECS[m].options])
def test_width_options_are_config_fields_checked_and_used(mixer):
    spec = mixers.SPECS[mixer]
    field = next(iter(spec.options))
    with pytest.raises(UserError, match=f"{field} must be positive"):
        E.make_config(mixer, "tiny", **{field: 0})
    wide = E.make_config(mixer, "tiny", **{field: 2 * getattr(E.make_config(mixer, "tiny"), field)})
    narrow = E.make_config(mixer, "tiny")
    count = lambda config: E.param_counts(E.make_policy(config, device="meta"))["trainable"]  # noqa: E731
    assert count(wide) > count(narrow)  # the option reaches the block


def test_paper_counts_of_every_mixer(tmp_path_factory, monkeypatch):
    """`smva params --preset paper --json`: B0 and M1 as in the paper, every other mixer its 8 blocks (sizes
    worked out by hand at width 720) in place of B0's 8 self-attention layers."""
    monkeypatch.setenv("SMVA_CACHE", str(tmp_path_factory.getbasetemp() / "smva-cache"))
    res = CliRunner().invoke(app, ["params", "--preset", "paper", "--json", "--no-flops"])  # FLOPs: test_flops
    assert res.exit_code == 0, res.output
    counts = json.loads(res.stdout)
    assert list(counts) == [spec.label for spec in mixers.SPECS.values()]
    d, self_attn = 720, 6_268_320
    per_layer = {  # each with its RMSNorm (d)
        "mamba": 3_319_920,
        # in_proj (z, x, B, C, dt of 30 heads), conv over x, B, C (kernel 4 + bias), dt_bias, A_log, D, gated
        # norm, out_proj
        "mamba2": d * (4 * d + 2 * 128 + 30) + (2 * d + 2 * 128) * 5 + 3 * 30 + 2 * d + 2 * d * d + d,
        # q, k (6 heads of 96), v and the output gate (6 x 192), o_proj, a and b (per head), 3 convs (kernel 4),
        # A_log, dt_bias, the output norm (192)
        "gated-deltanet": 2 * d * 576 + 3 * d * 1152 + 2 * d * 6 + (576 + 576 + 1152) * 4 + 12 + 192 + d,
        "mlstm": 5 * d * 896 + 2 * (d * 4 + 4) + 896 + d,  # q, k, v, o and out (4 heads of 224), 2 gates, norm
        "gru": 3 * (2 * d * d + 2 * d) + d,  # weights ih and hh, two biases, for 3 gates
        "conv": d * 4 * d + 2 * d * 4 + 2 * d + 2 * d * d + d,  # in_proj, depthwise conv (kernel 4), out_proj
        "mlp": d * 4 * d + 2 * d * d + d,  # in_proj (u and z), out_proj
        "none": 0,
    }
    assert (counts["B0"]["trainable"], counts["B0"]["total"]) == (99_880_992, 450_046_176)
    assert counts["M1"]["trainable"] == 76_293_792
    for label, c in counts.items():
        if c["mixer"] == "attention":
            continue
        change = 8 * (per_layer[c["mixer"]] - self_attn)
        assert (c["trainable"], c["total"]) == (99_880_992 + change, 450_046_176 + change), label
        n = 8 * per_layer[c["mixer"]]
        assert c["components"][c["mixer"]] == {"trainable": n, "total": n, "layers": 8}
        assert c["components"]["self_attn"]["layers"] == 0
        assert c["components"]["cross_attn"] == counts["B0"]["components"]["cross_attn"]


# ------------------------------------------------------------------------------------ one forward per mixer


def _stats():
    return {
        "observation.state": {"mean": torch.zeros(8), "std": torch.full((8,), 2.0)},
        "action": {"mean": torch.full((7,), 0.1), "std": torch.full((7,), 0.5)},
    }


@pytest.fixture(scope="module")
def models():
    """mixer -> (policy, preprocessed batch), tiny preset, eval mode."""
    g = torch.Generator().manual_seed(0)
    raw = {
        "observation.images.image": torch.rand(B, 3, 64, 64, generator=g),
        "observation.images.image2": torch.rand(B, 3, 64, 64, generator=g),
        "observation.state": torch.randn(B, 8, generator=g),
        "task": ["pick up the black bowl and place it on the plate", "open the middle drawer"],
        "action": torch.randn(B, CHUNK, 7, generator=g),
    }
    out = {}
    for m in MIXERS:
        config = E.make_config(m, "tiny", device="cpu")
        torch.manual_seed(0)
        policy = E.make_policy(config).eval()
        pre, _ = E.make_processors(config, _stats())
        out[m] = policy, pre(dict(raw))
    return out


def _position_losses(policy, batch, actions):
    """Per-position flow-matching losses (B, CHUNK, action dim) of the public training forward, fixed noise/time."""
    images, img_masks = policy.prepare_images(batch)
    inputs = (
        images,
        img_masks,
        batch["observation.language.tokens"],
        batch["observation.language.attention_mask"],
        policy.prepare_state(batch),
    )
    g = torch.Generator().manual_seed(2)
    noise, time = torch.randn(actions.shape, generator=g), torch.tensor([0.3, 0.8])
    with torch.no_grad():
        return policy.model.forward(*inputs, actions, noise=noise, time=time)


@pytest.mark.parametrize("mixer", MIXERS)
def test_causal_over_action_positions(models, mixer):
    """The loss at position t (a function of the velocity there) does not change when any action after t
    changes; for a mixer that mixes time, it does change when the action at t - 1 alone changes, for one
    that does not (mlp, none) no other position's does."""
    policy, batch = models[mixer]
    actions = policy.prepare_action(batch)
    base = _position_losses(policy, batch, actions)
    for t in (0, 9, 25, 48):
        later = actions.clone()
        later[:, t + 1 :] += torch.randn(later[:, t + 1 :].shape, generator=torch.Generator().manual_seed(t))
        changed = _position_losses(policy, batch, later)
        torch.testing.assert_close(changed[:, : t + 1], base[:, : t + 1], rtol=0, atol=1e-6)
        assert (changed[:, t + 1 :] - base[:, t + 1 :]).abs().amax(dim=(0, 2)).min() > 1e-5
    one = actions.clone()
    one[:, 30] += 1.0
    changed = _position_losses(policy, batch, one)
    torch.testing.assert_close(changed[:, :30], base[:, :30], rtol=0, atol=1e-6)
    if mixers.SPECS[mixer].mixes_time:
        assert (changed[:, 31] - base[:, 31]).abs().max() > 1e-5
    else:
        torch.testing.assert_close(changed[:, 31:], base[:, 31:], rtol=0, atol=1e-6)


def test_conv_sees_only_its_window():
    torch.manual_seed(0)
    layer = ConvMixerLayer(8, kernel=3, expand=2, dtype=torch.float64)
    x = torch.randn(2, 12, 8, dtype=torch.float64)
    x2 = x.clone()
    x2[:, 4] += 1.0
    d = (layer(x2) - layer(x)).abs().amax(dim=(0, 2))
    assert (d[:4] == 0).all() and (d[4:7] > 1e-6).all() and (d[7:] == 0).all()  # positions 4, 5, 6 only


@pytest.mark.parametrize("expand", [1, 2])
def test_gru_matches_a_hand_written_loop(expand):
    torch.manual_seed(0)
    d, L = 6, 11
    layer = GRUMixerLayer(d, expand=expand, dtype=torch.float64)
    with torch.no_grad():
        layer.norm.weight.uniform_(0.5, 1.5)
    x = torch.randn(3, L, d, dtype=torch.float64)
    gru = layer.mixer.gru
    w_ir, w_iz, w_in = gru.weight_ih_l0.chunk(3)
    w_hr, w_hz, w_hn = gru.weight_hh_l0.chunk(3)
    b_ir, b_iz, b_in = gru.bias_ih_l0.chunk(3)
    b_hr, b_hz, b_hn = gru.bias_hh_l0.chunk(3)
    with torch.no_grad():
        u = layer.norm(x)  # the pre-norm (lerobot's RMSNorm, in float32)
    h = x.new_zeros(3, expand * d)
    ys = []
    for t in range(L):
        r = torch.sigmoid(u[:, t] @ w_ir.T + b_ir + h @ w_hr.T + b_hr)
        z = torch.sigmoid(u[:, t] @ w_iz.T + b_iz + h @ w_hz.T + b_hz)
        n = torch.tanh(u[:, t] @ w_in.T + b_in + r * (h @ w_hn.T + b_hn))
        h = (1 - z) * n + z * h
        ys.append(h)
    y = torch.stack(ys, dim=1)
    if expand != 1:
        y = y @ layer.mixer.out_proj.weight.T
    with torch.no_grad():
        torch.testing.assert_close(layer(x), x + y, rtol=1e-12, atol=1e-12)


def _ssd_inputs(b=2, L=13, H=3, P=4, N=5, dtype=torch.float64):
    g = torch.Generator().manual_seed(0)
    return (
        torch.randn(b, L, H, P, generator=g, dtype=dtype),
        torch.rand(b, L, H, generator=g, dtype=dtype) * 0.5 + 0.01,
        -torch.rand(H, generator=g, dtype=dtype) * 2 - 0.1,
        torch.randn(b, L, N, generator=g, dtype=dtype),
        torch.randn(b, L, N, generator=g, dtype=dtype),
    )


def test_ssd_scan_is_the_recurrence():
    """The quadratic SSD form equals h_t = exp(dt_t A) h_{t-1} + dt_t x_t B_t^T, y_t = h_t C_t, in float64."""
    x, dt, A, B, C = _ssd_inputs()
    h = x.new_zeros(x.shape[0], x.shape[2], x.shape[3], B.shape[-1])  # (b, H, P, N)
    ys = []
    for t in range(x.shape[1]):
        decay = torch.exp(dt[:, t] * A)[..., None, None]
        h = decay * h + (dt[:, t, :, None] * x[:, t])[..., None] * B[:, t, None, None, :]
        ys.append((h * C[:, t, None, None, :]).sum(-1))
    torch.testing.assert_close(ssd_scan(x, dt, A, B, C), torch.stack(ys, dim=1), rtol=1e-12, atol=1e-12)


def test_ssd_scan_gradients_against_finite_differences():
    inputs = tuple(t.requires_grad_() for t in _ssd_inputs(b=1, L=6, H=2, P=2, N=3))
    assert torch.autograd.gradcheck(ssd_scan, inputs)


@pytest.mark.parametrize("direction", ["ours into transformers", "transformers into ours"])
def test_mamba2_matches_transformers_mamba2mixer(direction):
    """transformers' Mamba2Mixer (its torch path, n_groups 1) on the same weights, state dicts loading both ways."""
    from transformers import Mamba2Config
    from transformers.models.mamba2.modeling_mamba2 import Mamba2Mixer

    torch.manual_seed(0)
    d, n, p = 32, 16, 8
    ours = Mamba2(d, d_state=n, head_dim=p)
    config = Mamba2Config(
        hidden_size=d,
        state_size=n,
        conv_kernel=4,
        expand=2,
        head_dim=p,
        num_heads=2 * d // p,
        n_groups=1,
        use_bias=False,
        use_conv_bias=True,
        layer_norm_epsilon=1e-5,
        chunk_size=16,  # several chunks over 50 positions: their chunked scan against our one quadratic form
    )
    theirs = Mamba2Mixer(config, layer_idx=0)
    with torch.no_grad():  # random weights in every tensor, not the inits
        for t in [*ours.parameters(), *theirs.parameters()]:
            t.uniform_(-0.5, 0.5)
    if direction == "ours into transformers":
        theirs.load_state_dict(ours.state_dict())
    else:
        ours.load_state_dict(theirs.state_dict())
    x = torch.randn(2, CHUNK, d)
    with torch.no_grad():
        a, b = ours(x), theirs(x)
    assert (a - b).abs().max() <= 1e-5 * b.abs().max()


def _delta_inputs(b=2, L=CHUNK, H=3, dk=4, dv=6, dtype=torch.float32):
    g = torch.Generator().manual_seed(0)
    q, k = (F.normalize(torch.randn(b, L, H, dk, generator=g, dtype=dtype), dim=-1) for _ in range(2))
    return (
        q,
        k,
        torch.randn(b, L, H, dv, generator=g, dtype=dtype),
        -torch.rand(b, L, H, generator=g, dtype=dtype) * 0.5,  # log decays
        torch.rand(b, L, H, generator=g, dtype=dtype),
    )


def test_gated_delta_rule_matches_transformers_chunked_form():
    """Against transformers' torch_chunk_gated_delta_rule (Qwen3-Next; chunks of 16, its WY form), float32."""
    from transformers.models.qwen3_next.modeling_qwen3_next import torch_chunk_gated_delta_rule

    q, k, v, g, beta = _delta_inputs()
    theirs, _ = torch_chunk_gated_delta_rule(q, k, v, g, beta, chunk_size=16)
    ours = gated_delta_rule(q, k, v, g, beta)
    assert (ours - theirs).abs().max() <= 1e-5 * theirs.abs().max()


def test_gated_delta_rule_gradients_against_finite_differences():
    inputs = tuple(t.requires_grad_() for t in _delta_inputs(b=1, L=5, H=2, dk=3, dv=2, dtype=torch.float64))
    assert torch.autograd.gradcheck(gated_delta_rule, inputs)


def _mlstm_inputs(b=2, L=CHUNK, H=3, d=4, dtype=torch.float64):
    g = torch.Generator().manual_seed(0)
    q, k, v = (torch.randn(b, L, H, d, generator=g, dtype=dtype) for _ in range(3))
    return (
        q,
        k,
        v,
        2 * torch.randn(b, L, H, generator=g, dtype=dtype),
        2 + torch.randn(b, L, H, generator=g, dtype=dtype),
    )


def test_mlstm_parallel_form_is_the_stabilized_recurrence():
    """xLSTM's recurrent mLSTM, one position at a time with its stabilizer m_t (from m_0 = -inf), float64."""
    q, k, v, i_pre, f_pre = _mlstm_inputs()
    b, L, H, d = q.shape
    C, n = q.new_zeros(b, H, d, d), q.new_zeros(b, H, d)
    m = q.new_full((b, H), -math.inf)
    hs = []
    for t in range(L):
        log_f = F.logsigmoid(f_pre[:, t])
        m_new = torch.maximum(log_f + m, i_pre[:, t])
        f, i = torch.exp(log_f + m - m_new), torch.exp(i_pre[:, t] - m_new)
        kt = k[:, t] / math.sqrt(d)
        C = f[..., None, None] * C + i[..., None, None] * v[:, t, ..., :, None] * kt[..., None, :]
        n = f[..., None] * n + i[..., None] * kt
        m = m_new
        qn = (n * q[:, t]).sum(-1, keepdim=True).abs()
        hs.append((C @ q[:, t, ..., None])[..., 0] / torch.maximum(qn, torch.exp(-m)[..., None]))
    torch.testing.assert_close(mlstm_parallel(q, k, v, i_pre, f_pre), torch.stack(hs, dim=1), rtol=1e-10, atol=1e-12)


def test_mlstm_gradients_against_finite_differences():
    inputs = tuple(t.requires_grad_() for t in _mlstm_inputs(b=1, L=5, H=2, d=3))
    assert torch.autograd.gradcheck(mlstm_parallel, inputs)


# ------------------------------------------------------------------------ train, save, reload, resume, roll out


class _Envs:
    """Stands in for the simulator: FakeEnvs of the right count, and the observations the policy reads."""

    @staticmethod
    def policy_inputs(observations, language):
        return tiny_policy_inputs(len(observations), language, sum(obs["trial"] for obs in observations))


@pytest.mark.slow
@pytest.mark.parametrize("mixer", MIXERS)
def test_trains_saves_reloads_resumes_bit_exactly_and_rolls_out(mixer, tiny_root, tmp_path, monkeypatch):
    from smolmamba_cli.evaluation import rollout
    from smolmamba_cli.evaluation.rollout import ChunkPolicy
    from smolmamba_cli.libero.suites import Task
    from smolmamba_cli.results.store import Store
    from smolmamba_cli.training.log import read_log
    from smolmamba_cli.training.train import train

    opts = dict(mixer=mixer, steps=4, save_every=2)
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    full = train(tiny_train_options(tmp_path / "a", tiny_root, **opts))
    (run,) = Store(tmp_path / "a" / "r.db").runs()
    assert (run.label, run.mixer, run.status, run.steps) == (E.LABELS[mixer], mixer, "done", 4)
    losses = [r["loss"] for r in read_log(full.output_dir)]
    assert len(losses) == 4 and all(math.isfinite(x) for x in losses)

    # The run killed after its step-2 checkpoint, then resumed: the same losses and weights, bit for bit.
    cut = tmp_path / "b" / "out"
    shutil.copytree(full.output_dir, cut, symlinks=True)
    shutil.rmtree(cut / "checkpoints" / "000004")
    (cut / "checkpoints" / "last").unlink()
    (cut / "checkpoints" / "last").symlink_to("000002")
    (cut / "train_log.jsonl").write_text("\n".join((cut / "train_log.jsonl").read_text().splitlines()[:2]) + "\n")
    resumed = train(tiny_train_options(tmp_path / "b", tiny_root, resume=True, **opts))
    assert [r["loss"] for r in read_log(resumed.output_dir)] == losses
    policy, pre, post, info = E.load_pretrained(full.checkpoint)
    sd_a, sd_b = policy.state_dict(), E.load_pretrained(resumed.checkpoint)[0].state_dict()
    assert sd_a.keys() == sd_b.keys() and all(torch.equal(sd_a[k], sd_b[k]) for k in sd_a)
    assert policy.config.temporal_mixer == info["mixer"] == mixer
    assert E.param_counts(policy)["trainable"] == run.trainable_params
    kinds = {type(layer).__name__ for layer in policy.model.vlm_with_expert.lm_expert.layers}
    spec = mixers.SPECS[mixer]
    assert (spec.layer is None) == (kinds == {"LlamaDecoderLayer"}) and (
        spec.layer is None or spec.layer.__name__ in kinds
    )

    # A capped rollout of the reloaded checkpoint (fake envs stand in for the simulator): chunk actions, run.
    monkeypatch.setattr(rollout, "policy_inputs", _Envs.policy_inputs)
    envs = [FakeEnv(), FakeEnv()]
    task = Task("libero_goal", 0, "open_the_middle_drawer_of_the_cabinet", "open the middle drawer of the cabinet")
    results = rollout.run_trials(envs, ChunkPolicy(policy, pre, post), task, [0, 1], 2, max_steps=5, model=run.label)
    assert [(r.trial, r.steps, r.policy_calls, r.error) for r in results] == [(0, 5, 3, None), (1, 5, 3, None)]
    acts = np.stack([a for env in envs for a in env.actions])
    assert acts.shape == (10, 7) and np.isfinite(acts).all() and acts.std() > 0


@pytest.mark.parametrize("form", ["parallel", "recurrent"])
def test_mlstm_matches_the_xlstm_package(form):
    """Our mLSTM core against the xlstm package's native PyTorch mLSTM (xlstm.blocks.mlstm.backends: no
    triton, no CUDA), float64, random inputs. The mapping: our q, k, v (b, L, H, d) are its queries, keys and
    values (B, NH, S, DH), heads first; our input and forget gate pre-activations (b, L, H) its igate_preact
    and fgate_preact (B, NH, S, 1), per head, with the same activations (exp input gate, log-sigmoid forget
    gate), key scaling 1/sqrt(d) and normalizer max(|n^T q|, exp(-m)). It adds eps (default 1e-6) to the
    normalizer, which we do not: eps=0 here. Its recurrence starts from m = 0, ours from -inf; the stabilizer
    cancels in h, so both equal C q / max(|n^T q|, 1) of the unstabilized state."""
    backends = pytest.importorskip("xlstm.blocks.mlstm.backends")
    q, k, v, i_pre, f_pre = _mlstm_inputs()
    b, L, H, d = q.shape
    heads = [t.transpose(1, 2).contiguous() for t in (q, k, v)]
    gates = [t.transpose(1, 2)[..., None].contiguous() for t in (i_pre, f_pre)]
    if form == "parallel":
        theirs = backends.parallel_stabilized_simple(*heads, *gates, eps=0.0)
    else:
        c, n, m = q.new_zeros(b, H, d, d), q.new_zeros(b, H, d, 1), q.new_zeros(b, H, 1, 1)
        steps = []
        for t in range(L):
            step = [x[:, :, t : t + 1].clone() for x in (*heads, *gates)]  # it squeezes q, k, v in place
            h, (c, n, m) = backends.recurrent_step_stabilized_simple(c, n, m, *step, eps=0.0)
            steps.append(h)
        theirs = torch.cat(steps, dim=2)
    torch.testing.assert_close(mlstm_parallel(q, k, v, i_pre, f_pre), theirs.transpose(1, 2), rtol=1e-10, atol=1e-12)
