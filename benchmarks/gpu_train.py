"""Training cost of each expert at the paper's size on a GPU: seconds per step and peak memory.

B0 and M1 on the SmolVLM2-500M architecture (16 VLM layers, random backbone weights: load_vlm_weights
False, so no hub), batch 64, 512x512 inputs (SmolVLA resizes the 256x256 LIBERO cameras), bf16
autocast, smva's own training step (`smolmamba_cli.training.train.update`: forward with SmolVLA's flow-matching
noise/time sampling, backward, clip 10, AdamW, cosine schedule). Batches are synthetic LIBERO-shaped
tensors, so the numbers exclude data loading. `--tiny` runs the same on the CPU at the tiny preset
as a smoke check.

    .venv/bin/python benchmarks/gpu_train.py [--steps 50] [--batch-size 64] [--mixers attention,mamba]
    .venv/bin/python benchmarks/gpu_train.py --tiny
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import torch

WARMUP = 5
TASK = "put both the alphabet soup and the tomato sauce in the basket"


def synthetic_batch(batch: int, image: int, chunk: int, generator: torch.Generator) -> dict:
    cams = {
        k: torch.randint(0, 256, (batch, 3, image, image), dtype=torch.uint8, generator=generator)
        for k in ("observation.images.image", "observation.images.image2")
    }
    return {
        **cams,
        "observation.state": torch.randn(batch, 8, generator=generator),
        "action": torch.randn(batch, chunk, 7, generator=generator),
        "action_is_pad": torch.zeros(batch, chunk, dtype=torch.bool),
        "task": [TASK] * batch,
    }


def bench(mixer: str, args) -> dict:
    from lerobot.utils.random_utils import set_seed

    from smolmamba_cli import experts
    from smolmamba_cli.data.batch import to_policy_batch
    from smolmamba_cli.training.options import PRESET_OVERRIDES
    from smolmamba_cli.training.setup import make_accelerator
    from smolmamba_cli.training.train import update

    accelerator = make_accelerator()
    device = str(accelerator.device)
    preset = "tiny" if args.tiny else "paper-arch"
    set_seed(0)
    config = experts.make_config(mixer, preset, device=device, **PRESET_OVERRIDES.get(preset, {}))
    stats = {
        "observation.state": {"mean": torch.zeros(8), "std": torch.ones(8)},
        "action": {"mean": torch.zeros(7), "std": torch.ones(7)},
    }
    policy = experts.make_policy(config, device)
    policy.train()
    pre, _ = experts.make_processors(config, stats)
    optimizer = config.get_optimizer_preset().build([p for p in policy.parameters() if p.requires_grad])
    scheduler = config.get_scheduler_preset().build(optimizer, 30_000)
    policy, optimizer, scheduler = accelerator.prepare(policy, optimizer, scheduler)
    counts = experts.param_counts(accelerator.unwrap_model(policy))
    g = torch.Generator().manual_seed(0)
    image = 64 if args.tiny else 256
    pool = [synthetic_batch(args.batch_size, image, config.chunk_size, g) for _ in range(2)]
    cuda = accelerator.device.type == "cuda"
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    times, losses = [], []
    for step in range(args.steps):
        t = time.perf_counter()
        batch = to_policy_batch(dict(pool[step % 2]), pre)
        loss, _ = update(policy, batch, optimizer, scheduler, accelerator, config.optimizer_grad_clip_norm)
        losses.append(loss.item())  # synchronizes the device: the step is complete
        times.append(time.perf_counter() - t)
    steady = times[WARMUP:] if len(times) > WARMUP else times
    out = {
        "mixer": mixer,
        "label": experts.LABELS[mixer],
        "preset": preset,
        "device": device,
        "device_name": torch.cuda.get_device_name() if cuda else "cpu",
        "batch_size": args.batch_size,
        "steps": args.steps,
        "s_per_step_median": round(statistics.median(steady), 4),
        "s_per_step_mean": round(statistics.fmean(steady), 4),
        "samples_per_s": round(args.batch_size / statistics.median(steady), 1),
        "peak_memory_gib": round(torch.cuda.max_memory_allocated() / 2**30, 2) if cuda else None,
        "trainable_params": counts["trainable"],
        "total_params": counts["total"],
        "first_loss": round(losses[0], 4),
        "last_loss": round(losses[-1], 4),
        "mixed_precision": accelerator.mixed_precision,
    }
    del policy, optimizer, scheduler
    if cuda:
        torch.cuda.empty_cache()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tiny", action="store_true", help="CPU smoke check at the tiny preset")
    ap.add_argument("--steps", type=int, default=None, help="default 50 (8 with --tiny)")
    ap.add_argument("--batch-size", type=int, default=None, help="default 64 (8 with --tiny)")
    ap.add_argument("--mixers", default="attention,mamba")
    ap.add_argument("--json-out", default=None, help="also write the results to this file")
    args = ap.parse_args()
    args.steps = args.steps or (8 if args.tiny else 50)
    args.batch_size = args.batch_size or (8 if args.tiny else 64)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    if not args.tiny and not torch.cuda.is_available():
        raise SystemExit("no CUDA device: run with --tiny for the CPU smoke check")
    results = []
    for mixer in args.mixers.split(","):
        r = bench(mixer.strip(), args)
        results.append(r)
        mem = f", peak {r['peak_memory_gib']} GiB" if r["peak_memory_gib"] is not None else ""
        print(
            f"{r['label']} ({r['preset']}, {r['device_name']}, batch {r['batch_size']}, {r['mixed_precision']}): "
            f"{r['s_per_step_median']:.3f} s/step median, {r['samples_per_s']} samples/s{mem}; "
            f"trainable {r['trainable_params']:,}",
            flush=True,
        )
    print(json.dumps(results))
    if args.json_out:
        with open(args.json_out, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
