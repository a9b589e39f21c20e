"""The paper's Tables 1 and 2 as data, built once from a stats.Summary and drawn by every renderer
(report.terminal with rich, report.latex; a new renderer or a new table goes through this model too).

A Table has a title and captions, optional header groups over its columns, and sections of rows (a
renderer draws a rule between sections). Cells are typed and keep the unrounded numbers; None is a
missing cell. What a table holds, and which cells are bold, is decided here once, so renderers only
format. Bold marks the best of a comparison between two or more models: the highest mean of a
horizon within a row, the smallest drop.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..analysis.stats import CellStats, Summary

SUITE_LABELS = {"libero_spatial": "Spatial", "libero_object": "Object", "libero_goal": "Goal", "libero_10": "Long"}
MISSING = "—"  # a missing cell in plain text


# ------------------------------------------------------------------------------------------ cells


@dataclass(frozen=True)
class Text:
    """Plain text (a label, a model or suite name); renderers escape it."""

    text: str


@dataclass(frozen=True)
class Horizon:
    """An execution horizon: N=50; with `at`, a column measured there: @N=50."""

    n: int
    at: bool = False


@dataclass(frozen=True)
class Drop:
    """The label of the row of means at the first minus at the last horizon: N=1→50 drop."""

    first: int
    last: int


@dataclass(frozen=True)
class DiffOf:
    """The header of a paired-difference column: M1−B0 [95% CI]."""

    candidate: str
    baseline: str
    level: float


@dataclass(frozen=True)
class MeanStd:
    """A success rate (%) over seeds: 81.2 ± 6.2."""

    mean: float
    std: float
    bold: bool = False


@dataclass(frozen=True)
class Mean:
    """A number alone, one decimal: a drop, or a mean whose spread is shown elsewhere."""

    value: float
    bold: bool = False


@dataclass(frozen=True)
class Signed:
    """A difference in points, with its confidence interval when there is one: +21.9 [+15.6, +25.0]."""

    value: float
    ci: tuple[float, float] | None = None


Cell = Text | Horizon | Drop | DiffOf | MeanStd | Mean | Signed | None


def plain(cell: Cell) -> str:
    """A cell as plain text (what the terminal shows, without the bold)."""
    match cell:
        case None:
            return MISSING
        case Text(text):
            return text
        case Horizon(n, at):
            return f"{'@' * at}N={n}"
        case Drop(first, last):
            return f"N={first}→{last} drop"
        case DiffOf(candidate, baseline, level):
            return f"{candidate}−{baseline} [{level:.0%} CI]"
        case MeanStd(mean, std):
            return f"{mean:.1f} ± {std:.1f}"
        case Mean(value):
            return f"{value:.1f}"
        case Signed(value, ci):
            return f"{value:+.1f}" + ("" if ci is None else f" [{ci[0]:+.1f}, {ci[1]:+.1f}]")
    raise TypeError(f"not a table cell: {cell!r}")


def bold(cell: Cell) -> bool:
    return getattr(cell, "bold", False)


# ------------------------------------------------------------------------------------------ tables


@dataclass(frozen=True)
class Column:
    label: Cell
    numeric: bool = True  # right-aligned in the terminal, centred in LaTeX; False for the row labels


@dataclass(frozen=True)
class Group:
    """A header over `span` adjacent columns; `rule` draws a line under it (LaTeX's cmidrule)."""

    label: Cell
    span: int
    rule: bool = False


@dataclass(frozen=True)
class Table:
    name: str  # a short id: LaTeX's label is tab:NAME
    title: str  # plain text, e.g. "Per-suite success rate (%)"
    caption: str  # a short line under the table in the terminal
    description: str  # what a document's caption says after the title (no final full stop)
    columns: list[Column]
    sections: list[list[list[Cell]]]  # rows of cells, one per column
    groups: list[Group] | None = None  # spans add up to len(columns)
    notes: list[str] = field(default_factory=list)  # full sentences a document's caption adds
    wide: bool = False  # spans both columns of a two-column paper

    def group_of(self, column: int) -> Group | None:
        """The header group above a column, if any."""
        start = 0
        for g in self.groups or []:
            if start <= column < start + g.span:
                return g
            start += g.span
        return None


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


def horizon_table(summary: Summary) -> Table:
    """Table 1: a row per horizon (mean ± std per model, the paired difference), then the drop row."""
    models, paired = summary.models, summary.paired
    columns = [Column(Text("Horizon"), numeric=False), *(Column(Text(m)) for m in models)]
    notes = []
    if paired is not None:
        base, cand = summary.pair
        columns.append(Column(DiffOf(cand, base, summary.level)))
        n_tasks = max(p.n_tasks for p in paired.values())
        notes.append(f"The last column gives the mean per-task difference with a {summary.level:.0%} bootstrap "
                     f"confidence interval over the {n_tasks} tasks.")
    rows = []
    for h in summary.horizons:
        row = [Horizon(h), *_compared([summary.overall[m].get(h) for m in models])]
        if paired is not None:
            p = paired.get(h)
            row.append(None if p is None else Signed(p.diff, (p.ci_low, p.ci_high)))
        rows.append(row)
    sections = [rows]
    if len(summary.horizons) > 1:
        drops = [summary.drop.get(m) for m in models]
        least = _best(drops, min)
        row = [Drop(summary.horizons[0], summary.horizons[-1]),
               *(None if d is None else Mean(d, d == least) for d in drops)]
        if paired is not None:
            both = base in summary.drop and cand in summary.drop
            row.append(Signed(summary.drop[cand] - summary.drop[base]) if both else None)
        sections.append([row])
    return Table(name="horizon", title=f"Mean success rate (%) over {scope(summary)}",
                 caption=f"mean ± std over {_seeds(summary, '-')} (ddof=0)",
                 description="as a function of execution horizon, mean ± standard deviation across "
                             + _seeds(summary, "–"),
                 columns=columns, sections=sections, notes=notes)


def suite_table(summary: Summary) -> Table:
    """Table 2: a row per suite and an Average row; a column per horizon and model, the gap at the largest N."""
    models, horizons, pair = summary.models, summary.horizons, summary.pair
    last = horizons[-1]
    columns = [Column(Text("Suite"), numeric=False), *(Column(Text(m)) for _ in horizons for m in models)]
    groups = [Group(None, 1), *(Group(Horizon(h), len(models), rule=True) for h in horizons)]
    notes = []
    if pair is not None:
        columns.append(Column(Horizon(last, at=True)))
        groups.append(Group(Text("gap"), 1))
        notes.append(f"Gap: {pair[1]} minus {pair[0]} at N={last}.")

    def gap(cells: dict[str, dict[int, CellStats]]) -> Cell:
        base, cand = (cells.get(m, {}).get(last) for m in pair)
        return None if base is None or cand is None else Signed(cand.mean - base.mean)

    rows = []
    for suite, cells in summary.suites.items():
        row = [Text(SUITE_LABELS.get(suite, suite))]
        for h in horizons:
            row += _compared([cells.get(m, {}).get(h) for m in models])
        if pair is not None:
            row.append(gap(cells))
        rows.append(row)
    # Like the paper, the Average row gives means only: its spread is in Table 1.
    average = [Text("Average")]
    for h in horizons:
        average += _means([summary.overall[m].get(h) for m in models])
    if pair is not None:
        average.append(gap(summary.overall))
    return Table(name="grid", title="Per-suite success rate (%)",
                 caption=f"mean ± std over {_seeds(summary, '-')} (ddof=0)",
                 description="across execution horizons, mean ± standard deviation over " + _seeds(summary, "–"),
                 columns=columns, sections=[rows, [average]], groups=groups, notes=notes, wide=True)


def paper_tables(summary: Summary) -> list[Table]:
    """Tables 1 and 2, in the paper's order."""
    return [horizon_table(summary), suite_table(summary)]
