"""Where evaluation time goes, and what the harness itself costs.

    python benchmarks/bench_harness.py [--suite libero_object] [--task 0] [--trials 2] [--steps 20] [--repeats 2]
                                       [--threads T]

1. Bare simulator: reset_to(k) + `steps` zero-action steps per trial, nothing else.
2. The same rollouts through `run_sweep` (batching, observation conversion, one DB transaction per
   rollout) with a trivial policy that returns zero chunks at N=1 (the most replanning): the ratio
   to (1) is the harness overhead. Both reuse the same, already built environments. 1 and 2 are
   bench_engine.py's part (a), run here on this benchmark's task, trials, steps and repeats.
3. Per-step split: each camera render timed alone vs a whole env step (physics + controller + both
   renders).
4. Rollouts/hour of the tiny policy at N=1 and N=50 with the step cap (time split into reset, step,
   policy, observation conversion), and extrapolated to the suite's full episode length (a failing
   rollout runs to the limit) from the measured reset, step and policy-call costs.
"""

import argparse
import math
import shutil
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from bench_engine import part_a  # noqa: E402

from smolmamba_cli import experts  # noqa: E402
from smolmamba_cli.evaluation.rollout import ChunkPolicy, run_trials  # noqa: E402
from smolmamba_cli.libero.env import CAMERAS, EnvPool, suite_tasks  # noqa: E402
from smolmamba_cli.libero.suites import max_steps as suite_max_steps  # noqa: E402


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="libero_object")
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--trials", type=int, default=2)
    ap.add_argument("--steps", type=int, default=20, help="step cap per rollout")
    ap.add_argument("--repeats", type=int, default=2, help="bare/harness pairs to alternate")
    ap.add_argument("--threads", type=int, help="torch threads (default: torch's); 1 is steadier on a busy box")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    from helpers.checkpoints import build_tiny_checkpoint

    task = suite_tasks(args.suite, [args.task])[0]
    work = Path(tempfile.mkdtemp(prefix="smva-bench-"))
    ckpt = build_tiny_checkpoint(work / "ckpt", "mamba")
    size = experts.inspect_checkpoint(ckpt).camera_size
    trials, steps = list(range(args.trials)), args.steps
    # 1 and 2: bench_engine's part (a), with its scene seeds, warm-up and alternated pairs. First: its envs,
    # closed at its end, would leave the envs below without a current GL context for the raw renders of 3.
    grid = argparse.Namespace(
        suite=args.suite, tasks=[args.task], trials=args.trials, steps=steps, repeats=args.repeats
    )
    part_a(grid, ckpt, work)

    pool = EnvPool()
    t0 = time.perf_counter()
    envs = pool.get(task, size, len(trials))
    for env, k in zip(envs, trials):
        env.reset_to(k)
    print(f"{task.suite} task {task.task_id}, {len(trials)} trials, {steps} steps each, cameras {size}")
    print(f"build + first reset: {(time.perf_counter() - t0) / len(trials):.2f} s per env")
    zero = np.zeros(7)

    # Interleaved, so that a background load on a shared machine hits renders and steps alike.
    sim, cams, total = envs[0]._env.env.sim, [c.removesuffix("_image") for c in CAMERAS], Counter()
    for _ in range(10):
        for c in cams:
            total[c] += timed(lambda c=c: sim.render(width=size[1], height=size[0], camera_name=c))
        total["step"] += timed(lambda: envs[0].step(zero))
    step, renders = total["step"] / 10, sum(total[c] for c in cams) / 10
    each = ", ".join(f"{c} {100 * total[c]:.0f} ms" for c in cams)  # 100 * (sum of 10) = mean in ms
    print(
        f"\nper env step {1000 * step:.0f} ms: renders {each} ({100 * renders / step:.0f}%), "
        f"physics + controller + rest {1000 * (step - renders):.0f} ms ({100 * (step - renders) / step:.0f}%)"
    )

    from smolmamba_cli.experts import load_pretrained

    policy = ChunkPolicy(*load_pretrained(ckpt, "cpu")[:3])
    full = suite_max_steps(task.suite)
    print(f"\ntiny policy rollouts/hour, one process, batch of {len(trials)}, capped at {steps} steps:")
    clocks, walls, n_steps = {}, {}, 0
    for horizon in (1, 50):
        clocks[horizon] = Counter()
        t0 = time.perf_counter()
        results = run_trials(envs, policy, task, trials, horizon, steps, timings=clocks[horizon])
        walls[horizon] = time.perf_counter() - t0
        n_steps += sum(r.steps for r in results)
        split = ", ".join(
            f"{k} {100 * v / walls[horizon]:.0f}%" for k, v in sorted(clocks[horizon].items(), key=lambda kv: -kv[1])
        )
        print(f"  N={horizon:>2}: {3600 * len(trials) / walls[horizon]:6.0f}/h ({split})")
    # Full-length estimate from the costs measured above, pooled over both runs.
    per_call = clocks[1]["policy"] / math.ceil(steps / 1)  # N=1: one batched call per step
    per_step = sum(c["step"] for c in clocks.values()) / n_steps
    reset = sum(c["reset"] for c in clocks.values()) / (2 * len(trials))
    print(
        f"  costs: reset {reset:.1f} s, env step {1000 * per_step:.0f} ms, batched policy call "
        f"{1000 * per_call:.0f} ms at B={len(trials)} (torch threads {torch.get_num_threads()})"
    )
    for horizon in (1, 50):
        per_rollout = reset + full * per_step + math.ceil(full / horizon) * per_call / len(trials)
        print(
            f"  N={horizon:>2} at the full {full} steps: about {3600 / per_rollout:.0f}/h "
            f"({per_rollout:.0f} s per rollout)"
        )
    pool.close()
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
