"""M1 against B0 in one run: GFLOPs per call and per episode, and the measured latency of a call.

FLOPs are experts.flops' counts: at the tiny preset of a real call (call_flops on a random tiny model), at
the paper size from the architecture (architecture_flops: no weights; the CPU cannot time a paper-size
model usefully, so that size has FLOPs only). An episode is taken at the step limit of LIBERO-Spatial
(280 steps, the length of a failed episode): ceil(280 / N) calls at horizon N. The latency is the wall
time of one ChunkPolicy call on one observation (preprocessing, prefix, 10 Euler steps, postprocessing),
B0 and M1 timed in alternation so that load from other processes falls on both; medians and p90 are
reported with the load average.

    HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_compute.py [--repeats 20] [--threads 1] [--no-paper]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from smolmamba_cli import experts  # noqa: E402
from smolmamba_cli.evaluation.rollout import ChunkPolicy  # noqa: E402
from smolmamba_cli.experts.flops import INSTRUCTION, architecture_flops, call_flops  # noqa: E402

MODELS = {"B0": "attention", "M1": "mamba"}
EPISODE_STEPS = 280  # LIBERO-Spatial's step limit (lerobot's TASK_SUITE_MAX_STEPS)
HORIZONS = (1, 10, 50)


def _policy(mixer: str) -> ChunkPolicy:
    torch.manual_seed(0)
    config = experts.make_config(mixer, "tiny", device="cpu")
    stats = {
        "observation.state": {"mean": torch.zeros(8), "std": torch.ones(8)},
        "action": {"mean": torch.zeros(7), "std": torch.full((7,), 0.3)},
    }
    pre, post = experts.make_processors(config, stats)
    return ChunkPolicy(experts.make_policy(config, device="cpu").eval(), pre, post)


def _observation() -> dict:
    g = torch.Generator().manual_seed(0)
    return {
        "observation.images.image": torch.rand(1, 3, 256, 256, generator=g),
        "observation.images.image2": torch.rand(1, 3, 256, 256, generator=g),
        "observation.state": torch.randn(1, 8, generator=g),
        "task": [INSTRUCTION],
    }


def per_episode(flops: int) -> dict:
    return {str(n): flops * math.ceil(EPISODE_STEPS / n) / 1e9 for n in HORIZONS}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20, help="timed calls per model (after one warm-up)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (0: torch's choice)")
    ap.add_argument("--no-paper", action="store_true", help="skip the paper-size FLOP count (a minute on 2 cores)")
    ap.add_argument("--json", dest="json_out", help="also write the results as JSON here")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    load_before = os.getloadavg()
    obs = _observation()
    policies = {label: _policy(mixer) for label, mixer in MODELS.items()}
    noise = torch.randn(1, *policies["B0"].noise_shape, generator=torch.Generator().manual_seed(1))
    results: dict = {"tiny": {}, "paper": {}}
    for label, policy in policies.items():
        results["tiny"][label] = {"flops_per_call": call_flops(policy, obs, noise).as_dict()}
        policy(obs, noise)  # warm-up: M1's fused CPU extension is built or loaded on first use
    times: dict[str, list[float]] = {label: [] for label in policies}
    for _ in range(args.repeats):
        for label, policy in policies.items():
            t0 = time.perf_counter()
            policy(obs, noise)
            times[label].append(1000 * (time.perf_counter() - t0))
    for label, ms in times.items():
        ms.sort()
        results["tiny"][label]["latency_ms_p50"] = statistics.median(ms)
        results["tiny"][label]["latency_ms_p90"] = ms[min(len(ms) - 1, math.ceil(0.9 * len(ms)) - 1)]
    if not args.no_paper:
        for label, mixer in MODELS.items():
            config = experts.make_config(mixer, "paper-arch", device="cpu")
            results["paper"][label] = {"flops_per_call": architecture_flops(config).as_dict()}
    load_after = os.getloadavg()
    results["load_average"] = {"before": load_before, "after": load_after}
    results["threads"] = torch.get_num_threads()

    print(
        f"torch threads {torch.get_num_threads()}, load average {load_before[0]:.1f} before, "
        f"{load_after[0]:.1f} after; an episode = {EPISODE_STEPS} steps (ceil(steps / N) calls)"
    )
    for size, rows in results.items():
        if size not in ("tiny", "paper") or not rows:
            continue
        header = ["model", "GFLOPs/call", *(f"GFLOPs/ep N={n}" for n in HORIZONS)]
        if size == "tiny":
            header += ["p50 ms", "p90 ms"]
        print(f"\n{size} preset")
        print("  ".join(f"{h:>15}" for h in header))
        for label, r in rows.items():
            f = r["flops_per_call"]["total"]
            cells = [label, f"{f / 1e9:.3f}", *(f"{v:.1f}" for v in per_episode(f).values())]
            if size == "tiny":
                cells += [f"{r['latency_ms_p50']:.1f}", f"{r['latency_ms_p90']:.1f}"]
            print("  ".join(f"{c:>15}" for c in cells))
        b0, m1 = rows["B0"], rows["M1"]
        ratio = m1["flops_per_call"]["total"] / b0["flops_per_call"]["total"]
        expert = m1["flops_per_call"]["expert"] / b0["flops_per_call"]["expert"]
        line = f"M1/B0: FLOPs per call (and per episode) {ratio:.3f}, expert FLOPs {expert:.3f}"
        if size == "tiny":
            line += f", latency p50 {m1['latency_ms_p50'] / b0['latency_ms_p50']:.3f}"
        print(line)
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
