"""The tables of `smva power` (report.tables' model) from an analysis.power.Plan: the variance components,
the designs' half-widths and power, and the smallest design for a target half-width."""

from __future__ import annotations

from .tables import Column, Count, Mean, PlusMinus, Table, Text


def components_table(c, contrast: str, source: str) -> Table:
    """The variance components (analysis.power.Components) of `contrast`, e.g. 'M1−B0 at N=50'."""
    rows = [[Text("between tasks (true difference)"), Mean(c.between_tasks), Mean(c.between_tasks**0.5)]]
    parts = (("between seeds", c.seed), ("seed × task", c.seed_task), ("within trials, per trial", c.within))
    for label, part in parts:
        rows += [[Text(f"{label}, {m}"), Mean(v), Mean(v**0.5)] for m, v in part.items()]
    notes = [f"{source}; the estimate there: {contrast} = {c.estimate:+.1f} points.", *c.notes]
    return Table(
        name="components",
        title=f"Variance components of {contrast} (points²)",
        notes=notes,
        sections=[rows],
        columns=[Column(Text("Component"), numeric=False), Column(Text("variance")), Column(Text("sd"))],
    )


def design_table(rows: list, contrast: str, level: float, bootstrap: str, effect: float | None) -> Table:
    """Half-width (and power) of each design (analysis.power.Design)."""
    columns = [Column(Text(n)) for n in ("tasks", "seeds", "trials/task", "rollouts/model/N", f"{level:.0%} CI ±")]
    if effect is not None:
        columns.append(Column(Text(f"power @ {effect:+.1f} (%)")))
    cells = [
        [
            Count(d.tasks),
            Count(d.seeds),
            Count(d.trials),
            Count(d.rollouts),
            PlusMinus(d.half_width),
            *([] if d.power is None else [Mean(100 * d.power)]),
        ]
        for d in rows
    ]
    scope = "tasks and training seeds" if bootstrap == "tasks+seeds" else "tasks (these trained seeds)"
    note = (
        f"Normal approximation of the CI on {contrast}, generalising over {scope}"
        + ("" if effect is None else f"; power of a two-sided test at {1 - level:.0%}")
        + "."
    )
    return Table(
        name="design",
        title=f"Designs for {contrast}",
        notes=[note],
        columns=columns,
        sections=[cells],
    )


def power_tables(analysis) -> list[Table]:
    """The tables of `smva power` (an analysis.power.Plan)."""
    tables = [
        components_table(analysis.components, analysis.contrast, analysis.source),
        design_table(
            analysis.designs, analysis.contrast, analysis.spec.level, analysis.spec.bootstrap, analysis.effect
        ),
    ]
    if analysis.needed is not None:
        tables.append(needed_table(analysis.needed, analysis.target, analysis.design))
    return tables


def needed_table(needed: list, target: float, design: tuple[int, int, int]) -> Table:
    """The smallest value of each factor (analysis.power.Needed) for a half-width <= target."""
    fixed = dict(zip(("tasks", "seeds", "trials"), design))
    rows = [
        [
            Text(n.factor),
            Text("unreachable" if n.value is None else str(n.value)),
            PlusMinus(n.floor),
            Text(", ".join(f"{k} {v}" for k, v in fixed.items() if k != n.factor)),
        ]
        for n in needed
    ]
    note = "floor: the half-width as that factor alone grows without bound."
    return Table(
        name="needed",
        title=f"Needed for a CI half-width of ±{target:.1f}",
        notes=[note],
        sections=[rows],
        columns=[
            Column(Text("factor"), numeric=False),
            Column(Text("needed")),
            Column(Text("floor")),
            Column(Text("others fixed at"), numeric=False),
        ],
    )
