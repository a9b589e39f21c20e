"""`smva probe`: per-position action error of predicted chunks on dataset frames, without the simulator.

The work is smolmamba_cli.evaluation.probe's (models, data, storage) and analysis.probe's (statistics).
"""

from __future__ import annotations

from pathlib import Path

import typer

from ..specs import csv_list
from .common import DbOption, console, flag_errors, open_store

SHOWN_POSITIONS = (1, 10, 25, 50)  # 1-based positions printed in the summary table


def summary_table(name: str, curves: dict, level: float):
    from rich.table import Table

    from ..analysis.probe import METRIC_LABELS

    horizon = len(next(iter(curves.values())).value)
    shown = sorted({p for p in SHOWN_POSITIONS if p <= horizon} | {horizon})
    table = Table(
        title=f"{name}: error at chunk positions (mean [{level:.0%} CI] over "
        f"{next(iter(curves.values())).frames} frames)"
    )
    table.add_column("metric")
    for p in shown:
        table.add_column(f"pos {p}", justify="right")
    for metric, c in curves.items():
        table.add_row(
            METRIC_LABELS[metric],
            *(f"{c.value[p - 1]:.4g} [{c.ci_low[p - 1]:.3g}, {c.ci_high[p - 1]:.3g}]" for p in shown),
        )
    return table


def compare_table(results: list, positions=(1, 25, 50)):
    """Several runs side by side, a row each, means only: translation MSE and gripper sign agreement at a
    few chunk positions (a compact view, e.g. quickstart's)."""
    from rich.table import Table

    table = Table(
        title="Chunk error by position in the predicted chunk (mean over frames)",
        caption="MSE@P: translation MSE (dims 0-2) at position P; grip@P: gripper sign agreement",
    )
    table.add_column("model")
    for metric in ("MSE", "grip"):
        for p in positions:
            table.add_column(f"{metric}@{p}", justify="right")
    for r in results:
        cells = [
            f"{c.value[p - 1]:.3g}" if p <= len(c.value) else ""
            for c in (r.curves["mse_translation"], r.curves["gripper_agreement"])
            for p in positions
        ]
        table.add_row(f"{r.label} seed {r.seed}", *cells)
    return table


PROBE_HELP = (
    "Where in the chunk predictions go wrong: per-position error against the demonstrated chunk. Per run "
    "and position: MSE of translation (dims 0-2), rotation (3-5) and gripper (6) in the dataset's action "
    "units, and gripper sign agreement, with bootstrap CIs over frames. Stored in the database; a re-run "
    "replaces the run's rows for the dataset and split."
)


@flag_errors(level="--ci", per_episode="--frames-per-episode")
def probe_cmd(
    checkpoints: str = typer.Option(
        ..., "--checkpoints", help="Comma-separated checkpoint dirs (a pretrained_model dir or a training output dir)."
    ),
    dataset: str = typer.Option(..., "--dataset", help="LeRobot dataset: a local root or a hub id."),
    revision: str | None = typer.Option(None, "--revision", help="Hub revision of --dataset."),
    episodes: str = typer.Option(
        "all",
        "--episodes",
        help="Episodes to probe, e.g. held-out 40-49, 3,7,10-12 or last:10 (also the split name stored).",
    ),
    frames_per_episode: int = typer.Option(
        10,
        "--frames-per-episode",
        help="Frames per episode, evenly spaced over those whose whole demonstrated chunk is in it.",
    ),
    samples: int = typer.Option(4, "--samples", help="Predicted chunks per frame (noise samples)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the noise and of the bootstrap."),
    resamples: int = typer.Option(10_000, "--resamples", help="Bootstrap resamples of the frames."),
    ci: float = typer.Option(0.95, "--ci", help="Confidence level of the bootstrap interval."),
    batch_size: int = typer.Option(8, "--batch-size", help="Frames per forward pass."),
    device: str | None = typer.Option(None, "--device", help="Torch device (default: cuda if available)."),
    plot: Path | None = typer.Option(
        None, "--plot", help="PNG of error vs chunk position for every run stored on this dataset and split."
    ),
    db: DbOption = None,
):
    from ..analysis.probe import curves_from_records, plot_curves
    from ..data.datasets import resolve_source
    from ..evaluation.probe import dataset_name, probe_checkpoints

    for result in probe_checkpoints(
        db,
        csv_list(checkpoints),
        dataset,
        revision,
        episodes=episodes,
        frames_per_episode=frames_per_episode,
        samples=samples,
        seed=seed,
        resamples=resamples,
        level=ci,
        batch_size=batch_size,
        device=device,
        log=lambda msg: console.print(msg, highlight=False),
    ):
        console.print(summary_table(f"{result.label} seed {result.seed}", result.curves, ci))

    if plot is not None:
        source = resolve_source(dataset, revision)
        split = episodes.strip()
        with open_store(db, read_only=True) as store:
            rows = store.probe_rows(dataset=dataset_name(source, revision), split=split)
        curves_by_run = curves_from_records(rows)
        title = f"Chunk error vs position on {Path(source.name).name}, episodes {split} (shaded: {ci:.0%} CI)"
        console.print(f"wrote {plot_curves(curves_by_run, plot, title)}")
