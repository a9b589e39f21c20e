"""Rollout cost at the paper's size: wall time per rollout and the share spent in the policy.

    python benchmarks/gpu_rollouts.py [--suite libero_object] [--task 0] [--trials 10] [--max-steps M]
    python benchmarks/gpu_rollouts.py --tiny     # CPU smoke check: tiny experts, 2 trials, 4 steps

Both experts (B0 attention, M1 Mamba) are built with random weights on the SmolVLM2-500M
architecture ("paper-arch" preset, offline), one task's trials run as one batch at N=1 and N=50
(one batched policy call per replanning step), on the same environments, under each --batching
(exact: each row's forward alone; fast: one batched forward), with rollouts an hour. Random policies never
succeed, so every rollout runs to the step limit (the suite's by default): the worst case.
"""

import argparse
import json
import math
import time
from collections import Counter

import torch

from smolmamba_cli import experts
from smolmamba_cli.evaluation.rollout import ChunkPolicy, run_trials
from smolmamba_cli.libero.env import EnvPool, policy_inputs, suite_tasks
from smolmamba_cli.libero.suites import max_steps as suite_max_steps


def build(mixer: str, preset: str, device: str) -> ChunkPolicy:
    config = experts.make_config(mixer, preset=preset, device=device)
    stats = {
        "observation.state": {"mean": torch.zeros(8), "std": torch.ones(8)},
        "action": {"mean": torch.zeros(7), "std": torch.full((7,), 0.3)},
    }
    pre, post = experts.make_processors(config, stats)
    return ChunkPolicy(experts.make_policy(config, device).eval(), pre, post)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tiny", action="store_true", help="tiny experts on the CPU, 2 trials, 4 steps")
    ap.add_argument("--suite", default="libero_object")
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--trials", type=int)
    ap.add_argument("--max-steps", type=int)
    ap.add_argument("--horizons", default="1,50")
    ap.add_argument("--batching", default="exact,fast", help="ChunkPolicy batchings, comma-separated")
    ap.add_argument("--out", help="also write the results as JSON here")
    args = ap.parse_args()
    preset, device = ("tiny", "cpu") if args.tiny else ("paper-arch", "cuda" if torch.cuda.is_available() else "cpu")
    trials = list(range(args.trials or (2 if args.tiny else 10)))
    max_steps = args.max_steps or (4 if args.tiny else suite_max_steps(args.suite))
    horizons = [int(h) for h in args.horizons.split(",")]
    task = suite_tasks(args.suite, [args.task])[0]
    gpu = torch.cuda.get_device_name() if device == "cuda" else "cpu"
    print(
        f"{task.suite} task {task.task_id}: {len(trials)} trials, {max_steps} steps max, preset {preset}, "
        f"device {gpu}, torch threads {torch.get_num_threads()}"
    )

    pool = EnvPool()
    t0 = time.perf_counter()
    envs = pool.get(task, (256, 256), len(trials))
    first = [env.reset_to(k) for env, k in zip(envs, trials)]
    print(f"env build + first reset: {(time.perf_counter() - t0) / len(trials):.1f} s per env")
    rows = []
    for mixer in ("attention", "mamba"):
        t0 = time.perf_counter()
        policy = build(mixer, preset, device)
        # Warm-up: CUDA context, kernels, allocator.
        policy(policy_inputs(first, task.language), torch.zeros(len(first), *policy.noise_shape))
        print(f"\n{experts.label_of(mixer)}: built in {time.perf_counter() - t0:.1f} s")
        for horizon, batching in [(h, b) for h in horizons for b in args.batching.split(",")]:
            policy.batching = batching
            clock = Counter()
            t0 = time.perf_counter()
            results = run_trials(envs, policy, task, trials, horizon, max_steps, timings=clock)
            wall = time.perf_counter() - t0
            calls = max(r.policy_calls for r in results)
            row = {
                "model": experts.label_of(mixer),
                "horizon": horizon,
                "batching": batching,
                "trials": len(trials),
                "device": gpu,
                "steps": sum(r.steps for r in results),
                "wall_s": round(wall, 2),
                "s_per_rollout": round(wall / len(trials), 2),
                "rollouts_per_hour": round(3600 * len(trials) / wall),
                "policy_share": round(clock["policy"] / wall, 3),
                "ms_per_batched_call": round(1000 * clock["policy"] / calls, 1),
                "ms_per_env_step": round(1000 * clock["step"] / max(1, sum(r.steps for r in results)), 1),
                "errors": sum(r.error is not None for r in results),
            }
            rows.append(row)
            print(
                f"  N={horizon:>2} {batching}: {row['s_per_rollout']:.2f} s per rollout "
                f"({row['rollouts_per_hour']} an hour), "
                f"policy {100 * row['policy_share']:.0f}% "
                f"({calls} batched calls of {row['ms_per_batched_call']:.0f} ms), "
                f"env step {row['ms_per_env_step']:.0f} ms, reset {clock['reset'] / len(trials):.1f} s/rollout"
            )
            assert all(r.policy_calls == math.ceil(r.steps / horizon) for r in results)
        del policy
        if device == "cuda":
            torch.cuda.empty_cache()
    pool.close()
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
