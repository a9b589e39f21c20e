"""Training of the action experts (B0: attention, M1: Mamba-1) on LIBERO, the way the paper did it.

lerobot's pieces are used as they are: SmolVLA's optimizer and scheduler presets, its processors,
`EpisodeAwareSampler` + `compute_sampler_state` for a data order that is a pure function of
(seed, epoch) and resumes sample-exactly, and `lerobot.common.train_utils` for the training state
(optimizer, scheduler, RNG, step). accelerate provides data parallelism (`accelerate launch`) and,
under `--precision bf16-mixed`, bf16 autocast (see `precision`: by default none, as in lerobot-train).

Layout of an output directory (lerobot's):
    DIR/checkpoints/{step:06d}/pretrained_model/   experts.save_pretrained (policy, processors, run info)
    DIR/checkpoints/{step:06d}/training_state/     optimizer, scheduler, RNG states, step
    DIR/checkpoints/last -> {step:06d}
    DIR/train_log.jsonl                            one record per optimizer step
"""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import torch

from .. import experts
from ..errors import ParamError, UserError, param
from . import precision as precisions
from .log import TrainingLog
from .tracking import Tracking, TrackingOptions, open_tracking
from .tracking import check as check_tracking

DEFAULT_DATASET = "lerobot/libero"  # MP4 form of the 1,693 LIBERO episodes, the one SmolVLA trained on
DEFAULT_STEPS = 30_000
DEFAULT_BATCH = 64
DEFAULT_SAVE_EVERY = 5_000
CAMERAS = ("observation.images.image", "observation.images.image2")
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
    progress: bool = True
    tracking: TrackingOptions = dataclasses.field(default_factory=TrackingOptions)  # W&B / TensorBoard


@dataclasses.dataclass(frozen=True)
class TrainResult:
    run_id: int | None  # None on the non-main processes of a multi-GPU run
    checkpoint: Path  # the newest pretrained_model dir
    final_loss: float | None
    step: int
    status: str  # done | interrupted
    output_dir: Path


@dataclasses.dataclass(frozen=True)
class _Plan:
    """Options after validation: everything needed, nothing written yet."""

    opts: TrainOptions
    mixer: str
    label: str
    output: Path
    source: object  # datasets.DatasetSource
    resume_from: Path | None  # a checkpoint dir (…/checkpoints/NNNNNN)
    save_every: int
    num_workers: int


# ----------------------------------------------------------------------------------------- validation


def _world_size() -> int:
    return int(os.environ.get("WORLD_SIZE", "1"))  # set by accelerate launch / torchrun


def _default_output(label: str, seed: int) -> Path:
    return Path("outputs") / "train" / f"{label}_seed{seed}"


def last_checkpoint(output: Path) -> Path | None:
    """The checkpoint dir `checkpoints/last` points to, if any."""
    from lerobot.utils.constants import CHECKPOINTS_DIR, LAST_CHECKPOINT_LINK

    last = output / CHECKPOINTS_DIR / LAST_CHECKPOINT_LINK
    return last.resolve() if last.exists() else None


def plan(opts: TrainOptions) -> _Plan:
    """Check every option (and the dataset's features) before anything is written; UserError if bad."""
    from ..data.datasets import check_dataset, resolve_source

    mixer = experts.mixer_name(opts.mixer)
    precisions.check_precision(opts.precision)
    if opts.preset not in experts.PRESETS:
        raise UserError(f"unknown preset {opts.preset!r} (choose from {', '.join(experts.PRESETS)})")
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
    label = opts.name or experts.LABELS[mixer]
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
    elif opts.preset == "paper" and not experts.vlm_available(opts.vlm or experts.PAPER_VLM):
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
    return _Plan(opts, mixer, label, output, source, resume_from if opts.resume else None, save_every, workers)


def _check_resumable(ckpt: Path, mixer: str, label: str, opts: TrainOptions) -> None:
    """A resumed run must be the same run: same expert, seed and global batch, and not past --steps."""
    from lerobot.common.train_utils import load_training_step
    from lerobot.utils.constants import PRETRAINED_MODEL_DIR, TRAINING_STATE_DIR

    info = experts.read_run_info(ckpt / PRETRAINED_MODEL_DIR)
    want = {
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


# ---------------------------------------------------------------------------------------- the loop


def versions() -> dict[str, str]:
    import platform

    import accelerate
    import lerobot
    import transformers

    from .. import __version__

    return {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "lerobot": lerobot.__version__,
        "transformers": transformers.__version__,
        "accelerate": accelerate.__version__,
        "smva": __version__,
    }


def make_accelerator(precision: str = "lerobot"):
    from accelerate import Accelerator
    from accelerate.utils import DistributedDataParallelKwargs

    return Accelerator(
        mixed_precision=precisions.mixed_precision(precision),
        cpu=not torch.cuda.is_available(),
        step_scheduler_with_optimizer=False,  # one scheduler step per optimizer step, whatever the world size
        kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=False)],  # every trainable tensor is used
    )


def to_policy_batch(batch: dict, preprocessor) -> dict:
    """A collated dataset batch -> the policy's inputs: cameras uint8 -> [0, 1] floats, then lerobot's
    preprocessor (normalize state/action, tokenize the task, move to the device)."""
    for key in CAMERAS:
        if batch[key].dtype == torch.uint8:
            batch[key] = batch[key].to(torch.float32) / 255.0
    return preprocessor(batch)


def update(
    policy, batch: dict, optimizer, scheduler, accelerator, grad_clip: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """One optimizer step; SmolVLA samples the flow-matching noise and time inside `forward`."""
    with accelerator.autocast():
        loss, _ = policy.forward(batch)
    accelerator.backward(loss)
    grad_norm = accelerator.clip_grad_norm_(policy.parameters(), grad_clip)
    optimizer.step()
    optimizer.zero_grad(set_to_none=True)
    scheduler.step()
    return loss.detach(), grad_norm


def _rank_seed(seed: int, rank: int, step: int) -> int:
    # Ranks of a data-parallel run draw different flow-matching noise; rank 0 keeps the run's own stream.
    return int(np.random.SeedSequence([seed, rank, step]).generate_state(1)[0])


def _worker_init(_worker_id: int) -> None:
    from ..data.datasets import forget_inherited_decoders

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's: it saves, then stops us
    forget_inherited_decoders()


class _StopRequest:
    """First SIGINT/SIGTERM: finish the current step, save, stop. A second SIGINT interrupts at once."""

    def __init__(self):
        self.requested = False
        self._previous = {}

    def _handle(self, signum, _frame):
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self):
        if threading.current_thread() is not threading.main_thread():  # only the main thread may set handlers
            return self
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc):
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def train(opts: TrainOptions) -> TrainResult:
    """Train one expert; records the run in the database (status running -> done | interrupted)."""
    p = plan(opts)
    accelerator = make_accelerator(opts.precision)
    main = accelerator.is_main_process
    store, threads = None, torch.get_num_threads()
    if opts.preset == "tiny" and accelerator.device.type == "cpu":
        # The tiny model's matrices are too small to split: one thread is several times faster
        # than OpenMP's, which also stalls badly on a shared machine.
        torch.set_num_threads(1)
    try:
        if main:
            from ..results.store import Store

            store = Store(opts.db)
            _check_run_slot(store, p)
        if p.source is None:  # the tiny preset's default dataset, recorded once into the cache
            from ..data.datasets import resolve_source
            from ..data.tiny_dataset import build_tiny_dataset

            with accelerator.main_process_first():
                p = dataclasses.replace(p, source=resolve_source(str(build_tiny_dataset())))
        if main:
            p.output.mkdir(parents=True, exist_ok=True)
        return _train(p, accelerator, store)
    finally:
        if store is not None:
            store.close()
        accelerator.end_training()
        torch.set_num_threads(threads)


def _check_run_slot(store, p: _Plan) -> None:
    """(label, seed) names one run: a second training elsewhere would orphan the first one's rollouts."""
    run = store.find_run(p.label, p.opts.seed)
    if run is not None and run.checkpoint and not Path(run.checkpoint).is_relative_to(p.output):
        raise UserError(
            f"{p.label} seed {p.opts.seed} is already recorded with checkpoint {run.checkpoint}: "
            f"choose another {param('name')} or {param('seed')}"
        )


@dataclasses.dataclass
class _Session:
    """Everything a training loop touches, built (or restored from a checkpoint) by `_setup`."""

    policy: object
    pre: object
    post: object
    optimizer: object
    scheduler: object
    loader: object
    grad_clip: float
    step: int
    run_info: dict
    counts: dict
    config: object
    revision: str | None


def _setup(p: _Plan, accelerator) -> _Session:
    from lerobot.common.train_utils import load_training_state
    from lerobot.datasets import EpisodeAwareSampler, compute_sampler_state
    from lerobot.utils.constants import PRETRAINED_MODEL_DIR
    from lerobot.utils.random_utils import set_seed

    from ..data.datasets import open_training_data

    opts, world, rank = p.opts, accelerator.num_processes, accelerator.process_index
    # "cuda:1" keeps each rank on its own GPU; lerobot's configs know only a bare "cpu".
    device = str(accelerator.device) if accelerator.device.type == "cuda" else accelerator.device.type
    set_seed(opts.seed)  # initialization: the same on every rank
    config = experts.make_config(
        p.mixer, opts.preset, vlm=opts.vlm, device=device, **PRESET_OVERRIDES.get(opts.preset, {})
    )
    data = open_training_data(p.source, config)
    if p.resume_from is not None:
        policy, pre, post, _ = experts.load_pretrained(p.resume_from / PRETRAINED_MODEL_DIR, device)
        config = policy.config
    else:
        policy = experts.make_policy(config, device)
        pre, post = experts.make_processors(config, data.stats)
    precisions.apply(policy, opts.precision)  # before the optimizer: its state follows the weights' dtypes
    policy.train()
    optimizer = config.get_optimizer_preset().build([q for q in policy.parameters() if q.requires_grad])
    scheduler = config.get_scheduler_preset().build(optimizer, opts.steps)
    step = 0
    if p.resume_from is not None:  # also restores the RNG states saved with the checkpoint
        step, optimizer, scheduler = load_training_state(p.resume_from, optimizer, scheduler)
    if rank:
        torch.manual_seed(_rank_seed(opts.seed, rank, step))

    per_device_batch = opts.batch_size // world
    sampler = EpisodeAwareSampler(data.episode_from, data.episode_to, shuffle=True, seed=opts.seed)
    sampler_state = compute_sampler_state(step, len(sampler), per_device_batch, world)
    sampler.load_state_dict(sampler_state)
    loader = torch.utils.data.DataLoader(
        data.dataset,
        batch_size=per_device_batch,
        sampler=sampler,
        num_workers=p.num_workers,
        pin_memory=accelerator.device.type == "cuda",
        drop_last=False,
        persistent_workers=p.num_workers > 0,
        worker_init_fn=_worker_init if p.num_workers else None,
        generator=torch.Generator(),  # worker seeds must not draw from the global RNG (noise/time sampling)
    )
    policy, optimizer, loader, scheduler = accelerator.prepare(policy, optimizer, loader, scheduler)
    loader.set_epoch(sampler_state["epoch"])  # accelerate drives the sampler's epoch from its own counter

    run_info = {
        "label": p.label,
        "mixer": p.mixer,
        "seed": opts.seed,
        "preset": opts.preset,
        "dataset": p.source.name,
        "dataset_revision": data.revision,
        "batch_size": opts.batch_size,
        "steps": opts.steps,
        "num_processes": world,
        "precision": opts.precision,
        "param_dtypes": precisions.param_dtypes(policy),
    }
    if p.mixer == "mamba":  # which selective scan implementation trained it (mamba_ssm, triton or torch)
        from ..policies.smolmamba.selective_scan import scan_path

        run_info["scan_path"] = scan_path(device)
    return _Session(
        policy,
        pre,
        post,
        optimizer,
        scheduler,
        loader,
        config.get_optimizer_preset().grad_clip_norm,
        step,
        run_info,
        experts.param_counts(accelerator.unwrap_model(policy)),
        config,
        data.revision,
    )


def _train(p: _Plan, accelerator, store) -> TrainResult:
    from lerobot.utils.constants import PRETRAINED_MODEL_DIR
    from lerobot.utils.utils import cycle

    opts, main, world = p.opts, accelerator.is_main_process, accelerator.num_processes
    s = _setup(p, accelerator)
    step = saved_step = s.step
    checkpoint = p.resume_from / PRETRAINED_MODEL_DIR if p.resume_from is not None else None
    log = TrainingLog(p.output)
    last = None
    run_id = None
    tracking = Tracking(TrackingOptions())  # no backend: the other processes of a multi-GPU run log nothing
    if main:
        if p.resume_from is not None:
            log.truncate_after(step)
            last = log.last()
        record = _config_record(s.config, p, world)
        run_id = store.ensure_run(
            p.label,
            opts.seed,
            mixer=p.mixer,
            status="running",
            dataset=p.source.name,
            dataset_revision=s.revision,
            steps=step,
            trainable_params=s.counts["trainable"],
            total_params=s.counts["total"],
            versions=versions(),
            config=record,
            precision=opts.precision,
            param_dtypes=s.run_info["param_dtypes"],
        ).id
        tracking = open_tracking(
            opts.tracking,
            label=p.label,
            seed=opts.seed,
            output=p.output,
            start_step=step,
            config={**record, "run": s.run_info, "params": s.counts, "versions": versions()},
        )
    elapsed0 = last["elapsed_s"] if last else 0.0
    loss_value = last["loss"] if last else None
    status = "done"
    batches = cycle(s.loader)
    progress = _progress(main and opts.progress, p)
    try:
        with _StopRequest() as stop, progress:
            task = progress.add_task("train", total=opts.steps, completed=step, loss=float("nan"), lr=0.0, sps=0.0)
            t_start, window = time.perf_counter(), []
            while step < opts.steps:
                t0 = time.perf_counter()
                lr = s.optimizer.param_groups[0]["lr"]  # the rate this step applies
                batch = to_policy_batch(next(batches), s.pre)
                loss, grad_norm = update(s.policy, batch, s.optimizer, s.scheduler, accelerator, s.grad_clip)
                if world > 1:
                    loss = accelerator.reduce(loss, reduction="mean")
                loss_value = loss.item()  # syncs: the step's time is complete
                step += 1
                dt = time.perf_counter() - t0
                window = (window + [dt])[-20:]
                if main:
                    metrics = {
                        "loss": loss_value,
                        "lr": lr,
                        "grad_norm": float(grad_norm),
                        "samples_per_s": opts.batch_size / dt,
                    }
                    log.append(
                        {"step": step, **metrics, "elapsed_s": round(elapsed0 + time.perf_counter() - t_start, 3)}
                    )
                    tracking.log(step, metrics)
                progress.update(
                    task, completed=step, loss=loss_value, lr=lr, sps=opts.batch_size * len(window) / sum(window)
                )
                if not math.isfinite(loss_value):
                    raise UserError(f"loss is {loss_value} at step {step}: training diverged")
                stop_now = _agree(stop.requested, accelerator)
                if step % p.save_every == 0 or step == opts.steps or stop_now:
                    checkpoint = _save(p, step, s, accelerator)
                    saved_step = step
                    if main:
                        store.update_run(run_id, steps=step, checkpoint=str(checkpoint))
                        tracking.checkpoint(checkpoint, step)
                if stop_now:
                    status = "interrupted"
                    break
    except BaseException as exc:  # a second Ctrl-C, or a failure: the row keeps the last checkpoint
        if main:
            status = "interrupted" if isinstance(exc, KeyboardInterrupt) else "failed"
            store.update_run(run_id, status=status, steps=saved_step)
            tracking.close(status)
        raise
    if main:
        store.update_run(run_id, status=status, steps=step, checkpoint=str(checkpoint))
        tracking.close(status)
    return TrainResult(run_id, checkpoint, loss_value, step, status, p.output)


def _save(p: _Plan, step: int, s: _Session, accelerator) -> Path:
    """lerobot's layout: pretrained_model (experts.save_pretrained) + training_state, then `last` -> it."""
    from lerobot.common.train_utils import get_step_checkpoint_dir, save_training_state, update_last_checkpoint
    from lerobot.utils.constants import PRETRAINED_MODEL_DIR

    ckpt = get_step_checkpoint_dir(p.output, p.opts.steps, step)
    world = accelerator.num_processes
    accelerator.wait_for_everyone()
    if accelerator.is_main_process:
        experts.save_pretrained(
            ckpt / PRETRAINED_MODEL_DIR, accelerator.unwrap_model(s.policy), s.pre, s.post, {**s.run_info, "step": step}
        )
        save_training_state(
            ckpt, step, s.optimizer, s.scheduler, num_processes=world, batch_size=p.opts.batch_size // world
        )
        update_last_checkpoint(ckpt)  # only once both halves are complete
    accelerator.wait_for_everyone()
    return ckpt / PRETRAINED_MODEL_DIR


def _agree(flag: bool, accelerator) -> bool:
    """Every rank stops at the same step (a signal may reach the ranks at different times)."""
    if accelerator.num_processes == 1:
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=accelerator.device)
    return bool(accelerator.reduce(t, reduction="sum").item() > 0)


def _config_record(config, p: _Plan, world: int) -> dict:
    """What the run row keeps: the policy config as lerobot writes it, and the training options."""
    import draccus

    opt, sched = config.get_optimizer_preset(), config.get_scheduler_preset()
    return {
        "policy": draccus.encode(config),
        "train": {
            "steps": p.opts.steps,
            "batch_size": p.opts.batch_size,
            "seed": p.opts.seed,
            "preset": p.opts.preset,
            "precision": p.opts.precision,
            "save_every": p.save_every,
            "num_processes": world,
            "num_workers": p.num_workers,
            "output": str(p.output.resolve()),
            "optimizer": {"type": opt.type, **draccus.encode(opt)},
            "scheduler": {"type": sched.type, **draccus.encode(sched)},
        },
    }


def _progress(enabled: bool, p: _Plan):
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(
        TextColumn(f"[bold]{p.label}[/] seed {p.opts.seed}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("loss {task.fields[loss]:.4f}"),
        TextColumn("lr {task.fields[lr]:.2e}"),
        TextColumn("{task.fields[sps]:.1f} samples/s"),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        disable=not enabled,
        transient=False,
    )
