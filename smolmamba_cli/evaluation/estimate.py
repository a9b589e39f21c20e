"""`smva sweep --dry-run`: how long a sweep would take, from a few measured resets, steps and policy calls,
with nothing written.

What is left to run is worked out as run_sweep does (the spec checked by sweep.prepare, sweep.left_to_run against
the keys stored). Each checkpoint left is then loaded and timed on the first of its jobs' tasks: an
environment's build (its first reset), a reset, env steps and policy calls on real observations, each the
median of a few after a warm-up. `seconds` turns those costs and the jobs into the sweep's duration with
the worst case for every rollout: it runs to its step limit, so the estimate is an upper bound of what the
measured costs predict. What it leaves out: loading each policy (seconds, once per checkpoint and worker)
and counting a policy's FLOPs (once per policy); what it assumes: the costs measured on one task hold for
all, and W workers run W times as fast as one (each on its share of the cores, which a measurement in one
process does not see).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import statistics
import time
from collections.abc import Callable, Iterator, Mapping, Sequence

from ..benchmarks import EnvPool, camera_renders, policy_inputs
from ..benchmarks import max_steps as suite_max_steps
from ..libero.suites import Task
from .noise import chunk_noise, scene_seed
from .spec import SweepSpec
from .sweep import Job, check_stored, left_to_run, policy_threads, prepare, resolved

STEPS = 5  # env steps timed per checkpoint's cameras
CALLS = 3  # policy calls timed per kind of call, after one warm-up call
RESETS = 2  # resets timed after the first (which builds the simulator)


@dataclasses.dataclass(frozen=True)
class Costs:
    """One checkpoint's measured costs, in seconds.

    camera: its cameras' (height, width); environments of one task and camera size are shared by consecutive
        jobs (EnvPool), so they are built once for them.
    build: an environment built, beyond a reset (the first reset starts its simulator).
    reset: a reset, with its settle steps.
    step: an env step that renders the cameras (one whose observation a policy call reads, or a video's).
    blind: an env step that renders nothing (rollout.run_trials's other steps).
    row: exact batching, one row of a policy call computed alone: its inputs, noise and forward.
    batched: fast batching, a call of B rows in one forward, for each B the jobs call with.
    rtc_row: one row of an rtc cell's call (rtc computes the rows one by one, whatever the batching).
    load: loading the policy (shown, not counted: once per checkpoint and worker).
    """

    camera: tuple[int, int]
    build: float
    reset: float
    step: float
    blind: float
    row: float | None = None
    batched: Mapping[int, float] = dataclasses.field(default_factory=dict)
    rtc_row: float | None = None
    load: float = 0.0


def policy_calls(steps: int, horizon: int, delay: int = 0) -> int:
    """The policy calls of a rollout of `steps` steps at horizon N and delay d (rollout.run_trials): one per
    block of N steps; with d > 0 the call of the next block comes N - d steps into a block, so a last block
    that runs past that position makes one more call, whose chunk never runs."""
    blocks = math.ceil(steps / horizon)
    last = steps - (blocks - 1) * horizon  # the steps of the last block, 1..N
    return blocks + (delay > 0 and last > horizon - delay)


def rendered_steps(steps: int, horizon: int, delay: int = 0) -> int:
    """The steps of a rollout of `steps` steps that render the cameras (rollout.run_trials without a video): those
    whose observation the next call reads, at position (N - d - 1) mod N of each block of N."""
    read = (horizon - delay - 1) % horizon
    return steps // horizon + (steps % horizon > read)


def rounds_order(jobs: Sequence[Job]) -> list[Job]:
    """A sequential sweep's jobs as rounds.run_rounds runs them: round k is trial k of every job that has one,
    so each of its calls has one row (the whole grid: the rounds that stopping saves are not known ahead)."""
    last = max((k for job in jobs for _, ks in job.trials for k in ks), default=-1)
    rounds = [
        [dataclasses.replace(job, trials=tuple((h, (k,)) for h, ks in job.trials if k in ks)) for job in jobs]
        for k in range(last + 1)
    ]
    return [job for round_ in rounds for job in round_ if job.trials]


def seconds(
    jobs: Sequence[Job],
    costs: Sequence[Costs],
    *,
    batching: str,
    step_limits: Mapping[str, int],
    workers: int,
    policy_server: bool = False,
    videos: bool = False,
) -> float:
    """The duration of `jobs` (in the order one process runs them) with these costs (per checkpoint, by the
    jobs' index), every rollout running to its suite's step limit: per horizon's batch of R trials, R resets,
    R x limit steps (rendered_steps of them rendering the cameras; every one with `videos`), policy_calls calls of
    R rows (exact: R x a row's time; fast: a call of R rows; rtc: R
    x an rtc row's time), plus the environments EnvPool builds; divided over min(workers, jobs) workers,
    assuming they scale. With a policy server one process computes every worker's calls: their time is not
    divided (its batches of several workers' calls, which would take less under fast, are not modelled)."""
    envs, calls, pool_key, pool_size = 0.0, 0.0, None, 0
    for job in jobs:
        cost, limit = costs[job.checkpoint], step_limits[job.task.suite]
        if pool_key != (job.task, cost.camera):  # a new task: the pool closes its envs and builds new ones
            pool_key, pool_size = (job.task, cost.camera), 0
        for horizon, trials in job.trials:
            rows = len(trials)
            envs += max(0, rows - pool_size) * cost.build
            pool_size = max(pool_size, rows)
            if job.execution == "rtc":
                call = rows * cost.rtc_row
            else:
                call = cost.batched[rows] if batching == "fast" else rows * cost.row
            rendered = limit if videos else rendered_steps(limit, horizon, job.delay)
            envs += rows * (cost.reset + rendered * cost.step + (limit - rendered) * cost.blind)
            calls += policy_calls(limit, horizon, job.delay) * call
    share = max(1, min(workers, len(jobs)))
    return envs / share + (calls if policy_server else calls / share)


@dataclasses.dataclass(frozen=True)
class Estimate:
    """A dry run's result: what is left, what it was measured with, and how long it would take."""

    total: int  # rollouts in the grid (or its shard)
    stored: int  # of them, already stored
    labels: tuple[tuple[str, int], ...]  # (label, seed) of each checkpoint, in the spec's order
    costs: tuple[Costs | None, ...]  # per checkpoint; None: nothing of it is left to run
    step_limits: dict[str, int]  # the step limit every rollout is assumed to run to, per suite
    device: str
    batching: str
    workers: int  # that the jobs are divided over
    measured_on: Task | None  # the task the costs were measured on
    measured: tuple[int, int, int]  # resets, steps and calls timed (medians of)
    seconds: float
    policy_server: bool = False  # the spec's: one process computes every worker's calls
    sequential: bool = False  # the spec's: costed in rounds, as if no cell stopped
    videos: bool = False  # the spec's: every step renders, for the videos

    @property
    def to_run(self) -> int:
        return self.total - self.stored

    @property
    def per_hour(self) -> float | None:
        return 3600 * self.to_run / self.seconds if self.seconds else None


def estimate(
    spec: SweepSpec,
    store=None,
    *,
    steps: int = STEPS,
    calls: int = CALLS,
    resets: int = RESETS,
    env_pool: EnvPool | None = None,
) -> Estimate:
    """Estimate the spec's sweep: check it (sweep.prepare), find what `store` (a results Store, None: nothing is
    stored) lacks of its grid or shard, measure the checkpoints left and add it up (`seconds`). Reads the store
    only: no run, protocol or rollout is written. `env_pool`: environments to use and leave open."""
    ckpts, tasks = prepare(spec)
    spec = resolved(spec)
    device, batching = spec.device, spec.batching
    if store is not None:  # what the sweep would refuse (the simulator check's verdict aside: not run here)
        check_stored(store, spec, ckpts, unchecked=("sim_check",))
    jobs, todo = left_to_run(spec, len(ckpts), tasks, [_done_keys(store, ckpt, spec.retry_errors) for ckpt in ckpts])
    if spec.sequential is not None:
        todo = rounds_order(todo)
    total = sum(job.size for job in jobs)
    limits = {suite: spec.max_steps or suite_max_steps(suite) for suite in spec.suites}
    pool = env_pool or EnvPool()
    try:  # at the torch threads the sweep's processes compute calls with: the latency they will have
        with policy_threads(spec):
            costs = _measure(spec, ckpts, todo, device, batching, pool, steps=steps, calls=calls, resets=resets)
    finally:
        if env_pool is None:
            pool.close()
    return Estimate(
        total=total,
        stored=total - sum(job.size for job in todo),
        labels=tuple((ckpt.label, ckpt.seed) for ckpt in ckpts),
        costs=tuple(costs),
        step_limits=limits,
        device=device,
        batching=batching,
        workers=max(1, min(spec.workers, len(todo))),
        measured_on=todo[0].task if todo else None,
        measured=(resets, steps, calls),
        seconds=seconds(
            todo,
            costs,
            batching=batching,
            step_limits=limits,
            workers=spec.workers,
            policy_server=spec.policy_server,
            videos=spec.video_dir is not None,
        )
        if todo
        else 0.0,
        policy_server=spec.policy_server,
        sequential=spec.sequential is not None,
        videos=spec.video_dir is not None,
    )


@contextlib.contextmanager
def stored(db: str | None) -> Iterator:
    """The results Store at `db` opened read-only, or None when `db` is an SQLite file that does not exist (a
    dry run then counts nothing as stored and creates no file)."""
    from ..results.connection import resolve_url, sqlite_path
    from ..results.store import Store

    path = sqlite_path(resolve_url(db))
    if path is not None and not path.exists():
        yield None
        return
    with Store(db, read_only=True) as store:
        yield store


def _done_keys(store, ckpt, retry_errors: bool) -> set[tuple]:
    """run_sweep's stored keys of a checkpoint's run, read without creating the run."""
    run = None if store is None else store.find_run(ckpt.label, ckpt.seed)
    return set() if run is None else store.done_keys(run.id, include_errors=not retry_errors)


def _timed(run: Callable[[], object], n: int, warm_up: bool = True) -> tuple[float, object]:
    """The median seconds of n calls of `run` (after one untimed call when warm_up) and the last call's result."""
    if warm_up:
        run()
    times, result = [], None
    for _ in range(n):
        t0 = time.perf_counter()
        result = run()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result


def _measure(spec, ckpts, todo: Sequence[Job], device, batching, pool, *, steps, calls, resets) -> list[Costs | None]:
    """Costs of each checkpoint with jobs in `todo` (None for the others), on the first job's task; the env's
    costs once per camera size, with the first checkpoint of that size driving the steps."""
    envs: dict[tuple[int, int], tuple] = {}  # camera -> (build, reset, step, observation)
    out: list[Costs | None] = []
    for index, ckpt in enumerate(ckpts):
        jobs = [job for job in todo if job.checkpoint == index]
        out.append(
            _measure_checkpoint(spec, ckpt, jobs, todo[0].task, device, batching, pool, envs, steps, calls, resets)
            if jobs
            else None
        )
    return out


def _measure_checkpoint(spec, ckpt, jobs, task, device, batching, pool, envs, steps, calls, resets) -> Costs:
    """One checkpoint's Costs for its `jobs`; `envs` caches the env's costs by camera size."""
    import torch

    from ..experts import load_pretrained
    from .rollout import ChunkPolicy

    t0 = time.perf_counter()
    policy = ChunkPolicy(*load_pretrained(ckpt.path, device)[:3], batching)
    load = time.perf_counter() - t0
    horizon = jobs[0].trials[0][0]

    def noise(rows: int, call: int = 0):
        keys = [(spec.noise_seed, task.suite, task.task_id, k, horizon, call) for k in range(rows)]
        return torch.stack([chunk_noise(*key, policy.noise_shape) for key in keys])

    if ckpt.camera_size not in envs:
        env = pool.get(task, ckpt.camera_size, 1)[0]
        envs[ckpt.camera_size] = _measure_env(env, task, spec.noise_seed, policy, noise(1), steps, resets)
    build, reset, step, blind, obs = envs[ckpt.camera_size]

    def call(rows: int):
        return lambda: policy(policy_inputs([obs] * rows, task.language), noise(rows))

    sizes = {len(ks) for job in jobs if job.execution != "rtc" for _, ks in job.trials}
    rtc = next((job for job in jobs if job.execution == "rtc"), None)
    return Costs(
        camera=ckpt.camera_size,
        build=build,
        reset=reset,
        step=step,
        blind=blind,
        row=_timed(call(1), calls)[0] if batching == "exact" and sizes else None,
        batched={rows: _timed(call(rows), calls)[0] for rows in sorted(sizes)} if batching == "fast" else {},
        rtc_row=None if rtc is None else _rtc_row(policy, spec.rtc, task, obs, noise, rtc, calls),
        load=load,
    )


def _measure_env(env, task: Task, noise_seed: int, policy, noise, steps: int, resets: int) -> tuple:
    """(build, reset, step, blind) seconds of `env` and the last rendered observation: the first reset starts the
    simulator, `resets` more are timed, then `steps` steps of the policy's first chunk that render and as many
    that do not, in alternation (so that both see the same load)."""
    seed = scene_seed(noise_seed, task.suite, task.task_id, 0)
    t0 = time.perf_counter()
    env.reset_to(0, seed=seed)
    first = time.perf_counter() - t0
    reset, obs = _timed(lambda: env.reset_to(0, seed=seed), resets, warm_up=False)
    chunk = policy(policy_inputs([obs], task.language), noise)[0]
    times: dict[bool, list[float]] = {True: [], False: []}
    for j in range(2 * steps):
        render = j % 2 == 0
        t0 = time.perf_counter()
        with camera_renders(render):
            out = env.step(chunk[j % len(chunk)])[0]
        times[render].append(time.perf_counter() - t0)
        obs = out if render else obs
    return max(0.0, first - reset), reset, statistics.median(times[True]), statistics.median(times[False]), obs


def _rtc_row(policy, settings, task: Task, obs: dict, noise, job: Job, calls: int) -> float:
    """One row of a guided rtc call (a call k >= 1, blending the previous chunk's left-over actions)."""
    from .rtc import rtc_chunks

    horizon = job.trials[0][0]
    batch = policy_inputs([obs], task.language)
    _, raws = rtc_chunks(policy, batch, noise(1), [None], job.delay, settings)  # call 0, unguided
    left_over = [raws[0][horizon - job.delay :]]  # call 1 observes at N - d (rollout.run_trials)

    def guided():
        return rtc_chunks(policy, policy_inputs([obs], task.language), noise(1, 1), left_over, job.delay, settings)

    return _timed(guided, calls, warm_up=False)[0]  # call 0 warmed it up


def describe(est: Estimate, where: str = "") -> str:
    """The dry run's report: the rollouts left and stored, the measured costs, the estimate and its caveats."""
    lines = [
        f"dry run: nothing written; {est.to_run} rollouts to run, {est.stored} already stored, "
        f"{est.total} in the grid{where}"
    ]
    if not est.to_run:
        return "\n".join(lines + ["nothing left to run"])
    task, (resets, steps, calls) = est.measured_on, est.measured
    lines.append(
        f"measured on {task.suite} task {task.task_id} ({est.device}, batching {est.batching}; medians of "
        f"{resets} resets, {steps} steps and {calls} policy calls after a warm-up):"
    )
    for (label, seed), cost in zip(est.labels, est.costs):
        if cost is None:
            continue
        call = [f"{1000 * cost.row:.1f} ms a row"] if cost.row is not None else []
        call += [f"{1000 * s:.1f} ms at {b} rows" for b, s in sorted(cost.batched.items())]
        call += [f"rtc {1000 * cost.rtc_row:.1f} ms a row"] if cost.rtc_row is not None else []
        lines.append(
            f"  {label} seed {seed}: load {cost.load:.1f} s, env build {cost.build:.2f} s, reset {cost.reset:.2f} s, "
            f"step {1000 * cost.step:.1f} ms rendering, {1000 * cost.blind:.1f} ms not, policy call {', '.join(call)}"
        )
    limits = ", ".join(f"{suite} {n}" for suite, n in est.step_limits.items())
    lines.append(
        f"estimate: {est.seconds / 3600:.2f} h, {est.per_hour:,.0f} rollouts/h on {est.workers} "
        f"worker{'s' if est.workers > 1 else ''} (assumed to scale)"
    )
    lines.append(
        f"an upper bound from {steps} measured steps of each kind: every rollout runs to its step limit ({limits} "
        "steps), rendering the cameras only at the steps a policy call observes"
        + (" and, for its video, at every step" if est.videos else "")
        + "; policy loads and the simulator check are not counted"
    )
    if est.policy_server:
        lines.append(
            "policy calls costed in one policy server, one after another: its batches of several workers' calls "
            "(fewer, larger calls under fast) are not modelled"
        )
    if est.sequential:
        lines.append(
            "sequential: costed as rounds of one trial per job running the whole grid (the rounds that stopping "
            "saves are not known ahead); each round's worker start-up is not counted"
        )
    return "\n".join(lines)


__all__ = [
    "Costs",
    "Estimate",
    "describe",
    "estimate",
    "policy_calls",
    "rendered_steps",
    "rounds_order",
    "seconds",
    "stored",
]
