"""The policy server's own cost (issue 24: "the policy server at batch 10 with exact against today's path"),
steady state, each side measured in the same run.

    python benchmarks/bench_server.py [--suite libero_object] [--trials 10] [--steps 8] [--repeats 2]

One task's `--trials` episodes run as one batch at N=1 (a policy call every step) for `--steps` steps on the
same, already built environments, with the tiny M1 under exact batching:
  baseline:  today's path, the episodes' forwards computed in this process (ChunkPolicy);
  candidate: the same calls through the sweep's policy server, a spawned process started and warmed up once
             (evaluation.sweep's server process and queues), each call one request of `--trials` rows.
Both compute on one torch thread (the server's count with one worker on 2 cores), so the ratio is what the
server adds: pickling the inputs and chunks through the queues and the process hops. Start-up (spawning,
imports, loading) is left out: a sweep pays it once, and bench_engine.py's (c) measures it whole.
The two sides' outcomes are checked to be equal, bit for bit, as exact promises.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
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
from smolmamba_cli.evaluation import sweep  # noqa: E402
from smolmamba_cli.evaluation.rollout import run_trials  # noqa: E402
from smolmamba_cli.evaluation.spec import SweepSpec  # noqa: E402
from smolmamba_cli.libero.env import EnvPool, suite_tasks  # noqa: E402

TARGET = 1.02


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="libero_object")
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--trials", type=int, default=10, help="episodes in the batch: rows of each request")
    ap.add_argument("--steps", type=int, default=8, help="step cap per rollout (a call each step at N=1)")
    ap.add_argument("--repeats", type=int, default=2, help="alternated baseline/candidate pairs")
    args = ap.parse_args()
    from helpers.checkpoints import build_tiny_checkpoint

    torch.set_num_threads(1)
    work = Path(tempfile.mkdtemp(prefix="bench-server-"))
    ckpt = build_tiny_checkpoint(work / "m1", "mamba", seed=0)
    spec = SweepSpec(checkpoints=[ckpt], suites=[args.suite], horizons=[1], device="cpu", batching="exact")
    runs = sweep._Runs(f"sqlite:///{work / 'unused.db'}", (experts.inspect_checkpoint(ckpt),), (0,), (0,))
    task = suite_tasks(args.suite, [args.task])[0]
    trials = list(range(args.trials))
    pool = EnvPool()
    envs = pool.get(task, runs.checkpoints[0].camera_size, len(trials))

    ctx = mp.get_context("spawn")
    setup_q, request_q, reply_q, event_q = ctx.Queue(), ctx.Queue(), ctx.Queue(), ctx.Queue()
    server = ctx.Process(target=sweep._serve, args=(setup_q, request_q, [reply_q], event_q), daemon=True)
    server.start()
    setup_q.put((spec, runs))
    sides = {
        "today's path": sweep.load_policy(spec, runs, 0),
        "policy server": sweep._remote_loader(runs, "exact", 0, request_q, reply_q)(0),
    }
    try:
        outcomes, times = {}, {side: [] for side in sides}
        for policy in sides.values():  # untimed: the server's load and first call, the envs' first reset
            run_trials(envs, policy, task, trials, 1, 1)
        load = "/".join(f"{x:.1f}" for x in os.getloadavg())
        for _ in range(args.repeats):
            for side, policy in sides.items():
                t0 = time.perf_counter()
                records = run_trials(envs, policy, task, trials, 1, args.steps)
                times[side].append(time.perf_counter() - t0)
                outcomes.setdefault(side, [(r.success, r.steps, r.chunk_jump, r.obs_hash) for r in records])
        load += " -> " + "/".join(f"{x:.1f}" for x in os.getloadavg())
    finally:
        request_q.put(None)
        server.join(timeout=30)
        pool.close()
    same = outcomes["today's path"] == outcomes["policy server"]
    base, cand = (statistics.median(times[side]) for side in sides)
    ratio = cand / base
    print(f"policy server / today's path, {args.trials} episodes x {args.steps} steps at N=1, tiny M1, exact:")
    print(f"    ratio {ratio:.3f} (target at most {TARGET}: {'met' if ratio <= TARGET else 'NOT met'})")
    for side in sides:
        runs_s = ", ".join(f"{t:.2f}" for t in times[side])
        print(f"    {side:<14} median {statistics.median(times[side]):7.2f} s  (runs {runs_s})")
    print(f"    outcomes, steps, chunk jumps and observation hashes equal: {same}")
    print(f"    load average (1/5/15 min) {load}, median of {args.repeats} alternated pairs")
    if not same:
        raise SystemExit("exact batching through the server changed an outcome")
    assert np.isfinite(ratio)


if __name__ == "__main__":
    main()
