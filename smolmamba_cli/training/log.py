"""The training log: one JSON object per optimizer step (step, loss, lr, samples/s, ...) in a JSONL file.

Appending keeps the file valid after a crash (at worst the last line is cut, and is skipped on reading);
a resumed run first drops the lines past its checkpoint, so the log never holds a step twice.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path

from ..errors import UserError

LOG_NAME = "train_log.jsonl"


def read_log(path: str | os.PathLike) -> list[dict]:
    """Every complete record of a log, in file order."""
    path = Path(path)
    if path.is_dir():
        path = path / LOG_NAME
    if not path.is_file():
        raise UserError(f"training log {path} does not exist")
    records = []
    with open(path, encoding="utf-8") as f:
        for line in f:
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:  # a line cut by a crash
                continue
    return records


class TrainingLog:
    """Appends step records to DIR/train_log.jsonl."""

    def __init__(self, output_dir: str | os.PathLike):
        self.path = Path(output_dir) / LOG_NAME

    def truncate_after(self, step: int) -> None:
        """Keep only the records up to `step` (the checkpoint a run resumes from)."""
        if not self.path.is_file():
            return
        kept = [r for r in read_log(self.path) if r.get("step", 0) <= step]
        from ..fileio import atomic_text

        with atomic_text(self.path) as f:
            f.writelines(json.dumps(r) + "\n" for r in kept)

    def last(self) -> dict | None:
        """The newest complete record, if any."""
        records = read_log(self.path) if self.path.is_file() else []
        return records[-1] if records else None

    def append(self, record: dict) -> None:
        self.extend([record])

    def extend(self, records: list[dict]) -> None:
        """Append records in one write (the trainer writes its buffered steps together)."""
        with open(self.path, "a", encoding="utf-8") as f:
            f.write("".join(json.dumps(r) + "\n" for r in records))


def plot_loss_curves(
    log_paths: Iterable[str | os.PathLike],
    out_png: str | os.PathLike,
    labels: Iterable[str] | None = None,
    smooth: int = 0,
) -> Path:
    """Training loss against step for each log (a file or a training output dir) in one PNG.

    `smooth` > 1 also draws a centred moving average over that many steps (raw curves are noisy)."""
    import numpy as np
    from matplotlib.figure import Figure  # a bare Figure renders with Agg: no pyplot state, no display

    from ..fileio import save_figure

    log_paths = [Path(p) for p in log_paths]
    if not log_paths:
        raise UserError("no training logs to plot")
    labels = list(labels) if labels is not None else [p.parent.name if p.is_file() else p.name for p in log_paths]
    fig = Figure(figsize=(7, 4))
    ax = fig.subplots()
    for path, label in zip(log_paths, labels, strict=True):
        records = [r for r in read_log(path) if "loss" in r]
        if not records:
            raise UserError(f"training log {path} has no loss records")
        steps = np.array([r["step"] for r in records])
        loss = np.array([r["loss"] for r in records], dtype=float)
        if smooth > 1 and len(loss) >= smooth:
            (line,) = ax.plot(steps, loss, alpha=0.25, linewidth=0.8)
            kernel = np.ones(smooth) / smooth
            ax.plot(
                steps[smooth // 2 : smooth // 2 + len(loss) - smooth + 1],
                np.convolve(loss, kernel, "valid"),
                color=line.get_color(),
                label=label,
            )
        else:
            ax.plot(steps, loss, label=label)
    ax.set_xlabel("optimizer step")
    ax.set_ylabel("flow-matching loss")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return save_figure(fig, out_png, dpi=120)
