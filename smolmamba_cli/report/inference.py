"""The inference tables of a stats.Summary (report.tables' model): the paired comparison (bootstrap
difference, McNemar with Holm, the interaction), McNemar per suite, and the pooled and per-task rates with
their intervals; and `summary_tables`, what `smva stats` shows."""

from __future__ import annotations

from ..analysis.inference import BOOTSTRAP_NAMES
from ..analysis.intervals import INTERVAL_NAMES, Proportion
from ..analysis.stats import Summary
from .paper import model_grid, paper_tables, resampling
from .tables import SUITE_LABELS, Cell, Column, Count, DiffOf, Drop, Horizon, PValue, Rate, Signed, Table, Text


def _interval_name(summary: Summary) -> str:
    return f"{INTERVAL_NAMES[summary.spec.interval]} {summary.spec.level:.0%}"


MCNEMAR_COLUMNS = [Column(Text(label)) for label in ("b", "c", "pairs", "p", "p Holm")]


def _mcnemar(m) -> list[Cell]:
    """The cells under MCNEMAR_COLUMNS of a McNemar test (analysis.inference)."""
    return [Count(m.b), Count(m.c), Count(m.n_pairs), PValue(m.p), PValue(m.p_holm)]


def _flips(it) -> str:
    return f"all {it.permutations:,} sign patterns" if it.exact else f"{it.permutations:,} random sign flips"


def comparison_table(summary: Summary) -> Table:
    """Each candidate vs the baseline: per horizon the bootstrap difference and McNemar's test on matched
    trials with Holm's adjustment (over every candidate and horizon); then the interaction (the difference of
    drops) with its permutation p. Several candidates: a Candidate column, a block of rows for each."""
    base, comparisons = summary.baseline, summary.comparisons
    several = len(comparisons) > 1
    cand = "candidate" if several else next(iter(comparisons))
    columns = [
        *([Column(Text("Candidate"), numeric=False)] if several else []),
        Column(Text("Comparison"), numeric=False),
        Column(DiffOf(cand, base, summary.spec.level)),
        *MCNEMAR_COLUMNS,
    ]
    sections = []
    flips = {}
    for name, c in comparisons.items():
        label = [Text(name)] if several else []
        rows = []
        for h in summary.horizons:
            d, m = c.paired.get(h), c.mcnemar.get(h)
            tests = [None] * len(MCNEMAR_COLUMNS) if m is None else _mcnemar(m)
            rows.append([*label, Horizon(h), None if d is None else Signed(d.diff, (d.ci_low, d.ci_high)), *tests])
        sections.append(rows)
        for (a, b), it in (c.interaction or {}).items():
            drop = [Drop(a, b), Signed(it.diff, (it.ci_low, it.ci_high)), None, None, None, PValue(it.p), None]
            sections.append([[*label, *drop]])
            flips.setdefault((a, b), {})[name] = it
    tests = sum(len(c.mcnemar) for c in comparisons.values())
    the_candidate = f"the {cand}" if several else cand
    notes = [
        (
            f"Differences: mean per-task {cand} minus {base}, {BOOTSTRAP_NAMES[summary.spec.bootstrap]} "
            f"({resampling(summary)})."
        ),
        (
            f"b: trials {base} succeeded and {the_candidate} failed, c: the reverse, over trial pairs matched by "
            f"seed index (the i-th seed of each), suite, task and trial; p: exact McNemar test, "
            + (
                f"Holm-adjusted over all {tests} candidate and horizon tests."
                if several
                else f"Holm-adjusted over the {tests} horizons."
            )
        ),
    ]
    for (a, b), by_cand in flips.items():
        if not several:
            it = by_cand[cand]
            notes.append(
                f"Drop row: the mean over {it.n_tasks} tasks of each task's {cand} drop from N={a} to N={b} minus "
                f"its {base} drop (negative: {cand} drops less); p: sign-flip permutation test over tasks, "
                f"{_flips(it)}."
            )
            continue
        how = "; ".join(dict.fromkeys(_flips(it) for it in by_cand.values()))
        notes.append(
            f"Drop rows: the mean over the tasks both ran of each task's candidate drop from N={a} to N={b} minus "
            f"its {base} drop (negative: the candidate drops less); p: sign-flip permutation test over tasks, "
            f"{how}, not adjusted."
        )
    who = ", ".join(comparisons)
    return Table(
        name="tests",
        title=f"Paired comparison, {who} vs {base}" if not several else f"Paired comparisons with {base}: {who}",
        description=f"per horizon and for the drop, {summary.spec.level:.0%} confidence intervals",
        columns=columns,
        sections=sections,
        notes=notes,
    )


def suite_comparison_table(summary: Summary) -> Table:
    """McNemar per suite and horizon, Holm-adjusted over all of them and every candidate (--by-suite)."""
    base, comparisons = summary.baseline, summary.comparisons
    several = len(comparisons) > 1
    columns = [
        *([Column(Text("Candidate"), numeric=False)] if several else []),
        Column(Text("Suite"), numeric=False),
        Column(Text("Horizon"), numeric=False),
        *MCNEMAR_COLUMNS,
    ]
    sections = [
        [
            [*([Text(name)] if several else []), Text(SUITE_LABELS.get(suite, suite)), Horizon(h), *_mcnemar(m)]
            for h, m in by_h.items()
        ]
        for name, c in comparisons.items()
        for suite, by_h in c.mcnemar_by_suite.items()
    ]
    n = sum(len(by_h) for c in comparisons.values() for by_h in c.mcnemar_by_suite.values())
    cand = "each candidate" if several else next(iter(comparisons))
    failed = "the candidate" if several else cand
    family = (
        f"Holm-adjusted over all {n} candidate, suite and horizon tests"
        if several
        else f"Holm-adjusted over the {n} suite and horizon tests"
    )
    note = (
        f"Exact McNemar test of {cand} vs {base} on matched trial pairs per suite; b: {base} succeeded and "
        f"{failed} failed, c: the reverse; {family}."
    )
    who = ", ".join(comparisons)
    return Table(
        name="suitetests",
        title=f"Paired trials per suite, {who} vs {base}",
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
    columns, groups = model_grid("", models, horizons)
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
    if summary.comparisons is not None:
        tables.append(comparison_table(summary))
        if any(c.mcnemar_by_suite is not None for c in summary.comparisons.values()):
            tables.append(suite_comparison_table(summary))
    tables.append(pooled_table(summary))
    if summary.per_task is not None:
        tables.append(per_task_table(summary))
    return tables
