"""A training run built from its validated settings (policy, processors, optimizer, scheduler, data loader,
a checkpoint on resume), and saved in lerobot's checkpoint layout.

lerobot's pieces are used as they are: SmolVLA's optimizer and scheduler presets, its processors,
`EpisodeAwareSampler` + `compute_sampler_state` for a data order that is a pure function of
(seed, epoch) and resumes sample-exactly, and `lerobot.common.train_utils` for the training state
(optimizer, scheduler, RNG, step).
"""

from __future__ import annotations

import dataclasses
import signal
from pathlib import Path

import numpy as np
import torch

from .. import experts
from . import precision as precisions
from .options import PRESET_OVERRIDES, TrainSettings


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


def _rank_seed(seed: int, rank: int, step: int) -> int:
    # Ranks of a data-parallel run draw different flow-matching noise; rank 0 keeps the run's own stream.
    return int(np.random.SeedSequence([seed, rank, step]).generate_state(1)[0])


def _worker_init(_worker_id: int) -> None:
    from ..data.datasets import forget_inherited_decoders

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's: it saves, then stops us
    forget_inherited_decoders()


@dataclasses.dataclass
class Session:
    """Everything a training loop touches, built (or restored from a checkpoint) by `setup`."""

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
    accelerator: object


def setup(settings: TrainSettings, accelerator) -> Session:
    """The run of validated settings, built once: a new policy and processors, or the checkpoint's on resume (with
    its optimizer, scheduler and RNG states), and a loader positioned at the resumed step's sample."""
    from lerobot.common.train_utils import load_training_state
    from lerobot.datasets import EpisodeAwareSampler, compute_sampler_state
    from lerobot.utils.constants import PRETRAINED_MODEL_DIR
    from lerobot.utils.random_utils import set_seed

    from ..data.datasets import check_dataset, config_features, open_training_data

    opts, world, rank = settings.opts, accelerator.num_processes, accelerator.process_index
    # "cuda:1" keeps each rank on its own GPU; lerobot's configs know only a bare "cpu".
    device = str(accelerator.device) if accelerator.device.type == "cuda" else accelerator.device.type
    set_seed(opts.seed)  # initialization: the same on every rank
    meta, _ = check_dataset(settings.source)
    config = experts.make_config(
        settings.mixer,
        opts.preset,
        vlm=opts.vlm,
        policy=opts.policy,
        device=device,
        **PRESET_OVERRIDES.get(opts.preset, {}),
        **settings.overrides,
        **config_features(meta.features, settings.source.name),  # none for LIBERO: make_config's own
    )
    data = open_training_data(settings.source, config)
    if settings.resume_from is not None:
        policy, pre, post, _ = experts.load_pretrained(settings.resume_from / PRETRAINED_MODEL_DIR, device)
        config = policy.config
    else:
        policy = experts.make_policy(config, device)
        if settings.init is not None:
            from ..experts.init_weights import load_init

            load_init(policy, settings.init)
        pre, post = experts.make_processors(config, data.stats)
    precisions.apply(policy, opts.precision)  # before the optimizer: its state follows the weights' dtypes
    policy.train()
    optimizer = config.get_optimizer_preset().build([q for q in policy.parameters() if q.requires_grad])
    scheduler = config.get_scheduler_preset().build(optimizer, opts.steps)
    step = 0
    if settings.resume_from is not None:  # also restores the RNG states saved with the checkpoint
        step, optimizer, scheduler = load_training_state(settings.resume_from, optimizer, scheduler)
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
        num_workers=settings.num_workers,
        pin_memory=accelerator.device.type == "cuda",
        drop_last=False,
        persistent_workers=settings.num_workers > 0,
        worker_init_fn=_worker_init if settings.num_workers else None,
        generator=torch.Generator(),  # worker seeds must not draw from the global RNG (noise/time sampling)
    )
    policy, optimizer, loader, scheduler = accelerator.prepare(policy, optimizer, loader, scheduler)
    loader.set_epoch(sampler_state["epoch"])  # accelerate drives the sampler's epoch from its own counter

    run_info = {
        "label": settings.label,
        "family": opts.policy,
        "mixer": settings.mixer,
        "seed": opts.seed,
        "preset": opts.preset,
        "dataset": settings.source.name,
        "dataset_revision": data.revision,
        "batch_size": opts.batch_size,
        "steps": opts.steps,
        "num_processes": world,
        "precision": opts.precision,
        "param_dtypes": precisions.param_dtypes(policy),
    }
    if opts.init is not None:
        run_info["init"] = opts.init
    if settings.mixer == "mamba":  # which selective scan implementation trained it (mamba_ssm, triton or torch)
        from ..policies.smolmamba.selective_scan import scan_path

        run_info["scan_path"] = scan_path(device)
    return Session(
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
        accelerator,
    )


def save(settings: TrainSettings, step: int, session: Session) -> Path:
    """lerobot's layout: pretrained_model (experts.save_pretrained) + training_state, then `last` -> it."""
    from lerobot.common.train_utils import get_step_checkpoint_dir, save_training_state, update_last_checkpoint
    from lerobot.utils.constants import PRETRAINED_MODEL_DIR

    ckpt = get_step_checkpoint_dir(settings.output, settings.opts.steps, step)
    accelerator = session.accelerator
    world = accelerator.num_processes
    accelerator.wait_for_everyone()
    if accelerator.is_main_process:
        experts.save_pretrained(
            ckpt / PRETRAINED_MODEL_DIR,
            accelerator.unwrap_model(session.policy),
            session.pre,
            session.post,
            {**session.run_info, "step": step},
        )
        save_training_state(
            ckpt,
            step,
            session.optimizer,
            session.scheduler,
            num_processes=world,
            batch_size=settings.opts.batch_size // world,
        )
        update_last_checkpoint(ckpt)  # only once both halves are complete
    accelerator.wait_for_everyone()
    return ckpt / PRETRAINED_MODEL_DIR


def config_record(config, settings: TrainSettings, world: int) -> dict:
    """What the run row keeps: the policy config as lerobot writes it, and the training options."""
    import draccus

    opt, sched = config.get_optimizer_preset(), config.get_scheduler_preset()
    return {
        "family": settings.opts.policy,  # draccus writes no config type: the family says which policy it is
        "policy": draccus.encode(config),
        "train": {
            "steps": settings.opts.steps,
            "batch_size": settings.opts.batch_size,
            "seed": settings.opts.seed,
            "preset": settings.opts.preset,
            "precision": settings.opts.precision,
            "save_every": settings.save_every,
            "num_processes": world,
            "num_workers": settings.num_workers,
            "output": str(settings.output.resolve()),
            "optimizer": {"type": opt.type, **draccus.encode(opt)},
            "scheduler": {"type": sched.type, **draccus.encode(sched)},
        },
    }


def run_row(settings: TrainSettings, session: Session) -> tuple[dict, dict]:
    """The run row's fields, and the config tracking receives (the row's config, run info, parameter
    counts, versions)."""
    record, found = config_record(session.config, settings, session.accelerator.num_processes), versions()
    row = {
        "label": settings.label,
        "seed": settings.opts.seed,
        "mixer": settings.mixer,
        "dataset": settings.source.name,
        "dataset_revision": session.revision,
        "trainable_params": session.counts["trainable"],
        "total_params": session.counts["total"],
        "versions": found,
        "config": record,
        "precision": settings.opts.precision,
        "param_dtypes": session.run_info["param_dtypes"],
    }
    return row, {**record, "run": session.run_info, "params": session.counts, "versions": found}
