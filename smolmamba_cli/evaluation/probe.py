"""The model and dataset side of the chunk-error probe: predicted chunks of checkpoints on dataset frames,
with fixed noise, stored per run. The statistics are smolmamba_cli.analysis.probe's pure functions;
`smva probe` and `smva quickstart` call `probe_checkpoints`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from ..errors import ParamError, UserError


@dataclasses.dataclass(frozen=True)
class ProbeResult:
    label: str
    seed: int
    curves: dict  # metric -> analysis.probe.Curve


def default_device(name: str | None) -> str:
    import torch

    return name or ("cuda" if torch.cuda.is_available() else "cpu")


def run_identity(ckpt: Path) -> tuple[str, int, dict]:
    from ..experts import read_run_info

    info = read_run_info(ckpt)
    if "label" not in info or "seed" not in info:
        raise UserError(f"checkpoint {ckpt} has no label and seed in its smva_run.json: cannot name its run")
    return str(info["label"]), int(info["seed"]), info


def predict_chunks(
    policy, preprocessor, postprocessor, dataset, starts: list[int], samples: int, seed: int, batch_size: int
) -> tuple[np.ndarray, np.ndarray]:
    """(predictions (F, K, H, D), demonstrations (F, H, D)), both in the dataset's action units.

    The noise of frame f, sample k is drawn from one generator seeded with `seed`, whatever the batch
    size, so every model probed with the same seed starts from the same noise on the same frames."""
    import torch
    from torch.utils.data import default_collate

    from ..data.batch import to_policy_batch
    from ..data.datasets import ACTION

    cfg = policy.config
    noise = torch.randn(
        (len(starts), samples, cfg.chunk_size, cfg.max_action_dim), generator=torch.Generator().manual_seed(seed)
    )
    device = next(policy.parameters()).device
    preds, targets = [], []
    for i in range(0, len(starts), batch_size):
        items = [dataset[j] for j in starts[i : i + batch_size]]
        targets.append(torch.stack([item[ACTION] for item in items]).numpy())
        inputs = default_collate([{k: v for k, v in item.items() if not k.startswith(ACTION)} for item in items])
        inputs = to_policy_batch(inputs, preprocessor)
        chunk = []
        with torch.inference_mode():
            for k in range(samples):
                # predict_action_chunk rewrites the camera entries of its batch: give it a fresh dict.
                actions = policy.predict_action_chunk(dict(inputs), noise=noise[i : i + batch_size, k].to(device))
                chunk.append(postprocessor(actions).float().cpu().numpy())
        preds.append(np.stack(chunk, axis=1))
    return np.concatenate(preds), np.concatenate(targets)


def probe_checkpoints(
    db: str | None,
    checkpoints: list[str],
    dataset: str,
    revision: str | None = None,
    *,
    episodes: str = "all",
    frames_per_episode: int = 10,
    samples: int = 4,
    seed: int = 0,
    resamples: int = 10_000,
    level: float = 0.95,
    batch_size: int = 8,
    device: str | None = None,
    log: Callable[[str], None] = print,
) -> Iterator[ProbeResult]:
    """Probe each checkpoint on the selected episodes, replace its run's stored curve for (dataset, split)
    in the database `db`, and yield its curves. Everything that can fail cheaply fails before a model is
    loaded or the database is opened."""
    from ..analysis.probe import chunk_starts, curve_rows, frame_errors, position_curves
    from ..data.datasets import check_dataset, open_training_data, resolve_source
    from ..experts import load_pretrained, mixer_name, resolve_checkpoint
    from ..results.store import Store
    from ..specs import parse_episodes

    for name, value in (("samples", samples), ("batch_size", batch_size)):
        if value < 1:
            raise ParamError(name, f"must be >= 1, got {value}")
    ckpts = [resolve_checkpoint(c) for c in checkpoints]
    identities = [run_identity(c) for c in ckpts]
    source = resolve_source(dataset, revision)
    check_dataset(source)
    name = dataset_name(source, revision)
    split = episodes.strip()
    device = default_device(device)
    with Store(db) as store:
        for ckpt, (label, run_seed, info) in zip(ckpts, identities, strict=True):
            policy, pre, post, _ = load_pretrained(ckpt, device)
            data = open_training_data(source, policy.config)
            chosen = parse_episodes(split, len(data.episode_from))
            starts = chunk_starts(
                data.episode_from, data.episode_to, chosen, frames_per_episode, policy.config.chunk_size
            )
            log(
                f"{label} seed {run_seed}: {len(starts)} frames from {len(chosen)} episodes x {samples} samples "
                f"on {device}"
            )
            pred, target = predict_chunks(policy, pre, post, data.dataset, starts, samples, seed, batch_size)
            curves = position_curves(frame_errors(pred, target), resamples=resamples, level=level, seed=seed)
            run = store.find_run(label, run_seed) or store.ensure_run(
                label, run_seed, mixer=mixer_name(info.get("mixer", policy.config.temporal_mixer)), checkpoint=str(ckpt)
            )
            store.replace_probe(run.id, name, split, curve_rows(curves, samples, seed))
            del policy  # free the device before the next checkpoint
            yield ProbeResult(label, run_seed, curves)


def dataset_name(source, revision: str | None) -> str:
    """The dataset as probe rows name it: its source, with the revision when one was asked for."""
    return source.name + (f"@{revision}" if revision else "")
