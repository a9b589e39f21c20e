"""Where in a chunk do predictions go wrong: action error against the demonstrated chunk, per position.

The pure part: from predicted chunks (F frames x K noise samples x H positions x 7 dims) and the
demonstrated chunks (F x H x 7), both in the dataset's action units, each metric per frame and
position (averaged over the K samples), then per position its mean over frames with a percentile
bootstrap CI over frames. No model or dataset here: smolmamba_cli.evaluation.probe feeds it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from ..errors import ParamError, UserError
from .inference import bootstrap_ci

# LIBERO's 7-dim action: delta EEF translation (0-2), rotation (3-5), gripper (6, -1 open / +1 closed).
GROUPS = {"translation": slice(0, 3), "rotation": slice(3, 6), "gripper": slice(6, 7)}
GRIPPER = 6
METRICS = ("mse_translation", "mse_rotation", "mse_gripper", "gripper_agreement")
METRIC_LABELS = {
    "mse_translation": "translation MSE (dims 0-2)",
    "mse_rotation": "rotation MSE (dims 3-5)",
    "mse_gripper": "gripper MSE (dim 6)",
    "gripper_agreement": "gripper sign agreement",
}


@dataclasses.dataclass(frozen=True)
class Curve:
    """One metric along the chunk: mean over frames at each position, with its bootstrap CI."""

    value: np.ndarray  # (H,)
    ci_low: np.ndarray
    ci_high: np.ndarray
    frames: int


def frame_errors(pred: np.ndarray, target: np.ndarray) -> dict[str, np.ndarray]:
    """metric -> (F, H): per frame and position, averaged over the K samples.

    pred (F, K, H, D) or (F, H, D) for one sample; target (F, H, D). An MSE is the mean over the
    group's dims of the squared error; agreement is 1 where the predicted gripper has the
    demonstration's sign."""
    pred, target = np.asarray(pred, dtype=np.float64), np.asarray(target, dtype=np.float64)
    if pred.ndim == 3:
        pred = pred[:, None]
    if pred.ndim != 4 or pred.shape[:1] + pred.shape[2:] != target.shape:
        raise ValueError(f"predictions {pred.shape} do not match demonstrations {target.shape} (want F,K,H,D)")
    sq = (pred - target[:, None]) ** 2
    out = {f"mse_{name}": sq[..., dims].mean(axis=(1, 3)) for name, dims in GROUPS.items()}
    agree = np.sign(pred[..., GRIPPER]) == np.sign(target[:, None, :, GRIPPER])
    out["gripper_agreement"] = agree.mean(axis=1)
    return out


def position_curves(
    errors: dict[str, np.ndarray], *, resamples: int = 10_000, level: float = 0.95, seed: int | None = 0
) -> dict[str, Curve]:
    """metric -> Curve from frame_errors' (F, H) arrays.

    Every position (and every metric) is bootstrapped with a generator freshly seeded the same way,
    so all use the same resampled frames: a band's shape along the chunk is not resampling noise,
    and two models probed on the same frames get the same resamples."""
    if resamples < 1:
        raise ParamError("resamples", f"must be >= 1, got {resamples}")
    if not 0 < level < 1:
        raise ParamError("level", f"must be between 0 and 1 (exclusive), got {level}")
    curves = {}
    for metric, values in errors.items():
        frames, horizon = values.shape
        if frames == 0:
            raise UserError("no frames to probe")
        cis = np.array(
            [bootstrap_ci(values[:, p], resamples, level, np.random.default_rng(seed)) for p in range(horizon)]
        )
        curves[metric] = Curve(values.mean(axis=0), cis[:, 0], cis[:, 1], frames)
    return curves


def curve_rows(curves: dict[str, Curve], samples: int, probe_seed: int | None) -> list[dict]:
    """The rows Store.replace_probe stores: one per (metric, position)."""
    return [
        {
            "position": p,
            "metric": metric,
            "value": float(c.value[p]),
            "ci_low": float(c.ci_low[p]),
            "ci_high": float(c.ci_high[p]),
            "frames": c.frames,
            "samples": samples,
            "probe_seed": probe_seed,
        }
        for metric, c in curves.items()
        for p in range(len(c.value))
    ]


def curves_from_records(records: Iterable) -> dict[str, dict[str, Curve]]:
    """Stored ProbeRecords of one (dataset, split) -> model name ("B0 seed 0") -> metric -> Curve."""
    points: dict[tuple[str, str], list] = {}
    for r in records:
        points.setdefault((f"{r.model} seed {r.seed}", r.metric), []).append(r)
    out: dict[str, dict[str, Curve]] = {}
    for (name, metric), rows in points.items():
        rows.sort(key=lambda r: r.position)
        value, low, high = (
            np.array([getattr(r, f) for r in rows], dtype=float) for f in ("value", "ci_low", "ci_high")
        )
        out.setdefault(name, {})[metric] = Curve(value, low, high, rows[0].frames)
    return out


# --------------------------------------------------------------------------------------- frame choice


def chunk_starts(
    episode_from: Sequence[int], episode_to: Sequence[int], episodes: Iterable[int], per_episode: int, horizon: int
) -> list[int]:
    """Up to `per_episode` frames per episode, evenly spaced over those whose whole demonstrated chunk
    lies inside the episode (so every position is measured on the same frames, with no padding)."""
    if per_episode < 1:
        raise ParamError("per_episode", f"must be >= 1, got {per_episode}")
    starts: list[int] = []
    for e in episodes:
        first, last = episode_from[e], episode_to[e] - horizon  # episode_to is exclusive
        if last < first:
            continue
        starts += sorted({int(round(x)) for x in np.linspace(first, last, per_episode)})
    if not starts:
        raise UserError(f"no selected episode is long enough for a {horizon}-step chunk")
    return starts


# --------------------------------------------------------------------------------------------- figure


def plot_curves(curves: dict[str, dict[str, Curve]], path: str | Path, title: str) -> Path:
    """Error vs chunk position: a panel per metric, a line per model, its bootstrap CI shaded."""
    from matplotlib.figure import Figure  # a bare Figure renders with Agg: no pyplot state, no display

    from ..fileio import save_figure

    metrics = [m for m in METRICS if any(m in c for c in curves.values())]
    cols = 2 if len(metrics) > 1 else 1
    rows = -(-len(metrics) // cols)
    fig = Figure(figsize=(5.5 * cols, 3.4 * rows), layout="constrained")
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    for ax, metric in zip(axes.flat, metrics):
        for name, by_metric in curves.items():
            c = by_metric.get(metric)
            if c is None:
                continue
            x = np.arange(1, len(c.value) + 1)  # 1-based: position 1 is the action executed first
            (line,) = ax.plot(x, c.value, label=name, linewidth=1.5)
            ax.fill_between(x, c.ci_low, c.ci_high, color=line.get_color(), alpha=0.2, linewidth=0)
        ax.set_title(METRIC_LABELS[metric], fontsize=10)
        ax.set_ylabel("fraction of samples" if metric == "gripper_agreement" else "MSE (action units)")
        ax.set_ylim(0, 1.01 if metric == "gripper_agreement" else None)
        ax.grid(True, alpha=0.3)
    for ax in axes.flat[len(metrics) :]:
        ax.set_visible(False)
    for column in axes.T:
        bottom = [ax for ax in column if ax.get_visible()][-1]
        bottom.set_xlabel("position in the predicted chunk")
        bottom.tick_params(labelbottom=True)  # sharex hid them if the panel below is an empty slot
    axes.flat[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=11)
    return save_figure(fig, path, dpi=150)
