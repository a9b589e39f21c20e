"""`--precision lerobot` is lerobot-train's training step for SmolVLA, bit for bit (CPU, tiny backbone),
with a random backbone (all fp32) and with pretrained VLM weights (lerobot then builds a bf16 expert);
fp32 and bf16-mixed store fp32 trainable weights, bf16-mixed runs under autocast.

smva's side is the trainer's own code: `options.validate`, `setup.setup` (policy, optimizer, scheduler, data
loader, gradient clip), `update`. lerobot's side is built the way lerobot-train builds it, from
`SmolVLAConfig()`'s defaults with only the tiny architecture's fields named here, so a default that
drifts in smva shows. The steps take batches from the trainer's loader with their normalized actions
scaled up, so that gradient clipping engages on every step."""

import shutil

import pytest
import torch
from accelerate.state import AcceleratorState
from helpers.training import tiny_train_options

from smolmamba_cli import experts
from smolmamba_cli.data.batch import to_policy_batch
from smolmamba_cli.errors import UserError
from smolmamba_cli.experts.tiny_backbone import build_tiny_backbone
from smolmamba_cli.training import options, precision
from smolmamba_cli.training.setup import make_accelerator, setup
from smolmamba_cli.training.train import update

STEPS = 3  # optimizer steps compared
TOTAL_STEPS = 100  # the scheduler's horizon
ACTION_SCALE = 30.0  # normalized actions x30: the pre-clip gradient norm passes lerobot's clip of 10
TINY = {"resize_imgs_with_padding": (64, 64), "tokenizer_max_length": 32}  # the tiny preset's architecture
TINY_LR = {"optimizer_lr": 1e-3, "scheduler_decay_lr": 2.5e-5}  # the tiny preset's schedule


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


def _load_backbone_weights(monkeypatch):
    """The tiny preset, but with the backbone's weights loaded from `vlm` (the paper preset's way)."""
    tiny = {**options.PRESET_OVERRIDES["tiny"], "load_vlm_weights": True}
    monkeypatch.setitem(options.PRESET_OVERRIDES, "tiny", tiny)


def _record_grads(policy) -> dict:
    grads = {}
    for name, p in policy.named_parameters():
        if p.requires_grad:
            p.register_post_accumulate_grad_hook(lambda t, name=name: grads.__setitem__(name, t.grad.clone()))
    return grads


def _smva_steps(tmp_path, tiny_root, mode="lerobot", vlm=None):
    """STEPS steps the way `smva train` sets them up and takes them; returns what the reference needs."""
    p = options.validate(tiny_train_options(tmp_path, tiny_root, steps=TOTAL_STEPS, precision=mode, vlm=vlm))
    acc = make_accelerator(mode)
    s = setup(p, acc)
    loader = iter(s.loader)
    batches = []
    for _ in range(STEPS):
        batch = to_policy_batch(next(loader), s.pre)
        batch["action"] = batch["action"] * ACTION_SCALE
        batches.append(batch)
    grads = _record_grads(s.policy)
    torch.manual_seed(1)  # flow-matching noise and time
    losses, norms = [], []
    for batch in batches:
        loss, norm = update(s.policy, dict(batch), s.optimizer, s.scheduler, acc, s.grad_clip)
        losses.append(float(loss))
        norms.append(float(norm))
    return s.policy, batches, losses, norms, grads, acc


def _reference_config(tiny_root, **fields):
    """lerobot-train's SmolVLA config: SmolVLAConfig() defaults, the given fields, and the features
    lerobot's make_policy reads from the dataset."""
    from lerobot.configs.types import FeatureType
    from lerobot.datasets import LeRobotDatasetMetadata
    from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig
    from lerobot.utils.feature_utils import dataset_to_policy_features

    features = dataset_to_policy_features(LeRobotDatasetMetadata("local/tiny", root=tiny_root).features)
    return SmolVLAConfig(
        device="cpu",
        input_features={k: f for k, f in features.items() if f.type is not FeatureType.ACTION},
        output_features={k: f for k, f in features.items() if f.type is FeatureType.ACTION},
        **fields,
    )


def _lerobot_steps(cfg, batches):
    """lerobot-train's steps: its Accelerator choice, optimizer/scheduler presets and `update_policy`."""
    from accelerate import Accelerator
    from accelerate.utils import DistributedDataParallelKwargs
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy
    from lerobot.scripts.lerobot_train import update_policy
    from lerobot.utils.logging_utils import AverageMeter, MetricsTracker
    from lerobot.utils.random_utils import set_seed

    # lerobot_train.train: mixed precision from the config's `dtype`, else `use_amp` (SmolVLA: neither).
    assert not hasattr(cfg, "dtype") and not cfg.use_amp
    acc = Accelerator(
        step_scheduler_with_optimizer=False,
        mixed_precision=None,
        cpu=True,
        kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=True)],
    )
    set_seed(0)  # lerobot_train.train seeds before make_policy, as smva's setup does with the run's seed
    with experts.factory.quiet():
        policy = SmolVLAPolicy(cfg).to(cfg.device)
    opt = cfg.get_optimizer_preset().build(policy.get_optim_params())
    sched = cfg.get_scheduler_preset().build(opt, TOTAL_STEPS)
    policy, opt, sched = acc.prepare(policy, opt, sched)
    grads = _record_grads(policy)
    meters = {k: AverageMeter(k, ":.3f") for k in ("loss", "grad_norm", "lr", "update_s")}
    metrics = MetricsTracker(len(batches[0]["action"]), 10, 1, meters)
    torch.manual_seed(1)
    losses, norms = [], []
    for batch in batches:
        metrics, _ = update_policy(
            metrics, policy, dict(batch), opt, cfg.get_optimizer_preset().grad_clip_norm, acc, lr_scheduler=sched
        )
        losses.append(metrics.loss.val)
        norms.append(metrics.grad_norm.val)
    return policy, losses, norms, grads


def _assert_same_steps(tmp_path, tiny_root, reference_fields, vlm=None):
    ours, batches, our_losses, our_norms, our_grads, _ = _smva_steps(tmp_path, tiny_root, vlm=vlm)
    AcceleratorState._reset_state(reset_partial_state=True)
    cfg = _reference_config(tiny_root, **reference_fields)
    theirs, their_losses, their_norms, their_grads = _lerobot_steps(cfg, batches)
    clip = cfg.get_optimizer_preset().grad_clip_norm
    assert min(their_norms) > clip, (their_norms, clip)  # the pre-clip norm: clipping engaged on every step
    assert our_losses == their_losses and our_norms == their_norms
    assert our_grads.keys() == their_grads.keys() and our_grads
    for name, g in our_grads.items():  # the last step's gradients
        assert torch.equal(g, their_grads[name]), name
    theirs_after = theirs.state_dict()
    for name, t in ours.state_dict().items():  # weights after STEPS AdamW updates
        assert t.dtype == theirs_after[name].dtype and torch.equal(t, theirs_after[name]), name
    return ours


def test_lerobot_precision_is_lerobot_train_defaults_random_backbone(tmp_path, tiny_root, monkeypatch):
    # Without the tiny preset's schedule, smva's optimizer and scheduler are its defaults (the paper
    # preset's): they must be SmolVLAConfig's.
    monkeypatch.setitem(options.PRESET_OVERRIDES, "tiny", {})
    fields = {"vlm_model_name": str(build_tiny_backbone()), "load_vlm_weights": False, **TINY}
    policy = _assert_same_steps(tmp_path, tiny_root, fields)
    assert precision.param_dtypes(policy)["trainable"].keys() == {"float32"}


def test_lerobot_precision_is_lerobot_train_tiny_preset_pretrained_backbone(
    tmp_path, tiny_root, pretrained_backbone, monkeypatch
):
    # The tiny preset's schedule, with the backbone's weights loaded (lerobot then builds a bf16 expert).
    _load_backbone_weights(monkeypatch)
    fields = {"vlm_model_name": str(pretrained_backbone), "load_vlm_weights": True, **TINY, **TINY_LR}
    policy = _assert_same_steps(tmp_path, tiny_root, fields, vlm=pretrained_backbone)
    dtypes = precision.param_dtypes(policy)
    # lerobot's expert in bf16 (from the VLM's loaded text config), the projections in fp32
    assert set(dtypes["trainable"]) == {"bfloat16", "float32"}
    assert dtypes["trainable"]["bfloat16"] > dtypes["trainable"]["float32"]
    assert dtypes["frozen"].keys() == {"bfloat16"}


@pytest.mark.parametrize("mode", ["fp32", "bf16-mixed"])
def test_fp32_master_weights(tmp_path, tiny_root, pretrained_backbone, monkeypatch, mode):
    _load_backbone_weights(monkeypatch)
    policy, _, losses, _, grads, acc = _smva_steps(tmp_path, tiny_root, mode, vlm=pretrained_backbone)
    assert precision.param_dtypes(policy)["trainable"].keys() == {"float32"}
    assert all(g.dtype == torch.float32 for g in grads.values())
    assert acc.mixed_precision == ("bf16" if mode == "bf16-mixed" else "no")
    assert all(torch.isfinite(torch.tensor(losses)))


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

    config = experts.make_config(
        "attention", "tiny", device="cpu", vlm_model_name=str(pretrained_backbone), load_vlm_weights=True
    )
    policy = experts.make_policy(config, "cpu")
    pre, post = experts.make_processors(config, {})
    ckpt = experts.save_pretrained(tmp_path / "ckpt", policy, pre, post, {"label": "B0", "seed": 0})
    loaded, *_ = experts.load_pretrained(ckpt, "cpu")
    dtypes = {str(p.dtype).removeprefix("torch.") for p in loaded.parameters()}
    assert dtypes == {"bfloat16", "float32"} and policy_dtype(ckpt) == "expert bf16, rest bf16+fp32"
    assert precision.param_dtypes(loaded) == precision.param_dtypes(policy)
    assert EVAL_PRECISION == "saved-dtypes"
