"""`--precision lerobot` is lerobot-train's training step for SmolVLA, bit for bit (CPU, tiny backbone),
with a random backbone (all fp32) and with pretrained VLM weights (lerobot then builds a bf16 expert);
fp32 and bf16-mixed store fp32 trainable weights, bf16-mixed runs under autocast."""

import dataclasses
import shutil

import pytest
import torch
from accelerate.state import AcceleratorState

from smolmamba_cli import experts
from smolmamba_cli.errors import UserError
from smolmamba_cli.experts.tiny_backbone import build_tiny_backbone
from smolmamba_cli.training import precision
from smolmamba_cli.training.train import make_accelerator, to_policy_batch, update

B = 2


@pytest.fixture(autouse=True)
def fresh_accelerate_state():
    # accelerate keeps one process-wide state; each test builds accelerators of its own precision.
    AcceleratorState._reset_state(reset_partial_state=True)
    yield
    AcceleratorState._reset_state(reset_partial_state=True)


@pytest.fixture(scope="module")
def pretrained_backbone(tmp_path_factory):
    """The tiny backbone with saved (random) weights: lerobot loads such a VLM in bf16, like SmolVLM2."""
    from transformers import AutoConfig, SmolVLMForConditionalGeneration

    d = tmp_path_factory.mktemp("pretrained") / "vlm"
    shutil.copytree(build_tiny_backbone(), d)
    torch.manual_seed(0)
    SmolVLMForConditionalGeneration(AutoConfig.from_pretrained(d)).save_pretrained(d)
    return d


def _config(vlm=None):
    overrides = {"device": "cpu"}
    if vlm is not None:
        overrides.update(vlm_model_name=str(vlm), load_vlm_weights=True)
    return experts.make_config("attention", "tiny", **overrides)


def _batch(config):
    g = torch.Generator().manual_seed(3)
    raw = {
        "observation.images.image": torch.rand(B, 3, 256, 256, generator=g),
        "observation.images.image2": torch.rand(B, 3, 256, 256, generator=g),
        "observation.state": torch.randn(B, 8, generator=g),
        "action": torch.randn(B, 50, 7, generator=g),
        "action_is_pad": torch.zeros(B, 50, dtype=torch.bool),
        "task": ["put the bowl on the plate"] * B,
    }
    stats = {
        "observation.state": {"mean": torch.zeros(8), "std": torch.ones(8)},
        "action": {"mean": torch.zeros(7), "std": torch.ones(7)},
    }
    pre, _ = experts.make_processors(config, stats)
    return to_policy_batch(raw, pre)


def _record_grads(policy) -> dict:
    grads = {}
    for name, p in policy.named_parameters():
        if p.requires_grad:
            p.register_post_accumulate_grad_hook(lambda t, name=name: grads.__setitem__(name, t.grad.clone()))
    return grads


def _smva_step(config, batch, mode):
    """One step the way smva's trainer sets it up (train._setup) and takes it (train.update)."""
    torch.manual_seed(0)
    policy = precision.apply(experts.make_policy(config, "cpu"), mode)
    policy.train()
    acc = make_accelerator(mode)
    opt = config.get_optimizer_preset().build([q for q in policy.parameters() if q.requires_grad])
    sched = config.get_scheduler_preset().build(opt, 100)
    policy, opt, sched = acc.prepare(policy, opt, sched)
    grads = _record_grads(policy)
    torch.manual_seed(1)  # flow-matching noise and time
    loss, _ = update(policy, dict(batch), opt, sched, acc, config.get_optimizer_preset().grad_clip_norm)
    return policy, float(loss), grads, acc


def _lerobot_step(config, batch):
    """One step of lerobot-train: its Accelerator choice, optimizer/scheduler presets and `update_policy`."""
    from accelerate import Accelerator
    from accelerate.utils import DistributedDataParallelKwargs
    from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy
    from lerobot.scripts.lerobot_train import update_policy
    from lerobot.utils.logging_utils import AverageMeter, MetricsTracker

    cfg = SmolVLAConfig(**{f.name: getattr(config, f.name) for f in dataclasses.fields(SmolVLAConfig) if f.init})
    # lerobot_train.train: mixed precision from the config's `dtype`, else `use_amp` (SmolVLA: neither).
    assert not hasattr(cfg, "dtype") and not cfg.use_amp
    acc = Accelerator(
        step_scheduler_with_optimizer=False,
        mixed_precision=None,
        cpu=True,
        kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=True)],
    )
    torch.manual_seed(0)
    with experts.factory.quiet():
        policy = SmolVLAPolicy(cfg).to(cfg.device)
    opt = cfg.get_optimizer_preset().build(policy.get_optim_params())
    sched = cfg.get_scheduler_preset().build(opt, 100)
    policy, opt, sched = acc.prepare(policy, opt, sched)
    grads = _record_grads(policy)
    metrics = MetricsTracker(
        B,
        10,
        1,
        {
            "loss": AverageMeter("loss", ":.3f"),
            "grad_norm": AverageMeter("g", ":.3f"),
            "lr": AverageMeter("lr", ":.1e"),
            "update_s": AverageMeter("s", ":.3f"),
        },
    )
    torch.manual_seed(1)
    metrics, _ = update_policy(
        metrics, policy, dict(batch), opt, cfg.get_optimizer_preset().grad_clip_norm, acc, lr_scheduler=sched
    )
    return policy, metrics.loss.val, grads


def _assert_same_step(config):
    batch = _batch(config)
    ours, our_loss, our_grads, _ = _smva_step(config, batch, "lerobot")
    AcceleratorState._reset_state(reset_partial_state=True)
    theirs, their_loss, their_grads = _lerobot_step(config, batch)
    assert our_loss == their_loss
    assert our_grads.keys() == their_grads.keys() and our_grads
    for name, g in our_grads.items():
        assert torch.equal(g, their_grads[name]), name
    theirs_after = theirs.state_dict()
    for name, t in ours.state_dict().items():  # weights after AdamW
        assert t.dtype == theirs_after[name].dtype and torch.equal(t, theirs_after[name]), name
    return ours


def test_lerobot_precision_is_lerobot_train_step_random_backbone():
    policy = _assert_same_step(_config())
    assert precision.param_dtypes(policy)["trainable"].keys() == {"float32"}


def test_lerobot_precision_is_lerobot_train_step_pretrained_backbone(pretrained_backbone):
    policy = _assert_same_step(_config(pretrained_backbone))
    dtypes = precision.param_dtypes(policy)
    # lerobot's expert in bf16 (from the VLM's loaded text config), the projections in fp32
    assert set(dtypes["trainable"]) == {"bfloat16", "float32"}
    assert dtypes["trainable"]["bfloat16"] > dtypes["trainable"]["float32"]
    assert dtypes["frozen"].keys() == {"bfloat16"}


@pytest.mark.parametrize("mode", ["fp32", "bf16-mixed"])
def test_fp32_master_weights(pretrained_backbone, mode):
    config = _config(pretrained_backbone)
    policy, loss, grads, acc = _smva_step(config, _batch(config), mode)
    assert precision.param_dtypes(policy)["trainable"].keys() == {"float32"}
    assert all(g.dtype == torch.float32 for g in grads.values())
    assert acc.mixed_precision == ("bf16" if mode == "bf16-mixed" else "no")
    assert torch.isfinite(torch.tensor(loss))


def test_bf16_mixed_runs_under_autocast():
    with make_accelerator("bf16-mixed").autocast():
        assert torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16
    AcceleratorState._reset_state(reset_partial_state=True)
    with make_accelerator("lerobot").autocast():
        assert not torch.is_autocast_enabled("cpu")


def test_unknown_precision_and_description():
    with pytest.raises(UserError, match="unknown precision 'fp16'"):
        precision.check_precision("fp16")
    assert (
        precision.describe("lerobot", {"trainable": {"bfloat16": 75_000_000, "float32": 1_234}})
        == "lerobot (trainable bfloat16 75.0M, float32 1,234)"
    )
    assert precision.describe(None, None) == ""


def test_eval_records_the_dtypes_it_runs_in(pretrained_backbone, tmp_path):
    """The protocol's policy_dtype (read from the saved tensors before loading) is what the loaded policy
    computes in: a lerobot-precision B0 with a bf16 expert loads as bf16 + fp32, with every dtype kept."""
    from smolmamba_cli.evaluation.protocol import EVAL_PRECISION, policy_dtype

    config = _config(pretrained_backbone)
    policy = experts.make_policy(config, "cpu")
    pre, post = experts.make_processors(config, {})
    ckpt = experts.save_pretrained(tmp_path / "ckpt", policy, pre, post, {"label": "B0", "seed": 0})
    loaded, *_ = experts.load_pretrained(ckpt, "cpu")
    dtypes = {str(p.dtype).removeprefix("torch.") for p in loaded.parameters()}
    assert dtypes == {"bfloat16", "float32"} and policy_dtype(ckpt) == "bfloat16+float32"
    assert precision.param_dtypes(loaded) == precision.param_dtypes(policy)
    assert EVAL_PRECISION == "saved-dtypes"
