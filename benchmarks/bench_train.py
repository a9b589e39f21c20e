"""Training throughput on the CPU at the tiny preset: `smva train` (B0, M1) against lerobot's `lerobot-train`.

Both train the same SmolVLA configuration (tiny random SmolVLM backbone, 64x64 images, chunk 50) on the
same recorded tiny LIBERO dataset, batch and workers, as separate processes, interleaved over rounds so
that a shared machine's load hits both alike. Throughput is steady state: the median over steps after
the first few of batch / step time, where a step is data loading + preprocessing + forward/backward/AdamW
(lerobot logs `data_s` and `updt_s` per step, smva logs the step's wall time). Wall seconds per process
(start-up, dataset and model building, the final checkpoint) are shown too.

smva trains the tiny preset on one CPU thread (its matrices are too small to split); lerobot-train uses
torch's default (one thread per core). lerobot-train also runs with OMP_NUM_THREADS=1, so that the
comparison at equal threads is there as well.

    .venv/bin/python benchmarks/bench_train.py [--steps 30] [--rounds 2] [--batch-size 8] [--num-workers 0]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BIN = Path(sys.executable).parent
WARMUP = 5  # first steps excluded: allocator and kernel warm-up
LEROBOT, LEROBOT_1 = "lerobot SmolVLA", "lerobot SmolVLA 1 thread"
LEROBOT_STEP = re.compile(r"step:(\d+) .*?updt_s:([\d.]+) data_s:([\d.]+)")


def run_smva(mixer: str, args, work: Path, dataset: Path) -> tuple[list[float], float]:
    from smolmamba_cli.training.log import read_log

    out = work / f"smva-{mixer}-{time.monotonic_ns()}"
    t = time.perf_counter()
    subprocess.run(
        [
            str(BIN / "smva"),
            "train",
            "--mixer",
            mixer,
            "--seed",
            "0",
            "--name",
            f"bench-{out.name}",
            "--preset",
            "tiny",
            "--steps",
            str(args.steps),
            "--batch-size",
            str(args.batch_size),
            "--num-workers",
            str(args.num_workers),
            "--dataset",
            str(dataset),
            "--output",
            str(out),
            "--db",
            str(work / "bench.db"),
        ],
        check=True,
        capture_output=True,
    )
    wall = time.perf_counter() - t
    return [r["samples_per_s"] for r in read_log(out)][WARMUP:], wall


def run_lerobot(args, work: Path, dataset: Path, vlm: Path, threads: int | None) -> tuple[list[float], float]:
    from smolmamba_cli.training.train import PRESET_OVERRIDES

    lr = PRESET_OVERRIDES["tiny"]
    t = time.perf_counter()
    proc = subprocess.run(
        [
            str(BIN / "lerobot-train"),
            "--policy.type=smolvla",
            f"--policy.vlm_model_name={vlm}",
            "--policy.load_vlm_weights=false",
            "--policy.push_to_hub=false",
            "--policy.device=cpu",
            "--policy.resize_imgs_with_padding=[64,64]",
            "--policy.tokenizer_max_length=32",
            f"--policy.optimizer_lr={lr['optimizer_lr']}",
            f"--policy.scheduler_decay_lr={lr['scheduler_decay_lr']}",
            "--dataset.repo_id=local/tiny-libero",
            f"--dataset.root={dataset}",
            f"--batch_size={args.batch_size}",
            f"--steps={args.steps}",
            "--log_freq=1",
            "--save_checkpoint=false",
            f"--num_workers={args.num_workers}",
            f"--output_dir={work / f'lerobot-{time.monotonic_ns()}'}",
            "--wandb.enable=false",
            "--seed=0",
        ],
        check=True,
        capture_output=True,
        text=True,
        env={**os.environ, **({"OMP_NUM_THREADS": str(threads)} if threads else {})},
    )
    wall = time.perf_counter() - t
    steps = {int(m[1]): float(m[2]) + float(m[3]) for m in LEROBOT_STEP.finditer(proc.stdout + proc.stderr)}
    if len(steps) != args.steps:
        raise RuntimeError(f"parsed {len(steps)} of {args.steps} lerobot-train steps")
    return [args.batch_size / steps[k] for k in sorted(steps)][WARMUP:], wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--num-workers", type=int, default=0)
    args = ap.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")

    from smolmamba_cli.data.tiny_dataset import build_tiny_dataset
    from smolmamba_cli.experts.tiny_backbone import build_tiny_backbone

    dataset, vlm = build_tiny_dataset(), build_tiny_backbone()
    rates: dict[str, list[float]] = {"smva B0": [], LEROBOT: [], LEROBOT_1: [], "smva M1": []}
    walls: dict[str, list[float]] = {k: [] for k in rates}
    with tempfile.TemporaryDirectory(prefix="smva-bench-train-") as tmp:
        work = Path(tmp)
        for r in range(args.rounds):
            for name in rates:
                if name.startswith("lerobot"):
                    sps, wall = run_lerobot(args, work, dataset, vlm, 1 if name == LEROBOT_1 else None)
                else:
                    sps, wall = run_smva("attention" if name.endswith("B0") else "mamba", args, work, dataset)
                rates[name] += sps
                walls[name].append(wall)
                print(
                    f"round {r + 1}: {name:22s} {statistics.median(sps):7.1f} samples/s  ({wall:.1f} s wall)",
                    flush=True,
                )

    summary = {
        name: {"samples_per_s": round(statistics.median(v), 2), "wall_s": round(statistics.median(walls[name]), 1)}
        for name, v in rates.items()
    }
    ratio = summary["smva B0"]["samples_per_s"] / summary[LEROBOT]["samples_per_s"]
    ratio_1 = summary["smva B0"]["samples_per_s"] / summary[LEROBOT_1]["samples_per_s"]
    print(
        f"\nCPU, tiny preset, batch {args.batch_size}, {args.steps} steps (first {WARMUP} excluded), "
        f"{args.num_workers} workers, {args.rounds} rounds; median samples/s:"
    )
    for name, v in summary.items():
        print(f"  {name:22s} {v['samples_per_s']:7.1f}   wall {v['wall_s']:.1f} s")
    print(f"  ratio smva B0 / lerobot-train = {ratio:.2f} (defaults), {ratio_1:.2f} (both on 1 thread)")
    print(
        json.dumps(
            {
                "summary": summary,
                "ratio_b0_over_lerobot": round(ratio, 3),
                "ratio_b0_over_lerobot_1_thread": round(ratio_1, 3),
                "args": vars(args),
            }
        )
    )


if __name__ == "__main__":
    main()
