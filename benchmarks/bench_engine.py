"""The rollout engine's three ratios (issues 24 and 32), each against its baseline measured in the same run.

    python benchmarks/bench_engine.py [--suite libero_object] [--repeats 5] [--only a,b,c]
                                      [--trials 2] [--steps 10] [--tasks 0,1] [--jobs 8,2]
                                      [--worker-trials 2] [--worker-steps 40]

(a) harness: `run_sweep` of a trivial policy (zero chunks at N=1: a policy call every step, so every step
    renders, as bare stepping does) in this process, on already built environments, against bare stepping of
    the same envs (reset_to(k) + `steps` zero-action steps per trial). Target: at most 1.03.
(b) workers: `run_sweep --workers 2` of the tiny M1 checkpoint on capped rollouts (for each `--jobs` count J,
    tasks 0..J-1, one job each, `--worker-trials` trials of `--worker-steps` steps at N=1) against `--workers 1`
    (this process) on the same grid, both from scratch (env build, policy load, a fresh database; the workers
    start before the sweep plans). Targets: at least 1.8 at 8 jobs and 1.3 at 2.
(c) policy server: the grid of (b)'s first count with the policy server (batch 10, exact batching) against
    today's path, both with 2 workers. Target: no slower than 1.02. Skipped while evaluation/policy_server.py is absent.

Each pair of runs is alternated, baseline then candidate, `--repeats` times, so that a drifting background
load hits both alike; the ratios are of the medians. The load average (os.getloadavg) is printed before and
after each part: on a box shared with other jobs the wall times, and so the ratios, move with it. Each
process's CPU seconds (this process and its finished children) are printed beside the wall times.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import resource
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

import numpy as np  # noqa: E402

from smolmamba_cli import experts  # noqa: E402
from smolmamba_cli.evaluation import sweep  # noqa: E402
from smolmamba_cli.evaluation.noise import scene_seed  # noqa: E402
from smolmamba_cli.evaluation.spec import SweepSpec  # noqa: E402
from smolmamba_cli.libero.env import EnvPool, suite_tasks  # noqa: E402
from smolmamba_cli.results.store import Store  # noqa: E402

TARGETS = {"a": ("at most", 1.03), "b": ("at least", 1.8), "b2": ("at least", 1.3), "c": ("at most", 1.02)}


class ZeroPolicy:
    """A trivial policy: zero chunks, no model (the harness alone)."""

    chunk_size = 50
    noise_shape = (50, 32)

    def __call__(self, batch, noise):
        return np.zeros((len(batch["task"]), self.chunk_size, 7), np.float32)


def cpu_seconds() -> float:
    """User + system seconds of this process and of its children that have ended."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def load() -> str:
    return "/".join(f"{x:.1f}" for x in os.getloadavg())


def alternate(repeats: int, baseline: Callable[[int], None], candidate: Callable[[int], None]) -> dict:
    """(wall, cpu) seconds of each side, `repeats` times in alternation, with the load before and after."""
    times, before = {"baseline": [], "candidate": []}, load()
    for rep in range(repeats):
        for side, fn in (("baseline", baseline), ("candidate", candidate)):
            c0, t0 = cpu_seconds(), time.perf_counter()
            fn(rep)
            times[side].append((time.perf_counter() - t0, cpu_seconds() - c0))
    return {**times, "load": f"{before} -> {load()}"}


def report(part: str, label: str, base: str, cand: str, times: dict, *, speedup: bool = False) -> None:
    """The medians and their ratio (candidate / baseline, or baseline / candidate for a speed-up)."""
    med = {side: [statistics.median(t[i] for t in times[side]) for i in (0, 1)] for side in ("baseline", "candidate")}
    ratio = med["baseline"][0] / med["candidate"][0] if speedup else med["candidate"][0] / med["baseline"][0]
    word, target = TARGETS[part if part in TARGETS else part[0]]
    met = ratio <= target if word == "at most" else ratio >= target
    walls = {side: ", ".join(f"{w:.1f}" for w, _ in times[side]) for side in ("baseline", "candidate")}
    print(f"({part}) {label}: ratio {ratio:.3f} (target {word} {target}: {'met' if met else 'NOT met'})")
    for side, name in (("baseline", base), ("candidate", cand)):
        wall, cpu = med[side]
        print(f"    {name:<34} wall {wall:7.1f} s (runs {walls[side]})  cpu {cpu:7.1f} s")
    print(f"    load average (1/5/15 min) {times['load']}, median of {len(times['baseline'])} alternated pairs")


def part_a(args, ckpt: Path, work: Path) -> None:
    """Harness overhead: run_sweep of ZeroPolicy vs bare stepping on the same envs, with the same scene seeds."""
    task = suite_tasks(args.suite, [args.tasks[0]])[0]
    size = experts.inspect_checkpoint(ckpt).camera_size
    trials, zero, pool = list(range(args.trials)), np.zeros(7), EnvPool()
    envs = pool.get(task, size, len(trials))
    runner_policy, sweep._Runner.policy = sweep._Runner.policy, lambda self, index: ZeroPolicy()
    spec = SweepSpec(
        checkpoints=[ckpt],
        suites=[task.suite],
        task_ids=[task.task_id],
        horizons=[1],
        trials=len(trials),
        max_steps=args.steps,
    )
    stores = [Store(work / f"a{rep}.db") for rep in range(args.repeats + 1)]  # fresh databases: nothing to skip
    starts: list[float] = []  # seconds from run_sweep's call to its first rollout: its checks and run rows

    def bare(rep: int) -> None:
        for env, k in zip(envs, trials):
            env.reset_to(k, seed=scene_seed(spec.noise_seed, task.suite, task.task_id, k))
            for _ in range(args.steps):
                env.step(zero)

    def harness(rep: int) -> None:
        t0 = time.perf_counter()

        def started(*_) -> None:
            starts.append(time.perf_counter() - t0)

        summary = sweep.run_sweep(stores[rep], spec, env_pool=pool, on_start=started)
        assert summary.ran == len(trials) and summary.errors == 0

    try:
        harness(args.repeats)  # warm-up, untimed: the simulators built, the first imports and extension loads
        starts.clear()
        times = alternate(args.repeats, bare, harness)
    finally:
        sweep._Runner.policy = runner_policy
        pool.close()
        for store in stores:
            store.close()
    label = f"sweep / bare env, {len(trials)} trials x {args.steps} steps, zero policy at N=1"
    report("a", label, "bare env (reset + steps)", "run_sweep, zero policy", times)
    start = statistics.median(starts)
    print(f"    of run_sweep's wall, before its first rollout (checks, protocol, run rows): {start:.1f} s")


def grid_spec(args, ckpt: Path, jobs: int, **fields) -> SweepSpec:
    """The capped grid of (b) and (c): `jobs` tasks, one job each."""
    fields = {"max_steps": args.worker_steps, **fields}
    tasks = list(range(jobs))
    return SweepSpec(
        checkpoints=[ckpt], suites=[args.suite], task_ids=tasks, horizons=[1], trials=args.worker_trials, **fields
    )


def sweep_run(spec: SweepSpec, db: Path) -> None:
    with Store(db) as store:
        summary = sweep.run_sweep(store, spec)
    assert summary.ran == summary.total and summary.errors == 0, summary


def part_b(args, ckpt: Path, work: Path) -> None:
    """Scaling: --workers 2 vs --workers 1 on the same capped grid, each from scratch, for each job count."""
    sweep_run(grid_spec(args, ckpt, 1, workers=1, max_steps=1), work / "b-warm.db")  # untimed: imports, extension
    for jobs in args.jobs:
        times = alternate(
            args.repeats,
            lambda rep, jobs=jobs: sweep_run(grid_spec(args, ckpt, jobs, workers=1), work / f"b1-{jobs}-{rep}.db"),
            lambda rep, jobs=jobs: sweep_run(grid_spec(args, ckpt, jobs, workers=2), work / f"b2-{jobs}-{rep}.db"),
        )
        n = jobs * args.worker_trials
        label = f"--workers 1 / --workers 2 wall time, {n} rollouts of {args.worker_steps} steps ({jobs} jobs), tiny M1"
        report("b" if jobs >= 8 else "b2", label, "--workers 1", "--workers 2", times, speedup=True)


def part_c(args, ckpt: Path, work: Path) -> None:
    """The policy server at batch 10 (exact) vs each worker's own policy, both with 2 workers."""
    if importlib.util.find_spec("smolmamba_cli.evaluation.policy_server") is None:
        print("(c) policy server: skipped, evaluation/policy_server.py is not there yet")
        return
    common, jobs = {"workers": 2, "batching": "exact"}, args.jobs[0]
    times = alternate(
        args.repeats,
        lambda rep: sweep_run(grid_spec(args, ckpt, jobs, **common), work / f"c0-{rep}.db"),
        lambda rep: sweep_run(
            grid_spec(args, ckpt, jobs, **common, policy_server=True, server_batch=10), work / f"c1-{rep}.db"
        ),
    )
    label = "policy server (batch 10, exact) / today's path, 2 workers, the grid of (b)"
    report("c", label, "workers' own policies", "policy server", times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="libero_object")
    ap.add_argument("--tasks", default="0", help="(a): the task it runs")
    ap.add_argument("--trials", type=int, default=2, help="(a): trials (envs) in the batch")
    ap.add_argument("--steps", type=int, default=10, help="(a): step cap per rollout")
    ap.add_argument("--jobs", default="8,2", help="(b): the grids' job counts (tasks 0..J-1); (c) runs the first")
    ap.add_argument("--worker-trials", type=int, default=2, help="(b), (c): trials per task")
    ap.add_argument("--worker-steps", type=int, default=40, help="(b), (c): step cap per rollout")
    ap.add_argument("--repeats", type=int, default=5, help="alternated baseline/candidate pairs per part")
    ap.add_argument("--only", default="a,b,c", help="which parts to run, comma-separated")
    args = ap.parse_args()
    args.tasks = [int(t) for t in args.tasks.split(",")]
    args.jobs = [int(j) for j in args.jobs.split(",")]
    from helpers.checkpoints import build_tiny_checkpoint

    work = Path(tempfile.mkdtemp(prefix="smva-bench-engine-"))
    try:
        ckpt = build_tiny_checkpoint(work / "ckpt", "mamba")
        print(f"{os.cpu_count()} CPUs, load average {load()}; {args.suite}, cameras of the tiny checkpoint")
        for part in args.only.split(","):
            {"a": part_a, "b": part_b, "c": part_c}[part](args, ckpt, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
