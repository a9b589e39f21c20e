"""How often `--batching fast` changes a rollout against `exact`: real LIBERO rollouts of the tiny B0 and M1.

The same grid (tasks x horizons x trials, step-capped) runs once with each episode's forward alone
(ChunkPolicy batching "exact") and once with one batched forward per call ("fast"), on the same
environments, common random numbers and checkpoints (random tiny weights, built as the tests build
them), and the rollouts are compared key by key: success flips, changed step counts, the final
observation's robot state (eef pose, gripper, joints: max abs difference), and the executed actions
(how many of the actions both rollouts ran differ, and by how much at most). A control run repeats
`exact`: what differs there is the simulator's or the pipeline's nondeterminism, not fast's.

Random tiny policies never succeed within the cap, so 0 success flips here bounds nothing about trained
policies; the finer figures say how far fast's last bits carry through the simulator. Usage:
    python benchmarks/bench_flips.py [--suite libero_object] [--tasks 0] [--horizons 1,25] [--trials 3]
                                     [--steps 20] [--control] [--threads 1]
A bigger run: --tasks 0,1 --trials 3 --steps 40 --control.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterable
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import numpy as np  # noqa: E402

Key = tuple  # (model, task id, horizon, trial)


@dataclasses.dataclass(frozen=True)
class Rollout:
    success: bool
    steps: int
    state: np.ndarray  # the final observation's robot state, flattened
    actions: np.ndarray  # (steps, action dim): the actions the env executed, in order
    error: str | None = None


@dataclasses.dataclass(frozen=True)
class Flips:
    """One batching's rollouts against the other's, over the same keys."""

    rollouts: int
    success_flips: int
    step_changes: int
    state_changes: int  # rollouts whose final robot state differs in any value
    state_max: float  # the largest abs difference of a final robot-state value
    actions: int  # actions compared: each pair of rollouts' common prefix
    action_changes: int  # of those, actions with any value that differs
    action_max: float  # the largest abs difference of an action value


def compare(a: dict[Key, Rollout], b: dict[Key, Rollout]) -> Flips:
    """Compare two runs of one grid rollout by rollout; the runs must have the same keys."""
    if a.keys() != b.keys():
        raise ValueError(f"the runs have different rollouts: {sorted(a.keys() ^ b.keys())[:3]}")
    flips = steps = states = actions = action_changes = 0
    state_max = action_max = 0.0
    for key in a:
        x, y = a[key], b[key]
        flips += x.success != y.success
        steps += x.steps != y.steps
        # A rollout that failed at its reset has no state.
        state_diff = float(np.abs(x.state - y.state).max(initial=0.0)) if x.state.shape == y.state.shape else np.inf
        states += state_diff > 0
        state_max = max(state_max, state_diff)
        n = min(len(x.actions), len(y.actions))
        diff = np.abs(x.actions[:n].astype(np.float64) - y.actions[:n].astype(np.float64))
        actions += n
        action_changes += int((diff > 0).any(axis=1).sum())
        action_max = max(action_max, float(diff.max(initial=0.0)))
    return Flips(len(a), flips, steps, states, state_max, actions, action_changes, action_max)


def robot_state(observation: dict) -> np.ndarray:
    """Every array of an observation's robot_state (eef pos, quat, mat; gripper qpos, qvel; joints), flat."""
    out = []

    def add(value) -> None:
        if isinstance(value, dict):
            for key in sorted(value):
                add(value[key])
        elif value is not None:
            out.append(np.asarray(value, np.float64).ravel())

    add(observation["robot_state"])
    return np.concatenate(out)


class Recorded:
    """An env that keeps its rollout's executed actions and its latest observation's robot state."""

    def __init__(self, env):
        self.env, self.actions, self.state = env, [], np.zeros(0)

    def reset_to(self, k: int, seed: int | None = None) -> dict:
        obs = self.env.reset_to(k, seed=seed)
        self.actions, self.state = [], robot_state(obs)
        return obs

    def step(self, action):
        out = self.env.step(action)
        self.actions.append(np.array(action, copy=True))
        self.state = robot_state(out[0])
        return out

    def close(self) -> None:
        self.env.close()


def run_grid(checkpoints: dict, tasks, horizons, trials: int, steps: int, batching: str, pool, clock) -> dict:
    """Key -> Rollout for every (model, task, horizon, trial) of the grid under one batching."""
    from smolmamba_cli import experts
    from smolmamba_cli.evaluation.rollout import ChunkPolicy, run_trials

    policies = {label: ChunkPolicy(*experts.load_pretrained(path)[:3], batching) for label, path in checkpoints.items()}
    out = {}
    for task in tasks:  # the outer loop: the pool keeps one task's envs, and building them takes seconds
        for label, policy in policies.items():
            size = experts.inspect_checkpoint(checkpoints[label]).camera_size
            for horizon in horizons:
                envs = [Recorded(env) for env in pool.get(task, size, trials)]
                records = run_trials(envs, policy, task, range(trials), horizon, steps, model=label, timings=clock)
                for record, env in zip(records, envs):  # both in trial order
                    actions = np.stack(env.actions) if env.actions else np.zeros((0, 7))
                    rollout = Rollout(record.success, record.steps, env.state, actions, record.error)
                    out[(label, task.task_id, horizon, record.trial)] = rollout
    return out


def row(name: str, f: Flips) -> str:
    share = f"{f.action_changes} ({100 * f.action_changes / f.actions:.0f}%)" if f.actions else "0"
    return (
        f"| {name} | {f.rollouts} | {f.success_flips} | {f.step_changes} | {f.state_changes} | "
        f"{f.state_max:.1e} | {f.actions} | {share} | {f.action_max:.1e} |"
    )


def table(runs: Iterable[tuple[str, dict, dict]]) -> None:
    print(
        "| compared | rollouts | success flips | step counts changed | final robot states changed | "
        "largest state difference | actions compared | actions changed | largest action difference |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for name, a, b in runs:
        print(row(name, compare(a, b)))


def load() -> str:
    return ", ".join(f"{x:.1f}" for x in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="libero_object")
    ap.add_argument("--tasks", default="0", help="task ids, comma-separated")
    ap.add_argument("--horizons", default="1,25", help="execution horizons N, comma-separated")
    ap.add_argument("--trials", type=int, default=2, help="trials per task and horizon (one batch)")
    ap.add_argument("--steps", type=int, default=20, help="step cap per rollout")
    ap.add_argument("--control", action="store_true", help="run exact a second time and compare it too")
    ap.add_argument("--threads", type=int, default=1, help="torch threads; 1 is steadier on a busy box")
    args = ap.parse_args()

    import torch
    from helpers.checkpoints import build_tiny_checkpoint

    from smolmamba_cli.libero.env import EnvPool, suite_tasks

    torch.set_num_threads(args.threads)
    tasks = suite_tasks(args.suite, [int(t) for t in args.tasks.split(",")])
    horizons = [int(n) for n in args.horizons.split(",")]
    work = Path(tempfile.mkdtemp(prefix="smva-flips-"))
    pool = EnvPool()
    try:
        checkpoints = {
            "B0": build_tiny_checkpoint(work / "b0", "attention", seed=1),
            "M1": build_tiny_checkpoint(work / "m1", "mamba", seed=1),
        }
        print(
            f"{args.suite} tasks {args.tasks}, N={horizons}, {args.trials} trials, at most {args.steps} steps; "
            f"torch {torch.__version__}, {args.threads} thread(s); load average {load()} at the start"
        )
        runs, walls = {}, {}
        for name in ("exact", "fast") + (("exact again",) if args.control else ()):
            t0, clock = time.perf_counter(), Counter()
            runs[name] = run_grid(checkpoints, tasks, horizons, args.trials, args.steps, name.split()[0], pool, clock)
            walls[name] = time.perf_counter() - t0
            split = ", ".join(f"{k} {v:.0f} s" for k, v in sorted(clock.items(), key=lambda kv: -kv[1]))
            print(f"{name}: {walls[name]:.0f} s ({split})", flush=True)
        print(f"load average {load()} at the end")
        errors = sum(r.error is not None for run in runs.values() for r in run.values())
        successes = {name: sum(r.success for r in run.values()) for name, run in runs.items()}
        print(f"successes {successes}, errors {errors}\n")
        exact, fast = runs["exact"], runs["fast"]
        rows = []
        for model, horizon in sorted({(k[0], k[2]) for k in exact}):
            keys = [k for k in exact if (k[0], k[2]) == (model, horizon)]
            rows.append((f"fast vs exact, {model} N={horizon}", *({k: run[k] for k in keys} for run in (exact, fast))))
        rows.append(("fast vs exact, all", exact, fast))
        if args.control:
            rows.append(("exact vs exact again (control)", exact, runs["exact again"]))
        table(rows)
    finally:
        pool.close()
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
