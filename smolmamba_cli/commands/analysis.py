"""`smva stats` and `smva plot`: the paper's tables and figures from the rollouts in the database."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import typer

from ..analysis.spec import InferenceSpec
from ..specs import csv_list
from .common import DbOption, JsonOption, console, err_console, flag_errors, note_provenance, open_store, option_group

ModelsOption = Annotated[str | None, typer.Option("--models", help="Comma-separated model labels (default: all).")]
SuitesOption = Annotated[
    str | None,
    typer.Option(
        "--suites",
        help="Suites, groups (all, pro:all, pro:<family>) or @FILE, comma-separated (default: the four base suites).",
    ),
]
HorizonsOption = Annotated[str | None, typer.Option("--horizons", help="Comma-separated horizons N, e.g. 1,25,50.")]
# The options of a summary, shared with `smva export stats`.
PairedOption = Annotated[
    bool,
    typer.Option(
        "--paired",
        help="Add candidate - baseline per horizon, paired by task "
        "(each task averaged over seeds), with a bootstrap CI over tasks; the "
        "interaction (difference of drops) with its CI and sign-flip p; "
        "McNemar's exact test on matched trials per horizon, Holm-adjusted.",
    ),
]
BaselineOption = Annotated[str, typer.Option("--baseline", help="Baseline model of --paired.")]
CandidateOption = Annotated[str, typer.Option("--candidate", help="Candidate model of --paired.")]
CANDIDATE = "M1"  # --candidate's default
CandidatesOption = Annotated[
    str | None,
    typer.Option(
        "--candidates",
        metavar="A,B,...",
        help="Instead of --candidate: several candidates of --paired, each against --baseline; Holm adjusts "
        "McNemar's tests over every candidate and horizon, and JSON nests each candidate's results under its label.",
    ),
]
ResamplesOption = Annotated[int, typer.Option("--resamples", help="Bootstrap resamples of the tasks.")]
CiOption = Annotated[float, typer.Option("--ci", help="Confidence level of every interval (bootstrap and rates).")]
BootstrapOption = Annotated[
    str,
    typer.Option(
        "--bootstrap",
        help="What the bootstrap resamples: 'tasks', or "
        "'tasks+seeds' (also each model's training seeds in every task "
        "resample, so the CI carries seed-to-seed variance).",
    ),
]
InteractionOption = Annotated[
    str | None,
    typer.Option(
        "--interaction", metavar="A,B", help="Horizons A<B of the interaction of --paired (default: smallest,largest)."
    ),
]
BySuiteOption = Annotated[
    bool,
    typer.Option(
        "--by-suite", help="With --paired: McNemar per suite and horizon too, Holm-adjusted over all of them."
    ),
]
IntervalOption = Annotated[
    str,
    typer.Option(
        "--interval", help="Interval on every rate: 'wilson' (score) or 'exact' (Clopper-Pearson, conservative)."
    ),
]
PerTaskOption = Annotated[
    bool,
    typer.Option(
        "--per-task",
        help="Add every task's rate with its interval (over seeds in the table; per seed too in JSON and CSV).",
    ),
]
DelaysOption = Annotated[
    str | None,
    typer.Option(
        "--delays",
        metavar="D,...",
        help="Only rollouts at these inference delays, in control steps (default 0; with --by-delay: all).",
    ),
]
ExecutionOption = Annotated[
    str | None,
    typer.Option(
        "--execution",
        metavar="MODE,...",
        help="Only rollouts of these execution modes: sync, naive, rtc (default sync; with --by-delay: all).",
    ),
]
ByDelayOption = Annotated[
    bool,
    typer.Option(
        "--by-delay",
        help="Instead: success per execution mode, inference delay d, model and N; with --paired the "
        "difference of --candidate and --baseline per cell with its CI, and per mode and N the drop from d=0 "
        "to the largest delay with its interaction (CI and sign-flip p, as for horizons).",
    ),
]
INFERENCE = InferenceSpec()  # the defaults of the flags that build it
SeedOption = Annotated[
    int,
    typer.Option(
        "--seed",
        help="Seed of the bootstrap and of the random sign flips "
        "(fixed by default, so intervals and p-values repeat exactly).",
    ),
]
ProtocolOption = Annotated[
    int | None,
    typer.Option(
        "--protocol",
        help="Only rollouts of this evaluation protocol "
        "(ids: smva protocols); rollouts of protocols that differ are "
        "never pooled.",
    ),
]
OutFileOption = Annotated[Path | None, typer.Option("--out", "-o", help="Output file (default: stdout).")]
# The library parameters whose option has another name.
SUMMARY_FLAGS = {"level": "--ci", "fmt": "--format"}


def selection(
    models: str | None,
    suites: str | None,
    horizons: str | None,
    protocol: int | None,
    delays: str | None = None,
    executions: str | None = None,
    *,
    every_slice: bool = False,
):
    """The analysis.selection.Selection of these flags; `suites`: any registered suite or group
    (libero.suites.parse_suites), None: the paper's four; `delays`/`executions` None: sync at d = 0, or with
    `every_slice` every delay and mode (--by-delay)."""
    from ..analysis.selection import DEFAULT_DELAYS, DEFAULT_EXECUTIONS, Selection
    from ..benchmarks import parse_suites
    from ..errors import UserError
    from ..results.records import EXECUTIONS

    suite_list = None if suites is None else parse_suites(suites, usable_only=False)
    modes = csv_list(executions)
    unknown = [m for m in modes or () if m not in EXECUTIONS]
    if unknown:
        raise UserError(f"--execution: unknown mode {unknown[0]!r} (known: {', '.join(EXECUTIONS)})")
    delay_list = csv_list(delays, int)
    if every_slice:
        # naive's d = 0 is sync's (analysis.delays.mode_slices): read sync's too when naive is asked alone.
        if modes and "naive" in modes and "sync" not in modes:
            modes = [*modes, "sync"]
    else:
        # The tables key a cell by model, seed, task and N only: two delays or modes in one would pool.
        for flag, given in (("--delays", delay_list), ("--execution", modes)):
            if given is not None and len(set(given)) > 1:
                raise UserError(
                    f"{flag}: the tables read one slice, got {', '.join(map(str, given))}; --by-delay compares them"
                )
    return Selection(
        csv_list(models),
        suite_list,
        csv_list(horizons, int),
        protocol,
        delays=delay_list or (None if every_slice else DEFAULT_DELAYS),
        executions=modes or (None if every_slice else DEFAULT_EXECUTIONS),
    )


def candidate_list(text: str, baseline: str) -> list[str]:
    """The labels of --candidates A,B,...: at least one (csv_list), none twice, and not the baseline."""
    from ..errors import UserError

    names = csv_list(text)
    twice = [m for m in dict.fromkeys(names) if names.count(m) > 1]
    if twice:
        raise UserError(f"--candidates names {', '.join(twice)} twice")
    if baseline in names:
        raise UserError(f"--candidates names the baseline {baseline}")
    return names


def load_summary(db, chosen):
    """The summary of Selection `chosen` at the default spec (analysis.selection.summarize_selection), its
    notes and warnings printed to stderr."""
    from ..analysis.selection import summarize_selection

    return _noted(db, *summarize_selection(db, chosen))


def _noted(db, summary, others: list[str]):
    _print_notes(db, summary.warnings, others)
    return summary


def _print_notes(db, warnings: list[str], others: list[str] = ()) -> None:
    """The suites the selection left out, the warnings, then the database's provenance, on stderr."""
    from rich.markup import escape

    if others:
        err_console.print(
            f"note: the database also holds {len(others)} other suite(s) ({_few(others)}), "
            "left out: --suites names them (e.g. --suites all,pro:all)",
            highlight=False,
        )
    for warning in warnings:
        err_console.print(f"warning: {escape(warning)}", style="yellow", highlight=False)
    note_provenance(db)


@dataclass(frozen=True)
class SummaryOptions:
    """The options of a summary, shared by `smva stats` and `smva export stats` (common.option_group)."""

    models: ModelsOption = None
    suites: SuitesOption = None
    horizons: HorizonsOption = None
    paired: PairedOption = False
    baseline: BaselineOption = "B0"
    candidate: CandidateOption = CANDIDATE
    candidates: CandidatesOption = None
    resamples: ResamplesOption = INFERENCE.resamples
    ci: CiOption = INFERENCE.level
    seed: SeedOption = INFERENCE.seed
    protocol: ProtocolOption = None
    bootstrap: BootstrapOption = INFERENCE.bootstrap
    interaction: InteractionOption = None
    by_suite: BySuiteOption = False
    interval: IntervalOption = INFERENCE.interval
    per_task: PerTaskOption = False
    delays: DelaysOption = None
    execution: ExecutionOption = None
    by_delay: ByDelayOption = False

    def spec(self) -> InferenceSpec:
        return InferenceSpec(self.resamples, self.ci, self.seed, self.bootstrap, self.interval)

    def selection(self, default_suites: str | None = None):
        return selection(
            self.models,
            self.suites or default_suites,
            self.horizons,
            self.protocol,
            self.delays,
            self.execution,
            every_slice=self.by_delay,
        )

    def compared(self) -> list[str]:
        """The candidates of --paired: --candidates, else the one --candidate."""
        from ..errors import UserError

        if self.candidates is None:
            return [self.candidate]
        if not self.paired:
            raise UserError("--candidates needs --paired")
        if self.candidate != CANDIDATE:
            raise UserError("give --candidate or --candidates, not both")
        return candidate_list(self.candidates, self.baseline)

    def load(self, db):
        """The summary of the rollouts these options select, its notes and warnings printed to stderr."""
        from ..analysis.selection import summarize_selection
        from ..errors import UserError

        if not self.paired and (self.interaction is not None or self.by_suite):
            raise UserError(f"{'--interaction' if self.interaction is not None else '--by-suite'} needs --paired")
        at = csv_list(self.interaction, int)
        if at is not None and len(at) != 2:
            raise UserError(f"--interaction needs two horizons A,B, got {self.interaction!r}")
        candidates = self.compared()  # checked with or without --paired
        summarized = summarize_selection(
            db,
            self.selection(),
            self.spec(),
            pair=(self.baseline, *candidates) if self.paired else None,
            interaction_at=None if at is None else tuple(at),
            by_suite=self.by_suite,
            per_task=self.per_task,
        )
        return _noted(db, *summarized)


RobustnessOption = Annotated[
    bool,
    typer.Option(
        "--robustness",
        help="Instead: each LIBERO-PRO suite's success "
        "against its base suite per model and horizon, paired over the "
        "tasks it perturbs, the drop with a bootstrap CI, and the "
        "--candidate minus --baseline difference in the drop (default "
        "--suites all,pro:all).",
    ),
]


def stats_by_delay(db, options: SummaryOptions, fmt: str, out: Path | None) -> None:
    """`smva stats --by-delay`: analysis.delays over the selection (every delay and mode unless narrowed)."""
    from ..analysis.delays import analyse_delays
    from ..analysis.selection import select_records
    from ..errors import UserError
    from ..report.output import check_delay_format, show_delays

    if options.candidates is not None:
        raise UserError("--by-delay compares one --candidate, not --candidates")
    for flag, given in (
        ("--by-suite", options.by_suite),
        ("--interaction", options.interaction),
        ("--per-task", options.per_task),
    ):
        if given:
            raise UserError(f"--by-delay has no {flag}: it compares delays per mode and N over all selected tasks")
    check_delay_format(fmt)
    records, others = select_records(db, options.selection())
    spec = options.spec()
    pair = (options.baseline, options.candidate) if options.paired else None
    analysis = analyse_delays(records, spec, pair=pair, modes=csv_list(options.execution))
    _print_notes(db, analysis.warnings, others)
    show_delays(console, analysis, spec, fmt, out)


ComputeOption = Annotated[
    bool,
    typer.Option(
        "--compute",
        help="Instead: per model and N the success rate, policy calls, GFLOPs per call, per control step and per "
        "episode (which mixes in success), and per process layout (engine, torch threads) the warm calls' latency "
        "p50/p90/p99 (ms), the cold first call, the delay this device imposes (min d = ceil(p90 / LIBERO's 50 ms "
        "control period)) and whether it keeps up in real time (min d <= N and min d + N <= the chunk size; "
        "unknown without a recorded chunk size).",
    ),
]


def _load_compute(db, chosen):
    """analysis.compute's cells of the Selection `chosen` (one delay and execution slice), its warnings printed."""
    from ..analysis.compute import compute_cells, run_chunk_sizes
    from ..analysis.selection import select_records

    records, others = select_records(db, chosen)
    with open_store(db, read_only=True) as store:
        chunk_sizes = run_chunk_sizes(store.runs())
    compute = compute_cells(records, chosen.models, chunk_sizes)
    _print_notes(db, compute.warnings, others)
    return compute


def _compute(db, options: SummaryOptions, fmt: str, out: Path | None) -> None:
    """`smva stats --compute`."""
    from ..errors import UserError
    from ..report.compute import show_compute

    if options.paired or options.per_task:
        raise UserError(f"--compute has no {'--paired' if options.paired else '--per-task'}")
    show_compute(console, _load_compute(db, options.selection()), fmt, out)


def _robustness(db, chosen, spec: InferenceSpec, pair: tuple[str, str]):
    """analysis.selection.robustness_selection, its warnings printed."""
    from ..analysis.selection import robustness_selection

    rob = robustness_selection(db, chosen, spec, pair)
    _print_notes(db, rob.warnings)
    return rob


SequentialOption = Annotated[
    bool,
    typer.Option(
        "--sequential",
        help="Instead: the anytime-valid sequential test of --candidate against --baseline, replaying the "
        "rollouts in trial order (round k: trial k of every task and seed of both models); per horizon "
        "(and suite with --by-suite) the decision, its round, the rollouts used, the e-value and the "
        "anytime p, Holm-adjusted.",
    ),
]
AlphaOption = Annotated[
    float | None, typer.Option("--alpha", help="With --sequential: the family-wise error rate (default 0.05).")
]
TestOption = Annotated[
    str | None,
    typer.Option(
        "--test",
        help="With --sequential: 'paired' (default: an e-process on the discordant pairs) or 'step' (STEP, "
        "unpaired; needs the sequentialized-barnard-tests package).",
    ),
]
ClaimOption = Annotated[
    str | None,
    typer.Option(
        "--claim",
        help="With --sequential: what a decision supports. 'networks' (default): these trained networks differ "
        "(the seed pairs' trials pooled, round by round); 'architecture': the architectures differ, seed pairs "
        "as the unit (a seed pair won by the model that won more of its discordant pairs), valid under seed "
        "variance, needing many seeds.",
    ),
]


def _sequential(db, options: SummaryOptions, alpha: float, test: str, claim: str, fmt: str, out: Path | None) -> None:
    """`smva stats --sequential`: the replay (analysis.sequential) as a table or JSON."""
    from ..analysis.selection import select_records
    from ..analysis.sequential import check, replay
    from ..evaluation.rounds import planned_trials
    from ..report.output import check_sequential_format, show_sequential

    check(alpha, test, claim)
    check_sequential_format(fmt)
    records, _ = select_records(db, options.selection())
    with open_store(db, read_only=True) as store:  # a sequential sweep's STEP policy was sized by its plan
        planned = planned_trials(store, options.baseline, options.candidate)
    rep = replay(
        records,
        options.baseline,
        options.candidate,
        alpha=alpha,
        test=test,
        by_suite=options.by_suite,
        seed=options.seed,
        planned_trials=planned,
        claim=claim,
    )
    note_provenance(db)
    show_sequential(console, rep, fmt, out)


def _stopped_early(db, show: bool) -> None:
    """Rollouts of a sequential sweep (a recorded design, evaluation.rounds): say that fixed-sample statistics of
    them are biased and, on the terminal (`show`), print the design's sequential analysis first."""
    with open_store(db, read_only=True) as store:
        designs = store.sequential_designs()
        if not designs:  # the usual case: stats' start-up pays for no replay machinery
            return
        from ..evaluation.rounds import stored_replay
        from ..report.sequential import sequential_tables
        from ..report.terminal import print_table

        replays = [(d, stored_replay(store, d)) for d in designs]
    for d, rep in replays:
        runs = ", ".join(f"{label} seed {seed}" for label, seed in d.runs)
        err_console.print(
            f"warning: the rollouts of {runs} were stopped early by a sequential sweep ({d.rounds} of {d.trials} "
            f"rounds; test {d.test}, alpha {d.alpha:g}): fixed-sample intervals and p-values after optional "
            "stopping are biased; its sequential analysis comes first (smva stats --sequential "
            f"--baseline {d.baseline} --candidate {d.candidate} --test {d.test} --alpha {d.alpha:g}"
            f"{' --by-suite' if d.by_suite else ''} --suites {','.join(d.suites)} "
            f"--horizons {','.join(map(str, d.horizons))} replays it while the database holds no other rollouts of "
            "the pair)",
            style="yellow",
            highlight=False,
        )
        for table in sequential_tables(rep) if show and rep is not None else ():
            print_table(console, table)


def _few(items: list[str], shown: int = 3) -> str:
    return ", ".join(items[:shown]) + (f" and {len(items) - shown} more" if len(items) > shown else "")


LOSS_FILE = "training_loss.png"


def _make_dir(path: Path) -> None:
    from ..errors import UserError

    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create {path}: {exc.strerror}") from None


@flag_errors(**SUMMARY_FLAGS)
@option_group(SummaryOptions)
def stats_cmd(
    db: DbOption = None,
    json_out: JsonOption = False,
    options: SummaryOptions = SummaryOptions(),
    fmt: str = typer.Option(
        "table",
        "--format",
        "-f",
        help="table, json, csv, markdown (the tables as `smva report`'s report.md holds them) or latex (the "
        "paper's two booktabs tables, ready to \\input; --paired adds the difference and gap, and "
        "the tests table; then the rates with their intervals).",
    ),
    out: OutFileOption = None,
    robustness: RobustnessOption = False,
    sequential: SequentialOption = False,
    alpha: AlphaOption = None,
    test: TestOption = None,
    claim: ClaimOption = None,
    compute: ComputeOption = False,
):
    """Success rates per suite, model and horizon (mean ± std over seeds), like the paper's Tables 1-2."""
    from ..errors import UserError
    from ..report.output import check_summary_format, show_robustness, show_summary

    if json_out:
        if fmt not in ("table", "json"):
            raise UserError(f"--json contradicts --format {fmt}")
        fmt = "json"
    if options.candidates is not None and (sequential or robustness):
        analysis = "--sequential" if sequential else "--robustness"
        raise UserError(f"{analysis} compares one --candidate, not --candidates")
    if compute:
        if sequential or robustness or options.by_delay:
            raise UserError("--compute is an analysis of its own: give it without --sequential/--robustness/--by-delay")
        _compute(db, options, fmt, out)
        return
    if options.by_delay:
        if sequential or robustness:
            raise UserError(
                f"--by-delay and {'--sequential' if sequential else '--robustness'} are separate analyses: give one"
            )
        stats_by_delay(db, options, fmt, out)
        return
    if sequential:
        if robustness:
            raise UserError("--sequential and --robustness are separate analyses: give one")
        _sequential(db, options, 0.05 if alpha is None else alpha, test or "paired", claim or "networks", fmt, out)
        return
    given = {"--alpha": alpha, "--test": test, "--claim": claim}
    if any(v is not None for v in given.values()):
        raise UserError(f"{next(k for k, v in given.items() if v is not None)} goes with --sequential")
    if robustness:
        rob = _robustness(db, options.selection("all,pro:all"), options.spec(), (options.baseline, options.candidate))
        show_robustness(console, rob, fmt, out)
        return
    check_summary_format(fmt)
    _stopped_early(db, fmt == "table" and out is None)
    show_summary(console, options.load(db), fmt, out)


@flag_errors()
def plot_cmd(
    db: DbOption = None,
    out: Path = typer.Option(Path("outputs/figures"), "--out", help="Directory for the PNG files."),
    models: ModelsOption = None,
    baseline: str | None = typer.Option(None, help="Baseline of the annotated gap (default B0 if present)."),
    candidate: str | None = typer.Option(None, help="Candidate of the annotated gap (default M1 if present)."),
    candidates: str | None = typer.Option(
        None,
        "--candidates",
        metavar="A,B,...",
        help="Instead of --candidate: several candidates, each a difference panel against --baseline in the "
        "--per-task heatmap (the success figures draw every model's line, with no gap labels).",
    ),
    per_task: bool = typer.Option(
        False,
        "--per-task",
        help="Also a heatmap of each task's success per model "
        "and horizon (and the gap), rows labelled with the task instructions.",
    ),
    loss: str | None = typer.Option(
        None,
        "--loss",
        help="Instead: training loss curves of these training output dirs (or train_log.jsonl files), comma-separated.",
    ),
    smooth: int = typer.Option(50, "--smooth", help="Moving-average window of --loss curves (0: raw only)."),
    robustness: bool = typer.Option(
        False,
        "--robustness",
        help="Instead: the drop under each LIBERO-PRO "
        "perturbation family (base suite minus perturbed, with a 95% bootstrap "
        "CI) per model against the horizon, one panel per family.",
    ),
    suites: Annotated[
        str | None,
        typer.Option(
            "--suites",
            help="Suites, groups (all, pro:all, pro:<family>) or @FILE, comma-separated (default: the four base "
            "suites; with --robustness: all,pro:all).",
        ),
    ] = None,
    protocol: ProtocolOption = None,
    frontier: bool = typer.Option(
        False,
        "--frontier",
        help="Instead: the accuracy-complexity frontier, success against GFLOPs per control step (log x), a line per "
        "model through its N points, the Pareto-optimal points ringed (the rollouts' flops_per_call; sync, d = 0).",
    ),
):
    """Success rate vs execution horizon: four-suite mean, and one panel per suite (or --loss curves)."""
    from ..errors import UserError
    from ..report.figures import write_figures
    from ..report.heatmap import PER_TASK_FILE, plot_per_task

    if loss is not None:
        from ..training.log import plot_loss_curves

        _make_dir(out)
        console.print(f"wrote {plot_loss_curves(csv_list(loss), out / LOSS_FILE, smooth=smooth)}")
        return
    if frontier:
        from ..report.compute import FRONTIER_FILE, plot_frontier

        compute = _load_compute(db, selection(models, suites, None, protocol))
        _make_dir(out)
        console.print(f"wrote {plot_frontier(compute, out / FRONTIER_FILE)}")
        return
    if robustness:
        from ..report.robustness import FIGURE_FILE, plot_robustness

        chosen = selection(models, suites or "all,pro:all", None, protocol)
        rob = _robustness(db, chosen, INFERENCE, (baseline or "B0", candidate or "M1"))
        _make_dir(out)
        console.print(f"wrote {plot_robustness(rob, out / FIGURE_FILE)}")
        return
    if candidates is not None and candidate is not None:
        raise UserError("give --candidate or --candidates, not both")
    summary = load_summary(db, selection(models, suites, None, protocol))
    if candidates is not None:  # (baseline, candidate, ...)
        compared = (baseline or "B0", *candidate_list(candidates, baseline or "B0"))
    elif baseline is None and candidate is None:
        compared = ("B0", "M1") if {"B0", "M1"} <= set(summary.models) else None
    else:
        compared = (baseline or "B0", candidate or "M1")
    absent = [m for m in compared or () if m not in summary.models]
    if absent:
        raise UserError(
            f"gap needs {' and '.join(absent)}, not in the selected data (models: {', '.join(summary.models)})"
        )
    _make_dir(out)
    # One gap is labelled on the success figures; several candidates' would cover each other.
    paths = write_figures(summary, out, compared if compared is not None and len(compared) == 2 else None)
    if per_task:
        with open_store(db, read_only=True) as store:
            names = store.task_names()
        paths.append(plot_per_task(summary, names, out / PER_TASK_FILE, compared))
    for path in paths:
        console.print(f"wrote {path}")
