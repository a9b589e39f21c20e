"""Chunk-generation latency of B0 (attention expert) vs M1 (Mamba expert) on the CPU.

One chunk = `predict_action_chunk`: the prefix (vision encoder, VLM prefill of the KV cache) plus
`num_steps` (10) Euler denoising steps of the action expert over the 50 action positions. The denoising
time is measured separately (by wrapping `denoise_step`), since only that part differs between B0 and M1.

Presets:
- tiny: the tiny random backbone (tests), both LIBERO cameras;
- paper: the paper's expert size (SmolVLM2-500M architecture, first 16 VLM layers, expert width 720)
  with random weights (load_vlm_weights=False). To stay tractable on 2 CPU cores it uses one camera and
  resizes images to --paper-image-size (default 256 instead of the paper's 512): this shrinks only the
  (shared, frozen) vision/prefix part, not the expert.

M1 is timed three ways on the same model: "M1 before" runs the selective scan's training forward (state
checkpoints, saved tensors) as every chunk did before the inference forward existed, "M1 torch" the
PyTorch inference forward, and "M1" what `selective_scan` now takes when no backward follows: the fused
C++ loops (policies/smolmamba/cpu_fused.py; built on first use).

Runs use one torch thread by default (--threads). The runs are interleaved (B0, M1 before, M1, B0, ...)
so that load from other processes hits all alike; medians are reported. Usage:
    HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_chunk_latency.py [--presets tiny,paper]
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from smolmamba_cli import experts as E  # noqa: E402
from smolmamba_cli.policies.smolmamba import cpu_fused  # noqa: E402
from smolmamba_cli.policies.smolmamba import selective_scan as scan  # noqa: E402

TASK = "pick up the black bowl between the plate and the ramekin and place it on the plate"


def _build(mixer: str, preset: str, image_size: int, cameras: int):
    overrides = {"device": "cpu"}
    if preset == "paper":
        overrides["resize_imgs_with_padding"] = (image_size, image_size)
    config = E.make_config(mixer, "paper-arch" if preset == "paper" else "tiny", **overrides)
    torch.manual_seed(0)
    policy = E.make_policy(config).eval()
    pre, _ = E.make_processors(config, None)
    keys = ["observation.images.image", "observation.images.image2"][:cameras]
    return policy, pre, keys


def _batch(pre, keys, batch_size: int):
    g = torch.Generator().manual_seed(0)
    raw = {k: torch.rand(batch_size, 3, 256, 256, generator=g) for k in keys}
    raw["observation.state"] = torch.randn(batch_size, 8, generator=g)
    raw["task"] = [TASK] * batch_size
    return pre(raw)


class _DenoiseTimer:
    """Wraps model.denoise_step and accumulates its wall time."""

    def __init__(self, model):
        self.model, self.orig, self.total = model, model.denoise_step, 0.0
        model.denoise_step = self

    def __call__(self, *args, **kwargs):
        t = time.perf_counter()
        out = self.orig(*args, **kwargs)
        self.total += time.perf_counter() - t
        return out


def _timed_chunk(r: dict, noise, inference_forward: bool, fused: bool) -> None:
    scan.INFERENCE_FORWARD, cpu_fused.ENABLED = inference_forward, fused
    try:
        r["timer"].total = 0.0
        t = time.perf_counter()
        r["policy"].predict_action_chunk(dict(r["batch"]), noise=noise)
        r["chunk"].append(time.perf_counter() - t)
        r["denoise"].append(r["timer"].total)
    finally:
        scan.INFERENCE_FORWARD = cpu_fused.ENABLED = True


def bench_preset(preset: str, repeats: int, batch_size: int, image_size: int, cameras: int) -> dict:
    runs = {}
    for label, mixer in (("B0", "attention"), ("M1", "mamba")):
        t = time.perf_counter()
        policy, pre, keys = _build(mixer, preset, image_size, cameras)
        batch = _batch(pre, keys, batch_size)
        runs[label] = {
            "policy": policy,
            "batch": batch,
            "timer": _DenoiseTimer(policy.model),
            "build_s": time.perf_counter() - t,
            "chunk": [],
            "denoise": [],
        }
    # The same M1 model under the scan's training forward and its PyTorch inference forward.
    runs["M1 before"] = {**runs["M1"], "chunk": [], "denoise": []}
    runs["M1 torch"] = {**runs["M1"], "chunk": [], "denoise": []}
    variants = [("B0", True, True), ("M1 before", False, False), ("M1 torch", True, False), ("M1", True, True)]
    noise = torch.randn(batch_size, 50, 32, generator=torch.Generator().manual_seed(1))
    with torch.inference_mode():
        for label, inference_forward, fused in variants:  # warm-up (and the fused scan's build)
            _timed_chunk({**runs[label], "chunk": [], "denoise": []}, noise, inference_forward, fused)
        for _ in range(repeats):
            for label, inference_forward, fused in variants:
                _timed_chunk(runs[label], noise, inference_forward, fused)
    out = {}
    for label, r in runs.items():
        chunk, denoise = statistics.median(r["chunk"]), statistics.median(r["denoise"])
        out[label] = {
            "chunk_ms": 1e3 * chunk,
            "denoise_ms": 1e3 * denoise,
            "prefix_ms": 1e3 * statistics.median(c - d for c, d in zip(r["chunk"], r["denoise"])),
            "build_s": r["build_s"],
            "trainable": E.param_counts(r["policy"])["trainable"],
        }
    del runs
    gc.collect()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="tiny,paper")
    ap.add_argument("--repeats", type=int, default=None, help="timed chunks per model (tiny 10, paper 3)")
    ap.add_argument("--batch-size", type=int, default=1)
    ap.add_argument("--paper-image-size", type=int, default=256)
    ap.add_argument("--paper-cameras", type=int, default=1, choices=(1, 2))
    # One thread by default: on a shared 2-core box, 2 threads thrash (10x slower) as soon as other
    # processes run; pass --threads 2 (or more) on an idle machine.
    ap.add_argument("--threads", type=int, default=1, help="torch threads (0: torch's choice)")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch {args.batch_size}, "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    for preset in [p.strip() for p in args.presets.split(",") if p.strip()]:
        if preset not in ("tiny", "paper"):
            ap.error(f"unknown preset {preset!r}")
        repeats = args.repeats or (10 if preset == "tiny" else 3)
        cams = 2 if preset == "tiny" else args.paper_cameras
        size = 64 if preset == "tiny" else args.paper_image_size
        res = bench_preset(preset, repeats, args.batch_size, args.paper_image_size, cams)
        b0, before, torch_fwd, m1 = res["B0"], res["M1 before"], res["M1 torch"], res["M1"]
        print(
            f"\n[{preset}] {cams} camera(s) at {size}x{size}, {repeats} timed chunks each; "
            f"trainable B0 {b0['trainable']:,} / M1 {m1['trainable']:,}; build {b0['build_s']:.0f}s / "
            f"{m1['build_s']:.0f}s"
        )
        print(
            f"{'':18}{'B0 ms':>10}{'M1 before':>11}{'M1 torch':>10}{'M1 ms':>10}"
            f"{'M1/B0 before':>14}{'torch':>7}{'M1/B0':>8}"
        )
        for key, name in (("chunk_ms", "chunk (total)"), ("prefix_ms", "prefix"), ("denoise_ms", "denoise x10")):
            ratios = [r[key] / b0[key] if b0[key] else float("nan") for r in (before, torch_fwd, m1)]
            print(
                f"{name:18}{b0[key]:10.1f}{before[key]:11.1f}{torch_fwd[key]:10.1f}{m1[key]:10.1f}"
                f"{ratios[0]:14.2f}{ratios[1]:7.2f}{ratios[2]:8.2f}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
