"""The paper's figures: success rate vs execution horizon, mean over seeds with ±1 std bands."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure  # a bare Figure renders with Agg: no pyplot state, no display

from ..analysis.stats import CellStats, Summary
from ..fileio import save_figure
from .paper import scope
from .tables import SUITE_LABELS

OVERALL_FILE = "success_vs_horizon.png"
SUITES_FILE = "success_vs_horizon_per_suite.png"
DPI = 150
LINESTYLES = ("-", "--", ":", "-.")
LEGEND_COLUMNS = 5  # the legend wraps into rows beyond, so that many models fit under a narrow figure


def _draw(ax, cells: dict[str, dict[int, CellStats]], models: list[str], pair: tuple[str, str] | None) -> None:
    """One axes: a line per model with its std band, and the candidate - baseline gap at each horizon."""
    colors = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, m in enumerate(models):
        if not cells.get(m):
            continue
        hs = sorted(cells[m])
        mean = np.array([cells[m][h].mean for h in hs])
        std = np.array([cells[m][h].std for h in hs])
        color = colors[i % len(colors)]
        # Past the colour cycle (a registry of mixers has more models than colours), the dashes tell them apart.
        dashes = LINESTYLES[i // len(colors) % len(LINESTYLES)]
        ax.plot(hs, mean, marker="o", color=color, linestyle=dashes, label=m)
        ax.fill_between(hs, mean - std, mean + std, color=color, alpha=0.2, linewidth=0)
    if pair is not None:
        base, cand = (cells.get(m, {}) for m in pair)
        for h in sorted(base.keys() & cand.keys()):
            low, high = sorted((base[h].mean, cand[h].mean))
            ax.vlines(h, low, high, colors="0.4", linestyles=":", linewidth=1)
            gap = f"{cand[h].mean - base[h].mean:+.1f}".replace("-", "−")  # a typographic minus
            ax.annotate(
                gap,
                (h, high),
                xytext=(0, 8),
                textcoords="offset points",
                ha="center",
                fontsize=9,
                color="0.2",
                bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8},
            )
    horizons = sorted({h for m in models for h in cells.get(m, {})})
    ax.set_xticks(horizons)
    ax.set_xticklabels([f"N={h}" for h in horizons])
    pad = max(1.0, 0.06 * (horizons[-1] - horizons[0]))
    ax.set_xlim(horizons[0] - pad, horizons[-1] + pad)
    ax.set_ylim(0, 105)
    ax.grid(True, alpha=0.3)


def wrap_to_width(text, width: float) -> None:
    """Break a Text artist's lines at spaces so none is wider than `width` pixels once drawn: a title set
    for a wide figure would otherwise be cut off at both sides of a narrow one (one suite, one family)."""
    renderer = FigureCanvasAgg(text.figure).get_renderer()
    lines = []
    for paragraph in text.get_text().split("\n"):
        line = ""
        for word in paragraph.split(" "):
            text.set_text(f"{line} {word}" if line else word)
            if line and text.get_window_extent(renderer).width > width:
                lines.append(line)
                line = word
            else:
                line = text.get_text()
        lines.append(line)
    text.set_text("\n".join(lines))


def fitted_suptitle(fig: Figure, title: str, **kwargs) -> None:
    """The figure's title, wrapped to its width."""
    wrap_to_width(fig.suptitle(title, **kwargs), 0.96 * fig.bbox.width)


def figure_legend(fig: Figure) -> None:
    """The models' legend below the panels: inside one it would sit on the gap labels of low rates."""
    entries = {label: handle for ax in fig.axes for handle, label in zip(*ax.get_legend_handles_labels())}
    if entries:
        columns = min(len(entries), LEGEND_COLUMNS)
        fig.legend(entries.values(), entries.keys(), loc="outside lower center", ncols=columns, frameon=False)


def thin_x_tick_labels(fig: Figure) -> None:
    """Hide each x tick label that, once drawn, would overlap the last one kept (N=8 beside N=10 on a 1..50
    axis); its tick stays, so the horizon is still marked."""
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    for ax in fig.axes:
        kept = None
        for label in ax.get_xticklabels():  # in tick order, left to right
            if not (label.get_visible() and label.get_text()):
                continue
            box = label.get_window_extent(renderer)
            if kept is not None and box.x0 < kept.x1:
                label.set_visible(False)
            else:
                kept = box


def _gap_note(pair: tuple[str, str] | None) -> str:
    return f"; labels: {pair[1]}−{pair[0]} gap" if pair else ""


def overall_figure(summary: Summary, pair: tuple[str, str] | None = None) -> Figure:
    fig = Figure(figsize=(6, 4.2), layout="constrained")
    ax = fig.subplots()
    _draw(ax, summary.overall, summary.models, pair)
    ax.set_title(f"Mean success rate over {scope(summary)}\nbands: ±1 std over seeds{_gap_note(pair)}", fontsize=10)
    ax.set_xlabel("execution horizon N (actions executed per chunk)")
    ax.set_ylabel("success rate (%)")
    figure_legend(fig)
    thin_x_tick_labels(fig)
    return fig


def suites_figure(summary: Summary, pair: tuple[str, str] | None = None) -> Figure:
    """A panel per suite, two abreast."""
    suites = list(summary.suites)
    cols = 2 if len(suites) > 1 else 1
    rows = -(-len(suites) // cols)
    fig = Figure(figsize=(5 * cols, 3.6 * rows), layout="constrained")
    axes = fig.subplots(rows, cols, sharex=True, sharey=True, squeeze=False)
    for ax, suite in zip(axes.flat, suites):
        _draw(ax, summary.suites[suite], summary.models, pair)
        ax.set_title(SUITE_LABELS.get(suite, suite))
    for ax in axes.flat[len(suites) :]:
        ax.set_visible(False)
    for ax in axes[:, 0]:
        ax.set_ylabel("success rate (%)")
    for column in axes.T:
        bottom = [ax for ax in column if ax.get_visible()][-1]
        bottom.set_xlabel("execution horizon N")
        bottom.tick_params(labelbottom=True)  # sharex hid them if the panel below is an empty slot
    figure_legend(fig)
    fitted_suptitle(fig, f"LIBERO success rate vs execution horizon (bands: ±1\u00a0std over seeds{_gap_note(pair)})")
    thin_x_tick_labels(fig)
    return fig


def write_figures(summary: Summary, out_dir: Path, pair: tuple[str, str] | None = None) -> list[Path]:
    """Both figures into out_dir; returns the paths written."""
    return [
        save_figure(overall_figure(summary, pair), out_dir / OVERALL_FILE, DPI),
        save_figure(suites_figure(summary, pair), out_dir / SUITES_FILE, DPI),
    ]
