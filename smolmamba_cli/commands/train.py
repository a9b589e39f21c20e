"""`smva train` (one expert on LIBERO, resumable, data parallel under `accelerate launch`) and `smva runs`."""

from __future__ import annotations

import json
import time
from pathlib import Path

import typer

from .common import DbOption, JsonOption, console, err_console, flag_errors, open_store


@flag_errors()
def train_cmd(
    mixer: str = typer.Option(
        ...,
        "--mixer",
        # Written out (not read from the registry) so that `smva runs` imports no torch; test_mixers checks it.
        help="Temporal mixer of the action expert: attention (B0), mamba (M1), mamba2 (M2), gated-deltanet (GDN), "
        "mlstm (MLSTM), or a control: gru, conv, mlp, none (the self-attention layers removed); or one a package "
        "registers (entry point group smva.mixers).",
    ),
    seed: int = typer.Option(..., "--seed", help="Fixes initialization, data order and noise/time sampling."),
    policy: str = typer.Option(
        "smolvla",
        "--policy",
        help="VLA family: smolvla (SmolVLA, the study's), pi0 or pi05 (lerobot's pi0 / pi0.5: the mixer is a block "
        "added before each expert layer, attention adds none).",
    ),
    action_mask: str = typer.Option(
        None,
        "--action-mask",
        help="pi0/pi05: what the action tokens see of each other: full (lerobot's, the default), causal or none.",
    ),
    mixer_direction: str = typer.Option(
        None,
        "--mixer-direction",
        help="pi0/pi05: causal (the default) or bidirectional (a second scan over the reversed actions).",
    ),
    expert_only: bool = typer.Option(
        None,
        "--expert-only/--whole-model",
        help="Train the action expert (and projections, mixer) only, or the whole model with the VLM "
        "(lerobot's train_expert_only; default the family's: SmolVLA expert only, pi0/pi05 whole model).",
    ),
    name: str = typer.Option(
        None,
        "--name",
        help="Model label stored with the run (default B0 / M1 / M2 / GDN / MLSTM; GRU, CONV, MLP, NONE; "
        "pi: the family and cell, e.g. PI05, PI05-causal+M1bi).",
    ),
    dataset: str = typer.Option(
        None,
        "--dataset",
        help="LeRobot dataset: a local root or a hub id (default lerobot/libero; the tiny preset records its own).",
    ),
    revision: str = typer.Option(
        None,
        "--revision",
        help="Hub revision (branch, tag or commit) of the dataset (default: lerobot's dataset-format tag, v3.0).",
    ),
    steps: int = typer.Option(30_000, "--steps", help="Optimizer updates."),
    batch_size: int = typer.Option(64, "--batch-size", help="Global batch, split over the processes."),
    output: Path = typer.Option(None, "--output", help="Output dir (default outputs/train/LABEL_seedS)."),
    resume: bool = typer.Option(False, "--resume", help="Continue from OUTPUT/checkpoints/last, exactly."),
    preset: str = typer.Option(
        "paper",
        "--preset",
        help="paper (SmolVLM2-500M, 512x512; pi: lerobot's sizes), paper-arch (same architecture, random backbone; "
        "SmolVLA only) or tiny (CPU, seconds).",
    ),
    save_every: int = typer.Option(
        None, "--save-every", help="Checkpoint every K steps (default 5000; always at the end and on Ctrl-C)."
    ),
    num_workers: int = typer.Option(None, "--num-workers", help="DataLoader workers per process."),
    vlm: str = typer.Option(None, "--vlm", help="Backbone: a local SmolVLM2 dir or hub id (default: the preset's)."),
    precision: str = typer.Option(
        "lerobot",
        "--precision",
        help="lerobot: exactly lerobot-train's (no "
        "autocast; weights in the dtypes lerobot builds, i.e. a bf16 expert with "
        "pretrained VLM weights, fp32 with a random backbone). fp32: all trainable "
        "weights fp32, no autocast. bf16-mixed: fp32 master weights under bf16 "
        "autocast. A resumed run keeps its precision.",
    ),
    wandb: bool = typer.Option(
        False,
        "--wandb",
        help="Log to Weights & Biases: run LABEL_seedS, config and "
        "parameter counts as run config, loss/lr/grad norm/samples per second each step "
        "(needs the tracking extra).",
        rich_help_panel="Tracking",
    ),
    wandb_project: str = typer.Option("smva", "--wandb-project", help="W&B project.", rich_help_panel="Tracking"),
    wandb_entity: str = typer.Option(
        None, "--wandb-entity", help="W&B entity (user or team; default: yours).", rich_help_panel="Tracking"
    ),
    wandb_mode: str = typer.Option(
        "online",
        "--wandb-mode",
        help="online, or offline (files under the output dir or $WANDB_DIR; upload later with `wandb sync`).",
        rich_help_panel="Tracking",
    ),
    wandb_artifacts: bool = typer.Option(
        False,
        "--wandb-artifacts",
        help="Also upload each checkpoint as a W&B model artifact.",
        rich_help_panel="Tracking",
    ),
    tensorboard: Path = typer.Option(
        None,
        "--tensorboard",
        help="Write TensorBoard events to DIR/LABEL_seedS (needs the tracking extra).",
        rich_help_panel="Tracking",
    ),
    init: str = typer.Option(
        None,
        "--init",
        help="pi0/pi05: start from pretrained weights (a local checkpoint or hub id, e.g. lerobot/pi05_base), "
        "then convert to the cell; a key that does not load, other than the new mixer's, is an error.",
    ),
    db: DbOption = None,
):
    """Train one action expert; the run is recorded in the database (running -> done | interrupted)."""
    from ..policies.smolmamba.mixers import BROKEN
    from ..training.tracking import TrackingOptions
    from ..training.train import TrainOptions, train

    for broken, reason in BROKEN.items():  # the one asked for is an error instead, from the trainer
        if broken != mixer.strip().lower():
            err_console.print(f"warning: mixer {broken!r} left out: {reason}", highlight=False)

    tracking = TrackingOptions(
        wandb=wandb,
        wandb_project=wandb_project,
        wandb_entity=wandb_entity,
        wandb_mode=wandb_mode,
        wandb_artifacts=wandb_artifacts,
        tensorboard=tensorboard,
    )
    display = TrainDisplay()
    with display:
        result = train(
            TrainOptions(
                mixer=mixer,
                seed=seed,
                name=name,
                dataset=dataset,
                revision=revision,
                steps=steps,
                batch_size=batch_size,
                output=output,
                resume=resume,
                preset=preset,
                save_every=save_every,
                num_workers=num_workers,
                vlm=vlm,
                precision=precision,
                db=db,
                tracking=tracking,
                policy=policy,
                action_mask=action_mask,
                mixer_direction=mixer_direction,
                expert_only=expert_only,
                init=init,
            ),
            on_start=display.start,
            on_step=display.step,
        )
    if result.run_id is None:  # a non-main process of `accelerate launch`
        return
    loss = f"{result.final_loss:.4f}" if result.final_loss is not None else "n/a"
    if result.status == "interrupted":
        err_console.print(
            f"interrupted at step {result.step}: checkpoint {result.checkpoint} (continue with --resume)",
            highlight=False,
        )
        raise typer.Exit(130)
    console.print(
        f"run {result.run_id}: {result.step} steps, final loss {loss}, checkpoint {result.checkpoint}", highlight=False
    )


class TrainDisplay:
    """Progress of a training run on stderr: steps done / total, loss, lr, samples/s over the last 20
    steps, ETA. Drawn from the loop's callback at most once a second, never from a thread of its own:
    a refresh thread would take the GIL from the training step (and from kernel launches on a GPU)."""

    REFRESH_S = 1.0

    def __init__(self):
        self.progress, self.task, self.total, self.window, self.drawn = None, None, 0, [], 0.0

    def start(self, run_info: dict, start_step: int) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        self.progress = Progress(
            TextColumn(f"[bold]{run_info['label']}[/] seed {run_info['seed']}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("loss {task.fields[loss]:.4f}"),
            TextColumn("lr {task.fields[lr]:.2e}"),
            TextColumn("{task.fields[sps]:.1f} samples/s"),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            console=Console(stderr=True),
            auto_refresh=False,
        )
        self.total = run_info["steps"]
        self.task = self.progress.add_task(
            "train", total=self.total, completed=start_step, loss=float("nan"), lr=0.0, sps=0.0
        )
        self.progress.start()

    def step(self, record: dict) -> None:
        self.window = (self.window + [1 / record["samples_per_s"]])[-20:]  # seconds per sample
        self.progress.update(
            self.task,
            completed=record["step"],
            loss=record["loss"],
            lr=record["lr"],
            sps=len(self.window) / sum(self.window),
        )
        now = time.monotonic()
        if now - self.drawn >= self.REFRESH_S or record["step"] == self.total:
            self.progress.refresh()
            self.drawn = now

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        if self.progress is not None:
            self.progress.stop()


def runs_cmd(db: DbOption = None, json_out: JsonOption = False):
    """List the trained (or imported) runs: label, mixer, seed, status, steps, parameters, training precision
    (with the trainable parameters' dtypes), checkpoint."""
    with open_store(db, read_only=True) as store:
        runs = store.runs()
    if json_out:
        rows = [
            {
                c: getattr(r, c)
                for c in (
                    "id",
                    "label",
                    "mixer",
                    "seed",
                    "status",
                    "steps",
                    "trainable_params",
                    "total_params",
                    "precision",
                    "param_dtypes",
                    "dataset",
                    "dataset_revision",
                    "checkpoint",
                    "versions",
                    "config",
                    "created_at",
                    "updated_at",
                )
            }
            for r in runs
        ]
        console.print_json(json.dumps(rows, default=str))
        return
    from rich import box
    from rich.table import Column, Table

    from ..training.precision import describe

    # The paths go under the table, one line each: in a column they fold into pieces that cannot be copied.
    table = Table(
        *(Column(c, no_wrap=True) for c in ("label", "mixer", "seed", "status", "steps", "trainable")),
        Column("precision"),
        box=box.SIMPLE_HEAD,
        show_edge=False,
        pad_edge=False,
        collapse_padding=True,
    )
    for r in runs:
        table.add_row(
            r.label,
            r.mixer or "",
            str(r.seed),
            r.status,
            "" if r.steps is None else str(r.steps),
            "" if r.trainable_params is None else f"{r.trainable_params:,}",
            describe(r.precision, r.param_dtypes),
        )
    console.print(table)
    for r in runs:
        named = (("checkpoint", r.checkpoint), ("dataset", r.dataset))
        paths = [f"{what} {_short_path(path)}" for what, path in named if path]
        if paths:
            console.print(f"{r.label} seed {r.seed}: " + ", ".join(paths), highlight=False)


def _short_path(path: str) -> str:
    """A path as the user would type it here: relative to the working directory when inside it, else from ~."""
    p = Path(path)
    for base, prefix in ((Path.cwd(), ""), (Path.home(), "~/")):
        if p.is_absolute() and p.is_relative_to(base) and p != base:
            return prefix + str(p.relative_to(base))
    return path
