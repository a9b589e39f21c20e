"""What a training run records besides its checkpoints: the database row, the JSONL log and tracking.

The loop sees three calls: `step` after each optimizer step, `saved` after each checkpoint, `finished`
once. Step records are buffered and written (log lines and tracking) together, at most once a second
and before every checkpoint is recorded, so a step pays for no file or tracking I/O; the log on disk
still holds every step up to the last checkpoint, which is all a resumed run keeps.
"""

from __future__ import annotations

import time
from pathlib import Path

from .log import TrainingLog
from .tracking import Tracking, open_tracking

FLUSH_EVERY_S = 1.0


class Recorder:
    """The main process's records of one run (`open` creates or updates its row)."""

    def __init__(self, store, run_id: int, log: TrainingLog, tracking: Tracking, last: dict | None, saved_step: int):
        self.store, self.run_id, self.log, self.tracking = store, run_id, log, tracking
        self.last = last  # the newest log record a resumed run keeps (None for a new run)
        self.saved_step = saved_step  # the step of the newest checkpoint
        self._pending: list[dict] = []
        self._flushed_at = time.monotonic()

    @classmethod
    def open(cls, store, *, output: Path, start_step: int, row: dict, tracking_opts, tracking_config: dict):
        """`row`: the run's fields (label, seed, mixer, ...); the log is cut back to `start_step` first."""
        log = TrainingLog(output)
        last = None
        if start_step:
            log.truncate_after(start_step)
            last = log.last()
        fields = {k: v for k, v in row.items() if k not in ("label", "seed")}
        run_id = store.ensure_run(row["label"], row["seed"], status="running", steps=start_step, **fields).id
        tracking = open_tracking(
            tracking_opts,
            label=row["label"],
            seed=row["seed"],
            output=output,
            start_step=start_step,
            config=tracking_config,
        )
        return cls(store, run_id, log, tracking, last, start_step)

    def step(self, record: dict) -> None:
        """One optimizer step's record: step, loss, lr, grad_norm, samples_per_s, data_s, update_s, elapsed_s."""
        self._pending.append(record)
        if time.monotonic() - self._flushed_at >= FLUSH_EVERY_S:
            self.flush()

    def flush(self) -> None:
        if self._pending:
            self.log.extend(self._pending)
            for r in self._pending:
                self.tracking.log(r["step"], {k: v for k, v in r.items() if k not in ("step", "elapsed_s")})
            self._pending = []
        self._flushed_at = time.monotonic()

    def saved(self, step: int, checkpoint: Path) -> None:
        self.flush()  # the log reaches the checkpoint before the row points at it
        self.saved_step = step
        self.store.update_run(self.run_id, steps=step, checkpoint=str(checkpoint))
        self.tracking.checkpoint(checkpoint, step)

    def finished(self, status: str, step: int | None = None, checkpoint: Path | None = None) -> None:
        """status done | interrupted | failed; without `step`, the row keeps its last checkpoint's."""
        self.flush()
        fields = {"status": status, "steps": self.saved_step if step is None else step}
        if checkpoint is not None:
            fields["checkpoint"] = str(checkpoint)
        self.store.update_run(self.run_id, **fields)
        self.tracking.close(status)


class Silent:
    """The other processes of a multi-GPU run record nothing."""

    run_id = None
    last = None

    def step(self, record: dict) -> None:
        pass

    def saved(self, step: int, checkpoint: Path) -> None:
        pass

    def finished(self, status: str, step: int | None = None, checkpoint: Path | None = None) -> None:
        pass
