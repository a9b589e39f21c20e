"""Training of the action experts (B0: attention, M1: Mamba-1) on LIBERO, the way the paper did it.

`train` is the whole run: its options are checked (`options.validate`), the run is built or restored
(`setup`), then the loop below takes optimizer steps, checkpoints and hands each step's record to the
`recorder` (database row, JSONL log, tracking) and to the caller's `on_step` (the command's display).
accelerate provides data parallelism (`accelerate launch`) and, under `--precision bf16-mixed`, bf16
autocast (see `precision`: by default none, as in lerobot-train).

Layout of an output directory (lerobot's):
    DIR/checkpoints/{step:06d}/pretrained_model/   experts.save_pretrained (policy, processors, run info)
    DIR/checkpoints/{step:06d}/training_state/     optimizer, scheduler, RNG states, step
    DIR/checkpoints/last -> {step:06d}
    DIR/train_log.jsonl                            one record per optimizer step
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

import torch

from ..data.batch import to_policy_batch
from ..errors import UserError, param
from .options import TrainOptions, TrainSettings, validate
from .recorder import Recorder, Silent
from .setup import Session, make_accelerator, run_row, save, setup


@dataclasses.dataclass(frozen=True)
class TrainResult:
    run_id: int | None  # None on the non-main processes of a multi-GPU run
    checkpoint: Path  # the newest pretrained_model dir
    final_loss: float | None
    step: int
    status: str  # done | interrupted
    output_dir: Path


def _check_run_slot(store, settings: TrainSettings) -> None:
    """(label, seed) names one run: a second training elsewhere would orphan the first one's rollouts."""
    run = store.find_run(settings.label, settings.opts.seed)
    if run is not None and run.checkpoint and not Path(run.checkpoint).is_relative_to(settings.output):
        raise UserError(
            f"{settings.label} seed {settings.opts.seed} is already recorded with checkpoint {run.checkpoint}: "
            f"choose another {param('name')} or {param('seed')}"
        )


def train(
    opts: TrainOptions,
    on_start: Callable[[dict, int], None] | None = None,
    on_step: Callable[[dict], None] | None = None,
) -> TrainResult:
    """Train one expert; records the run in the database (status running -> done | interrupted).

    On the main process, `on_start(run_info, start_step)` is called once the run is built, and
    `on_step(record)` after each optimizer step with the record the log gets (step, loss, lr,
    grad_norm, samples_per_s, data_s, update_s, elapsed_s)."""
    settings = validate(opts)
    accelerator = make_accelerator(opts.precision)
    main = accelerator.is_main_process
    threads = torch.get_num_threads()
    with contextlib.ExitStack() as resources:  # unwound last to first: the store, then accelerate, then threads
        resources.callback(torch.set_num_threads, threads)
        resources.callback(accelerator.end_training)
        if opts.preset == "tiny" and accelerator.device.type == "cpu":
            # The tiny model's matrices are too small to split: one thread is several times faster
            # than OpenMP's, which also stalls badly on a shared machine.
            torch.set_num_threads(1)
        store = None
        if main:
            from ..results.store import Store

            store = resources.enter_context(Store(opts.db))
            _check_run_slot(store, settings)
        if settings.source is None:  # the tiny preset's default dataset, recorded once into the cache
            from ..data.datasets import resolve_source
            from ..data.tiny_dataset import build_tiny_dataset

            with accelerator.main_process_first():
                settings = dataclasses.replace(settings, source=resolve_source(str(build_tiny_dataset())))
        if main:
            settings.output.mkdir(parents=True, exist_ok=True)
        session = setup(settings, accelerator)
        if main:
            row, tracking_config = run_row(settings, session)
            recorder = Recorder.open(
                store,
                output=settings.output,
                start_step=session.step,
                row=row,
                tracking_opts=opts.tracking,
                tracking_config=tracking_config,
            )
            if on_start is not None:
                on_start(session.run_info, session.step)
        else:
            recorder, on_step = Silent(), None
        return _loop(settings, session, recorder, on_step)


def _loop(settings: TrainSettings, session: Session, recorder, on_step) -> TrainResult:
    from lerobot.utils.constants import PRETRAINED_MODEL_DIR
    from lerobot.utils.utils import cycle

    accelerator, steps, batch_size = session.accelerator, settings.opts.steps, settings.opts.batch_size
    step = session.step
    checkpoint = settings.resume_from / PRETRAINED_MODEL_DIR if settings.resume_from is not None else None
    loss = recorder.last["loss"] if recorder.last else None
    elapsed = (recorder.last["elapsed_s"] if recorder.last else 0.0) - time.perf_counter()
    status, batches = "done", cycle(session.loader)
    try:
        with _StopRequest() as stop:
            while step < steps:
                t0 = time.perf_counter()
                lr = session.optimizer.param_groups[0]["lr"]  # the rate this step applies
                batch = to_policy_batch(next(batches), session.pre)
                t1 = time.perf_counter()
                loss_t, grad_norm = update(
                    session.policy, batch, session.optimizer, session.scheduler, accelerator, session.grad_clip
                )
                if accelerator.num_processes > 1:
                    loss_t = accelerator.reduce(loss_t, reduction="mean")
                loss, step, t2 = loss_t.item(), step + 1, time.perf_counter()  # item() syncs: the step is done
                record = {
                    "step": step,
                    "loss": loss,
                    "lr": lr,
                    "grad_norm": float(grad_norm),
                    "samples_per_s": batch_size / (t2 - t0),
                    "data_s": round(t1 - t0, 6),
                    "update_s": round(t2 - t1, 6),
                    "elapsed_s": round(elapsed + t2, 3),
                }
                recorder.step(record)
                if on_step is not None:
                    on_step(record)
                if not math.isfinite(loss):
                    raise UserError(f"loss is {loss} at step {step}: training diverged")
                stop_now = _agree(stop.requested, accelerator)
                if step % settings.save_every == 0 or step == steps or stop_now:
                    checkpoint = save(settings, step, session)
                    recorder.saved(step, checkpoint)
                if stop_now:
                    status = "interrupted"
                    break
    except BaseException as exc:  # a second Ctrl-C, or a failure: the row keeps the last checkpoint
        recorder.finished("interrupted" if isinstance(exc, KeyboardInterrupt) else "failed")
        raise
    recorder.finished(status, step, checkpoint)
    return TrainResult(recorder.run_id, checkpoint, loss, step, status, settings.output)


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


def _agree(flag: bool, accelerator) -> bool:
    """Every rank stops at the same step (a signal may reach the ranks at different times)."""
    if accelerator.num_processes == 1:
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=accelerator.device)
    return bool(accelerator.reduce(t, reduction="sum").item() > 0)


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
