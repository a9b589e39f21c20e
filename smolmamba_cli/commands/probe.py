"""`smva probe`: per-position action error of predicted chunks on dataset frames, without the simulator.

The model and dataset side lives here (loading through experts/datasets, batching, fixed noise); the
statistics are smolmamba_cli.analysis.probe's pure functions.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from .common import DbOption, console, csv_list, open_store

SHOWN_POSITIONS = (1, 10, 25, 50)  # 1-based positions printed in the summary table


def _device(name: str | None) -> str:
    import torch

    return name or ("cuda" if torch.cuda.is_available() else "cpu")


def _run_identity(ckpt: Path) -> tuple[str, int, dict]:
    from ..errors import UserError
    from ..experts import read_run_info

    info = read_run_info(ckpt)
    if "label" not in info or "seed" not in info:
        raise UserError(f"checkpoint {ckpt} has no label and seed in its smva_run.json: cannot name its run")
    return str(info["label"]), int(info["seed"]), info


def predict_chunks(policy, preprocessor, postprocessor, dataset, starts: list[int], samples: int, seed: int,
                   batch_size: int) -> tuple[np.ndarray, np.ndarray]:
    """(predictions (F, K, H, D), demonstrations (F, H, D)), both in the dataset's action units.

    The noise of frame f, sample k is drawn from one generator seeded with `seed`, whatever the batch
    size, so every model probed with the same seed starts from the same noise on the same frames."""
    import torch
    from torch.utils.data import default_collate

    from ..data.datasets import ACTION
    from ..training.train import to_policy_batch

    cfg = policy.config
    noise = torch.randn((len(starts), samples, cfg.chunk_size, cfg.max_action_dim),
                        generator=torch.Generator().manual_seed(seed))
    device = next(policy.parameters()).device
    preds, targets = [], []
    for i in range(0, len(starts), batch_size):
        items = [dataset[j] for j in starts[i:i + batch_size]]
        targets.append(torch.stack([item[ACTION] for item in items]).numpy())
        inputs = default_collate([{k: v for k, v in item.items() if not k.startswith(ACTION)} for item in items])
        inputs = to_policy_batch(inputs, preprocessor)
        chunk = []
        with torch.inference_mode():
            for k in range(samples):
                # predict_action_chunk rewrites the camera entries of its batch: give it a fresh dict.
                actions = policy.predict_action_chunk(dict(inputs), noise=noise[i:i + batch_size, k].to(device))
                chunk.append(postprocessor(actions).float().cpu().numpy())
        preds.append(np.stack(chunk, axis=1))
    return np.concatenate(preds), np.concatenate(targets)


def _summary_table(name: str, curves: dict, level: float):
    from rich.table import Table

    from ..analysis.probe import METRIC_LABELS

    horizon = len(next(iter(curves.values())).value)
    shown = sorted({p for p in SHOWN_POSITIONS if p <= horizon} | {horizon})
    table = Table(title=f"{name}: error at chunk positions (mean [{level:.0%} CI] over "
                        f"{next(iter(curves.values())).frames} frames)")
    table.add_column("metric")
    for p in shown:
        table.add_column(f"pos {p}", justify="right")
    for metric, c in curves.items():
        table.add_row(METRIC_LABELS[metric], *(f"{c.value[p - 1]:.4g} [{c.ci_low[p - 1]:.3g}, {c.ci_high[p - 1]:.3g}]"
                                               for p in shown))
    return table


def register(app: typer.Typer) -> None:
    @app.command("probe", help="Where in the chunk predictions go wrong: per-position error against the "
                 "demonstrated chunk. Per run and position: MSE of translation (dims 0-2), rotation (3-5) and "
                 "gripper (6) in the dataset's action units, and gripper sign agreement, with bootstrap CIs "
                 "over frames. Stored in the database; a re-run replaces the run's rows for the dataset and split.")
    def probe_cmd(
        checkpoints: str = typer.Option(..., "--checkpoints", help="Comma-separated checkpoint dirs (a "
                                        "pretrained_model dir or a training output dir)."),
        dataset: str = typer.Option(..., "--dataset", help="LeRobot dataset: a local root or a hub id."),
        revision: str | None = typer.Option(None, "--revision", help="Hub revision of --dataset."),
        episodes: str = typer.Option("all", "--episodes", help="Episodes to probe, e.g. held-out 40-49, "
                                     "3,7,10-12 or last:10 (also the split name stored)."),
        frames_per_episode: int = typer.Option(10, "--frames-per-episode", help="Frames per episode, evenly "
                                               "spaced over those whose whole demonstrated chunk is in it."),
        samples: int = typer.Option(4, "--samples", help="Predicted chunks per frame (noise samples)."),
        seed: int = typer.Option(0, "--seed", help="Seed of the noise and of the bootstrap."),
        resamples: int = typer.Option(10_000, "--resamples", help="Bootstrap resamples of the frames."),
        ci: float = typer.Option(0.95, "--ci", help="Confidence level of the bootstrap interval."),
        batch_size: int = typer.Option(8, "--batch-size", help="Frames per forward pass."),
        device: str | None = typer.Option(None, "--device", help="Torch device (default: cuda if available)."),
        plot: Path | None = typer.Option(None, "--plot", help="PNG of error vs chunk position for every run "
                                         "stored on this dataset and split."),
        db: DbOption = None,
    ):
        from ..data.datasets import check_dataset, open_training_data, resolve_source
        from ..errors import UserError
        from ..experts import load_pretrained, mixer_name, resolve_checkpoint
        from ..analysis.probe import chunk_starts, curve_rows, curves_from_records, frame_errors, parse_episodes, \
            plot_curves, position_curves

        for name, value in (("--samples", samples), ("--batch-size", batch_size)):
            if value < 1:
                raise UserError(f"{name} must be >= 1, got {value}")
        # Everything that can fail cheaply fails before a model is loaded.
        ckpts = [resolve_checkpoint(c) for c in csv_list(checkpoints)]
        identities = [_run_identity(c) for c in ckpts]
        source = resolve_source(dataset, revision)
        check_dataset(source)
        dataset_name = source.name + (f"@{revision}" if revision else "")
        split = episodes.strip()
        store = open_store(db)
        device = _device(device)

        for ckpt, (label, run_seed, info) in zip(ckpts, identities):
            policy, pre, post, _ = load_pretrained(ckpt, device)
            data = open_training_data(source, policy.config)
            chosen = parse_episodes(split, len(data.episode_from))
            starts = chunk_starts(data.episode_from, data.episode_to, chosen, frames_per_episode,
                                  policy.config.chunk_size)
            console.print(f"{label} seed {run_seed}: {len(starts)} frames from {len(chosen)} episodes x {samples} "
                          f"samples on {device}")
            pred, target = predict_chunks(policy, pre, post, data.dataset, starts, samples, seed, batch_size)
            curves = position_curves(frame_errors(pred, target), resamples=resamples, level=ci, seed=seed)
            run = store.find_run(label, run_seed) or store.ensure_run(
                label, run_seed, mixer=mixer_name(info.get("mixer", policy.config.temporal_mixer)),
                checkpoint=str(ckpt))
            store.replace_probe(run.id, dataset_name, split, curve_rows(curves, samples, seed))
            console.print(_summary_table(f"{label} seed {run_seed}", curves, ci))
            del policy  # free the device before the next checkpoint

        if plot is not None:
            curves_by_run = curves_from_records(store.probe_rows(dataset=dataset_name, split=split))
            title = f"Chunk error vs position on {Path(source.name).name}, episodes {split} (shaded: {ci:.0%} CI)"
            console.print(f"wrote {plot_curves(curves_by_run, plot, title)}")
