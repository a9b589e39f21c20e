"""Experiment tracking of a training run: Weights & Biases and/or TensorBoard, both optional dependencies.

The training loop sees one small interface (`open_tracking` -> `Tracking.log / checkpoint / close`);
which backends run behind it is the options' business. Both are imported only when asked for, and
`check` names a missing one before anything is trained or written.

W&B: run name LABEL_seedS, files under the output dir (or $WANDB_DIR); its id is derived from the
output dir, so a `--resume`d run continues the same W&B run. TensorBoard: events go to DIR/LABEL_seedS,
and a resumed run purges the events past its checkpoint (like the JSONL log, no step is logged twice).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import json
import os
from pathlib import Path

from ..errors import ParamError, UserError, param

WANDB_MODES = ("online", "offline")
DEFAULT_PROJECT = "smva"
INSTALL_HINT = "pip install 'smolmamba-cli[tracking]'"


@dataclasses.dataclass(frozen=True)
class TrackingOptions:
    wandb: bool = False
    wandb_project: str = DEFAULT_PROJECT
    wandb_entity: str | None = None
    wandb_mode: str = "online"
    wandb_artifacts: bool = False  # each checkpoint's pretrained_model dir as a W&B model artifact
    tensorboard: Path | None = None  # log dir; the run writes DIR/LABEL_seedS

    @property
    def enabled(self) -> bool:
        return self.wandb or self.tensorboard is not None


def _require(module: str, option: str, package: str):
    try:
        return importlib.import_module(module)
    except ImportError:
        raise UserError(f"{option} needs the {package} package, which is not installed ({INSTALL_HINT})") from None


def check(opts: TrackingOptions) -> None:
    """Refuse bad or unusable tracking options (a missing package, an unknown mode) before a run starts."""
    if opts.wandb_mode not in WANDB_MODES:
        raise ParamError("wandb_mode", f"must be one of {', '.join(WANDB_MODES)} (got {opts.wandb_mode!r})")
    if opts.wandb:
        if not opts.wandb_project.strip():
            raise ParamError("wandb_project", "must not be empty")
        _require("wandb", param("wandb", True), "wandb")
    elif opts.wandb_artifacts:
        raise ParamError("wandb_artifacts", "needs W&B logging turned on")
    if opts.tensorboard is not None:
        _require("torch.utils.tensorboard", param("tensorboard"), "tensorboard")


def run_name(label: str, seed: int) -> str:
    return f"{label}_seed{seed}"


def wandb_run_id(label: str, seed: int, output: Path) -> str:
    """Stable per (run, output dir): a resumed run logs into the same W&B run, another output dir does not."""
    digest = hashlib.sha256(str(Path(output).absolute()).encode()).hexdigest()[:8]
    return f"{run_name(label, seed)}-{digest}".replace("/", "-")[:64]


class Tracking:
    """The backends of one run. Metrics are logged as train/NAME against the optimizer step."""

    def __init__(self, opts: TrackingOptions, *, wandb_run=None, writer=None):
        self.opts, self._wandb, self._writer = opts, wandb_run, writer

    def log(self, step: int, metrics: dict[str, float]) -> None:
        scalars = {f"train/{k}": float(v) for k, v in metrics.items()}
        if self._wandb is not None:
            self._wandb.log(scalars, step=step)
        if self._writer is not None:
            for key, value in scalars.items():
                self._writer.add_scalar(key, value, step)

    def checkpoint(self, path: Path, step: int) -> None:
        """A saved pretrained_model dir: uploaded as an artifact when asked for."""
        if self._wandb is None or not self.opts.wandb_artifacts:
            return
        import wandb

        artifact = wandb.Artifact(f"{self._wandb.name}-model".replace("/", "-"), type="model", metadata={"step": step})
        artifact.add_dir(str(path))
        self._wandb.log_artifact(artifact, aliases=[f"step-{step}", "latest"])

    def close(self, status: str) -> None:
        """status: done | interrupted | failed (W&B marks the latter two as failed runs)."""
        if self._writer is not None:
            self._writer.close()
        if self._wandb is not None:
            self._wandb.finish(exit_code=0 if status == "done" else 1)


def open_tracking(
    opts: TrackingOptions, *, label: str, seed: int, output: Path, config: dict, start_step: int
) -> Tracking:
    """Start the asked-for backends; `config` (training options, policy config, parameter counts,
    versions) becomes the W&B run config and a TensorBoard text entry."""
    wandb_run = writer = None
    if opts.wandb:
        import wandb

        wandb_run = wandb.init(
            project=opts.wandb_project,
            entity=opts.wandb_entity,
            mode=opts.wandb_mode,
            name=run_name(label, seed),
            id=wandb_run_id(label, seed, output),
            resume="allow",
            config=config,
            dir=os.environ.get("WANDB_DIR", str(output)),
        )
    if opts.tensorboard is not None:
        from torch.utils.tensorboard import SummaryWriter

        log_dir = Path(opts.tensorboard).expanduser() / run_name(label, seed)
        # purge_step: events a crashed run logged past its checkpoint are dropped on resume.
        writer = SummaryWriter(str(log_dir), purge_step=start_step + 1 if start_step else None)
        if not start_step:
            writer.add_text("config", "```json\n" + json.dumps(config, indent=2, default=str) + "\n```", 0)
    return Tracking(opts, wandb_run=wandb_run, writer=writer)
