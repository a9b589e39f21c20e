"""Per-task success as a heatmap: which tasks drive a difference between models.

Rows are the tasks, grouped by suite in LIBERO's order and labelled with their instructions; columns
are model x horizon (models side by side within a horizon). Each cell is the task's success rate
averaged over seeds (stats.task_means). With a baseline and candidates, a panel per candidate shows
candidate - baseline per horizon on a diverging scale, the same for every panel.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure  # a bare Figure renders with Agg: no pyplot state, no display

from ..analysis.stats import Summary, suite_order, task_means
from ..fileio import save_figure
from ..libero.suites import Task
from .tables import SUITE_LABELS

PER_TASK_FILE = "success_per_task.png"
DPI = 150
ROW_INCHES = 0.24
COL_INCHES = 0.62


def task_label(task: Task, names: dict[Task, str]) -> str:
    suite, task_id = task
    return names.get(task) or f"{SUITE_LABELS.get(suite, suite)} task {task_id}"


def task_order(summary: Summary) -> list[Task]:
    tasks = {r.task for r in summary.rates}
    return [t for suite in suite_order({s for s, _ in tasks}) for t in sorted(tasks) if t[0] == suite]


def success_matrix(summary: Summary, tasks: list[Task]) -> tuple[np.ndarray, list[tuple[str, int]]]:
    """(tasks x columns) rates in %, NaN where a model did not run a task; columns are (model, horizon)."""
    means = task_means(summary.rates)
    columns = [(m, h) for h in summary.horizons for m in summary.models]
    grid = np.array([[means.get(col, {}).get(t, np.nan) for col in columns] for t in tasks], dtype=float)
    return grid, columns


def _signed(v: float) -> str:
    text = f"{v:+.0f}"
    return "0" if text in ("+0", "-0") else text.replace("-", "−")  # a typographic minus


def _annotate(ax, grid: np.ndarray, dark, fmt) -> None:
    for (i, j), v in np.ndenumerate(grid):
        if not np.isnan(v):
            ax.text(j, i, fmt(v), ha="center", va="center", fontsize=6.5, color="white" if dark(v) else "black")


def _suite_bounds(tasks: list[Task]) -> list[tuple[str, int, int]]:
    """(suite, first row, last row) for each suite block."""
    out: list[tuple[str, int, int]] = []
    for i, (suite, _) in enumerate(tasks):
        if out and out[-1][0] == suite:
            out[-1] = (suite, out[-1][1], i)
        else:
            out.append((suite, i, i))
    return out


def _frame(ax, tasks: list[Task], xlabels: list[str], blocks) -> None:
    ax.set_xticks(range(len(xlabels)), xlabels, fontsize=8)
    ax.xaxis.tick_top()
    ax.tick_params(axis="x", length=0)
    for _, first, _ in blocks[1:]:
        ax.axhline(first - 0.5, color="white", linewidth=3)
    for spine in ax.spines.values():
        spine.set_visible(False)


def plot_per_task(
    summary: Summary, names: dict[Task, str], path: str | Path, compared: tuple[str, ...] | None = None
) -> Path:
    """The heatmap of every model; `compared` (baseline, candidate, ...): a difference panel per candidate."""
    tasks = task_order(summary)
    grid, columns = success_matrix(summary, tasks)
    blocks = _suite_bounds(tasks)
    diffs = []
    if compared is not None:
        base, *candidates = compared
        at = {m: [columns.index((m, h)) for h in summary.horizons] for m in compared}
        diffs = [(cand, grid[:, at[cand]] - grid[:, at[base]]) for cand in candidates]

    widths = [len(columns)] + [len(summary.horizons)] * len(diffs)
    width = 5.2 + COL_INCHES * sum(widths) + 1.4 * len(diffs)
    fig = Figure(figsize=(width, 1.6 + ROW_INCHES * len(tasks)), layout="constrained")
    axes = fig.subplots(1, len(widths), sharey=True, squeeze=False, width_ratios=widths)[0]

    ax = axes[0]
    im = ax.imshow(grid, cmap="viridis", vmin=0, vmax=100, aspect="auto", interpolation="nearest")
    _annotate(ax, grid, lambda v: v < 60, lambda v: f"{v:.0f}")
    _frame(ax, tasks, [f"{m}\nN={h}" for m, h in columns], blocks)
    ax.set_yticks(range(len(tasks)), [task_label(t, names) for t in tasks], fontsize=7)
    ax.set_title("success rate (%), mean over seeds", fontsize=9)
    for k in range(len(models := summary.models), len(columns), len(models)):
        ax.axvline(k - 0.5, color="white", linewidth=3)  # separates the horizons
    fig.colorbar(im, ax=ax, location="bottom", shrink=0.6, aspect=30, pad=0.01)

    # Symmetric about 0 and fitted to the data (in steps of 10), so that typical gaps are not washed out; one
    # scale for every candidate, so that equal colours are equal gaps.
    vlim = max(10.0, 10 * np.ceil(max((np.nanmax(np.abs(d), initial=0) for _, d in diffs), default=0) / 10))
    last = ax
    for last, (cand, diff) in zip(axes[1:], diffs):
        im = last.imshow(diff, cmap="RdBu", vmin=-vlim, vmax=vlim, aspect="auto", interpolation="nearest")
        _annotate(last, diff, lambda v: abs(v) > 0.6 * vlim, _signed)
        last.tick_params(axis="y", length=0)
        _frame(last, tasks, [f"N={h}" for h in summary.horizons], blocks)
        last.set_title(f"{cand} − {compared[0]} (points)", fontsize=9)
        fig.colorbar(im, ax=last, location="bottom", shrink=0.9, aspect=15, pad=0.01)
    # Suite names on the right, centred on their block of rows.
    for suite, first, end in blocks:
        last.annotate(
            SUITE_LABELS.get(suite, suite),
            xy=(1.02, (first + end) / 2),
            xycoords=("axes fraction", "data"),
            rotation=-90,
            va="center",
            ha="left",
            fontsize=9,
            fontweight="bold",
        )
    fig.suptitle("LIBERO success per task", fontsize=11)
    return save_figure(fig, path, DPI)
