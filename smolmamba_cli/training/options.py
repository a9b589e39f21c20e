"""The options of a training run and their validation (`validate`): everything is checked, and the run's
output, dataset and resume point are resolved, before anything is built or written."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from .. import experts
from ..errors import ParamError, UserError, param
from . import precision as precisions
from .tracking import TrackingOptions
from .tracking import check as check_tracking

DEFAULT_DATASET = "lerobot/libero"  # MP4 form of the 1,693 LIBERO episodes, the one SmolVLA trained on
DEFAULT_STEPS = 30_000
DEFAULT_BATCH = 64
DEFAULT_SAVE_EVERY = 5_000
# The tiny preset trains for seconds: a 10x learning rate makes its loss visibly fall in 20 steps.
PRESET_OVERRIDES = {"tiny": {"optimizer_lr": 1e-3, "scheduler_decay_lr": 2.5e-5}}


@dataclasses.dataclass
class TrainOptions:
    mixer: str
    seed: int = 0
    name: str | None = None  # model label; default B0 (attention) / M1 (mamba)
    dataset: str | None = None  # local dataset root or hub id; default: the preset's
    revision: str | None = None
    steps: int = DEFAULT_STEPS
    batch_size: int = DEFAULT_BATCH  # global: split evenly over the processes
    output: str | os.PathLike | None = None  # default outputs/train/{label}_seed{seed}
    resume: bool = False
    preset: str = "paper"
    save_every: int | None = None  # default: DEFAULT_SAVE_EVERY (and always at the end)
    num_workers: int | None = None  # DataLoader workers per process; default by preset
    vlm: str | None = None  # backbone dir or hub id (default: the preset's)
    precision: str = "lerobot"  # lerobot | fp32 | bf16-mixed (see training.precision)
    db: str | None = None
    tracking: TrackingOptions = dataclasses.field(default_factory=TrackingOptions)  # W&B / TensorBoard
    policy: str = "smolvla"  # the VLA family: smolvla, pi0 or pi05 (experts.pi)
    action_mask: str | None = None  # pi only: full | causal | none (default full, lerobot's)
    mixer_direction: str | None = None  # pi only: causal | bidirectional (default causal)
    expert_only: bool | None = None  # lerobot's train_expert_only; default the family's (SmolVLA yes, pi no)
    init: str | None = None  # pi only: pretrained weights (a local checkpoint or hub id) loaded, then converted


@dataclasses.dataclass(frozen=True)
class TrainSettings:
    """Options after validation: everything needed, nothing written yet."""

    opts: TrainOptions
    mixer: str
    label: str
    overrides: dict  # the policy config's fields the options set (config_overrides)
    init: Path | None  # the weights file --init names (experts.init_weights)
    output: Path
    source: object  # datasets.DatasetSource
    resume_from: Path | None  # a checkpoint dir (…/checkpoints/NNNNNN)
    save_every: int
    num_workers: int


def _world_size() -> int:
    return int(os.environ.get("WORLD_SIZE", "1"))  # set by accelerate launch / torchrun


def _default_output(label: str, seed: int) -> Path:
    return Path("outputs") / "train" / f"{label}_seed{seed}"


def last_checkpoint(output: Path) -> Path | None:
    """The checkpoint dir `checkpoints/last` points to, if any."""
    from lerobot.utils.constants import CHECKPOINTS_DIR, LAST_CHECKPOINT_LINK

    last = output / CHECKPOINTS_DIR / LAST_CHECKPOINT_LINK
    return last.resolve() if last.exists() else None


def config_overrides(opts: TrainOptions) -> dict:
    """The policy config fields the options set: the pi axes, and train_expert_only when asked. The axes are
    pi's: SmolVLA's expert has a causal action block and its mixer replaces layers (nothing to direct)."""
    from ..experts.pi import FAMILIES, PI_FAMILIES, PI_PRESETS

    if opts.policy not in FAMILIES:
        raise ParamError("policy", f"must be one of {', '.join(FAMILIES)} (got {opts.policy!r})")
    axes = {"action_mask": opts.action_mask, "mixer_direction": opts.mixer_direction}
    axes = {k: v for k, v in axes.items() if v is not None}
    if opts.policy not in PI_FAMILIES:
        if axes:
            raise ParamError(next(iter(axes)), f"applies to {param('policy')} pi0 or pi05 only")
        if opts.preset not in experts.PRESETS:
            raise UserError(f"unknown preset {opts.preset!r} (choose from {', '.join(experts.PRESETS)})")
    elif opts.preset not in PI_PRESETS:
        raise UserError(f"the {opts.policy} family has the presets {', '.join(PI_PRESETS)}, not {opts.preset!r}")
    elif opts.vlm is not None:  # pi's backbone is PaliGemma, built from the config (weights: --init)
        raise ParamError("vlm", f"names a SmolVLM backbone: not for {param('policy')} {opts.policy}")
    if opts.expert_only is not None:
        axes["train_expert_only"] = opts.expert_only
    return axes


def validate(opts: TrainOptions) -> TrainSettings:
    """Check every option (and the dataset's features) before anything is written; UserError if bad."""
    from ..data.datasets import check_dataset, resolve_source

    mixer = experts.mixer_name(opts.mixer)
    precisions.check_precision(opts.precision)
    overrides = config_overrides(opts)
    pi = opts.policy != "smolvla"
    if opts.steps < 1:
        raise ParamError("steps", f"must be at least 1 (got {opts.steps})")
    if opts.batch_size < 1:
        raise ParamError("batch_size", f"must be at least 1 (got {opts.batch_size})")
    if opts.batch_size % _world_size():
        raise ParamError("batch_size", f"{opts.batch_size} does not split over {_world_size()} processes")
    if opts.save_every is not None and opts.save_every < 1:
        raise ParamError("save_every", f"must be at least 1 (got {opts.save_every})")
    if opts.num_workers is not None and opts.num_workers < 0:
        raise ParamError("num_workers", f"must be at least 0 (got {opts.num_workers})")
    check_tracking(opts.tracking)
    # A pi model's default label names its cell (PI05-causal+M1bi), from its config (nothing is built).
    if pi:
        default_label = experts.label_of(experts.make_config(mixer, opts.preset, policy=opts.policy, **overrides))
    else:
        default_label = experts.LABELS[mixer]
    label = opts.name or default_label
    if not label.strip() or len(label) > 64:
        raise ParamError("name", f"must be 1-64 characters (got {label!r})")
    # Absolute: the database outlives the working directory the run was started from.
    output = (Path(opts.output).expanduser() if opts.output else _default_output(label, opts.seed)).absolute()
    resume_from = last_checkpoint(output)
    if opts.resume and resume_from is None:
        raise UserError(f"nothing to resume: {output} has no checkpoints/last")
    if not opts.resume and (output / "checkpoints").exists():
        raise UserError(f"{output} already holds checkpoints: resume that run, or choose another output directory")

    if opts.resume:
        _check_resumable(resume_from, mixer, label, opts)
    elif opts.preset == "paper" and not pi and not experts.vlm_available(opts.vlm or experts.PAPER_VLM):
        # (a resumed run needs no download: its checkpoint holds the backbone's weights)
        raise UserError(
            f"backbone {opts.vlm or experts.PAPER_VLM} is not available (not a local SmolVLM2 dir, "
            f"not in the hub cache, hub unreachable): pass {param('vlm', 'DIR')}"
        )
    source = None
    if opts.dataset is not None or opts.preset != "tiny":
        source = resolve_source(opts.dataset or DEFAULT_DATASET, opts.revision)
    else:  # the tiny preset's own recording, made on first use (see `train`)
        from ..data.tiny_dataset import default_tiny_dataset_dir

        if default_tiny_dataset_dir().is_dir():
            source = resolve_source(str(default_tiny_dataset_dir()))
    if source is not None:
        check_dataset(source)
    save_every = opts.save_every or (opts.steps if opts.preset == "tiny" else DEFAULT_SAVE_EVERY)
    if opts.num_workers is not None:
        workers = opts.num_workers
    elif opts.preset == "tiny":  # runs of seconds: worker start-up would cost more than it saves
        workers = 0
    else:  # the cores of this machine shared by its processes, one left to each main loop, at most 8
        workers = min(8, max(1, (os.cpu_count() or 2) // _world_size() - 1))
    resumed = resume_from if opts.resume else None
    return TrainSettings(opts, mixer, label, overrides, _init(opts), output, source, resumed, save_every, workers)


def _init(opts: TrainOptions) -> Path | None:
    """The weights file of --init, found before anything is written (a resumed run has its own weights)."""
    from ..experts.init_weights import init_file

    if opts.init is None:
        return None
    if opts.policy == "smolvla":
        raise ParamError("init", f"applies to {param('policy')} pi0 or pi05 (SmolVLA's backbone: {param('vlm')})")
    if opts.resume:
        raise ParamError("init", f"starts a run: a resumed run ({param('resume')}) continues from its checkpoint")
    return init_file(opts.init)


def _check_resumable(ckpt: Path, mixer: str, label: str, opts: TrainOptions) -> None:
    """A resumed run must be the same run: same expert, seed and global batch, and not past --steps."""
    from lerobot.common.train_utils import load_training_step
    from lerobot.utils.constants import PRETRAINED_MODEL_DIR, TRAINING_STATE_DIR

    info = experts.read_run_info(ckpt / PRETRAINED_MODEL_DIR)
    want = {
        "family": opts.policy,
        "mixer": mixer,
        "label": label,
        "seed": opts.seed,
        "batch_size": opts.batch_size,
        "preset": opts.preset,
        "precision": opts.precision,
    }
    diff = [f"{k} {info[k]!r} (asked {v!r})" for k, v in want.items() if k in info and info[k] != v]
    if diff:
        raise UserError(f"cannot resume {ckpt}: it was trained with " + ", ".join(diff))
    step = load_training_step(ckpt / TRAINING_STATE_DIR)
    if step > opts.steps:
        raise UserError(f"cannot resume {ckpt} at step {step} to {opts.steps} steps: that is behind it")
