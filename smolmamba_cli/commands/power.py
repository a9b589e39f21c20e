"""`smva power`: how many trials, seeds and tasks a comparison needs, from a pilot database or given rates."""

from __future__ import annotations

from typing import Annotated

import typer

from ..analysis.spec import PLANNING
from ..specs import csv_list
from .analysis import SuitesOption, load_summary, selection
from .common import DbOption, JsonOption, console, flag_errors


@flag_errors(level="--ci")
def power_cmd(
    db: DbOption = None,
    json_out: JsonOption = False,
    baseline: str = typer.Option("B0", "--baseline", help="Baseline model."),
    candidate: str = typer.Option("M1", "--candidate", help="Candidate model."),
    suites: SuitesOption = None,
    horizon: int | None = typer.Option(
        None, "--horizon", help="Plan the paired difference at this horizon (default: the pilot's largest)."
    ),
    interaction: Annotated[
        str | None,
        typer.Option(
            "--interaction", metavar="A,B", help="Plan the interaction (difference of drops from A to B) instead."
        ),
    ] = None,
    rates: str | None = typer.Option(
        None,
        "--rates",
        help="No pilot: success rates in %, baseline then "
        "candidate at the horizon (2 values), or baseline at A, B then candidate "
        "at A, B for the interaction (4 values).",
    ),
    task_sd: float = typer.Option(
        0.0, "--task-sd", help="With --rates: sd over tasks of the true candidate - baseline difference (points)."
    ),
    seed_sd: float = typer.Option(
        0.0, "--seed-sd", help="With --rates: sd of a model's mean between training seeds (points)."
    ),
    tasks: str | None = typer.Option(
        None, "--tasks", help="Task counts to try, comma-separated (default: the pilot's; 40 with --rates)."
    ),
    seeds: str | None = typer.Option(None, "--seeds", help="Seeds per model to try (default: the pilot's; 3)."),
    trials: str | None = typer.Option(
        None,
        "--trials",
        help="Trials per task and seed to try (default: the pilot's K, 2K and 5K; K = 10 with --rates).",
    ),
    target: float | None = typer.Option(
        None,
        "--target",
        help="A CI half-width in points: also print the "
        "trials, seeds or tasks needed (each alone, the others at the first "
        "value tried).",
    ),
    effect: float | None = typer.Option(
        None, "--effect", help="A true difference in points: add the power to detect it."
    ),
    ci: float = typer.Option(
        PLANNING.level, "--ci", help="Confidence level of the planned CI (and 1 - the test's level)."
    ),
    bootstrap: str = typer.Option(
        PLANNING.bootstrap,
        "--bootstrap",
        help="'tasks+seeds': generalise over retraining too (the seed terms count); 'tasks': for these trained seeds.",
    ),
    sequential: bool = typer.Option(
        False,
        "--sequential",
        help="Also the anytime-valid paired test (smva stats --sequential) at --effect (default: the pilot's) "
        "with the first design as the budget, by simulated sweeps: its power and expected rollouts to a "
        "decision, beside fixed-sample McNemar at 1 - --ci.",
    ),
    sweeps: int = typer.Option(2000, "--sweeps", help="With --sequential: simulated sweeps."),
    cells: int | None = typer.Option(
        None,
        "--cells",
        help="With --sequential: the cells the sweep tests as one Holm family (its horizons, x suites with "
        "--by-suite), the effect in one and none in the others (default: the pilot's horizons; 3, the paper's, "
        "with --rates).",
    ),
):
    """Trials per task, seeds and tasks needed for a CI half-width, or the power to detect an effect."""
    import json

    from ..analysis.power import analyse
    from ..analysis.spec import InferenceSpec
    from ..errors import UserError
    from ..report.formats import power_json
    from ..report.power import power_tables
    from ..report.terminal import print_table

    pair = csv_list(interaction, int)
    if pair is not None and len(pair) != 2:
        raise UserError(f"--interaction needs two horizons A,B, got {interaction!r}")
    given = csv_list(rates, float)
    if given is None and (task_sd or seed_sd):
        raise UserError("--task-sd and --seed-sd go with --rates (a pilot gives its own)")
    pilot = (
        None if given is not None else load_summary(db, selection(f"{baseline},{candidate}", suites, None, None)).rates
    )
    result = analyse(
        pilot,
        baseline=baseline,
        candidate=candidate,
        horizon=horizon,
        interaction=None if pair is None else tuple(pair),
        given=given,
        task_sd=task_sd,
        seed_sd=seed_sd,
        tasks=csv_list(tasks, int),
        seeds=csv_list(seeds, int),
        trials=csv_list(trials, int),
        target=target,
        effect=effect,
        spec=InferenceSpec(level=ci, bootstrap=bootstrap),
    )
    simulated = None
    if sequential:
        from ..analysis.power import baseline_spread, sequential_design

        if pair is not None:
            raise UserError("--sequential plans the difference at one horizon, not --interaction")
        spread = (given[0], 0.0) if given is not None else baseline_spread(pilot, baseline, horizon)
        if cells is None:
            cells = 3 if given is not None else len({r.horizon for r in pilot})
        simulated = sequential_design(result, spread, cells=cells, alpha=1 - ci, sweeps=sweeps)
    elif cells is not None:
        raise UserError("--cells goes with --sequential")
    if json_out:
        from ..report.sequential import simulated_json

        extra = {} if simulated is None else {"sequential": simulated_json(simulated)}
        console.out(json.dumps(power_json(result) | extra, indent=2), highlight=False)
        return
    for table in power_tables(result):
        print_table(console, table)
    if simulated is not None:
        from ..report.sequential import simulated_table

        print_table(console, simulated_table(simulated, result.contrast, result.design, 1 - ci))
