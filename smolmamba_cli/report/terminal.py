"""A stats.Summary as the `--json` dict or as tables laid out like the paper's Tables 1 and 2."""

from __future__ import annotations

import dataclasses
import io

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from ..analysis.stats import CellStats, Summary

SUITE_LABELS = {"libero_spatial": "Spatial", "libero_object": "Object", "libero_goal": "Goal", "libero_10": "Long"}
MISSING = "—"


def _cell_json(cells: dict[int, CellStats]) -> dict:
    return {str(h): {"mean": c.mean, "std": c.std, "seeds": c.seeds} for h, c in cells.items()}


def to_json(summary: Summary) -> dict:
    """Percentages 0-100, unrounded; horizon keys are strings (JSON object keys)."""
    out = {
        "models": summary.models,
        "horizons": summary.horizons,
        "suites": {s: {m: _cell_json(cells) for m, cells in models.items()} for s, models in summary.suites.items()},
        "overall": {m: _cell_json(cells) for m, cells in summary.overall.items()},
        "drop": summary.drop,
    }
    if summary.paired is not None:
        out["paired"] = {str(h): dataclasses.asdict(p) for h, p in summary.paired.items()}
    return out


def _mean_std(cell: CellStats | None, bold: bool = False) -> str:
    if cell is None:
        return MISSING
    text = f"{cell.mean:.1f} ± {cell.std:.1f}"
    return f"[bold]{text}[/]" if bold else text


def _best(cells: list[CellStats | None]) -> float | None:
    """The highest mean in a row, bolded like the paper when more than one model competes."""
    means = [c.mean for c in cells if c is not None]
    return max(means) if len(means) > 1 else None


def _row(cells: list[CellStats | None]) -> list[str]:
    best = _best(cells)
    return [_mean_std(c, c is not None and c.mean == best) for c in cells]


def _seeds_caption(summary: Summary) -> str:
    counts = sorted({c.seeds for cells in summary.overall.values() for c in cells.values()})
    seeds = str(counts[0]) if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
    return f"mean ± std over {seeds} seed{'s' * (seeds != '1')} (ddof=0)"


def scope(summary: Summary) -> str:
    """What the overall mean covers, e.g. '4 suites, 40 tasks'."""
    suites, tasks = len(summary.suites), len({r.task for r in summary.rates})
    return f"{suites} suite{'s' * (suites != 1)}, {tasks} task{'s' * (tasks != 1)}"


def horizon_table(summary: Summary) -> Table:
    """Table 1: rows = horizons, one mean ± std column per model, the paired difference, then the drop."""
    table = Table(title=f"Mean success rate (%) over {scope(summary)}", caption=_seeds_caption(summary))
    table.add_column("Horizon")
    for m in summary.models:
        table.add_column(escape(m), justify="right")
    paired = summary.paired
    if paired is not None:
        base, cand = summary.pair
        table.add_column(escape(f"{cand}−{base} [{summary.level:.0%} CI]"), justify="right")
    for h in summary.horizons:
        row = [f"N={h}", *_row([summary.overall[m].get(h) for m in summary.models])]
        if paired is not None:
            p = paired.get(h)
            row.append(MISSING if p is None else escape(f"{p.diff:+.1f} [{p.ci_low:+.1f}, {p.ci_high:+.1f}]"))
        table.add_row(*row, end_section=h == summary.horizons[-1])
    if len(summary.horizons) > 1:
        row = [f"N={summary.horizons[0]}→{summary.horizons[-1]} drop",
               *(f"{summary.drop[m]:.1f}" if m in summary.drop else MISSING for m in summary.models)]
        if paired is not None:
            both = base in summary.drop and cand in summary.drop
            row.append(f"{summary.drop[cand] - summary.drop[base]:+.1f}" if both else MISSING)
        table.add_row(*row)
    return table


def suite_table(summary: Summary) -> Table:
    """Table 2: rows = suites (then the average), columns = horizon x model, and the gap at the largest N."""
    table = Table(title="Per-suite success rate (%)", caption=_seeds_caption(summary))
    table.add_column("Suite")
    for h in summary.horizons:
        for m in summary.models:
            table.add_column(f"N={h}\n{escape(m)}", justify="right")
    last = summary.horizons[-1]
    if summary.pair is not None:
        table.add_column(f"gap\n@N={last}", justify="right")

    def gap(cells: dict[str, dict[int, CellStats]]) -> str:
        base, cand = (cells.get(m, {}).get(last) for m in summary.pair)
        return MISSING if base is None or cand is None else f"{cand.mean - base.mean:+.1f}"

    for suite, cells in summary.suites.items():
        row = [escape(SUITE_LABELS.get(suite, suite))]
        for h in summary.horizons:
            row += _row([cells.get(m, {}).get(h) for m in summary.models])
        if summary.pair is not None:
            row.append(gap(cells))
        table.add_row(*row, end_section=suite == list(summary.suites)[-1])
    # Like the paper, the average row gives means only: its spread is in the horizon table.
    row = ["Average"]
    for h in summary.horizons:
        row += [MISSING if h not in summary.overall[m] else f"{summary.overall[m][h].mean:.1f}"
                for m in summary.models]
    if summary.pair is not None:
        row.append(gap(summary.overall))
    table.add_row(*row)
    return table


def tables(summary: Summary) -> list[Table]:
    return [horizon_table(summary), suite_table(summary)]


def print_tables(console: Console, summary: Summary) -> None:
    for table in tables(summary):
        out = console
        if not console.is_terminal:  # no screen to fit (a pipe, a file): full width, never wrapped cells
            needed = console.measure(table, options=console.options.update_width(10_000)).maximum
            out = Console(file=console.file, width=max(console.width, needed), color_system=None)
        out.print(table)


def render_plain(summary: Summary) -> str:
    """The tables as plain text (no colour or markup), e.g. for tests and logs."""
    buf = io.StringIO()
    print_tables(Console(file=buf, color_system=None, force_terminal=False), summary)
    return buf.getvalue()
