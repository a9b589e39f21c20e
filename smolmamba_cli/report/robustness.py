"""The robustness analysis (analysis.robustness) as a table (report.tables: terminal and LaTeX) and a figure."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.figure import Figure

from ..analysis.robustness import Drop, Robustness
from .tables import Column, Group, Horizon, Mean, Signed, Table, Text

FIGURE_FILE = "robustness_drop.png"


def _cells(d: Drop | None) -> list:
    if d is None:
        return [None, None, None]
    return [Mean(d.rate), Mean(d.base_rate), Signed(d.drop, (d.ci_low, d.ci_high))]


def _section(label: str, by_model: dict, diffs: dict | None, rob: Robustness) -> list[list]:
    rows = [
        [Text(label), Text(m), *(c for h in rob.horizons for c in _cells(by_model.get(m, {}).get(h)))]
        for m in rob.models
        if m in by_model
    ]
    if diffs:
        base, cand = rob.pair
        row = [Text(label), Text(f"{cand}-{base}")]
        for h in rob.horizons:
            d = diffs.get(h)
            row += [None, None, None if d is None else Signed(d.diff, (d.ci_low, d.ci_high))]
        rows.append(row)
    return rows


def robustness_table(rob: Robustness) -> Table:
    """A section per perturbed suite, then one per family (its suites' pairs pooled); per horizon the
    perturbed rate, the base rate of the same tasks, and the drop with its CI."""
    columns = [Column(Text("Suite"), numeric=False), Column(Text("Model"), numeric=False)]
    groups = [Group(None, 2)]
    for h in rob.horizons:
        columns += [Column(Text("rate")), Column(Text("base")), Column(Text(f"drop [{rob.spec.level:.0%} CI]"))]
        groups.append(Group(Horizon(h), 3, rule=True))
    sections = [_section(s, rob.drops.get(s, {}), rob.diffs.get(s), rob) for s in rob.suites]
    sections += [
        _section(f"family {f}", by_model, rob.diffs.get(f"family:{f}"), rob) for f, by_model in rob.families.items()
    ]
    notes = [
        "Each perturbed task is paired with the base-suite task it perturbs (same task file name, else the "
        "same BDDL instruction, else the same BDDL goal); rates are over those pairs, each task averaged "
        "over seeds.",
        f"Drop: base minus perturbed success in points, with a {rob.spec.level:.0%} percentile bootstrap CI that "
        "resamples base tasks, each with all its pairs; a family row pools the pairs of its suites.",
    ]
    if rob.pair is not None:
        notes.append(
            f"{rob.pair[1]}-{rob.pair[0]}: difference of the drops over the pairs both models ran "
            "(negative: the candidate loses less)."
        )
    return Table(
        name="robustness",
        title="Success under LIBERO-PRO perturbations (%)",
        caption="rate: perturbed; base: the same tasks unperturbed; drop = base - rate",
        description="per perturbed suite, model and execution horizon",
        columns=columns,
        sections=[s for s in sections if s],
        groups=groups,
        notes=notes,
        wide=True,
    )


def robustness_figure(rob: Robustness) -> Figure:
    """A panel per perturbation family: each model's drop (points) against the horizon, with its CI."""
    from .figures import figure_legend, fitted_suptitle, wrap_to_width

    families = list(rob.families)
    fig = Figure(figsize=(3.2 * len(families) + 0.6, 3.4), layout="constrained")
    axes = fig.subplots(1, len(families), sharey=True, squeeze=False)[0]
    colors = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    offsets = np.linspace(-0.1, 0.1, len(rob.models)) if len(rob.models) > 1 else [0.0]
    for ax, f in zip(axes, families):
        for i, m in enumerate(rob.models):
            cells = rob.families[f].get(m, {})
            hs = [h for h in rob.horizons if h in cells]
            if not hs:
                continue
            x = np.array([rob.horizons.index(h) for h in hs]) + offsets[i]
            y = np.array([cells[h].drop for h in hs])
            err = np.array(
                [[cells[h].drop - cells[h].ci_low for h in hs], [cells[h].ci_high - cells[h].drop for h in hs]]
            )
            ax.errorbar(x, y, yerr=err, marker="o", capsize=3, color=colors[i % len(colors)], label=m)
        ax.axhline(0, color="0.5", linewidth=0.8)
        ax.set_xticks(range(len(rob.horizons)))
        ax.set_xticklabels([f"N={h}" for h in rob.horizons])
        n = max((d.n_tasks for by_h in rob.families[f].values() for d in by_h.values()), default=0)
        wrap_to_width(ax.set_title(f"{f} ({n} task pairs)"), 0.9 * fig.bbox.width / len(families))
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("drop under perturbation (points)")
    figure_legend(fig)
    fitted_suptitle(fig, f"Success drop (base − perturbed) with {rob.spec.level:.0%} bootstrap CI")
    return fig


def plot_robustness(rob: Robustness, path: Path) -> Path:
    from ..fileio import save_figure
    from .figures import DPI

    return save_figure(robustness_figure(rob), path, DPI)
