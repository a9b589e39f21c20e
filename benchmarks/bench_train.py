"""Training throughput on the CPU at the tiny preset: `smva train` (B0, M1) against lerobot's `lerobot-train`.

Both train the same SmolVLA configuration (tiny random SmolVLM backbone, 64x64 images, chunk 50) on the
same recorded tiny LIBERO dataset, batch and workers, as separate processes, interleaved over rounds so
that a shared machine's load hits both alike. Each worker count given is run (default 0 and 2: with
workers, data loading overlaps the update, as on a GPU box).

Throughput is steady state: the median over steps after the first few of batch / step time, where a
step is data loading + preprocessing + forward/backward/AdamW. The split of a step, as means over the
same steps, is
- data: next batch + preprocessing (lerobot logs it as `data_s`, smva as `data_s`);
- update: forward, backward, clipping, AdamW, scheduler (lerobot's `updt_s`, smva's `update_s`);
- other: the rest of the wall time between two steps (logging, display, checkpoint checks). smva's
  comes from its log's `elapsed_s`; lerobot-train's from the time between its `update_policy` calls,
  taken by running lerobot-train's own `main` with `update_policy` wrapped in a timestamp.
Wall seconds per process (start-up, dataset and model building, the final checkpoint) are shown too.

smva trains the tiny preset on one CPU thread (its matrices are too small to split); lerobot-train uses
torch's default (one thread per core). lerobot-train also runs with OMP_NUM_THREADS=1, so that the
comparison at equal threads is there as well. The load average is printed with the figures: on a
shared machine compare only the ratios of one run.

    .venv/bin/python benchmarks/bench_train.py [--steps 30] [--rounds 3] [--batch-size 8] [--num-workers 0 2]
        [--baseline DIR]   # also smva B0 from another source tree, e.g. `git archive REV | tar -x -C DIR`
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
BASELINE = "smva B0 baseline"
PARTS = ("data_ms", "update_ms", "other_ms")
LEROBOT_STEP = re.compile(r"step:(\d+) .*?updt_s:([\d.]+) data_s:([\d.]+)")
UPDATE_START = re.compile(r"^bench-update-start ([\d.]+)$", re.M)
# lerobot-train itself, with a timestamp at the start of each update_policy call.
LEROBOT_MAIN = """
import sys, time
from lerobot.scripts import lerobot_train as lt
update_policy = lt.update_policy
def timed(*args, **kwargs):
    print(f"bench-update-start {time.perf_counter():.6f}", file=sys.stderr, flush=True)
    return update_policy(*args, **kwargs)
lt.update_policy = timed
sys.argv[0] = "lerobot-train"
lt.main()
"""


def run_smva(mixer: str, args, workers: int, work: Path, dataset: Path, source: Path | None = None) -> dict:
    """`source`: a source tree of smolmamba_cli to run instead of the installed one (a baseline)."""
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
            str(workers),
            "--dataset",
            str(dataset),
            "--output",
            str(out),
            "--db",
            str(work / "bench.db"),
        ],
        check=True,
        capture_output=True,
        env={**os.environ, **({"PYTHONPATH": str(source)} if source else {})},
    )
    wall = time.perf_counter() - t
    log = read_log(out)
    # other of step k: its end to the next step's end, less the next step's time (batch / samples_per_s);
    # smva before the split was logged has no data_s / update_s.
    split = [
        (
            r.get("data_s"),
            r.get("update_s"),
            nxt["elapsed_s"] - r["elapsed_s"] - args.batch_size / nxt["samples_per_s"],
        )
        for r, nxt in zip(log[WARMUP:], log[WARMUP + 1 :])
    ]
    return {"sps": [r["samples_per_s"] for r in log][WARMUP:], "split": split, "wall": wall}


def run_lerobot(args, workers: int, work: Path, dataset: Path, vlm: Path, threads: int | None) -> dict:
    from smolmamba_cli.training.options import PRESET_OVERRIDES

    lr = PRESET_OVERRIDES["tiny"]
    t = time.perf_counter()
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            LEROBOT_MAIN,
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
            f"--num_workers={workers}",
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
    text = proc.stdout + proc.stderr
    steps = {int(m[1]): (float(m[3]), float(m[2])) for m in LEROBOT_STEP.finditer(text)}  # step: (data, update)
    starts = [float(m) for m in UPDATE_START.findall(text)]
    if len(steps) != args.steps or len(starts) != args.steps:
        raise RuntimeError(f"parsed {len(steps)} steps and {len(starts)} updates of {args.steps} lerobot-train steps")
    # update k starts at starts[k-1]; the next starts after update k, other k and data k+1
    split = [
        (*steps[k], starts[k] - starts[k - 1] - steps[k][1] - steps[k + 1][0]) for k in range(WARMUP + 1, args.steps)
    ]
    return {"sps": [args.batch_size / sum(steps[k]) for k in sorted(steps)][WARMUP:], "split": split, "wall": wall}


def load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--num-workers", type=int, nargs="+", default=[0, 2])
    ap.add_argument(
        "--baseline", type=Path, help="Also run smva B0 from this source tree (e.g. an older commit's checkout)."
    )
    args = ap.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")

    from smolmamba_cli.data.tiny_dataset import build_tiny_dataset
    from smolmamba_cli.experts.tiny_backbone import build_tiny_backbone

    dataset, vlm = build_tiny_dataset(), build_tiny_backbone()
    names = ("smva B0", LEROBOT, LEROBOT_1, "smva M1") + ((BASELINE,) if args.baseline else ())
    runs: dict[tuple[int, str], list[dict]] = {(w, n): [] for w in args.num_workers for n in names}
    loads = [load()]
    with tempfile.TemporaryDirectory(prefix="smva-bench-train-") as tmp:
        work = Path(tmp)
        for r in range(args.rounds):
            for workers in args.num_workers:
                for name in names:
                    if name.startswith("lerobot"):
                        run = run_lerobot(args, workers, work, dataset, vlm, 1 if name == LEROBOT_1 else None)
                    elif name == BASELINE:
                        run = run_smva("attention", args, workers, work, dataset, args.baseline)
                    else:
                        run = run_smva("attention" if name.endswith("B0") else "mamba", args, workers, work, dataset)
                    runs[workers, name].append(run)
                    print(
                        f"round {r + 1}, {workers} workers: {name:26s} {statistics.median(run['sps']):7.1f} samples/s"
                        f"  ({run['wall']:.1f} s wall, load {load()})",
                        flush=True,
                    )
            loads.append(load())

    summary = {}
    print(
        f"\nCPU, tiny preset, batch {args.batch_size}, {args.steps} steps (first {WARMUP} excluded), "
        f"{args.rounds} rounds; load average (1, 5, 15 min) before and after each round: {' | '.join(loads)}"
    )
    for workers in args.num_workers:
        print(f"{workers} workers: median samples/s; mean ms per step: data / update / other")
        rows = {}
        for name in names:
            done = runs[workers, name]
            row = {
                "samples_per_s": round(statistics.median(x for d in done for x in d["sps"]), 2),
                "wall_s": round(statistics.median(d["wall"] for d in done), 1),
            }
            splits = [s for d in done for s in d["split"]]
            for i, k in enumerate(PARTS):
                known = [s[i] for s in splits if s[i] is not None]
                row[k] = round(1e3 * statistics.mean(known), 1) if known else None
            rows[name] = row
            parts = " / ".join("   n/a" if row[k] is None else f"{row[k]:6.1f}" for k in PARTS)
            print(f"  {name:26s} {row['samples_per_s']:7.1f}   {parts}   wall {row['wall_s']:.1f} s")
        b0 = rows["smva B0"]["samples_per_s"]
        rows["ratio_b0_over_lerobot"] = round(b0 / rows[LEROBOT]["samples_per_s"], 3)
        rows["ratio_b0_over_lerobot_1_thread"] = round(b0 / rows[LEROBOT_1]["samples_per_s"], 3)
        if args.baseline:
            rows["ratio_b0_over_baseline"] = round(b0 / rows[BASELINE]["samples_per_s"], 3)
            print(f"  ratio smva B0 / baseline = {rows['ratio_b0_over_baseline']:.2f}")
        print(
            f"  ratio smva B0 / lerobot-train = {rows['ratio_b0_over_lerobot']:.2f} (defaults), "
            f"{rows['ratio_b0_over_lerobot_1_thread']:.2f} (both on 1 thread)"
        )
        summary[f"{workers}_workers"] = rows
    print(json.dumps({"summary": summary, "load": loads, "args": vars(args)}, default=str))


if __name__ == "__main__":
    main()
