"""The paper's Tables 1 and 2 as data, built once from a stats.Summary and drawn by every renderer
(report.terminal with rich, report.latex; a new renderer or a new table goes through this model too).

A Table has a title and captions, optional header groups over its columns, and sections of rows (a
renderer draws a rule between sections). Cells are typed and keep the unrounded numbers; None is a
missing cell. What a table holds, and which cells are bold, is decided here once, so renderers only
format. Bold marks the best of a comparison between two or more models: the highest mean of a
horizon within a row, the smallest drop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from ..analysis.inference import BOOTSTRAP_NAMES
from ..analysis.intervals import INTERVAL_NAMES, Proportion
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


@dataclass(frozen=True)
class Rate:
    """A success rate (%) with its interval: 76.4 [73.9, 78.7]."""

    value: float
    low: float
    high: float


@dataclass(frozen=True)
class PValue:
    """A p-value: 0.014, or <0.001."""

    p: float


@dataclass(frozen=True)
class Count:
    """A whole number: trial pairs, discordant pairs."""

    n: int


@dataclass(frozen=True)
class PlusMinus:
    """A CI half-width in points: ±3.9."""

    value: float


Cell = Text | Horizon | Drop | DiffOf | MeanStd | Mean | Signed | Rate | PValue | Count | PlusMinus | None


@dataclass(frozen=True)
class Notation:
    """How a renderer writes the numbers of a cell: plain text (PLAIN) or LaTeX (report.latex). Which digits,
    signs and brackets each kind of number cell shows is decided once, in `number`."""

    formula: Callable[..., str] = lambda text, bold=False: text  # (text, bold) -> a formula (LaTeX: math mode)
    strong: Callable[[str, bool], str] = lambda text, bold: text  # (text, bold) -> text outside a formula
    signed: Callable[[float], str] = lambda x: f"{x:+.1f}"  # a signed one-decimal number
    pm: str = "±"


PLAIN = Notation()


def number(cell: Cell, notation: Notation) -> str:
    """A number cell (MeanStd, Mean, Signed, Rate, PValue, Count, PlusMinus) in a renderer's notation."""
    math, sign = notation.formula, notation.signed
    match cell:
        case MeanStd(mean, std, bold):
            return math(f"{mean:.1f} {notation.pm} {std:.1f}", bold)
        case Mean(value, bold):
            return notation.strong(f"{value:.1f}", bold)
        case Signed(value, ci):
            return math(sign(value)) + ("" if ci is None else " " + math(f"[{sign(ci[0])}, {sign(ci[1])}]"))
        case Rate(value, low, high):
            return math(f"{value:.1f}") + " " + math(f"[{low:.1f}, {high:.1f}]")
        case PValue(p):
            return math("<0.001" if p < 0.001 else f"{p:.3f}")
        case Count(n):
            return str(n)
        case PlusMinus(value):
            return math(f"{notation.pm}{value:.1f}")
    raise TypeError(f"not a table cell: {cell!r}")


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
    return number(cell, PLAIN)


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
    columns: list[Column]
    sections: list[list[list[Cell]]]  # rows of cells, one per column
    caption: str | None = None  # a short line under the table in the terminal; None: the notes
    description: str = ""  # what a document's caption says after the title (no final full stop)
    groups: list[Group] | None = None  # spans add up to len(columns)
    notes: list[str] = field(default_factory=list)  # full sentences a document's caption adds
    wide: bool = False  # spans both columns of a two-column paper

    def __post_init__(self):
        if self.caption is None:
            object.__setattr__(self, "caption", " ".join(self.notes))

    def page_notes(self) -> list[str]:
        """The lines a page shows under the table: the caption, then the notes; a caption that is only the
        notes joined (the default) is not shown twice."""
        own = self.caption and self.caption != " ".join(self.notes)
        return ([self.caption] if own else []) + self.notes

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


def _model_grid(label: str, models: list[str], horizons: list[int]) -> tuple[list[Column], list[Group]]:
    """The columns of a grid with a column per horizon and model, after the row labels, and the horizon
    headers over them."""
    columns = [Column(Text(label), numeric=False), *(Column(Text(m)) for _ in horizons for m in models)]
    return columns, [Group(None, 1), *(Group(Horizon(h), len(models), rule=True) for h in horizons)]


def horizon_table(summary: Summary) -> Table:
    """Table 1: a row per horizon (mean ± std per model, the paired difference), then the drop row."""
    models, paired = summary.models, summary.paired
    columns = [Column(Text("Horizon"), numeric=False), *(Column(Text(m)) for m in models)]
    notes = []
    if paired is not None:
        base, cand = summary.pair
        columns.append(Column(DiffOf(cand, base, summary.level)))
        n_tasks = max(p.n_tasks for p in paired.values())
        seeds = " and each model's seeds" if summary.bootstrap == "tasks+seeds" else ""
        notes.append(
            f"The last column gives the mean per-task difference with a {summary.level:.0%} bootstrap "
            f"confidence interval over the {n_tasks} tasks{seeds} ({resampling(summary)})."
        )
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
        row = [
            Drop(summary.horizons[0], summary.horizons[-1]),
            *(None if d is None else Mean(d, d == least) for d in drops),
        ]
        if paired is not None:
            # The paired table's interaction, the same number: not the difference of the two drops beside it.
            it = summary.drop_difference
            row.append(None if it is None else Signed(it.diff))
            if it is not None:
                notes.append(
                    f"In the drop row it is the mean over the {it.n_tasks} tasks of each task's {cand} drop minus "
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
    models, horizons, pair = summary.models, summary.horizons, summary.pair
    last = horizons[-1]
    columns, groups = _model_grid("Suite", models, horizons)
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


# ------------------------------------------------------------------------------ inference tables


def resampling(summary: Summary) -> str:
    """The bootstrap's parameters, e.g. '10,000 resamples, seed 0'."""
    seed = "unseeded" if summary.seed is None else f"seed {summary.seed}"
    return f"{summary.resamples:,} resamples, {seed}"


def _interval_name(summary: Summary) -> str:
    return f"{INTERVAL_NAMES[summary.interval]} {summary.level:.0%}"


MCNEMAR_COLUMNS = [Column(Text(label)) for label in ("b", "c", "pairs", "p", "p Holm")]


def _mcnemar(m) -> list[Cell]:
    """The cells under MCNEMAR_COLUMNS of a McNemar test (analysis.inference)."""
    return [Count(m.b), Count(m.c), Count(m.n_pairs), PValue(m.p), PValue(m.p_holm)]


def comparison_table(summary: Summary) -> Table:
    """Candidate vs baseline: per horizon the bootstrap difference and McNemar's test on matched trials with
    Holm's adjustment; then the interaction (the difference of drops) with its permutation p."""
    base, cand = summary.pair
    columns = [Column(Text("Comparison"), numeric=False), Column(DiffOf(cand, base, summary.level)), *MCNEMAR_COLUMNS]
    rows = []
    for h in summary.horizons:
        d, m = summary.paired.get(h), (summary.mcnemar or {}).get(h)
        tests = [None] * len(MCNEMAR_COLUMNS) if m is None else _mcnemar(m)
        rows.append([Horizon(h), None if d is None else Signed(d.diff, (d.ci_low, d.ci_high)), *tests])
    sections = [rows]
    notes = [
        (
            f"Differences: mean per-task {cand} minus {base}, {BOOTSTRAP_NAMES[summary.bootstrap]} "
            f"({resampling(summary)})."
        ),
        (
            f"b: trials {base} succeeded and {cand} failed, c: the reverse, over trial pairs matched by seed index "
            f"(the i-th seed of each), suite, task and trial; p: exact McNemar test, Holm-adjusted over the "
            f"{len(summary.mcnemar or {})} horizons."
        ),
    ]
    for (a, b), it in (summary.interaction or {}).items():
        sections.append([[Drop(a, b), Signed(it.diff, (it.ci_low, it.ci_high)), None, None, None, PValue(it.p), None]])
        flips = f"all {it.permutations:,} sign patterns" if it.exact else f"{it.permutations:,} random sign flips"
        notes.append(
            f"Drop row: the mean over {it.n_tasks} tasks of each task's {cand} drop from N={a} to N={b} minus "
            f"its {base} drop (negative: {cand} drops less); p: sign-flip permutation test over tasks, {flips}."
        )
    return Table(
        name="tests",
        title=f"Paired comparison, {cand} vs {base}",
        description=f"per horizon and for the drop, {summary.level:.0%} confidence intervals",
        columns=columns,
        sections=sections,
        notes=notes,
    )


def suite_comparison_table(summary: Summary) -> Table:
    """McNemar per suite and horizon, Holm-adjusted over all of them (--by-suite)."""
    base, cand = summary.pair
    columns = [Column(Text("Suite"), numeric=False), Column(Text("Horizon"), numeric=False), *MCNEMAR_COLUMNS]
    sections = [
        [[Text(SUITE_LABELS.get(suite, suite)), Horizon(h), *_mcnemar(m)] for h, m in by_h.items()]
        for suite, by_h in summary.mcnemar_by_suite.items()
    ]
    n = sum(map(len, summary.mcnemar_by_suite.values()))
    note = (
        f"Exact McNemar test of {cand} vs {base} on matched trial pairs per suite; b: {base} succeeded and "
        f"{cand} failed, c: the reverse; Holm-adjusted over the {n} suite and horizon tests."
    )
    return Table(
        name="suitetests",
        title=f"Paired trials per suite, {cand} vs {base}",
        description="McNemar's exact test per suite and horizon",
        columns=columns,
        sections=sections,
        notes=[note],
    )


def _rate_grid(
    summary: Summary,
    name: str,
    title: str,
    description: str,
    note: str,
    rows: list[tuple[Text, dict[str, dict[int, Proportion]]]],
    sections: list[int],
) -> Table:
    """Rows of rates with intervals, a column per horizon and model; `sections` are the row counts."""
    models, horizons = summary.models, summary.horizons
    columns, groups = _model_grid("", models, horizons)
    cells = []
    for label, by_model in rows:
        row = [label]
        for h in horizons:
            row += [
                None
                if h not in by_model.get(m, {})
                else Rate(by_model[m][h].rate, by_model[m][h].low, by_model[m][h].high)
                for m in models
            ]
        cells.append(row)
    split, start = [], 0
    for n in sections:
        split.append(cells[start : start + n])
        start += n
    return Table(
        name=name,
        title=f"{title} with {_interval_name(summary)} intervals",
        description=description,
        columns=columns,
        sections=split,
        groups=groups,
        notes=[note],
        wide=True,
    )


def pooled_table(summary: Summary) -> Table:
    """Every cell's trials pooled over its tasks and seeds, with the rate's interval."""
    rows = [(Text(SUITE_LABELS.get(s, s)), cells) for s, cells in summary.pooled_suites.items()]
    rows.append((Text("All tasks"), summary.pooled_overall))
    note = (
        "Successes over all trials of a cell's tasks and seeds; the interval treats those trials as independent "
        "draws of one rate, so it is a floor on the cell's uncertainty (the spread over tasks and seeds is not in "
        "it)."
    )
    return _rate_grid(
        summary, "pooled", "Pooled success rate (%)", "per suite, model and horizon", note, rows, [len(rows) - 1, 1]
    )


def per_task_table(summary: Summary) -> Table:
    """Every task's trials pooled over seeds, with the rate's interval (--per-task)."""
    grid: dict[tuple[str, int], dict[str, dict[int, Proportion]]] = {}
    for (model, suite, task, h), prop in summary.per_task.items():
        grid.setdefault((suite, task), {}).setdefault(model, {})[h] = prop
    order = {s: i for i, s in enumerate(summary.suites)}
    keys = sorted(grid, key=lambda k: (order.get(k[0], len(order)), k[1]))
    rows = [(Text(f"{SUITE_LABELS.get(s, s)} {t}"), grid[(s, t)]) for s, t in keys]
    sizes = [sum(k[0] == s for k in keys) for s in dict.fromkeys(k[0] for k in keys)]
    note = "Each task's successes over its trials of every seed."
    return _rate_grid(summary, "pertask", "Per-task success rate (%)", "per task, model and horizon", note, rows, sizes)


def summary_tables(summary: Summary) -> list[Table]:
    """What `smva stats` shows: Tables 1 and 2, the paired tests, and the rates with their intervals."""
    tables = paper_tables(summary)
    if summary.pair is not None:
        tables.append(comparison_table(summary))
        if summary.mcnemar_by_suite is not None:
            tables.append(suite_comparison_table(summary))
    tables.append(pooled_table(summary))
    if summary.per_task is not None:
        tables.append(per_task_table(summary))
    return tables


# ------------------------------------------------------------------------------------ smva power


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


def plan_tables(plan) -> list[Table]:
    """The tables of `smva power` (an analysis.power.Plan)."""
    tables = [
        components_table(plan.components, plan.contrast, plan.source),
        design_table(plan.designs, plan.contrast, plan.level, plan.bootstrap, plan.effect),
    ]
    if plan.needed is not None:
        tables.append(needed_table(plan.needed, plan.target, plan.design))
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
