"""`smva quickstart`: the whole pipeline at toy scale (what `make demo` runs)."""

from __future__ import annotations

from pathlib import Path

import typer

from ..specs import csv_list
from .common import DbOption, console, flag_errors


@flag_errors()
def quickstart_cmd(
    db: DbOption = None,
    output: Path = typer.Option(
        Path("outputs/quickstart"), "--output", help="Where the tiny checkpoints and the report go."
    ),
    steps: int = typer.Option(30, "--steps", help="Training steps of each tiny policy."),
    suite: str = typer.Option("libero_object", "--suite", help="LIBERO suite of the sweep."),
    tasks: str = typer.Option("0,1", "--tasks", help="Task ids of the sweep."),
    horizons: str = typer.Option("1,50", "--horizons", help="Execution horizons of the sweep."),
    trials: int = typer.Option(2, "--trials", help="Rollouts per task and horizon."),
    max_steps: int = typer.Option(30, "--max-steps", help="Step cap of each rollout (toy scale)."),
    mixers: str = typer.Option(
        "attention,mamba",
        "--mixers",
        help="Mixers to train, sweep and report, two or more (names or labels, as smva train --mixer takes), "
        "e.g. attention,mamba,mlp; labelled B0-tiny, M1-tiny, MLP-tiny, ... The pair compared: B0 and M1 "
        "when both run, else B0 (or the first named) and the first other.",
    ),
    delays: str = typer.Option(
        "0,2",
        "--delays",
        help="Inference delays of the small delay grid, run at --delay-horizon with naive and rtc execution "
        "(the report's delay section); 'none': no delay grid.",
    ),
    delay_horizon: int = typer.Option(25, "--delay-horizon", help="The one N of the delay grid."),
    verbose: bool = typer.Option(
        False,
        "--verbose",
        help="Show the libraries' output (video encoder, "
        "simulator, warnings) here instead of in OUTPUT/quickstart.log.",
    ),
):
    """The whole pipeline at toy scale, offline on the CPU (what `make demo` runs).

    Records a tiny dataset in LIBERO, trains tiny B0 and M1 (or the --mixers named), sweeps real LIBERO
    rollouts into the database, probes the chunk error of each on the dataset, prints the tables and
    writes the report page (OUTPUT/report/report.html). Toy-scale success rates mean nothing."""
    from contextlib import nullcontext

    from ..output import divert_to_log
    from ..quickstart import LOG_FILE, REAL_EXPERIMENT, QuickstartOptions, models, run
    from ..report.terminal import print_tables
    from .eval import SweepDisplay
    from .probe import compare_table

    opts = QuickstartOptions(
        db=db,
        output=output,
        steps=steps,
        suite=suite,
        tasks=tuple(csv_list(tasks, int)),
        horizons=tuple(csv_list(horizons, int)),
        trials=trials,
        max_steps=max_steps,
        mixers=tuple(csv_list(mixers)),
        delays=() if delays == "none" else tuple(csv_list(delays, int)),
        delay_horizon=delay_horizon,
    )
    models(opts.mixers)  # a bad --mixers fails here, before the log file is opened
    log = lambda msg: console.print(f"[bold]quickstart:[/] {msg}")  # noqa: E731
    log_file = output / LOG_FILE
    if not verbose:
        log(f"the libraries' output goes to {log_file} (--verbose shows it here)")
    with nullcontext() if verbose else divert_to_log(log_file), SweepDisplay() as display:
        result = run(opts, log, on_start=display.start, on_rollout=display.rollout)
    print_tables(console, result.summary)
    console.print(compare_table(result.probes))
    console.print(
        "[bold yellow]These are tiny random policies trained for seconds on a toy dataset, "
        f"with rollouts capped at {max_steps} steps: their success rates mean nothing.[/]\n"
        "They show that every piece runs end to end.\n\n" + REAL_EXPERIMENT,
        highlight=False,
    )
    console.print(f"\n[bold]report:[/] {result.report.absolute()}", highlight=False)
