"""Chunk latency of every registered mixer on the CPU, as a ratio to B0 (attention), in one run.

One chunk = one policy call, `predict_action_chunk` of one observation: the prefix (vision encoder, VLM
prefill), which every mixer shares, plus 10 Euler denoising steps of the action expert, where the mixer
is. The denoising time is measured apart (bench_chunk_latency's denoise_step wrapper) since only it
differs between mixers.

Presets (bench_chunk_latency's): paper (default) = the paper's expert at its size (SmolVLM2-500M
architecture, random weights, one camera resized to --image-size) where the mixer's share of the time is
the real one; tiny = the tests' tiny backbone, a smoke run whose ratios say little.

B0 stays built; each other mixer is built in turn (two paper-size models at most in memory) and timed in
alternation with B0 (B0, X, B0, X, ...), so each ratio divides medians taken under the same load. One torch
thread by default. Usage:
    HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_mixers.py [--preset paper|tiny] [--mixers a,b] [--repeats 3]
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
sys.path.insert(0, str(Path(__file__).resolve().parent))

import torch  # noqa: E402
from bench_chunk_latency import _batch, _build, _DenoiseTimer  # noqa: E402  (same models, inputs and timer)

from smolmamba_cli import experts as E  # noqa: E402
from smolmamba_cli.policies.smolmamba.mixers import MIXERS, SPECS  # noqa: E402

BASELINE = "attention"


class Timed:
    """One built policy with its preprocessed observation, and its chunk and denoise times (s)."""

    def __init__(self, mixer: str, preset: str, image_size: int, cameras: int):
        t = time.perf_counter()
        self.policy, pre, keys = _build(mixer, preset, image_size, cameras)
        self.batch = _batch(pre, keys, 1)
        self.timer = _DenoiseTimer(self.policy.model)
        self.build_s = time.perf_counter() - t
        self.trainable = E.param_counts(self.policy)["trainable"]
        self.chunk: list[float] = []
        self.denoise: list[float] = []

    def call(self, noise, keep: bool = True) -> None:
        self.timer.total = 0.0
        t = time.perf_counter()
        self.policy.predict_action_chunk(dict(self.batch), noise=noise)
        if keep:
            self.chunk.append(time.perf_counter() - t)
            self.denoise.append(self.timer.total)


def bench(mixers: list[str], preset: str, repeats: int, image_size: int, cameras: int, log=print) -> dict:
    """mixer -> {chunk_ms, denoise_ms, b0_chunk_ms, chunk_ratio, denoise_ratio, trainable, build_s}: medians;
    a ratio is the median of each call's time over the B0 call just before it, so that a load which
    changes during the run cancels."""
    noise = torch.randn(1, 50, 32, generator=torch.Generator().manual_seed(1))
    base = Timed(BASELINE, preset, image_size, cameras)
    out = {}
    with torch.inference_mode():
        base.call(noise, keep=False)  # warm-up
        for mixer in mixers:
            other = base if mixer == BASELINE else Timed(mixer, preset, image_size, cameras)
            other.call(noise, keep=False)  # warm-up (and a kernel's first-use build)
            base.chunk, base.denoise = [], []
            if other is not base:
                other.chunk, other.denoise = [], []
            for _ in range(repeats):
                base.call(noise)
                if other is not base:
                    other.call(noise)
            b0 = {k: 1e3 * statistics.median(getattr(base, k)) for k in ("chunk", "denoise")}
            x = {k: 1e3 * statistics.median(getattr(other, k)) for k in ("chunk", "denoise")}
            ratio = {k: statistics.median(a / b for a, b in zip(getattr(other, k), getattr(base, k))) for k in b0}
            out[mixer] = {
                "chunk_ms": x["chunk"],
                "denoise_ms": x["denoise"],
                "chunk_ratio": ratio["chunk"],
                "denoise_ratio": ratio["denoise"],
                "b0_chunk_ms": b0["chunk"],
                "trainable": other.trainable,
                "build_s": other.build_s,
            }
            log(f"  {mixer}: chunk {x['chunk']:.0f} ms (B0 beside it {b0['chunk']:.0f} ms)")
            if other is not base:
                del other
                gc.collect()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="paper", choices=("paper", "tiny"))
    ap.add_argument("--mixers", default=",".join(MIXERS), help="registered mixers (default: all)")
    ap.add_argument("--repeats", type=int, default=3, help="timed chunks of each mixer, and of B0 beside it")
    ap.add_argument("--image-size", type=int, default=256, help="paper preset: the camera's size")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (0: torch's choice)")
    args = ap.parse_args(argv)
    mixers = [m.strip() for m in args.mixers.split(",") if m.strip()]
    unknown = [m for m in mixers if m not in SPECS]
    if unknown:
        ap.error(f"unknown mixer(s) {', '.join(unknown)} (choose from {', '.join(MIXERS)})")
    if args.threads:
        torch.set_num_threads(args.threads)
    cameras, size = (1, args.image_size) if args.preset == "paper" else (2, 64)
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), batch 1, preset {args.preset} "
        f"({cameras} camera(s) at {size}x{size}), {args.repeats} timed chunks each, "
        f"load average {os.getloadavg()[0]:.1f} at start"
    )
    res = bench(mixers, args.preset, args.repeats, args.image_size, cameras)
    print(f"load average {os.getloadavg()[0]:.1f} at end\n")
    # B0's own times beside each mixer: under a changing load they move as much as the mixers' do.
    header = f"{'mixer (label)':24}{'trainable':>13}{'chunk ms':>10}{'B0 ms':>8}{'x/B0':>7}"
    print(header + f"{'denoise x10 ms':>16}{'x/B0':>7}")
    for mixer, r in res.items():
        name = f"{mixer} ({SPECS[mixer].label})"
        print(
            f"{name:24}{r['trainable']:>13,}{r['chunk_ms']:10.0f}{r['b0_chunk_ms']:8.0f}{r['chunk_ratio']:7.2f}"
            f"{r['denoise_ms']:16.0f}{r['denoise_ratio']:7.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
