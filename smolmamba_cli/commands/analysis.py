"""`smva stats` and `smva plot`: the paper's tables and figures from the rollouts in the database."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from .common import DbOption, JsonOption, console, csv_list, err_console, open_store

ModelsOption = Annotated[str | None, typer.Option("--models", help="Comma-separated model labels (default: all).")]
SuitesOption = Annotated[str | None, typer.Option("--suites", help="Comma-separated suites (default: all).")]
HorizonsOption = Annotated[str | None, typer.Option("--horizons", help="Comma-separated horizons N, e.g. 1,25,50.")]


def _summarize(db, models, suites, horizons, **kwargs):
    """Load the selected rollouts (unknown names are errors) and summarise them; print the warnings."""
    from rich.markup import escape

    from ..errors import UserError
    from ..schema import SUITES
    from ..stats import summarize

    model_list, suite_list = csv_list(models), csv_list(suites)
    horizon_list = csv_list(horizons, int)
    bad = [s for s in suite_list or [] if s not in SUITES]
    if bad:
        raise UserError(f"unknown suite(s) {', '.join(bad)} (known: {', '.join(SUITES)})")
    store = open_store(db)
    if model_list:
        known = {run.label for run in store.runs()}
        bad = [m for m in model_list if m not in known]
        if bad:
            raise UserError(f"unknown model(s) {', '.join(bad)} (known: {', '.join(sorted(known)) or 'none'})")
    records = store.records(models=model_list, suites=suite_list, horizons=horizon_list)
    if not records:
        raise UserError("no rollouts match the selection" if models or suites or horizons
                        else f"no rollouts in {store.url}")
    summary = summarize(records, models=model_list, **kwargs)
    for warning in summary.warnings:
        err_console.print(f"warning: {escape(warning)}", style="yellow", highlight=False)
    return summary


def register(app: typer.Typer) -> None:
    @app.command("stats")
    def stats_cmd(
        db: DbOption = None,
        json_out: JsonOption = False,
        models: ModelsOption = None,
        suites: SuitesOption = None,
        horizons: HorizonsOption = None,
        paired: bool = typer.Option(False, "--paired", help="Add candidate - baseline per horizon, paired by "
                                    "task (each task averaged over seeds), with a bootstrap CI over tasks."),
        baseline: str = typer.Option("B0", help="Baseline model of --paired."),
        candidate: str = typer.Option("M1", help="Candidate model of --paired."),
        resamples: int = typer.Option(10_000, help="Bootstrap resamples of the tasks."),
        ci: float = typer.Option(0.95, help="Confidence level of the bootstrap interval."),
        seed: int | None = typer.Option(None, help="Seed of the bootstrap, for a reproducible CI."),
    ):
        """Success rates per suite, model and horizon (mean ± std over seeds), like the paper's Tables 1-2."""
        from ..report import print_tables, to_json

        summary = _summarize(db, models, suites, horizons, pair=(baseline, candidate) if paired else None,
                             resamples=resamples, level=ci, seed=seed)
        if json_out:
            typer.echo(json.dumps(to_json(summary), indent=2))
            return
        print_tables(console, summary)

    @app.command("plot")
    def plot_cmd(
        db: DbOption = None,
        out: Path = typer.Option(Path("outputs/figures"), "--out", help="Directory for the PNG files."),
        models: ModelsOption = None,
        baseline: str | None = typer.Option(None, help="Baseline of the annotated gap (default B0 if present)."),
        candidate: str | None = typer.Option(None, help="Candidate of the annotated gap (default M1 if present)."),
    ):
        """Success rate vs execution horizon: four-suite mean, and one panel per suite."""
        from ..errors import UserError
        from ..plots import write_figures

        summary = _summarize(db, models, None, None)
        if baseline is None and candidate is None:
            pair = ("B0", "M1") if {"B0", "M1"} <= set(summary.models) else None
        else:
            pair = (baseline or "B0", candidate or "M1")
            absent = [m for m in pair if m not in summary.models]
            if absent:
                raise UserError(f"gap needs {' and '.join(absent)}, not in the selected data "
                                f"(models: {', '.join(summary.models)})")
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"cannot create {out}: {exc.strerror}") from None
        for path in write_figures(summary, out, pair):
            console.print(f"wrote {path}")
