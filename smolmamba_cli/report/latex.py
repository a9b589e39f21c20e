"""A stats.Summary as the paper's Tables 1 and 2 in LaTeX (booktabs), ready to `\\input`.

Needs `booktabs` and `amsmath` in the preamble. Bold marks the best model of each comparison (a
horizon within a row; the smallest drop), the rule the terminal tables use too (report._best).
"""

from __future__ import annotations

from .terminal import SUITE_LABELS, _best, scope
from ..analysis.stats import CellStats, Summary

MISSING = "--"
_SPECIALS = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
             "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}


def escape(text: str) -> str:
    """Text (a model label, a suite name) safe in a LaTeX table cell."""
    return "".join(_SPECIALS.get(ch, ch) for ch in str(text))


def signed(x: float) -> str:
    """A signed one-decimal number for math mode; zero gets a phantom sign so columns stay aligned."""
    text = f"{x:+.1f}"
    return r"\phantom{+}0.0" if text in ("+0.0", "-0.0") else text


def _mean_std(cell: CellStats | None, best: float | None) -> str:
    if cell is None:
        return MISSING
    body = f"{cell.mean:.1f} \\pm {cell.std:.1f}"
    return f"$\\mathbf{{{body}}}$" if cell.mean == best else f"${body}$"


def _cells(cells: list[CellStats | None]) -> list[str]:
    best = _best(cells)
    return [_mean_std(c, best) for c in cells]


def _seeds(summary: Summary) -> str:
    counts = sorted({c.seeds for cells in summary.overall.values() for c in cells.values()})
    n = str(counts[0]) if len(counts) == 1 else f"{counts[0]}--{counts[-1]}"
    return f"{n} seed{'s' * (n != '1')}"


def _row(cells: list[str]) -> str:
    return " & ".join(cells) + r" \\"


def horizon_table(summary: Summary) -> str:
    """Table 1: a row per horizon (mean ± std per model, the paired difference), then the drop row."""
    models, paired = summary.models, summary.paired
    cols = "l" + "c" * len(models) + ("c" if paired is not None else "")
    header = ["Horizon", *map(escape, models)]
    caption = (f"Mean success rate (\\%) over {scope(summary)} as a function of execution horizon, "
               f"mean $\\pm$ standard deviation across {_seeds(summary)}.")
    if paired is not None:
        base, cand = summary.pair
        level = f"{summary.level:.0%}".replace("%", r"\%")
        header.append(f"{escape(cand)}$-${escape(base)} [{level} CI]")
        n_tasks = max(p.n_tasks for p in paired.values())
        caption += (f" The last column gives the mean per-task difference with a {level} bootstrap confidence "
                    f"interval over the {n_tasks} tasks.")
    lines = [r"\begin{table}[t]", r"\centering", f"\\caption{{{caption}}}", r"\label{tab:horizon}",
             f"\\begin{{tabular}}{{{cols}}}", r"\toprule", _row(header), r"\midrule"]
    for h in summary.horizons:
        row = [f"$N={h}$", *_cells([summary.overall[m].get(h) for m in models])]
        if paired is not None:
            p = paired.get(h)
            row.append(MISSING if p is None else f"${signed(p.diff)}$ $[{signed(p.ci_low)}, {signed(p.ci_high)}]$")
        lines.append(_row(row))
    if len(summary.horizons) > 1:
        lo, hi = summary.horizons[0], summary.horizons[-1]
        drops = [summary.drop.get(m) for m in models]
        known = [d for d in drops if d is not None]
        least = min(known) if len(known) > 1 else None
        row = [f"$N{{=}}{lo} \\rightarrow {hi}$ drop",
               *(MISSING if d is None else (f"\\textbf{{{d:.1f}}}" if d == least else f"{d:.1f}") for d in drops)]
        if paired is not None:
            both = base in summary.drop and cand in summary.drop
            row.append(f"${signed(summary.drop[cand] - summary.drop[base])}$" if both else MISSING)
        lines += [r"\midrule", _row(row)]
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def suite_table(summary: Summary) -> str:
    """Table 2: a row per suite and an Average row; a column per horizon and model, the gap at the largest N."""
    models, horizons, pair = summary.models, summary.horizons, summary.pair
    k = len(models)
    last = horizons[-1]
    cols = "l" + "c" * (k * len(horizons)) + (" c" if pair is not None else "")
    groups = ["", *(f"\\multicolumn{{{k}}}{{c}}{{$N={h}$}}" for h in horizons)]
    rules = "".join(f"\\cmidrule(lr){{{2 + i * k}-{1 + (i + 1) * k}}}" for i in range(len(horizons)))
    header = ["Suite", *(escape(m) for _ in horizons for m in models)]
    if pair is not None:
        groups.append("gap")
        header.append(f"@\\,$N{{=}}{last}$")

    def gap(cells: dict[str, dict[int, CellStats]]) -> str:
        base, cand = (cells.get(m, {}).get(last) for m in pair)
        return MISSING if base is None or cand is None else f"${signed(cand.mean - base.mean)}$"

    caption = (f"Per-suite success rate (\\%) across execution horizons, mean $\\pm$ standard deviation over "
               f"{_seeds(summary)}.")
    if pair is not None:
        caption += f" Gap: {escape(pair[1])} minus {escape(pair[0])} at $N={last}$."
    lines = [r"\begin{table*}[t]", r"\centering", f"\\caption{{{caption}}}", r"\label{tab:grid}",
             f"\\begin{{tabular}}{{{cols}}}", r"\toprule", _row(groups), rules, _row(header), r"\midrule"]
    for suite, cells in summary.suites.items():
        row = [escape(SUITE_LABELS.get(suite, suite))]
        for h in horizons:
            row += _cells([cells.get(m, {}).get(h) for m in models])
        if pair is not None:
            row.append(gap(cells))
        lines.append(_row(row))
    # Like the paper, the Average row gives means only: its spread is in Table 1.
    row = ["Average"]
    for h in horizons:
        means = [summary.overall[m].get(h) for m in models]
        best = _best(means)
        row += [MISSING if c is None else (f"\\textbf{{{c.mean:.1f}}}" if c.mean == best else f"{c.mean:.1f}")
                for c in means]
    if pair is not None:
        row.append(gap(summary.overall))
    lines += [r"\midrule", _row(row), r"\bottomrule", r"\end{tabular}", r"\end{table*}"]
    return "\n".join(lines) + "\n"


def render(summary: Summary) -> str:
    """Both tables, each a float with the paper's label (tab:horizon, tab:grid)."""
    note = "% Generated by `smva stats --format latex`; needs \\usepackage{booktabs,amsmath}.\n"
    return note + horizon_table(summary) + "\n" + suite_table(summary)
