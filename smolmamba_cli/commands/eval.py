"""`smva eval` (one checkpoint, one suite, one horizon) and `smva sweep` (the whole grid) on LIBERO.

Each builds its SweepSpec from its flags once, and the library runs it (evaluation.sweep.run_sweep).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Annotated

import typer

from ..evaluation.spec import EXECUTIONS, RTC_SCHEDULES, Rtc, Sequential, SweepSpec
from ..specs import csv_list, parse_delays, parse_horizons, parse_ids, parse_shard
from .common import DbOption, console, err_console, flag_errors, open_store, option_group

TasksOption = Annotated[
    str | None, typer.Option("--tasks", help="Task ids of each suite, e.g. 0-9 or 0,3,5 (default: all).")
]
TrialsOption = Annotated[
    int,
    typer.Option(
        "--trials",
        help="Rollouts per task; trial k starts from init state k "
        "(at most the suite's init states: 50, or 10 for some LIBERO-PRO suites).",
    ),
]
MaxStepsOption = Annotated[
    int | None,
    typer.Option(
        "--max-steps",
        help="Step limit per rollout (default: the "
        "suite's, 280/280/300/520, libero_90 400, a LIBERO-PRO suite "
        "its base suite's; `smva suites` lists them).",
    ),
]
NoiseSeedOption = Annotated[
    int,
    typer.Option(
        "--noise-seed",
        help="Seed of the common random numbers: each "
        "policy call's sampler noise and each reset's scene come from "
        "(suite, task, init state[, horizon, replanning step]) and this seed, "
        "never from the model or the batch; part of the protocol.",
    ),
]
AllowDriftOption = Annotated[
    bool,
    typer.Option(
        "--allow-sim-drift",
        help="Evaluate even if the simulator "
        "check finds LIBERO's objects away from the reference scenes "
        "(see smva doctor); the verdict is recorded in the protocol.",
    ),
]
DelaysOption = Annotated[
    str,
    typer.Option(
        "--delays",
        help="Inference delays d in control steps, e.g. 0,2,4,8: call k >= 1 observes d steps before its chunk "
        "is due and executes its actions d..d+N-1 (needs d <= N and d + N <= chunk size); a sync cell runs "
        "once, at d = 0.",
    ),
]
ExecutionOption = Annotated[
    str,
    typer.Option(
        "--execution",
        help=f"Execution modes, comma-separated ({'|'.join(EXECUTIONS)}): sync waits for every chunk; naive "
        "swaps each late chunk in; rtc generates it with lerobot's real-time chunking.",
    ),
]
PolicyThreadsOption = Annotated[
    int,
    typer.Option(
        "--policy-threads",
        help="torch threads of every process that computes policy calls, whatever --engine, --workers or "
        "--policy-server: a call's latency depends on them, and each rollout records them with its latency.",
    ),
]
BatchingOption = Annotated[
    str | None,
    typer.Option(
        "--batching",
        help="exact: each episode's policy forward runs alone, so a rollout never depends on its batch "
        "(default on the CPU); fast: one batched forward per call, whose last bits can differ (default on "
        "CUDA). Part of the protocol.",
    ),
]
AllowProtocolOption = Annotated[
    bool,
    typer.Option(
        "--allow-protocol-change",
        help="Add rollouts to a run that "
        "already has rollouts under another protocol (versions, step "
        "limits, noise seed, ...); stats then needs --protocol.",
    ),
]


# spec.Rtc's parameters whose flag is not -- + their name (errors.param)
RTC_FLAGS = {"guidance": "--rtc-guidance", "schedule": "--rtc-schedule"}
RtcGuidanceOption = Annotated[
    float,
    typer.Option(
        "--rtc-guidance",
        help="RTC's guidance weight cap (lerobot's max_guidance_weight) for the rtc cells; part of the protocol.",
    ),
]
RtcScheduleOption = Annotated[
    str,
    typer.Option(
        "--rtc-schedule",
        help=f"RTC's prefix-attention schedule ({'|'.join(RTC_SCHEDULES)}): how the weight of the previous "
        "chunk's actions falls from 1 over the first d to 0 at the end of the overlap; part of the protocol.",
    ),
]
RtcOverlapOption = Annotated[
    int,
    typer.Option(
        "--rtc-overlap",
        help="How many of the previous chunk's left-over actions an rtc chunk is blended with (RTC's "
        "execution_horizon, not the execution horizon N of --horizon(s)); part of the protocol.",
    ),
]


@dataclasses.dataclass(frozen=True)
class SweepFlags:
    """The flags `smva eval` and `smva sweep` share (common.option_group), as typed; each command turns them,
    with its own, into its SweepSpec. Their defaults are the spec's."""

    tasks: TasksOption = SweepSpec.task_ids  # a spec of ids such as 0-9 (specs.parse_ids); None: all
    trials: TrialsOption = SweepSpec.trials
    max_steps: MaxStepsOption = SweepSpec.max_steps
    noise_seed: NoiseSeedOption = SweepSpec.noise_seed
    delays: DelaysOption = ",".join(map(str, SweepSpec.delays))  # specs.parse_delays
    execution: ExecutionOption = ",".join(SweepSpec.executions)  # checked with the spec (sweep.check_cells)
    allow_protocol_change: AllowProtocolOption = SweepSpec.allow_protocol_change
    allow_sim_drift: AllowDriftOption = False  # the spec records the simulator check's verdict it leads to
    batching: BatchingOption = SweepSpec.batching  # None: by device, resolved with it (protocol.eval_batching)
    policy_threads: PolicyThreadsOption = SweepSpec.policy_threads
    rtc_guidance: RtcGuidanceOption = Rtc.guidance  # spec.Rtc's, for the rtc cells
    rtc_schedule: RtcScheduleOption = Rtc.schedule
    rtc_overlap: RtcOverlapOption = Rtc.rtc_overlap


@flag_errors(executions="--execution", **RTC_FLAGS)
@option_group(SweepFlags)
def eval_cmd(
    checkpoint: Annotated[Path, typer.Option("--checkpoint", help="Checkpoint directory.")],
    suite: Annotated[
        str,
        typer.Option(
            "--suite", help="A usable suite of `smva suites`, e.g. libero_object, libero_90 or libero_goal_lan."
        ),
    ],
    horizon: Annotated[
        int,
        typer.Option("--horizon", help="Execution horizon N: actions executed per predicted chunk before replanning."),
    ],
    options: SweepFlags = SweepFlags(),
    video: Annotated[
        Path | None, typer.Option("--video", help="Write an MP4 per rollout (agent view | wrist) to this directory.")
    ] = None,
    db: DbOption = None,
):
    """Evaluate one checkpoint on one suite at one horizon; rollouts already stored are skipped."""
    spec = _spec(options, [checkpoint], suite, str(horizon), video_dir=video)
    _sweep(db, spec, options.allow_sim_drift)


@flag_errors(executions="--execution", server_wait="--server-wait-ms", **RTC_FLAGS)
@option_group(SweepFlags)
def sweep_cmd(
    checkpoints: Annotated[
        str,
        typer.Option("--checkpoints", help="Checkpoint directories, comma-separated; each is one run (label + seed)."),
    ],
    horizons: Annotated[str, typer.Option("--horizons", help="Execution horizons, e.g. 1,25,50.")],
    suites: Annotated[
        str,
        typer.Option(
            "--suites",
            help="Comma-separated suites and groups: all "
            "(the four base suites), pro:all (every usable LIBERO-PRO "
            "suite), pro:<family> (e.g. pro:lan, pro:swap, pro:with), "
            "@FILE (a file listing them). `smva suites` lists them.",
        ),
    ] = "all",
    options: SweepFlags = SweepFlags(),
    shard: Annotated[
        str | None, typer.Option("--shard", help="Run part I of N of the grid, counting from 1, e.g. 2/4.")
    ] = None,
    shard_index: Annotated[
        int | None,
        typer.Option(
            "--shard-index",
            help="Run part I of --shards N, counting from 0: a job array's task id (SLURM's --array=0-15 "
            "with --shards 16).",
        ),
    ] = None,
    shards: Annotated[int | None, typer.Option("--shards", help="The number of parts, with --shard-index.")] = None,
    workers: Annotated[
        int, typer.Option("--workers", help="Env workers: worker processes, or Ray's env actors with --engine ray.")
    ] = SweepSpec.workers,
    engine: Annotated[
        str,
        typer.Option(
            "--engine",
            help="local: this process, or --workers processes on this machine; ray: env actors on a Ray "
            "cluster (the ray extra), which this process plans, hands jobs to and stores the rollouts of.",
        ),
    ] = SweepSpec.engine,
    ray_address: Annotated[
        str | None,
        typer.Option(
            "--ray-address",
            help="With --engine ray: the cluster's HOST:PORT (ray start --head's), or auto "
            "(default: RAY_ADDRESS, else a new local cluster).",
        ),
    ] = SweepSpec.ray_address,
    policy_server: Annotated[
        bool,
        typer.Option(
            "--policy-server",
            help="The env workers send their policy calls to one policy server per device, which batches the "
            "requests of all of them (up to --server-batch rows, waiting at most --server-wait-ms); each "
            "request carries its episodes' noise. Under --batching exact the outcomes are as without it.",
        ),
    ] = SweepSpec.policy_server,
    server_batch: Annotated[
        int, typer.Option("--server-batch", help="With --policy-server: the largest batch, in episodes.")
    ] = SweepSpec.server_batch,
    server_wait_ms: Annotated[
        float,
        typer.Option(
            "--server-wait-ms", help="With --policy-server: the longest wait for more requests after a batch's first."
        ),
    ] = SweepSpec.server_wait * 1000,
    retry_errors: Annotated[
        bool, typer.Option("--retry-errors", help="Rerun rollouts stored with a simulator error.")
    ] = SweepSpec.retry_errors,
    sequential: Annotated[
        bool,
        typer.Option(
            "--sequential",
            help="Run in rounds (round k: trial k of every checkpoint, task and horizon) and stop each horizon "
            "(suite and horizon with --by-suite) once the anytime-valid test of --candidate against --baseline "
            "decides it, up to --trials; the design is recorded with the runs.",
        ),
    ] = False,
    alpha: Annotated[
        float | None,
        typer.Option("--alpha", help=f"With --sequential: the family-wise error rate (default {Sequential.alpha})."),
    ] = None,
    test: Annotated[
        str | None,
        typer.Option(
            "--test", help="With --sequential: 'paired' (default, on the discordant pairs) or 'step' (STEP, unpaired)."
        ),
    ] = None,
    baseline: Annotated[
        str | None,
        typer.Option("--baseline", help="With --sequential: the baseline model (default: the first checkpoint's)."),
    ] = None,
    candidate: Annotated[
        str | None,
        typer.Option("--candidate", help="With --sequential: the candidate model (default: the other model)."),
    ] = None,
    by_suite: Annotated[
        bool, typer.Option("--by-suite", help="With --sequential: decide each suite and horizon apart.")
    ] = False,
    dry_run: Annotated[
        bool,
        typer.Option(
            "--dry-run",
            help="Write nothing: check the flags, count the rollouts left and stored, time a few resets, env steps "
            "and policy calls per checkpoint, and print the sweep's estimated hours (an upper bound: every rollout "
            "runs to its step limit). The simulator check is skipped.",
        ),
    ] = False,
    db: DbOption = None,
):
    """Run checkpoints x suites x tasks x horizons x trials, resumably: what is stored is skipped."""
    from ..errors import UserError

    given = {"--alpha": alpha, "--test": test, "--baseline": baseline, "--candidate": candidate}
    given["--by-suite"] = by_suite or None
    if not sequential and any(v is not None for v in given.values()):
        raise UserError(f"{next(k for k, v in given.items() if v is not None)} goes with --sequential")
    design = None
    if sequential:
        design = Sequential(
            baseline=baseline,
            candidate=candidate,
            test=Sequential.test if test is None else test,
            alpha=Sequential.alpha if alpha is None else alpha,
            by_suite=by_suite,
        )
    where = _shard_label(shard, shard_index, shards)
    spec = _spec(
        options,
        csv_list(checkpoints),
        suites,
        horizons,
        shard=parse_shard(shard, shard_index, shards),
        workers=workers,
        engine=engine,
        ray_address=ray_address,
        policy_server=policy_server,
        server_batch=server_batch,
        server_wait=server_wait_ms / 1000,
        retry_errors=retry_errors,
        sequential=design,
    )
    if dry_run:
        _dry_run(db, spec, where)
        return
    _sweep(db, spec, options.allow_sim_drift, where)


def _spec(flags: SweepFlags, checkpoints: list, suites: str, horizons: str, **how) -> SweepSpec:
    """The spec of a command's flags: the shared ones, the grid's strings parsed, and `how` (SweepSpec fields)
    as given. A malformed string is a one-line error that names its flag."""
    from ..benchmarks import parse_suites

    return SweepSpec(
        checkpoints=checkpoints,
        suites=parse_suites(suites),
        task_ids=parse_ids(flags.tasks, "task"),
        horizons=parse_horizons(horizons),
        delays=parse_delays(flags.delays),
        executions=csv_list(flags.execution),
        trials=flags.trials,
        max_steps=flags.max_steps,
        noise_seed=flags.noise_seed,
        batching=flags.batching,
        policy_threads=flags.policy_threads,
        rtc=Rtc(guidance=flags.rtc_guidance, schedule=flags.rtc_schedule, rtc_overlap=flags.rtc_overlap),
        allow_protocol_change=flags.allow_protocol_change,
        **how,
    )


def _sweep(db, spec: SweepSpec, allow_sim_drift: bool, where: str = "") -> None:
    """Check the spec and the simulator, then run it into the database `db`; `where` names the shard."""
    from ..errors import UserError
    from ..evaluation.sim_gate import PASS, gate
    from ..evaluation.sweep import prepare, run_sweep

    video_dir = spec.video_dir
    if video_dir is not None and video_dir.exists() and not video_dir.is_dir():
        raise UserError(f"--video {video_dir} is not a directory")
    # Before the database is touched:
    prepare(spec)
    verdict = gate(allow_sim_drift, notify=lambda m: err_console.print(m, highlight=False))  # also before it
    if verdict != PASS:
        err_console.print(f"[yellow]warning:[/] simulator {verdict}", highlight=False)
    spec = dataclasses.replace(spec, sim_check=verdict)  # known only now: bad flags fail before the check
    with open_store(db) as store, SweepDisplay(where) as display:
        summary = run_sweep(store, spec, on_start=display.start, on_rollout=display.rollout)
    console.print(
        f"{summary.ran} rollouts run ({summary.errors} errors), {summary.skipped} already stored, "
        f"{summary.total} in the grid{where}"
    )
    if summary.design is not None:
        console.print(_decisions(summary.design, summary.sequential), highlight=False)


def _dry_run(db, spec: SweepSpec, where: str) -> None:
    """`smva sweep --dry-run`: the spec checked as a sweep checks it, then its estimate; the database is only
    read (not even created), and the simulator check, which changes no estimate, is skipped."""
    from ..evaluation.estimate import describe, estimate, stored
    from ..evaluation.sweep import prepare

    prepare(spec)  # before the database is opened, as in a sweep
    with stored(db) as store:
        console.print(describe(estimate(spec, store), where), highlight=False)


def _decisions(design, rep) -> str:
    """What a sequential sweep decided, per cell, in one line."""
    head = f"sequential ({design.candidate} vs {design.baseline}, test {design.test}, alpha {design.alpha:g}): "
    head += f"{design.rounds} of {design.trials} rounds run"
    if rep is None:
        return head + "; no matched trial yet"
    cells = []
    for (suite, horizon), r in rep.cells.items():
        name = f"{suite} N={horizon}" if suite is not None else f"N={horizon}"
        when = f"round {r.round}" if r.round is not None else f"{r.rounds} rounds"
        cells.append(f"{name} {r.decision} ({when}, {r.rollouts_used} rollouts)")
    from ..analysis.sequential import CLAIM_TEXT

    # The sweep stops by rounds of trials: its decisions are about its trained networks (analysis.sequential).
    return (
        f"{head}; {', '.join(cells)}; a decision rejects that {CLAIM_TEXT['networks']} (claim networks, not the "
        "architectures: smva stats --sequential --claim architecture)"
    )


def _shard_label(shard: str | None, index: int | None, count: int | None) -> str:
    """' (shard 2/4)' or ' (shard index 1 of 4)', as the user gave it (--shard, --shard-index, --shards); ''
    for the whole grid."""
    if shard is not None:
        return f" (shard {shard})"
    return f" (shard index {index} of {count})" if index is not None else ""


class SweepDisplay:
    """Live view of a sweep: rollouts done / total with ETA, rollouts an hour and the policy's mean batch size,
    and success rates per model and horizon."""

    def __init__(self, where: str = ""):
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.progress = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            TextColumn("{task.fields[rate]}"),
            TextColumn("{task.fields[batch]}"),
            console=console,
        )
        self.task = None
        # (label, (horizon, execution, delay)) -> [successes, rollouts, errors]
        self.counts: dict[tuple[str, tuple], list[int]] = {}
        self.live, self.where = None, where  # where: the shard, as _shard_label names it
        # The finished rollouts' policy_batch values (a rollout that recorded none is left out): their sum, count.
        self.batch_sum, self.batches = 0.0, 0

    def start(self, summary, _checkpoints) -> None:
        from rich.live import Live

        # After a job array, a run of the whole grid without a shard says here what the shards left out.
        missing = ", ".join(f"{label} seed {seed}: {n}" for (label, seed), n in sorted(summary.missing.items()))
        console.print(
            f"{summary.skipped} of {summary.total} rollouts in the grid{self.where} are stored; "
            f"{summary.total - summary.skipped} missing" + (f" ({missing})" if missing else ""),
            highlight=False,
        )
        skipped = f" ({summary.skipped} already stored)" if summary.skipped else ""
        self.task = self.progress.add_task(
            f"rollouts{skipped}", total=summary.total - summary.skipped, rate="", batch=""
        )
        self.started = time.monotonic()
        self.live = Live(self._render(), console=console, refresh_per_second=2)
        self.live.start()

    def rollout(self, record, _stored: bool) -> None:
        cell = record.horizon, record.execution, record.delay
        counts = self.counts.setdefault((record.model, cell), [0, 0, 0])
        counts[0] += record.success
        counts[1] += 1
        counts[2] += record.error is not None
        elapsed = time.monotonic() - self.started
        done = sum(n for _, n, _ in self.counts.values())
        if record.policy_batch is not None:
            self.batch_sum += record.policy_batch
            self.batches += 1
        self.progress.update(
            self.task,
            advance=1,
            rate=f"{3600 * done / elapsed:,.0f} rollouts/h" if elapsed else "",
            # How full the policy's batches ran, shown once a rollout recorded its batches.
            batch=f"batch {self.batch_sum / self.batches:.1f}" if self.batches else "",
        )
        self.live.update(self._render())

    def _render(self):
        from rich.console import Group
        from rich.table import Table

        columns = sorted({cell for _, cell in self.counts})
        names = [f"N={h}" if mode == "sync" else f"N={h} {mode} d={d}" for h, mode, d in columns]
        table = Table("model", *names, title="success so far")
        for label in sorted({m for m, _ in self.counts}):
            cells = []
            for cell in columns:
                wins, n, errors = self.counts.get((label, cell), (0, 0, 0))
                cells.append(f"{100 * wins / n:.1f}% ({wins}/{n})" + (f", {errors} err" if errors else "") if n else "")
            table.add_row(label, *cells)
        return Group(self.progress, table) if self.counts else self.progress

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        if self.live is not None:
            self.live.stop()
            if not console.is_terminal:  # rich's last non-terminal render ends without a newline
                console.line()
