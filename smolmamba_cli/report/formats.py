"""The aggregated tables (a stats.Summary) as text files: JSON, CSV or LaTeX, to a file or stdout.

JSON and CSV are the unrounded numbers of the Summary, for other programs; LaTeX draws the paper's
tables (report.tables), as the terminal does."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import sys
from pathlib import Path

from ..errors import UserError
from ..analysis.stats import CellStats, Summary

FORMATS = ("json", "csv", "latex")
CSV_FIELDS = ("table", "suite", "model", "horizon", "mean", "std", "seeds", "ci_low", "ci_high", "n_tasks")


def _cell_json(cells: dict[int, CellStats]) -> dict:
    return {str(h): {"mean": c.mean, "std": c.std, "seeds": c.seeds} for h, c in cells.items()}


def to_json(summary: Summary) -> dict:
    """The `--json` form: percentages 0-100, unrounded; horizon keys are strings (JSON object keys)."""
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


def csv_rows(summary: Summary) -> list[dict]:
    """One long table, a row per number of the JSON form, unrounded percentages.

    table "suite": a suite's cell; "overall": over every selected task; "paired": candidate - baseline
    (model "M1-B0") with its CI; "drop": mean at the smallest minus at the largest horizon (no horizon)."""
    rows = []
    for suite, models in summary.suites.items():
        for model, cells in models.items():
            rows += [{"table": "suite", "suite": suite, "model": model, "horizon": h, "mean": c.mean, "std": c.std,
                      "seeds": c.seeds} for h, c in cells.items()]
    for model, cells in summary.overall.items():
        rows += [{"table": "overall", "model": model, "horizon": h, "mean": c.mean, "std": c.std, "seeds": c.seeds}
                 for h, c in cells.items()]
    if summary.paired is not None:
        name = f"{summary.pair[1]}-{summary.pair[0]}"
        rows += [{"table": "paired", "model": name, "horizon": h, "mean": p.diff, "ci_low": p.ci_low,
                  "ci_high": p.ci_high, "n_tasks": p.n_tasks} for h, p in summary.paired.items()]
    rows += [{"table": "drop", "model": m, "mean": d} for m, d in summary.drop.items()]
    return rows


def render(summary: Summary, fmt: str) -> str:
    from . import latex

    if fmt == "json":
        return json.dumps(to_json(summary), indent=2) + "\n"
    if fmt == "csv":
        buf = io.StringIO()
        writer = csv.DictWriter(buf, CSV_FIELDS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(csv_rows(summary))
        return buf.getvalue()
    if fmt == "latex":
        return latex.render(summary)
    raise UserError(f"unknown format {fmt!r} (known: {', '.join(FORMATS)})")


def write(summary: Summary, fmt: str, out: str | Path | None) -> None:
    """Render, then write `out` whole (atomically) or print to stdout when no file is given."""
    from ..fileio import atomic_text

    text = render(summary, fmt)
    if out is None:
        sys.stdout.write(text)
        return
    with atomic_text(out) as f:
        f.write(text)
