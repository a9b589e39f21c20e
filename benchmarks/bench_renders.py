"""Rollouts an hour when only the observed steps render (issue 32), against rendering every step, in one run.

    python benchmarks/bench_renders.py [--suite libero_object] [--task 0] [--trials 2] [--steps 100]
                                       [--horizons 1,25,50] [--repeats 3]

The tiny M1 checkpoint (random weights: its rollouts run to the step cap, the worst case of every sweep) runs
`--trials` trials of `--steps` steps at each N through rollout.run_trials, with renders="all" (every step renders
its two cameras, as before) and renders="used" (only the steps whose observation a policy call reads), alternated
`--repeats` times on the same environments. Printed per N: the median wall and CPU seconds of each, rollouts an
hour, the ratio used / all, and whether every outcome, step count, call count, observation hash and executed
action was equal; then the paper's mix (equal thirds of N=1, 25, 50: the hours of the three added). Targets: at
least 5x at N=50 and 2x on the mix. The load average is printed before and after: on a shared box it moves the
wall times, the CPU times much less.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

import numpy as np  # noqa: E402
import torch  # noqa: E402

from smolmamba_cli import experts  # noqa: E402
from smolmamba_cli.evaluation.rollout import ChunkPolicy, run_trials  # noqa: E402
from smolmamba_cli.libero.env import EnvPool, suite_tasks  # noqa: E402

TARGETS = {50: 5.0, "mix": 2.0}


def verdict(ratio: float, target: float | None) -> str:
    return "" if target is None else f" (target at least {target:g}: {'met' if ratio >= target else 'NOT met'})"


def cpu_seconds() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    return own.ru_utime + own.ru_stime


def load() -> str:
    return "/".join(f"{x:.1f}" for x in os.getloadavg())


class Actions:
    """Wraps the envs' step to keep every executed action of a run."""

    def __init__(self, envs):
        self.envs, self.log = envs, []
        for env in envs:
            env.step = self._logged(env)

    def _logged(self, env):
        def step(action):
            self.log.append(np.array(action))
            return type(env).step(env, action)

        return step


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="libero_object")
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--trials", type=int, default=2)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--horizons", default="1,25,50")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    from helpers.checkpoints import build_tiny_checkpoint

    torch.set_num_threads(1)  # the sweep's default (--policy-threads)
    ckpt = build_tiny_checkpoint(Path(tempfile.mkdtemp(prefix="bench-renders-")) / "m1", "mamba")
    policy = ChunkPolicy(*experts.load_pretrained(ckpt)[:3], "exact")
    task = suite_tasks(args.suite, [args.task])[0]
    pool = EnvPool()
    envs = pool.get(task, experts.inspect_checkpoint(ckpt).camera_size, args.trials)
    actions = Actions(envs)
    trials = list(range(args.trials))
    horizons = [int(h) for h in args.horizons.split(",")]
    print(
        f"{os.cpu_count()} CPUs, load average {load()}; {task.suite} task {task.task_id}, tiny M1, "
        f"{args.trials} trials x {args.steps} steps, median of {args.repeats} alternated pairs"
    )
    run_trials(envs, policy, task, trials, 1, 2)  # untimed: the simulators built, the policy warm
    per_rollout: dict[str, dict[int, float]] = {"all": {}, "used": {}}
    try:
        for n in horizons:
            times: dict[str, list] = {"all": [], "used": []}
            facts: dict[str, list] = {}
            before = load()
            for _ in range(args.repeats):
                for renders in ("all", "used"):
                    actions.log.clear()
                    c0, t0 = cpu_seconds(), time.perf_counter()
                    records = run_trials(envs, policy, task, trials, n, args.steps, renders=renders)
                    times[renders].append((time.perf_counter() - t0, cpu_seconds() - c0))
                    got = [(r.success, r.steps, r.policy_calls, r.obs_hash) for r in records], list(actions.log)
                    facts.setdefault(renders, got)
            (old_facts, old_actions), (new_facts, new_actions) = facts["all"], facts["used"]
            equal = old_facts == new_facts and all(np.array_equal(a, b) for a, b in zip(old_actions, new_actions))
            med = {k: [statistics.median(t[i] for t in v) for i in (0, 1)] for k, v in times.items()}
            for k in med:
                per_rollout[k][n] = med[k][0] / args.trials
            ratio = med["all"][0] / med["used"][0]
            met = verdict(ratio, TARGETS.get(n))
            print(f"N={n}: used / all rollouts an hour {ratio:.2f}x{met}; outcomes, actions equal: {equal}")
            for k, label in (("all", "every step renders"), ("used", "observed steps render")):
                wall, cpu = med[k]
                print(
                    f"    {label:<22} wall {wall:6.1f} s  cpu {cpu:6.1f} s  {3600 * args.trials / wall:8.0f} rollouts/h"
                )
            print(f"    load average {before} -> {load()}")
            if not equal:
                raise SystemExit(f"rendering only the observed steps changed a rollout at N={n}")
        if set(horizons) >= {1, 25, 50}:
            mix = {k: 3600 * 3 / sum(v[n] for n in (1, 25, 50)) for k, v in per_rollout.items()}
            ratio = mix["used"] / mix["all"]
            print(
                f"paper's mix (equal thirds of N=1, 25, 50): {mix['all']:.0f} -> {mix['used']:.0f} rollouts/h, "
                f"{ratio:.2f}x{verdict(ratio, TARGETS['mix'])}"
            )
    finally:
        pool.close()


if __name__ == "__main__":
    main()
