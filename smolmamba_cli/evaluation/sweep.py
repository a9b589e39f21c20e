"""The evaluation grid: checkpoints x suites x tasks x horizons x trials, run resumably.

A job is one checkpoint on one task: all its horizons and trials, run with the same policy and the
same environments. Jobs come in a fixed order; `--shard I/N` takes every N-th job from the I-th,
and `workers` processes take jobs from a queue, each writing its own rows. Every rollout is stored
in its own transaction as it ends, and a rerun skips the keys already stored, so an interrupted
sweep loses at most the rollouts in flight and the table's unique key rules out duplicates.
Every rollout points at its protocol (evaluation.protocol); a run's rollouts share one unless the
caller allows a change. Scenes and sampler noise are common random numbers (evaluation.noise).
"""

from __future__ import annotations

import dataclasses
import queue
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import ParamError, UserError, param
from ..results.protocols import describe_differences
from ..results.records import RolloutRecord, Task
from .libero_env import EnvPool, init_states, suite_tasks
from .protocol import NOT_CHECKED, eval_device, sweep_protocol
from .suites import max_steps as suite_max_steps

if TYPE_CHECKING:  # the experts import lerobot: seconds, not needed to plan a sweep
    from ..experts.checkpoints import Checkpoint


@dataclasses.dataclass(frozen=True)
class Job:
    checkpoint: int  # index into the sweep's checkpoints
    task: Task
    trials: tuple[tuple[int, tuple[int, ...]], ...]  # (horizon, trials to run) pairs

    @property
    def size(self) -> int:
        return sum(len(t) for _, t in self.trials)


def plan(n_checkpoints: int, tasks: Sequence[Task], horizons: Sequence[int], trials: int) -> list[Job]:
    """Every job of the grid, in the sweep's order."""
    grid = tuple((h, tuple(range(trials))) for h in horizons)
    return [Job(c, t, grid) for c in range(n_checkpoints) for t in tasks]


def shard(jobs: Sequence[Job], index: int, count: int) -> list[Job]:
    """The I-th of N disjoint parts of the grid (1-based), whole jobs each."""
    return list(jobs[index - 1 :: count])


def pending(job: Job, done: set[tuple]) -> Job | None:
    """The job without what is stored already (`done`: the run's Store.done_keys); None if nothing is left."""
    t = job.task
    left = tuple((h, tuple(k for k in ks if (t.suite, t.task_id, h, k) not in done)) for h, ks in job.trials)
    left = tuple((h, ks) for h, ks in left if ks)
    return dataclasses.replace(job, trials=left) if left else None


@dataclasses.dataclass
class SweepSummary:
    total: int = 0  # rollouts in this shard of the grid
    skipped: int = 0  # already stored before this sweep
    ran: int = 0
    stored: int = 0
    errors: int = 0
    missing: dict = dataclasses.field(default_factory=dict)  # (label, seed) -> rollouts not stored before the sweep
    outcomes: dict = dataclasses.field(default_factory=dict)  # (label, seed, horizon) -> [successes, rollouts]

    def add(self, record: RolloutRecord, stored: bool) -> None:
        self.ran += 1
        self.stored += stored
        self.errors += record.error is not None
        counts = self.outcomes.setdefault((record.model, record.seed, record.horizon), [0, 0])
        counts[0] += record.success
        counts[1] += 1


@dataclasses.dataclass(frozen=True)
class _Settings:
    url: str
    checkpoints: tuple[Checkpoint, ...]
    run_ids: tuple[int, ...]
    protocol_ids: tuple[int, ...]
    max_steps: int | None
    noise_seed: int
    retry_errors: bool
    video_dir: Path | None
    device: str


def prepare(
    checkpoints: Sequence[str | Path],
    suites: Sequence[str],
    task_ids: list[int] | None,
    horizons: Sequence[int],
    trials: int,
    max_steps: int | None,
    workers: int = 1,
) -> tuple[list[Checkpoint], list[Task]]:
    """Check every input (checkpoints, tasks, horizons vs chunk sizes, trials) before anything is written."""
    from ..experts.checkpoints import inspect_checkpoint

    if workers < 1:
        raise ParamError("workers", f"must be at least 1, got {workers}")
    ckpts = [inspect_checkpoint(p) for p in checkpoints]
    if not ckpts:
        raise UserError("no checkpoint given")
    seen: dict[tuple[str, int], Path] = {}
    for c in ckpts:
        if (c.label, c.seed) in seen:
            raise UserError(f"checkpoints {seen[c.label, c.seed]} and {c.path} are both {c.label} seed {c.seed}")
        seen[c.label, c.seed] = c.path
    shapes = {(c.chunk_size, c.max_action_dim): c.path for c in ckpts}
    if len(shapes) > 1:  # their noise would come from the same keys but differ: the models would not pair
        shown = ", ".join(f"{n}x{d} for {path}" for (n, d), path in shapes.items())
        raise ParamError("checkpoints", f"need one sampler noise shape (chunk size x max action dim), got {shown}")
    if not horizons:
        raise UserError("no horizon given")
    for c in ckpts:
        for n in horizons:
            if not 1 <= n <= c.chunk_size:
                raise UserError(f"horizon N={n} is outside 1..{c.chunk_size} (chunk size of {c.path})")
    tasks = [t for s in suites for t in suite_tasks(s, task_ids)]
    if trials < 1:
        raise ParamError("trials", f"must be at least 1, got {trials}")
    for t in tasks:
        if trials > len(init_states(t)):
            raise UserError(
                f"{t.suite} task {t.task_id} has {len(init_states(t))} init states, "
                f"fewer than {trials} trials (trial k starts from init state k)"
            )
    if max_steps is not None and max_steps < 1:
        raise ParamError("max_steps", f"must be at least 1, got {max_steps}")
    if max_steps is None:
        unknown = [s for s in suites if suite_max_steps(s) is None]
        if unknown:
            raise ParamError("max_steps", f"is needed: no step limit known for {', '.join(unknown)}")
    return ckpts, tasks


def run_sweep(
    store,
    checkpoints: Sequence[str | Path],
    suites: Sequence[str],
    task_ids: list[int] | None,
    horizons: Sequence[int],
    trials: int = 10,
    max_steps: int | None = None,
    *,
    noise_seed: int = 0,
    allow_protocol_change: bool = False,
    sim_check: str = NOT_CHECKED,
    shard_spec: tuple[int, int] = (1, 1),
    workers: int = 1,
    retry_errors: bool = False,
    video_dir: str | Path | None = None,
    device: str | None = None,
    env_pool: EnvPool | None = None,
    on_start: Callable[[SweepSummary, list[Checkpoint]], None] | None = None,
    on_rollout: Callable[[RolloutRecord, bool], None] | None = None,
) -> SweepSummary:
    """Run what is not stored yet of the grid (or of one shard of it) and return what happened.

    `max_steps` None means the suite's default; `device` None means CUDA when available. `noise_seed`
    seeds the common random numbers; `sim_check` is the simulator check's verdict, recorded in the
    protocol. A run that has rollouts under another protocol is refused unless `allow_protocol_change`.
    An `env_pool`
    (single process only) is used and left open, so that consecutive sweeps share environments.
    `on_start(summary, checkpoints)` is called once the plan is known, `on_rollout(record, stored)` per
    finished rollout (stored is False if another process stored the same key first).
    """
    ckpts, tasks = prepare(checkpoints, suites, task_ids, horizons, trials, max_steps, workers)
    device = eval_device(device)
    protocols = [sweep_protocol(c, suites, max_steps, noise_seed, sim_check, device) for c in ckpts]
    if not allow_protocol_change:
        check_protocols(store, ckpts, protocols)
    run_ids = [_ensure_run(store, c) for c in ckpts]
    protocol_ids = [store.ensure_protocol(p) for p in protocols]
    jobs = shard(plan(len(ckpts), tasks, horizons, trials), *shard_spec)
    done = [store.done_keys(r, include_errors=not retry_errors) for r in run_ids]
    summary = SweepSummary(total=sum(j.size for j in jobs))
    todo = [p for j in jobs if (p := pending(j, done[j.checkpoint])) is not None]
    summary.skipped = summary.total - sum(j.size for j in todo)
    for j in todo:
        key = ckpts[j.checkpoint].label, ckpts[j.checkpoint].seed
        summary.missing[key] = summary.missing.get(key, 0) + j.size
    if on_start is not None:
        on_start(summary, ckpts)
    if video_dir is not None:
        Path(video_dir).mkdir(parents=True, exist_ok=True)
    settings = _Settings(
        store.url,
        tuple(ckpts),
        tuple(run_ids),
        tuple(protocol_ids),
        max_steps,
        noise_seed,
        retry_errors,
        Path(video_dir) if video_dir is not None else None,
        device,
    )

    def report(record: RolloutRecord, stored: bool) -> None:
        summary.add(record, stored)
        if on_rollout is not None:
            on_rollout(record, stored)

    workers = min(workers, len(todo))
    if workers <= 1:
        pool = env_pool or EnvPool()
        runner = _Runner(settings, store, report, pool)
        try:
            for job in todo:
                runner.run(job)
        finally:
            if env_pool is None:
                pool.close()
    else:
        _run_in_processes(settings, todo, workers, report)
    return summary


def check_protocols(store, checkpoints: Sequence[Checkpoint], protocols: Sequence[dict]) -> None:
    """UserError if a checkpoint's run already has rollouts under a protocol that conflicts with its new one."""
    stored = None
    for ckpt, fields in zip(checkpoints, protocols):
        run = store.find_run(ckpt.label, ckpt.seed)
        if run is None:
            continue
        stored = stored or store.protocol_fields()
        for pid in sorted(store.run_protocols(run.id)):
            diff = describe_differences(stored[pid], fields)
            if diff:
                raise UserError(
                    f"{ckpt.label} seed {ckpt.seed} has rollouts under protocol {pid} and this sweep's "
                    f"differs in {diff}: pass {param('allow_protocol_change', True)} to add rollouts under it anyway"
                )


def _ensure_run(store, ckpt: Checkpoint) -> int:
    """The checkpoint's run row, with its parameter counts when it has none yet (an imported run)."""
    run = store.ensure_run(ckpt.label, ckpt.seed, mixer=ckpt.mixer, checkpoint=str(ckpt.path))
    if run.trainable_params is None or run.total_params is None:
        from ..experts import checkpoint_param_counts

        counts = checkpoint_param_counts(ckpt.path)
        store.update_run(run.id, trainable_params=counts["trainable"], total_params=counts["total"])
    return run.id


class _Runner:
    """Runs jobs one after another, keeping the last policy (and, in the pool, the last task's envs)."""

    def __init__(self, settings: _Settings, store, emit: Callable[[RolloutRecord, bool], None], pool: EnvPool):
        self.s, self.store, self.emit, self.pool = settings, store, emit, pool
        self._policy_key = self._policy = None

    def policy(self, index: int):
        if self._policy_key != index:
            from ..experts import load_pretrained
            from .rollout import ChunkPolicy

            self._policy = None  # free the previous one first: paper-size policies are large
            policy, pre, post, _info = load_pretrained(self.s.checkpoints[index].path, self.s.device)
            self._policy, self._policy_key = ChunkPolicy(policy, pre, post), index
        return self._policy

    def run(self, job: Job) -> None:
        from .rollout import run_trials
        from .video import VideoWriter, video_name

        ckpt, task = self.s.checkpoints[job.checkpoint], job.task
        policy = self.policy(job.checkpoint)
        max_steps = self.s.max_steps or suite_max_steps(task.suite)
        for horizon, trials in job.trials:
            envs = self.pool.get(task, ckpt.camera_size, len(trials))
            videos = (
                None
                if self.s.video_dir is None
                else {
                    k: VideoWriter(
                        self.s.video_dir / video_name(ckpt.label, ckpt.seed, task.suite, task.task_id, k, horizon)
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
                    noise_seed=self.s.noise_seed,
                    model=ckpt.label,
                    seed=ckpt.seed,
                    videos=videos,
                    on_done=lambda r: self.store_record(job, r),
                )
            finally:  # interrupted: drop the unfinished videos (finished ones are already in place)
                for v in (videos or {}).values():
                    v.abort()

    def store_record(self, job: Job, record: RolloutRecord) -> None:
        record = dataclasses.replace(record, protocol_id=self.s.protocol_ids[job.checkpoint])
        stored = self.store.add_record(self.s.run_ids[job.checkpoint], record, replace_error=self.s.retry_errors)
        self.emit(record, stored)


# ------------------------------------------------------------------------------ worker processes


def _run_in_processes(settings: _Settings, jobs: list[Job], workers: int, report) -> None:
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # a fresh interpreter each: no inherited EGL contexts or torch threads
    job_q, event_q = ctx.Queue(), ctx.Queue()
    for job in jobs:
        job_q.put(job)
    for _ in range(workers):
        job_q.put(None)
    procs = [ctx.Process(target=_worker, args=(settings, workers, job_q, event_q), daemon=True) for _ in range(workers)]
    for p in procs:
        p.start()
    try:
        running = workers
        while running:
            try:
                kind, payload = event_q.get(timeout=2.0)
            except queue.Empty:
                dead = [p for p in procs if p.exitcode not in (None, 0)]
                if dead:
                    raise RuntimeError(f"sweep worker died (exit code {dead[0].exitcode})") from None
                continue
            if kind == "rollout":
                report(*payload)
            elif kind == "exit":
                running -= 1
            elif kind == "user_error":
                raise UserError(payload)
            else:
                raise RuntimeError(f"sweep worker failed:\n{payload}")
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
            p.join()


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


def _worker(settings: _Settings, workers: int, job_q, event_q) -> None:
    import os

    import torch

    from ..results.store import Store

    _die_with_parent()
    # Share the cores: W workers each running torch on all of them thrash (seconds per call on 2 busy cores).
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // workers))
    store, pool = Store(settings.url, migrate=False), EnvPool()
    runner = _Runner(settings, store, lambda record, stored: event_q.put(("rollout", (record, stored))), pool)
    try:
        for job in iter(job_q.get, None):
            runner.run(job)
        event_q.put(("exit", None))
    except UserError as exc:
        event_q.put(("user_error", str(exc)))
    except Exception:  # noqa: BLE001 - handed to the parent, which stops the sweep with it
        event_q.put(("failed", traceback.format_exc()))
    finally:
        pool.close()
        store.close()


__all__ = ["Job", "SweepSummary", "check_protocols", "pending", "plan", "prepare", "run_sweep", "shard"]
