"""The paper's Tables 1 and 2 (report.tables' model), built once from a stats.Summary.

Bold marks the best of a comparison between two or more models: the highest mean of a horizon within a
row, the smallest drop.
"""

from __future__ import annotations

from ..analysis.stats import CellStats, Summary
from .tables import SUITE_LABELS, Cell, Column, DiffOf, Drop, Group, Horizon, Mean, MeanStd, Signed, Table, Text


def scope(summary: Summary) -> str:
    """What the overall mean covers, e.g. '4 suites, 40 tasks'."""
    suites, tasks = len(summary.suites), len({r.task for r in summary.rates})
    return f"{suites} suite{'s' * (suites != 1)}, {tasks} task{'s' * (tasks != 1)}"


def seed_range(summary: Summary) -> tuple[int, int]:
    """The fewest and the most seeds behind a cell."""
    counts = sorted({c.seeds for cells in summary.overall.values() for c in cells.values()})
    return counts[0], counts[-1]


def _seeds(summary: Summary, dash: str) -> str:
    lo, hi = seed_range(summary)
    return f"{lo} seed{'s' * (lo != 1)}" if lo == hi else f"{lo}{dash}{hi} seeds"


def _best(values: list[float | None], pick=max) -> float | None:
    """The best value of a comparison, or None when fewer than two models compete."""
    known = [v for v in values if v is not None]
    return pick(known) if len(known) > 1 else None


def _compared(cells: list[CellStats | None]) -> list[Cell]:
    best = _best([None if c is None else c.mean for c in cells])
    return [None if c is None else MeanStd(c.mean, c.std, c.mean == best) for c in cells]


def _means(cells: list[CellStats | None]) -> list[Cell]:
    best = _best([None if c is None else c.mean for c in cells])
    return [None if c is None else Mean(c.mean, c.mean == best) for c in cells]


def model_grid(label: str, models: list[str], horizons: list[int]) -> tuple[list[Column], list[Group]]:
    """The columns of a grid with a column per horizon and model, after the row labels, and the horizon
    headers over them: Table 2's, and report.inference's rate grids."""
    columns = [Column(Text(label), numeric=False), *(Column(Text(m)) for _ in horizons for m in models)]
    return columns, [Group(None, 1), *(Group(Horizon(h), len(models), rule=True) for h in horizons)]


def resampling(summary: Summary) -> str:
    """The bootstrap's parameters, e.g. '10,000 resamples, seed 0' (Table 1's note, and the inference tables')."""
    seed = "unseeded" if summary.spec.seed is None else f"seed {summary.spec.seed}"
    return f"{summary.spec.resamples:,} resamples, {seed}"


def horizon_table(summary: Summary) -> Table:
    """Table 1: a row per horizon (mean ± std per model, the paired difference), then the drop row."""
    models, comparisons, base = summary.models, summary.comparisons or {}, summary.baseline
    columns = [Column(Text("Horizon"), numeric=False), *(Column(Text(m)) for m in models)]
    columns += [Column(DiffOf(cand, base, summary.spec.level)) for cand in comparisons]
    notes = []
    if comparisons:
        n_tasks = max(p.n_tasks for c in comparisons.values() for p in c.paired.values())
        seeds = " and each model's seeds" if summary.spec.bootstrap == "tasks+seeds" else ""
        gives, over = (
            ("The last column gives the mean per-task difference", f"the {n_tasks} tasks")
            if len(comparisons) == 1
            else (
                f"The last {len(comparisons)} columns give each candidate's mean per-task difference from {base}",
                f"the tasks both ran (at most {n_tasks})",
            )
        )
        notes.append(
            f"{gives} with a {summary.spec.level:.0%} bootstrap "
            f"confidence interval over {over}{seeds} ({resampling(summary)})."
        )
    rows = []
    for h in summary.horizons:
        row = [Horizon(h), *_compared([summary.overall[m].get(h) for m in models])]
        for c in comparisons.values():
            p = c.paired.get(h)
            row.append(None if p is None else Signed(p.diff, (p.ci_low, p.ci_high)))
        rows.append(row)
    sections = [rows]
    if len(summary.horizons) > 1:
        drops = [summary.drop.get(m) for m in models]
        least = _best(drops, min)
        row = [
            Drop(summary.horizons[0], summary.horizons[-1]),
            *(None if d is None else Mean(d, d == least) for d in drops),
        ]
        # The paired table's interaction, the same number: not the difference of the two drops beside it.
        differences = [c.drop_difference for c in comparisons.values()]
        row += [None if it is None else Signed(it.diff) for it in differences]
        if any(it is not None for it in differences):
            it, cand = differences[0], next(iter(comparisons))
            what = (
                f"it is the mean over the {it.n_tasks} tasks of each task's {cand} drop"
                if len(comparisons) == 1
                else "each is the mean over the tasks both ran of each task's candidate drop"
            )
            notes.append(
                f"In the drop row {what} minus "
                f"its {base} drop (each averaged over seeds), as in the paired comparison; it can differ in "
                "the last digit from the difference of the two rounded drops."
            )
        sections.append([row])
    return Table(
        name="horizon",
        title=f"Mean success rate (%) over {scope(summary)}",
        caption=f"mean ± std over {_seeds(summary, '-')} (ddof=0)",
        description="as a function of execution horizon, mean ± standard deviation across " + _seeds(summary, "–"),
        columns=columns,
        sections=sections,
        notes=notes,
    )


def suite_table(summary: Summary) -> Table:
    """Table 2: a row per suite and an Average row; a column per horizon and model, the gap at the largest N."""
    models, horizons, base, candidates = summary.models, summary.horizons, summary.baseline, summary.candidates
    last = horizons[-1]
    columns, groups = model_grid("Suite", models, horizons)
    notes = []
    if len(candidates) == 1:
        columns.append(Column(Horizon(last, at=True)))
        groups.append(Group(Text("gap"), 1))
        notes.append(f"Gap: {candidates[0]} minus {base} at N={last}.")
    elif candidates:  # a gap column per candidate, under one header
        columns += [Column(Text(cand)) for cand in candidates]
        groups.append(Group(Text("gap"), len(candidates)))
        notes.append(f"Gap: each candidate minus {base} at N={last}.")

    def gaps(cells: dict[str, dict[int, CellStats]]) -> list[Cell]:
        b = cells.get(base, {}).get(last)
        at = [cells.get(cand, {}).get(last) for cand in candidates]
        return [None if b is None or c is None else Signed(c.mean - b.mean) for c in at]

    rows = []
    for suite, cells in summary.suites.items():
        row = [Text(SUITE_LABELS.get(suite, suite))]
        for h in horizons:
            row += _compared([cells.get(m, {}).get(h) for m in models])
        rows.append(row + gaps(cells))
    # Like the paper, the Average row gives means only: its spread is in Table 1.
    average = [Text("Average")]
    for h in horizons:
        average += _means([summary.overall[m].get(h) for m in models])
    average += gaps(summary.overall)
    return Table(
        name="grid",
        title="Per-suite success rate (%)",
        caption=f"mean ± std over {_seeds(summary, '-')} (ddof=0)",
        description="across execution horizons, mean ± standard deviation over " + _seeds(summary, "–"),
        columns=columns,
        sections=[rows, [average]],
        groups=groups,
        notes=notes,
        wide=True,
    )


def paper_tables(summary: Summary) -> list[Table]:
    """Tables 1 and 2, in the paper's order."""
    return [horizon_table(summary), suite_table(summary)]
