"""The aggregated tables (a stats.Summary) as text: JSON, CSV, LaTeX or Markdown (report.output writes it).

JSON and CSV are the unrounded numbers of the Summary, for other programs; LaTeX and Markdown draw the
tables of report.inference, as the terminal does (Markdown: exactly as `smva report`'s page holds them)."""

from __future__ import annotations

import csv
import dataclasses
import io
import json

from ..analysis.intervals import Proportion
from ..analysis.stats import CellStats, Comparison, Summary
from ..errors import UserError

FORMATS = ("json", "csv", "latex", "markdown")
CSV_FIELDS = (
    "table",
    "suite",
    "model",
    "horizon",
    "mean",
    "std",
    "seeds",
    "ci_low",
    "ci_high",
    "n_tasks",
    "task_id",
    "seed",
    "successes",
    "trials",
    "b",
    "c",
    "n_pairs",
    "p",
    "p_holm",
)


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
    out |= _comparisons_json(summary.comparisons or {})
    out["pooled"] = {
        "suites": {
            s: {m: _rates_json(cells) for m, cells in models.items()} for s, models in summary.pooled_suites.items()
        },
        "overall": {m: _rates_json(cells) for m, cells in summary.pooled_overall.items()},
    }
    if summary.per_task is not None:
        out["per_task"] = _per_task_json(summary)
    out["methods"] = summary.methods()
    return out


def _comparison_json(c: Comparison) -> dict:
    """A candidate's paired differences, interaction and McNemar tests, each keyed as the JSON form keys it."""
    out = {"paired": {str(h): dataclasses.asdict(p) for h, p in c.paired.items()}}
    if c.interaction is not None:
        out["interaction"] = {f"{a}-{b}": dataclasses.asdict(it) for (a, b), it in c.interaction.items()}
    out["mcnemar"] = {str(h): dataclasses.asdict(m) for h, m in c.mcnemar.items()}
    if c.mcnemar_by_suite is not None:
        out["mcnemar_by_suite"] = {
            s: {str(h): dataclasses.asdict(m) for h, m in by_h.items()} for s, by_h in c.mcnemar_by_suite.items()
        }
    return out


def _comparisons_json(comparisons: dict[str, Comparison]) -> dict:
    """The keys "paired", "interaction", "mcnemar" and "mcnemar_by_suite" at the top level, as one candidate has
    always had them; with several, each nests under the candidate's label: "paired": {"M1": {...}, ...}."""
    per = {cand: _comparison_json(c) for cand, c in comparisons.items()}
    if len(per) == 1:
        return next(iter(per.values()))
    out: dict = {}
    for key in ("paired", "interaction", "mcnemar", "mcnemar_by_suite"):
        nested = {cand: part[key] for cand, part in per.items() if key in part}
        if nested:
            out[key] = nested
    return out


def _rate_json(p: Proportion) -> dict:
    return {"successes": p.successes, "trials": p.trials, "rate": p.rate, "low": p.low, "high": p.high}


def _rates_json(cells: dict[int, Proportion]) -> dict:
    return {str(h): _rate_json(p) for h, p in cells.items()}


def _per_task_json(summary: Summary) -> dict:
    """model -> suite -> task id -> horizon -> the rate over all seeds, with "seeds": seed -> its own rate."""
    out: dict = {}
    for (model, suite, task, h), p in summary.per_task.items():
        by_h = out.setdefault(model, {}).setdefault(suite, {}).setdefault(str(task), {})
        by_h[str(h)] = _rate_json(p) | {"seeds": {}}
    for (model, seed, suite, task, h), p in summary.per_task_seed.items():
        out[model][suite][str(task)][str(h)]["seeds"][str(seed)] = _rate_json(p)
    return out


def power_json(analysis) -> dict:
    """`smva power --json`: an analysis.power.Plan in points (variances in points^2)."""
    out = {k: getattr(analysis, k) for k in ("contrast", "source", "target")}
    out |= {"level": analysis.spec.level, "bootstrap": analysis.spec.bootstrap, "effect": analysis.effect}
    out["components"] = dataclasses.asdict(analysis.components)
    out["designs"] = [dataclasses.asdict(d) | {"rollouts": d.rollouts} for d in analysis.designs]
    if analysis.needed is not None:
        out["needed"] = {n.factor: {"value": n.value, "floor": n.floor} for n in analysis.needed}
        out["needed_with"] = dict(zip(("tasks", "seeds", "trials"), analysis.design))
    return out


def csv_rows(summary: Summary) -> list[dict]:
    """One long table, a row per number of the JSON form, unrounded percentages.

    table "suite": a suite's cell; "overall": over every selected task; "paired": candidate - baseline
    (model "M1-B0") with its CI; "drop": mean at the smallest minus at the largest horizon (no horizon);
    "interaction": the candidate's drop minus the baseline's (horizon "1-50") with its CI and p;
    "mcnemar" (per horizon, and per suite with --by-suite): b, c, n_pairs, p, p_holm; with several
    candidates each has its rows of paired, interaction and mcnemar (model "MLP-B0"); "pooled_suite",
    "pooled_overall", "per_task", "per_task_seed": successes, trials, the rate (mean) and its interval."""
    rows = []
    for suite, models in summary.suites.items():
        for model, cells in models.items():
            rows += [
                {
                    "table": "suite",
                    "suite": suite,
                    "model": model,
                    "horizon": h,
                    "mean": c.mean,
                    "std": c.std,
                    "seeds": c.seeds,
                }
                for h, c in cells.items()
            ]
    for model, cells in summary.overall.items():
        rows += [
            {"table": "overall", "model": model, "horizon": h, "mean": c.mean, "std": c.std, "seeds": c.seeds}
            for h, c in cells.items()
        ]
    comparisons = {f"{cand}-{summary.baseline}": c for cand, c in (summary.comparisons or {}).items()}
    for name, c in comparisons.items():
        rows += [
            {
                "table": "paired",
                "model": name,
                "horizon": h,
                "mean": p.diff,
                "ci_low": p.ci_low,
                "ci_high": p.ci_high,
                "n_tasks": p.n_tasks,
            }
            for h, p in c.paired.items()
        ]
    rows += [{"table": "drop", "model": m, "mean": d} for m, d in summary.drop.items()]
    for name, c in comparisons.items():
        rows += [
            {
                "table": "interaction",
                "model": name,
                "horizon": f"{a}-{b}",
                "mean": it.diff,
                "ci_low": it.ci_low,
                "ci_high": it.ci_high,
                "n_tasks": it.n_tasks,
                "p": it.p,
            }
            for (a, b), it in (c.interaction or {}).items()
        ]
        tests = [("", h, m) for h, m in c.mcnemar.items()]
        tests += [(s, h, m) for s, by_h in (c.mcnemar_by_suite or {}).items() for h, m in by_h.items()]
        rows += [
            {"table": "mcnemar", "suite": s, "model": name, "horizon": h, **dataclasses.asdict(m)} for s, h, m in tests
        ]

    def rate(table: str, p: Proportion, **key) -> dict:
        return {
            "table": table,
            **key,
            "mean": p.rate,
            "ci_low": p.low,
            "ci_high": p.high,
            "successes": p.successes,
            "trials": p.trials,
        }

    for suite, models in summary.pooled_suites.items():
        rows += [
            rate("pooled_suite", p, suite=suite, model=m, horizon=h)
            for m, cells in models.items()
            for h, p in cells.items()
        ]
    rows += [
        rate("pooled_overall", p, model=m, horizon=h)
        for m, cells in summary.pooled_overall.items()
        for h, p in cells.items()
    ]
    for (model, suite, task, h), p in (summary.per_task or {}).items():
        rows.append(rate("per_task", p, suite=suite, model=model, task_id=task, horizon=h))
    for (model, seed, suite, task, h), p in (summary.per_task_seed or {}).items():
        rows.append(rate("per_task_seed", p, suite=suite, model=model, seed=seed, task_id=task, horizon=h))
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
    if fmt == "markdown":
        from .inference import summary_tables
        from .markdown import tables_markdown

        return tables_markdown(summary_tables(summary))
    raise UserError(f"unknown format {fmt!r} (known: {', '.join(FORMATS)})")
