"""How often `--batching fast` changes what `exact` computes, on the CPU with the tiny B0 and M1.

For each model and batch size B, `--calls` policy calls on random inputs and sampler noise are computed
both ways (rollout.ChunkPolicy: exact, each row alone; fast, one batched forward), and the table gives the
share of chunks (rows) with any action value that differs, the share of action values that differ, and
the largest difference. Random weights (the tiny preset, seed 0); one torch thread by default. Usage:
    HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_batching.py [--batches 2,5,10] [--calls 5]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from smolmamba_cli import experts  # noqa: E402
from smolmamba_cli.evaluation.rollout import ChunkPolicy  # noqa: E402

TASK = "put the bowl on the plate"


def build(mixer: str) -> ChunkPolicy:
    torch.manual_seed(0)
    config = experts.make_config(mixer, preset="tiny", device="cpu")
    stats = {
        "observation.state": {"mean": torch.zeros(8), "std": torch.ones(8)},
        "action": {"mean": torch.zeros(7), "std": torch.full((7,), 0.3)},
    }
    pre, post = experts.make_processors(config, stats)
    return ChunkPolicy(experts.make_policy(config).eval(), pre, post)


def inputs(n: int, g: torch.Generator) -> dict:
    return {
        "observation.images.image": torch.rand(n, 3, 64, 64, generator=g),
        "observation.images.image2": torch.rand(n, 3, 64, 64, generator=g),
        "observation.state": torch.randn(n, 8, generator=g),
        "task": [TASK] * n,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", default="2,5,10", help="batch sizes, comma-separated")
    ap.add_argument("--calls", type=int, default=5, help="policy calls per model and batch size")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    capability = torch.backends.cpu.get_cpu_capability()
    print(f"torch {torch.__version__}, CPU capability {capability}, {args.threads} thread(s)")
    print("| model | B | chunks | chunks that differ | action values that differ | largest difference |")
    print("| --- | --- | --- | --- | --- | --- |")
    for label, mixer in (("B0", "attention"), ("M1", "mamba")):
        policy = build(mixer)
        for batch in map(int, args.batches.split(",")):
            g = torch.Generator().manual_seed(batch)
            rows = values = differ_rows = differ_values = 0
            largest = 0.0
            for _ in range(args.calls):
                obs, noise = inputs(batch, g), torch.randn(batch, *policy.noise_shape, generator=g)
                policy.batching = "exact"
                exact = policy(obs, noise)
                policy.batching = "fast"
                fast = policy(obs, noise)
                differ = exact != fast
                rows += batch
                values += differ.size
                differ_rows += int(differ.reshape(batch, -1).any(axis=1).sum())
                differ_values += int(differ.sum())
                largest = max(largest, float(np.abs(exact - fast).max()))
            print(
                f"| {label} | {batch} | {rows} | {differ_rows} ({100 * differ_rows / rows:.0f}%) | "
                f"{100 * differ_values / values:.1f}% | {largest:.1e} |"
            )


if __name__ == "__main__":
    main()
