"""The evaluation grid: checkpoints x suites x tasks x horizons x delays x executions x trials, run resumably.

What to run comes as one SweepSpec (evaluation.spec). A job is one checkpoint on one task in one cell of
execution mode and inference delay (`cells`): all its horizons and trials, run with the same policy and the
same environments. The plan is the grid's jobs in a fixed order; a shard (I, N) takes every N-th job from
the I-th, and `workers` processes take jobs from a queue, each writing its own rows. Every rollout is stored
in its own transaction as it ends, and a rerun skips the keys already stored, so an interrupted sweep loses
at most the rollouts in flight and the table's unique key rules out duplicates. Every rollout points at its
protocol (evaluation.protocol); a run's rollouts share one unless the spec allows a change. Scenes and
sampler noise are common random numbers (evaluation.noise). A sequential spec runs the jobs in rounds
of one trial each and stops the cells that are decided (evaluation.rounds).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import queue
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from ..benchmarks import EnvPool, suite_tasks, trial_limit
from ..benchmarks import max_steps as suite_max_steps
from ..errors import ParamError, UserError, param
from ..libero.suites import Task
from ..results.protocols import describe_differences
from ..results.records import RolloutRecord
from . import rounds
from .protocol import eval_batching, eval_device, sweep_protocol
from .spec import BATCHINGS, ENGINES, EXECUTIONS, SweepSpec, timing_problem

if TYPE_CHECKING:  # the experts import lerobot: seconds, not needed to check a spec or list its jobs
    from ..experts.checkpoints import Checkpoint

SERVER_END_SECONDS = 30.0  # how long an idle worker, then the policy server, has to end on its own when told


@dataclasses.dataclass(frozen=True)
class Job:
    checkpoint: int  # index into the sweep's checkpoints
    task: Task
    trials: tuple[tuple[int, tuple[int, ...]], ...]  # (horizon, trials to run) pairs
    delay: int = 0  # the inference delay d of every horizon's trials, in control steps
    execution: str = "sync"  # spec.EXECUTIONS

    @property
    def size(self) -> int:
        return sum(len(trials) for _, trials in self.trials)


Cell = tuple[str, int]  # (execution, delay)
SYNC: Cell = ("sync", 0)


def cells(executions: Sequence[str], delays: Sequence[int]) -> list[Cell]:
    """The (execution, delay) cells of the grid, in its order: sync once at d = 0 (it waits for every chunk, so
    a delay changes nothing), every other mode at every delay."""
    return [SYNC if mode == "sync" else (mode, d) for mode in executions for d in ([0] if mode == "sync" else delays)]


def plan(
    n_checkpoints: int,
    tasks: Sequence[Task],
    horizons: Sequence[int],
    trials: int,
    grid_cells: Sequence[Cell] = (SYNC,),
) -> list[Job]:
    """The plan: every job of the grid, in the sweep's order (a checkpoint's tasks, each task's cells)."""
    grid = tuple((h, tuple(range(trials))) for h in horizons)
    return [
        Job(checkpoint, task, grid, delay, execution)
        for checkpoint in range(n_checkpoints)
        for task in tasks
        for execution, delay in grid_cells
    ]


def shard(jobs: Sequence[Job], index: int, count: int) -> list[Job]:
    """The I-th of N disjoint parts of the grid (1-based), whole jobs each."""
    return list(jobs[index - 1 :: count])


def pending(job: Job, done: set[tuple]) -> Job | None:
    """The job without what is stored already (`done`: the run's Store.done_keys); None if nothing is left."""
    task, cell = job.task, (job.delay, job.execution)
    left = tuple(
        (h, tuple(k for k in ks if (task.suite, task.task_id, h, *cell, k) not in done)) for h, ks in job.trials
    )
    left = tuple((h, ks) for h, ks in left if ks)
    return dataclasses.replace(job, trials=left) if left else None


def left_to_run(spec: SweepSpec, n_checkpoints: int, tasks: Sequence[Task], done: Sequence[set]) -> tuple[list, list]:
    """The jobs of the spec's grid (or of its shard), and those jobs without what is stored (`done`: each
    checkpoint's Store.done_keys), the ones with nothing left dropped."""
    grid = plan(n_checkpoints, tasks, spec.horizons, spec.trials, cells(spec.executions, spec.delays))
    jobs = shard(grid, *spec.shard)
    return jobs, [left for job in jobs if (left := pending(job, done[job.checkpoint])) is not None]


@dataclasses.dataclass
class SweepSummary:
    total: int = 0  # rollouts in this shard of the grid
    skipped: int = 0  # already stored before this sweep
    ran: int = 0
    stored: int = 0
    errors: int = 0
    missing: dict = dataclasses.field(default_factory=dict)  # (label, seed) -> rollouts not stored before the sweep
    # (label, seed, horizon, delay, execution) -> [successes, rollouts]
    outcomes: dict = dataclasses.field(default_factory=dict)
    design: object = None  # a sequential sweep's results.records.DesignRecord, with the rounds run
    sequential: object = None  # its final analysis.sequential.Replay (None: fixed, or no matched trial)

    def add(self, record: RolloutRecord, stored: bool) -> None:
        self.ran += 1
        self.stored += stored
        self.errors += record.error is not None
        key = record.model, record.seed, record.horizon, record.delay, record.execution
        counts = self.outcomes.setdefault(key, [0, 0])
        counts[0] += record.success
        counts[1] += 1


@dataclasses.dataclass(frozen=True)
class _Runs:
    """Where a sweep's rollouts go, which a worker receives with the spec: the store's URL and, for each of
    the spec's checkpoints in its order, the checkpoint inspected, its run and its protocol; and the process
    layout (results.records.LAYOUTS) that every rollout records with its latency."""

    url: str
    checkpoints: tuple[Checkpoint, ...]
    run_ids: tuple[int, ...]
    protocol_ids: tuple[int, ...]
    layout: str = "in-process"


def layout(spec: SweepSpec, in_process: bool) -> str:
    """The results.records.LAYOUTS name of the processes that compute a sweep's policy calls."""
    if spec.engine == "ray":
        return "ray+policy-server" if spec.policy_server else "ray"
    if spec.policy_server:
        return "policy-server"
    return "in-process" if in_process else "workers"


@contextlib.contextmanager
def policy_threads(spec: SweepSpec, computes: bool = True):
    """torch's threads in a process of the sweep: spec.policy_threads where it computes policy calls, one where it
    only steps envs (a policy server's env workers); the caller's threads are back afterwards."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(spec.policy_threads if computes else 1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def prepare(spec: SweepSpec) -> tuple[list[Checkpoint], list[Task]]:
    """Check every input of the spec (checkpoints, tasks, horizons vs chunk sizes, trials, limits, workers)
    before anything is written; return its checkpoints inspected and its tasks, in the grid's order."""
    from ..experts.checkpoints import inspect_checkpoint

    if spec.workers < 1:
        raise ParamError("workers", f"must be at least 1, got {spec.workers}")
    if spec.policy_threads < 1:
        raise ParamError("policy_threads", f"must be at least 1, got {spec.policy_threads}")
    for name, allowed in (("batching", BATCHINGS), ("engine", ENGINES)):
        if getattr(spec, name) not in (None, *allowed):
            raise ParamError(name, f"must be one of {', '.join(allowed)}, got {getattr(spec, name)!r}")
    if spec.server_batch < 1:
        raise ParamError("server_batch", f"must be at least 1 row, got {spec.server_batch}")
    if not 0 <= spec.server_wait < math.inf:  # NaN too
        raise ParamError("server_wait", "must be a finite time of at least 0")
    changed = [name for name in ("server_batch", "server_wait") if getattr(spec, name) != getattr(SweepSpec, name)]
    if changed and not spec.policy_server:  # else silently unused
        raise UserError(f"{param(changed[0])} goes with {param('policy_server', True)}")
    if spec.ray_address is not None and spec.engine != "ray":
        raise UserError(f"{param('ray_address')} goes with {param('engine', 'ray')}")
    if spec.engine == "ray":  # Ray installed and its cluster answering, before the simulator check
        from .engine_ray import check

        check(spec.ray_address)
    ckpts = [inspect_checkpoint(path) for path in spec.checkpoints]
    if not ckpts:
        raise UserError("no checkpoint given")
    seen: dict[tuple[str, int], Path] = {}
    for ckpt in ckpts:
        if (ckpt.label, ckpt.seed) in seen:
            raise UserError(
                f"checkpoints {seen[ckpt.label, ckpt.seed]} and {ckpt.path} are both {ckpt.label} seed {ckpt.seed}"
            )
        seen[ckpt.label, ckpt.seed] = ckpt.path
    shapes = {(ckpt.chunk_size, ckpt.max_action_dim): ckpt.path for ckpt in ckpts}
    if len(shapes) > 1:  # their noise would come from the same keys but differ: the models would not pair
        shown = ", ".join(f"{n}x{d} for {path}" for (n, d), path in shapes.items())
        raise ParamError("checkpoints", f"need one sampler noise shape (chunk size x max action dim), got {shown}")
    if not spec.horizons:
        raise UserError("no horizon given")
    for ckpt in ckpts:
        for n in spec.horizons:
            if not 1 <= n <= ckpt.chunk_size:
                raise UserError(f"horizon N={n} is outside 1..{ckpt.chunk_size} (chunk size of {ckpt.path})")
    check_cells(spec, ckpts[0].chunk_size)  # one chunk size: the noise shapes agree
    task_ids = None if spec.task_ids is None else list(spec.task_ids)
    tasks = [task for suite in spec.suites for task in suite_tasks(suite, task_ids)]
    if spec.trials < 1:
        raise ParamError("trials", f"must be at least 1, got {spec.trials}")
    for task in tasks:
        if (limit := trial_limit(task)) is not None and spec.trials > limit:
            raise UserError(
                f"{task.suite} task {task.task_id} has {limit} init states, "
                f"fewer than {spec.trials} trials (trial k starts from init state k)"
            )
    if spec.max_steps is not None and spec.max_steps < 1:
        raise ParamError("max_steps", f"must be at least 1, got {spec.max_steps}")
    if spec.max_steps is None:
        unknown = [suite for suite in spec.suites if suite_max_steps(suite) is None]
        if unknown:
            raise ParamError("max_steps", f"is needed: no step limit known for {', '.join(unknown)}")
    if spec.sequential is not None:
        rounds.resolve(spec.sequential, [ckpt.label for ckpt in ckpts])
        if cells(spec.executions, spec.delays) != [SYNC]:  # its replay reads the sync, d = 0 rollouts
            raise ParamError("executions", "must be sync alone in a sequential sweep (its rounds replay sync, d = 0)")
        if tuple(spec.shard) != (1, 1):  # each shard would decide on its part of the rounds alone
            raise ParamError("shard", "cannot split a sequential sweep: it decides on the whole grid after each round")
    return ckpts, tasks


def run_sweep(
    store,
    spec: SweepSpec,
    *,
    env_pool: EnvPool | None = None,
    on_start: Callable[[SweepSummary, list[Checkpoint]], None] | None = None,
    on_rollout: Callable[[RolloutRecord, bool], None] | None = None,
) -> SweepSummary:
    """Run what is not stored yet of the spec's grid (or of its shard) and return what happened.

    Args:
        store: the results.Store the rollouts go to; worker processes open their own on its URL.
        spec: the grid (C checkpoints x T tasks over its suites x E cells of execution and delay (`cells`) x
            H horizons x K trials: C*T*E*H*K rollouts) and how to run it. It is checked (`prepare`) before
            anything is written. A run that has rollouts under another protocol is refused unless
            spec.allow_protocol_change.
        env_pool: environments to use and leave open, so that consecutive sweeps share them (one process
            only: with spec.workers > 1 each worker builds its own).
        on_start: `on_start(summary, checkpoints)`, once the jobs to run are known: the summary with total,
            skipped and missing set, and the C inspected experts.Checkpoint in the spec's order.
        on_rollout: `on_rollout(record, stored)` per finished rollout, in this process; stored is False if
            another process stored the same key first.

    Returns:
        SweepSummary: total (the shard's rollouts, C*T*E*H*K for the whole grid), skipped (stored before),
        ran, stored, errors; missing {(label, seed): rollouts not stored before}; outcomes
        {(label, seed, horizon, delay, execution): [successes, rollouts]} of those that ran.
    """
    # Env worker processes start first, so that their imports (seconds each) overlap the checks and planning.
    local = spec.engine == "local" and (spec.workers > 1 or spec.policy_server)
    procs = _Processes(max(1, spec.workers), spec.policy_server) if local else None
    try:
        return _run_sweep(store, spec, procs, env_pool, on_start, on_rollout)
    finally:
        if procs is not None:
            procs.close()


def _run_sweep(store, spec: SweepSpec, procs, env_pool, on_start, on_rollout) -> SweepSummary:
    """run_sweep's work, with its worker processes `procs` started (None: in this process, or on Ray)."""
    ckpts, tasks = prepare(spec)
    spec = resolved(spec)
    protocols, fields, found = check_stored(store, spec, ckpts)
    keys = [(ckpt.label, ckpt.seed) for ckpt in ckpts]
    run_ids = tuple(_ensure_run(store, ckpt) for ckpt in ckpts)
    done = [store.done_keys(run_id, include_errors=not spec.retry_errors) for run_id in run_ids]
    jobs, todo = left_to_run(spec, len(ckpts), tasks, done)
    workers = min(spec.workers, len(todo))
    in_process = workers <= 1 and spec.engine == "local" and not spec.policy_server  # else env worker processes
    protocol_ids = tuple(store.ensure_protocol(fields) for fields in protocols)
    runs = _Runs(store.url, tuple(ckpts), run_ids, protocol_ids, layout(spec, in_process))
    summary = SweepSummary(total=sum(job.size for job in jobs))  # for a sequential sweep, at most
    summary.skipped = summary.total - sum(job.size for job in todo)
    for job in todo:
        key = ckpts[job.checkpoint].label, ckpts[job.checkpoint].seed
        summary.missing[key] = summary.missing.get(key, 0) + job.size
    if on_start is not None:
        on_start(summary, ckpts)
    if spec.video_dir is not None:
        spec.video_dir.mkdir(parents=True, exist_ok=True)

    def report(record: RolloutRecord, stored: bool) -> None:
        summary.add(record, stored)
        if on_rollout is not None:
            on_rollout(record, stored)

    pool = (env_pool or EnvPool()) if in_process else None
    runner = _Runner(spec, runs, store, report, pool)  # also the Ray engine's writer (store_record)
    engine = None  # the Ray engine's actors, started by the first batch and kept for the next rounds
    if procs is not None:  # the extra processes end now; the others wait for their first batch
        procs.setup(spec, runs, 0 if in_process or not todo else workers)

    def execute(batch: list[Job]) -> None:
        nonlocal engine
        if spec.engine == "ray":
            from .engine_ray import RayEngine

            engine = engine or RayEngine(spec, runs, spec.workers, _Collector, new_policy_server)
            engine.run(batch, runner.store_record)
        elif pool is None:
            procs.run(batch, report)
        else:
            with policy_threads(spec):
                for job in batch:
                    runner.run(job)

    try:
        if fields is None:
            if todo:  # nothing left: no process, server or actor is started
                execute(todo)
        else:
            summary.design = rounds.save(store, found, fields)
            summary.sequential = rounds.run_rounds(store, summary.design, tasks, todo, execute)
            summary.design = rounds.recorded(store, keys, fields)  # with the rounds run
    finally:
        if engine is not None:
            engine.close()
        if pool is not None and env_pool is None:
            pool.close()
    return summary


def check_cells(spec: SweepSpec, chunk_size: int) -> None:
    """UserError naming the first cell of the spec's grid (N, d, execution) that cannot run on chunks of
    `chunk_size` (spec.timing_problem), or a delay or execution given wrong."""
    if not spec.executions:
        raise ParamError("executions", "is empty: give at least one execution mode")
    for name, values in (("executions", spec.executions), ("delays", spec.delays)):
        if len(set(values)) != len(values):
            raise ParamError(name, f"repeats a value: {', '.join(map(str, values))}")
    unknown = [mode for mode in spec.executions if mode not in EXECUTIONS]
    if unknown:
        raise ParamError("executions", f"must be among {', '.join(EXECUTIONS)}, got {', '.join(map(repr, unknown))}")
    if not spec.delays or min(spec.delays) < 0:
        raise ParamError("delays", f"must be one or more steps >= 0, got {', '.join(map(str, spec.delays)) or 'none'}")
    for execution, delay in cells(spec.executions, spec.delays):
        for n in spec.horizons:
            problem = timing_problem(execution, delay, n, chunk_size)
            if problem:
                raise UserError(f"cannot run the cell N={n}, d={delay}, {execution}: {problem}")
        # RTC guides only the positions below its overlap (lerobot's prefix weights are 0 from there on), and
        # the actions that run start at d: at d >= overlap it would guide none of them.
        if execution == "rtc" and delay >= spec.rtc.rtc_overlap:
            raise UserError(
                f"cannot run the rtc cells at d={delay}: RTC guides only the actions below its overlap "
                f"({spec.rtc.rtc_overlap}) and the executed ones start at d; raise {param('rtc_overlap')} above {delay}"
            )


def resolved(spec: SweepSpec) -> SweepSpec:
    """The spec with its device and batching as this machine resolves them (None: what every worker would pick)."""
    spec = dataclasses.replace(spec, device=eval_device(spec.device))
    return dataclasses.replace(spec, batching=eval_batching(spec.batching, spec.device))


def check_stored(
    store, spec: SweepSpec, ckpts: Sequence[Checkpoint], unchecked: Sequence[str] = ()
) -> tuple[list[dict], dict | None, object]:
    """What a sweep checks against the store before it writes anything (read only): the checkpoints' protocols
    (check_protocols, unless allow_protocol_change; `unchecked`: fields left out, a dry run's sim_check, which
    it does not run) and the sequential design (rounds.recorded: a resume with another design stops here).
    Returns the protocols, the design's fields (None: a fixed sweep) and the design recorded. `spec`: resolved."""
    rtc = spec.rtc if "rtc" in spec.executions else None  # RTC's settings are in the protocol when an rtc cell runs
    protocols = [
        sweep_protocol(
            ckpt, spec.suites, spec.max_steps, spec.noise_seed, spec.sim_check, spec.device, rtc, spec.batching
        )
        for ckpt in ckpts
    ]
    if not spec.allow_protocol_change:
        check_protocols(store, ckpts, protocols, unchecked)
    keys = [(ckpt.label, ckpt.seed) for ckpt in ckpts]
    fields = None
    if spec.sequential is not None:
        fields = rounds.design_fields(rounds.resolve(spec.sequential, [k[0] for k in keys]), spec, keys)
    return protocols, fields, rounds.recorded(store, keys, fields)


def check_protocols(
    store, checkpoints: Sequence[Checkpoint], protocols: Sequence[dict], unchecked: Sequence[str] = ()
) -> None:
    """UserError if a checkpoint's run already has rollouts under a protocol that conflicts with its new one
    (the `unchecked` fields aside)."""
    stored = None
    drop = lambda fields: None if fields is None else {k: v for k, v in fields.items() if k not in unchecked}
    for ckpt, fields in zip(checkpoints, protocols):
        run = store.find_run(ckpt.label, ckpt.seed)
        if run is None:
            continue
        stored = stored or store.protocol_fields()
        for pid in sorted(store.run_protocols(run.id)):
            diff = describe_differences(drop(stored[pid]), drop(fields), conflicts_only=True)
            if diff:
                raise UserError(
                    f"{ckpt.label} seed {ckpt.seed} has rollouts under protocol {pid} and this sweep's "
                    f"differs in {diff}: pass {param('allow_protocol_change', True)} to add rollouts under it anyway"
                )


def _ensure_run(store, ckpt: Checkpoint) -> int:
    """The checkpoint's run row, with its parameter counts when it has none yet (an imported run)."""
    run = store.ensure_run(
        ckpt.label, ckpt.seed, mixer=ckpt.mixer, checkpoint=str(ckpt.path), chunk_size=ckpt.chunk_size
    )
    if run.trainable_params is None or run.total_params is None:
        from ..experts import checkpoint_param_counts

        counts = checkpoint_param_counts(ckpt.path)
        store.update_run(run.id, trainable_params=counts["trainable"], total_params=counts["total"])
    return run.id


def load_policy(spec: SweepSpec, runs: _Runs, index: int):
    """The spec's checkpoint `index`, loaded on its device, as a ChunkPolicy under its batching."""
    from ..experts import load_pretrained
    from .rollout import ChunkPolicy

    policy, pre, post, _info = load_pretrained(runs.checkpoints[index].path, spec.device)
    return ChunkPolicy(policy, pre, post, spec.batching)


def new_policy_server(spec: SweepSpec, runs: _Runs, clients: int):
    """The policy server of `clients` env workers (the local server process's and each Ray server actor's).
    Under exact batching it takes what is queued and waits for nothing: a batch computes its rows one by one
    there, no faster together."""
    from .policy_server import PolicyServer

    wait = 0.0 if spec.batching == "exact" else spec.server_wait
    return PolicyServer(lambda index: load_policy(spec, runs, index), spec.server_batch, wait, clients)


class _Runner:
    """Runs jobs one after another, keeping every policy it has loaded (and, in the pool, the last task's envs).
    `load(index)` gives checkpoint `index`'s policy: by default loaded here (load_policy); an env worker of a
    policy server gets a RemotePolicy. A policy is loaded once per process: a sequential sweep's rounds move
    each worker through the checkpoints again every round (as the policy server, it holds them all)."""

    def __init__(
        self,
        spec: SweepSpec,
        runs: _Runs,
        store,
        emit: Callable[[RolloutRecord, bool], None],
        pool: EnvPool,
        load: Callable | None = None,
    ):
        self.spec, self.runs, self.store, self.emit, self.pool = spec, runs, store, emit, pool
        self.load = load or (lambda index: load_policy(spec, runs, index))
        self._policies: dict = {}

    def policy(self, index: int):
        if index not in self._policies:
            self._policies[index] = self.load(index)
        return self._policies[index]

    def run(self, job: Job) -> None:
        from .rollout import run_trials
        from .video import VideoWriter, video_name

        ckpt, task, video_dir = self.runs.checkpoints[job.checkpoint], job.task, self.spec.video_dir
        cell = {"delay": job.delay, "execution": job.execution}
        policy = self.policy(job.checkpoint)
        max_steps = self.spec.max_steps or suite_max_steps(task.suite)
        for horizon, trials in job.trials:
            envs = self.pool.get(task, ckpt.camera_size, len(trials))
            videos = (
                None
                if video_dir is None
                else {
                    k: VideoWriter(
                        video_dir / video_name(ckpt.label, ckpt.seed, task.suite, task.task_id, k, horizon, **cell)
                    )
                    for k in trials
                }
            )
            try:
                run_trials(
                    envs,
                    policy,
                    task,
                    trials,
                    horizon,
                    max_steps,
                    noise_seed=self.spec.noise_seed,
                    model=ckpt.label,
                    seed=ckpt.seed,
                    videos=videos,
                    on_done=lambda record: self.store_record(job, record),
                    rtc=self.spec.rtc,
                    **cell,
                )
            finally:  # interrupted: drop the unfinished videos (finished ones are already in place)
                for video in (videos or {}).values():
                    video.abort()

    def store_record(self, job: Job, record: RolloutRecord) -> None:
        protocol = self.runs.protocol_ids[job.checkpoint]
        record = dataclasses.replace(record, protocol_id=protocol, engine=self.runs.layout)
        run_id = self.runs.run_ids[job.checkpoint]
        stored = self.store.add_record(run_id, record, replace_error=self.spec.retry_errors)
        self.emit(record, stored)


class _Collector(_Runner):
    """A runner whose records go back to its caller (the Ray engine's driver) instead of into a store."""

    def __init__(self, spec: SweepSpec, runs: _Runs, load: Callable | None = None):
        super().__init__(spec, runs, None, None, EnvPool(), load)
        self.records: list[RolloutRecord] = []

    def store_record(self, job: Job, record: RolloutRecord) -> None:
        self.records.append(record)

    def collect(self, job: Job) -> list[RolloutRecord]:
        self.records = []
        self.run(job)
        return self.records

    def close(self) -> None:
        self.pool.close()


# ------------------------------------------------------------------------------ worker processes


class _Processes:
    """A local sweep's env worker processes (each a `_worker`) and, with a policy server, its server process
    (`_serve`), which computes every worker's policy calls.

    They are started before the sweep plans, so that their imports (torch, lerobot, the simulator: seconds each)
    overlap its checks; `setup` then hands them the sweep. They are kept from one `run` to the next (a sequential
    sweep's rounds), each worker with its envs and every policy it has loaded, until `close`. Between batches a
    worker waits on its own control queue, so it takes exactly one of a batch's end markers."""

    def __init__(self, workers: int, policy_server: bool):
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # a fresh interpreter each: no inherited EGL contexts or torch threads
        self.job_q, self.event_q = ctx.Queue(), ctx.Queue()
        self.controls = [ctx.Queue() for _ in range(workers)]  # each worker's: its sweep, then per batch True, None
        self.server_setup = ctx.Queue() if policy_server else None  # the server's sweep (or None)
        self.server_q = ctx.Queue() if policy_server else None  # the workers' requests
        self.reply_qs = [ctx.Queue() for _ in range(workers)] if policy_server else []
        self.active = 0  # workers set up
        self.procs = []
        if policy_server:
            args = (self.server_setup, self.server_q, self.reply_qs, self.event_q)
            self.procs.append(ctx.Process(target=_serve, args=args, daemon=True, name="policy server"))
        for i, control in enumerate(self.controls):
            channel = (i, self.server_q, self.reply_qs[i]) if policy_server else None
            args = (control, self.job_q, self.event_q, channel)
            self.procs.append(ctx.Process(target=_worker, args=args, daemon=True, name="sweep worker"))
        self.batches, self.idle = 0, True  # idle: every worker set up waits for its control
        try:
            for proc in self.procs:
                proc.start()
        except BaseException:
            self.close()
            raise

    def setup(self, spec: SweepSpec, runs: _Runs, workers: int) -> None:
        """Hand the first `workers` workers (and the server) the sweep; the others end."""
        self.active = min(workers, len(self.controls))
        if self.server_setup is not None:
            self.server_setup.put((spec, runs) if self.active else None)
        for i, control in enumerate(self.controls):
            control.put((spec, runs) if i < self.active else None)

    def run(self, jobs: list[Job], report) -> None:
        """Run the jobs on the workers set up; `report(record, stored)` per rollout, in this process."""
        for control in self.controls[: self.active]:
            control.put(True)  # a batch
        self.batches, self.idle = self.batches + 1, False
        for job in jobs:
            self.job_q.put(job)
        for _ in range(self.active):
            self.job_q.put(None)  # one end of the batch for each worker, which then waits for its control
        running = self.active
        while running:
            try:
                kind, payload = self.event_q.get(timeout=2.0)
            except queue.Empty:
                dead = [proc for proc in self.procs if proc.exitcode not in (None, 0)]
                if dead:
                    raise RuntimeError(f"{dead[0].name} died (exit code {dead[0].exitcode})") from None
                continue
            if kind == "rollout":
                report(*payload)
            elif kind == "idle":
                running -= 1
            elif kind == "user_error":
                raise UserError(payload)
            else:
                raise RuntimeError(f"{payload[0]} failed:\n{payload[1]}")
        self.idle = True

    def close(self) -> None:
        """End the workers, then the server (on its end marker), when they are idle; whatever still runs (after an
        error or an interrupt, mid-batch: its rollouts in flight are lost, as a resume expects) is terminated, and so
        is every process when no batch ran (nothing to store; they may still be importing). A second call finds
        nothing to end."""
        if self.active and self.idle and self.batches:
            for control in self.controls[: self.active]:
                control.put(None)
            for proc in self.procs:
                if proc.name == "sweep worker":
                    proc.join(SERVER_END_SECONDS)
            if self.server_q is not None:
                self.server_q.put(None)  # the server ends once the workers have
                self.procs[0].join(SERVER_END_SECONDS)
        self.active = 0
        for proc in (proc for proc in self.procs if proc.pid is not None):  # those started
            if proc.is_alive():
                proc.terminate()
            proc.join()


def _die_with_parent() -> None:
    """Linux: get SIGKILL when the parent dies, so a killed sweep leaves no workers storing rows behind;
    exit now if it died before this call (the signal is never sent then: the worker has another parent)."""
    import ctypes
    import multiprocessing as mp
    import os
    import signal

    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    parent = mp.parent_process()
    if parent is not None and os.getppid() != parent.pid:
        os._exit(1)


def _preload() -> None:
    """Import what a worker needs before it is handed its sweep: the policies' and the simulator's packages."""
    from ..experts import load_pretrained  # noqa: F401 - lerobot, transformers, the policies
    from ..libero.env import _libero_env_class
    from . import rollout  # noqa: F401

    _libero_env_class()  # lerobot's LIBERO env: robosuite and MuJoCo


def _worker(control, job_q, event_q, channel=None) -> None:
    """One env worker process (_Processes): it opens the store and builds its own envs. `control` gives it its
    sweep, (spec, runs), or None, then after each batch True (the next) or None (the end). `channel`: (its index,
    the policy server's request queue, its reply queue); None: it loads its own policies."""
    import pickle

    from ..results.store import Store
    from .policy_server import Clients

    _die_with_parent()
    _preload()
    setup = control.get()
    if setup is None:
        return
    spec, runs = setup
    load = None if channel is None else _remote_loader(runs, spec.batching, *channel)
    tell = (lambda change: channel[1].put(pickle.dumps((channel[0], Clients(change))))) if channel else None
    pool = EnvPool()
    with Store(runs.url, migrate=False) as store, policy_threads(spec, computes=channel is None):
        emit = lambda record, stored: event_q.put(("rollout", (record, stored)))
        runner = _Runner(spec, runs, store, emit, pool, load)
        try:
            while control.get() is not None:  # True: a batch, until its end marker; None: the sweep is over
                if tell:  # the server's batches wait for this worker's requests too
                    tell(+1)
                for job in iter(job_q.get, None):
                    runner.run(job)
                if tell:  # and no longer
                    tell(-1)
                event_q.put(("idle", None))
        except UserError as exc:
            event_q.put(("user_error", str(exc)))
        except Exception:  # noqa: BLE001 - handed to the parent, which stops the sweep with it
            event_q.put(("failed", ("sweep worker", traceback.format_exc())))
        finally:
            pool.close()


# Requests and replies cross the queues pickled by the caller: a queue would pickle their tensors into shared
# memory in its feeder thread, which drops an item it cannot share (no room in /dev/shm, too many open files)
# and leaves its caller waiting for good; plain pickle copies a tensor's data into the bytes.


def _remote_loader(runs: _Runs, batching: str, client: int, request_q, reply_q) -> Callable:
    """An env worker's `load` under the policy server process: its RemotePolicies over the queues."""
    import pickle

    from .policy_server import remote_loader

    def ask(request):
        request_q.put(pickle.dumps((client, request)))
        return pickle.loads(reply_q.get())

    return remote_loader(runs.checkpoints, batching, ask)


def _serve(setup_q, request_q, reply_qs, event_q) -> None:
    """The policy server process (_Processes): its sweep, (spec, runs), from `setup_q` (None: it ends unused), then
    the env workers' policy calls from `request_q`, batched (new_policy_server), until None."""
    import pickle

    _die_with_parent()
    _preload()
    setup = setup_q.get()
    if setup is None:
        return
    spec, runs = setup
    server = new_policy_server(spec, runs, 0)  # each worker says when it starts and ends asking (Clients)

    def get(timeout):
        item = request_q.get(timeout=timeout)
        return None if item is None else pickle.loads(item)

    try:
        with policy_threads(spec):
            server.serve(get, lambda client, reply: reply_qs[client].put(pickle.dumps(reply)))
    except UserError as exc:
        event_q.put(("user_error", str(exc)))
    except Exception:  # noqa: BLE001 - handed to the parent, which stops the sweep with it
        event_q.put(("failed", ("policy server", traceback.format_exc())))


__all__ = [
    "Cell",
    "Job",
    "SweepSpec",
    "SweepSummary",
    "cells",
    "check_cells",
    "check_protocols",
    "check_stored",
    "left_to_run",
    "pending",
    "plan",
    "prepare",
    "resolved",
    "run_sweep",
    "shard",
]
