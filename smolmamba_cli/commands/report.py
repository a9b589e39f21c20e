"""`smva report`: the experiment as one self-contained HTML page and its Markdown twin."""

from __future__ import annotations

from pathlib import Path

import typer

from ..specs import csv_list
from .analysis import CANDIDATE, INFERENCE, CiOption, ModelsOption, ProtocolOption, ResamplesOption, candidate_list
from .common import DbOption, console, flag_errors, note_provenance


@flag_errors()
def report_cmd(
    out: Path = typer.Option(
        Path("outputs/report"),
        "--out",
        help="Directory for report.html, report.md and the figures' PNG files (which the Markdown references).",
    ),
    db: DbOption = None,
    models: ModelsOption = None,
    protocol: ProtocolOption = None,
    baseline: str = typer.Option(
        "B0",
        "--baseline",
        help="Baseline of the paired comparison (skipped when it or the candidate is not in the data).",
    ),
    candidate: str = typer.Option(CANDIDATE, "--candidate", help="Candidate of the paired comparison."),
    candidates: str | None = typer.Option(
        None,
        "--candidates",
        metavar="A,B,...",
        help="Instead of --candidate: several candidates, each compared with --baseline (as smva stats "
        "--candidates); the per-task heatmap gets a difference panel for each.",
    ),
    resamples: ResamplesOption = INFERENCE.resamples,
    ci: CiOption = INFERENCE.level,
    seed: int = typer.Option(
        INFERENCE.seed, "--seed", help="Seed of the bootstrap (the report shows it in its commands)."
    ),
    title: str = typer.Option(
        "SmolVLA action experts on LIBERO: attention vs Mamba-1", "--title", help="Heading of the page."
    ),
):
    """One shareable page from the database: the paper's two tables with their CIs, the figures
    (success vs horizon, per suite, per task, chunk-error probe and training loss when recorded), the
    warnings of `smva stats`, the protocols and software versions behind the rollouts and runs, and the
    command that reproduces each table and figure. No server, no network: the HTML embeds its images."""
    from ..analysis.spec import InferenceSpec
    from ..errors import UserError
    from ..report.page import ReportOptions, write

    if candidates is not None and candidate != CANDIDATE:
        raise UserError("give --candidate or --candidates, not both")
    html, md = write(
        ReportOptions(
            db=db,
            models=csv_list(models),
            protocol=protocol,
            baseline=baseline,
            candidate=candidate,
            candidates=None if candidates is None else candidate_list(candidates, baseline),
            spec=InferenceSpec(resamples=resamples, level=ci, seed=seed),
            title=title,
        ),
        out,
    )
    console.print(f"wrote {html}\nwrote {md}", highlight=False)
    note_provenance(db)
