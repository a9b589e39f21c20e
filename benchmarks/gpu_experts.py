"""Training-step and chunk-generation time and peak memory of B0 vs M1 at the paper's size (GPU).

For a GPU session: both experts are built with the paper's architecture (SmolVLM2-500M, first 16
layers, expert width 720, 2 cameras at 512x512) and random weights (nothing is downloaded), run under
bf16 autocast, and timed after warm-up with CUDA synchronisation:

- train step: forward (flow-matching loss) + backward + grad-norm clip + AdamW step, batch --train-batch (64);
- chunk: `predict_action_chunk` (prefix + 10 Euler steps) under inference mode, at each --infer-batches (1, 10);
- peak memory: torch.cuda.max_memory_allocated during each phase (models are built one at a time).

M1 is measured once per selective-scan implementation available on the device (`--scan-paths`,
default all of `selective_scan.available_paths`: mamba_ssm when installed, the Triton kernels, the
plain-PyTorch scan), B0 once (its expert has no scan); every figure is also printed as a ratio to B0.
Then the scan alone at one M1 layer's shape, per implementation, as a ratio to the PyTorch scan.

--dtypes pretrained (default) reproduces the dtypes lerobot 0.6.1 gets with load_vlm_weights=True:
the VLM *and the action expert* in bfloat16 (the expert's config inherits the loaded VLM's dtype),
Mamba's A_log and D in float32, the projections in float32. --dtypes float32 keeps everything float32.

`--tiny` runs the same code on the tiny test backbone (CPU is fine) to check the script end to end:
    HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/gpu_experts.py --tiny
On a GPU box with torch and transformers but not lerobot, README (Benchmarks) gives the one command
that installs the carried wheels and runs this script.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import statistics
import sys
import time
from contextlib import nullcontext
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from smolmamba_cli import experts as E  # noqa: E402
from smolmamba_cli.policies.smolmamba import selective_scan as scan  # noqa: E402

TASK = "put both the alphabet soup and the tomato sauce in the basket"


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def _reset_peak(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats()


def _peak_gb(device: str) -> float | None:
    return torch.cuda.max_memory_allocated() / 2**30 if device.startswith("cuda") else None


def _like_pretrained_dtypes(policy) -> None:
    """VLM and expert in bf16 as with load_vlm_weights=True; Mamba's A_log/D stay float32."""
    vwe = policy.model.vlm_with_expert
    vwe.vlm.to(torch.bfloat16)
    for name, p in vwe.lm_expert.named_parameters():
        if not name.endswith(("A_log", ".D")):
            p.data = p.data.to(torch.bfloat16)


def _build(mixer: str, args):
    if args.tiny:
        config = E.make_config(mixer, "tiny", device=args.device)
    else:
        config = E.make_config(
            mixer, "paper-arch", device=args.device, resize_imgs_with_padding=(args.image_size, args.image_size)
        )
    torch.manual_seed(0)
    policy = E.make_policy(config, device="cpu")
    if args.dtypes == "pretrained":
        _like_pretrained_dtypes(policy)
    policy.to(args.device)
    pre, _ = E.make_processors(config, None)
    return config, policy, pre


def _batch(pre, batch_size: int, cameras: int, with_action: bool):
    g = torch.Generator().manual_seed(0)
    raw = {
        k: torch.rand(batch_size, 3, 256, 256, generator=g)
        for k in ["observation.images.image", "observation.images.image2"][:cameras]
    }
    raw["observation.state"] = torch.randn(batch_size, 8, generator=g)
    raw["task"] = [TASK] * batch_size
    if with_action:
        raw["action"] = torch.randn(batch_size, 50, 7, generator=g)
    return pre(raw)


def _timed(fn, device: str, warmup: int, steps: int) -> list[float]:
    for _ in range(warmup):
        fn()
    _sync(device)
    out = []
    for _ in range(steps):
        t = time.perf_counter()
        fn()
        _sync(device)
        out.append(time.perf_counter() - t)
    return out


def scan_figures(args, paths: list[str]) -> list[dict]:
    """The selective scan alone at one M1 layer's shape (d_inner 1440, d_state 16, L 50; tiny: 64, 16, 50),
    bf16 inputs: forward under inference mode at the first inference batch, forward + backward at the
    training batch, per implementation."""
    d_inner = 64 if args.tiny else 1440
    out = []
    for path in paths:
        scan.set_scan_path(path)
        try:
            res = {"scan_path": path}
            for key, batch, grad in (
                ("scan_infer_ms", args.infer_batches[0], False),
                ("scan_train_ms", args.train_batch, True),
            ):
                g = torch.Generator().manual_seed(0)
                x = {
                    k: torch.randn(batch, 50, n, generator=g).to(args.device, torch.bfloat16).requires_grad_(grad)
                    for k, n in (("u", d_inner), ("delta", d_inner), ("z", d_inner), ("B", 16), ("C", 16))
                }
                A = -torch.rand(d_inner, 16, generator=g).mul(16).to(args.device).requires_grad_(grad)
                D, bias = (torch.randn(d_inner, generator=g).to(args.device).requires_grad_(grad) for _ in range(2))

                def step(x=x, A=A, D=D, bias=bias, grad=grad):
                    with torch.inference_mode(not grad):
                        y = scan.selective_scan(x["u"], x["delta"], A, x["B"], x["C"], D, x["z"], bias, True)
                    if grad:
                        y.float().sum().backward()

                res[key] = 1e3 * statistics.median(_timed(step, args.device, args.warmup, args.steps))
            out.append(res)
        finally:
            scan.set_scan_path(None)
    return out


def bench(label: str, mixer: str, args, path: str | None = None) -> dict:
    """Train step and chunk figures of one model; `path` forces the selective scan implementation (M1)."""
    scan.set_scan_path(path)
    try:
        return _bench(label, mixer, args) | {"scan_path": path or "-"}
    finally:
        scan.set_scan_path(None)


def _bench(label: str, mixer: str, args) -> dict:
    device = args.device
    autocast = (
        torch.autocast(device_type=device.split(":")[0], dtype=torch.bfloat16) if args.autocast else nullcontext()
    )
    _reset_peak(device)
    config, policy, pre = _build(mixer, args)
    counts = E.param_counts(policy)
    res = {"model": label, "trainable": counts["trainable"], "total": counts["total"], "weights_gb": _peak_gb(device)}

    # ---- training step
    policy.train()
    params = [p for p in policy.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(
        params,
        lr=config.optimizer_lr,
        betas=config.optimizer_betas,
        eps=config.optimizer_eps,
        weight_decay=config.optimizer_weight_decay,
    )
    batch = _batch(pre, args.train_batch, args.cameras, with_action=True)

    def train_step():
        with autocast:
            loss, _ = policy.forward(dict(batch))
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, config.optimizer_grad_clip_norm)
        opt.step()
        opt.zero_grad(set_to_none=True)

    _reset_peak(device)
    times = _timed(train_step, device, args.warmup, args.steps)
    res["train_ms"] = 1e3 * statistics.median(times)
    res["train_peak_gb"] = _peak_gb(device)
    opt = batch = None  # free the optimizer state before the chunk's peak is measured
    for p in params:
        p.grad = None
    gc.collect()

    # ---- chunk generation, at each inference batch size
    policy.eval()
    for size in args.infer_batches:
        batch = _batch(pre, size, args.cameras, with_action=False)
        noise = torch.randn(size, 50, config.max_action_dim, generator=torch.Generator().manual_seed(1)).to(device)

        def chunk(batch=batch, noise=noise):
            with torch.inference_mode(), autocast:
                policy.predict_action_chunk(dict(batch), noise=noise)

        _reset_peak(device)
        times = _timed(chunk, device, args.warmup, args.steps)
        res[f"chunk{size}_ms"] = 1e3 * statistics.median(times)
        res[f"chunk{size}_peak_gb"] = _peak_gb(device)
    policy = batch = pre = None
    gc.collect()
    _reset_peak(device)
    return res


def _fmt(v, spec):
    return format("-", ">" + spec.split(".")[0]) if v is None else format(v, spec)


def _columns(infer_batches) -> list[tuple[str, str, str]]:
    """(result key, header, format) of the figures, in print order."""
    cols = [("train_ms", "train ms", "10.1f"), ("train_peak_gb", "train GB", "10.2f")]
    for b in infer_batches:
        cols += [(f"chunk{b}_ms", f"chunk@{b} ms", "13.1f"), (f"chunk{b}_peak_gb", f"chunk@{b} GB", "13.2f")]
    return cols


def print_table(results: list[dict], infer_batches) -> None:
    """Figures of every run, then each as a ratio to B0's."""
    cols = _columns(infer_batches)
    print(f"\n{'model':6}{'scan':>11}{'trainable':>13}" + "".join(f"{h:>{f.split('.')[0]}}" for _, h, f in cols))
    for r in results:
        print(f"{r['model']:6}{r['scan_path']:>11}{r['trainable']:>13,}" + "".join(_fmt(r[k], f) for k, _, f in cols))
    base = next((r for r in results if r["model"] == "B0"), None)
    if base is None:
        return
    print("ratio to B0:")
    for r in results:
        if r is not base:
            ratios = [r[k] / base[k] if base[k] and r[k] is not None else None for k, _, _ in cols]
            print(
                f"{r['model']:6}{r['scan_path']:>11}{'':13}"
                + "".join(_fmt(v, f.split(".")[0] + ".2f") for v, (_, _, f) in zip(ratios, cols))
            )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiny", action="store_true", help="tiny backbone, small batches (CPU check)")
    ap.add_argument("--device", default=None, help="default: cuda if available, else cpu")
    ap.add_argument("--train-batch", type=int, default=None, help="default 64 (tiny: 4)")
    ap.add_argument("--infer-batches", default="1,10", help="chunk generation batch sizes, comma-separated")
    ap.add_argument(
        "--scan-paths",
        default=None,
        help="M1's selective scan implementations to time, comma-separated (mamba_ssm, triton, torch); "
        "default: all available on the device",
    )
    ap.add_argument("--steps", type=int, default=None, help="timed iterations (default 10, tiny 2)")
    ap.add_argument("--warmup", type=int, default=None, help="default 3 (tiny 1)")
    ap.add_argument("--cameras", type=int, default=2, choices=(1, 2))
    ap.add_argument("--image-size", type=int, default=512, help="resize_imgs_with_padding (paper: 512)")
    ap.add_argument("--dtypes", choices=("pretrained", "float32"), default="pretrained")
    ap.add_argument("--no-autocast", dest="autocast", action="store_false")
    ap.add_argument("--models", default="B0,M1")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args(argv)
    args.device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    args.train_batch = args.train_batch or (4 if args.tiny else 64)
    args.infer_batches = [int(b) for b in args.infer_batches.split(",") if b.strip()]
    available = scan.available_paths(args.device)
    paths = [p.strip() for p in args.scan_paths.split(",") if p.strip()] if args.scan_paths else available
    for p in paths:
        if p not in available:
            ap.error(f"scan path {p!r} is not available on {args.device} (available: {', '.join(available)})")
    args.steps = args.steps or (2 if args.tiny else 10)
    args.warmup = args.warmup if args.warmup is not None else (1 if args.tiny else 3)
    if args.device.startswith("cuda"):
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
        name = torch.cuda.get_device_name()
    else:
        name = f"CPU ({torch.get_num_threads()} threads)"
    print(
        f"device {name}; torch {torch.__version__}; {'tiny' if args.tiny else 'paper'} size; "
        f"train batch {args.train_batch}, infer batches {args.infer_batches}, {args.cameras} camera(s) at "
        f"{64 if args.tiny else args.image_size}px; dtypes {args.dtypes}; "
        f"bf16 autocast {'on' if args.autocast else 'off'}; median of {args.steps} after {args.warmup} warm-up"
    )
    print(f"selective scan paths timed for M1: {', '.join(paths)} (available: {', '.join(available)})")
    mixers = {"B0": "attention", "M1": "mamba"}
    results = []
    for label in [m.strip() for m in args.models.split(",") if m.strip()]:
        for path in paths if label == "M1" else [None]:
            results.append(bench(label, mixers[label], args, path))
    print_table(results, args.infer_batches)
    scans = scan_figures(args, paths)
    base = scans[-1] if paths[-1] == "torch" else scans[0]
    print(
        f"\nselective scan alone (bf16 inputs): forward at batch {args.infer_batches[0]} under inference mode, "
        f"forward + backward at batch {args.train_batch}; ratio to {base['scan_path']}"
    )
    for r in scans:
        infer, train = r["scan_infer_ms"], r["scan_train_ms"]
        print(
            f"{r['scan_path']:>11}  infer {infer:9.3f} ms ({infer / base['scan_infer_ms']:.2f}x)"
            f"  train {train:9.3f} ms ({train / base['scan_train_ms']:.2f}x)"
        )
    if args.json:
        args.json.write_text(
            json.dumps(
                {"device": name, "args": {k: str(v) for k, v in vars(args).items()}, "results": results, "scan": scans},
                indent=2,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
